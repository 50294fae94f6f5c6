"""msotq.control"""
