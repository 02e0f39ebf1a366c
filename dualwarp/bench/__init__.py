"""dualwarp.bench"""
