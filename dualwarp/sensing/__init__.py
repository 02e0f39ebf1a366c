"""dualwarp.sensing"""
