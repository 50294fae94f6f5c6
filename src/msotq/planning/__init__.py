"""msotq.planning"""
