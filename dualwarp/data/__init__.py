"""dualwarp.data"""
