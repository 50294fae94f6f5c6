"""msotq.io"""
