"""Fusion of the frames into world-frame state the later stages read (the floor grid)."""
