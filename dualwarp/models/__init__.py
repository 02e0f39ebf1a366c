"""dualwarp.models"""
