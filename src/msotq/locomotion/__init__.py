"""msotq.locomotion"""
