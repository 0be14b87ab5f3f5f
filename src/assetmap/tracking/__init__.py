"""Tracking detections into spatial slots in the world frame."""

from assetmap.tracking.slots import SlotState, SlotTracker, TrackerConfig

__all__ = ["SlotState", "SlotTracker", "TrackerConfig"]
