"""dualwarp.viz"""
