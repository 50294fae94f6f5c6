"""msotq.perception"""
