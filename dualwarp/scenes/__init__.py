"""dualwarp.scenes"""
