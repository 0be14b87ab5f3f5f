"""Synthetic worlds: room layouts, low-vantage trajectories, RGB-D rendering and a
RealSense-like sensor model, with ground truth (objects, boxes, instance masks, poses)."""
