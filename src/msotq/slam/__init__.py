"""msotq.slam"""
