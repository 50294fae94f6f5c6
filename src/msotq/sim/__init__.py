"""msotq.sim"""
