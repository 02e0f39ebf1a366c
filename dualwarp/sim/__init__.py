"""dualwarp.sim"""
