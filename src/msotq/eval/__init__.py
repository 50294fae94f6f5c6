"""msotq.eval"""
