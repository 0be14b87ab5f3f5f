"""Perception: the floor and walls of each frame, then its objects as slots.

``StructureStage`` grows the run's floor and wall model from every frame's points (for
any segmenter). ``FramePerception`` runs a per-frame 2D segmenter and associates its
detections, structure removed, into 3D slots with the ``SlotTracker``.
"""

from __future__ import annotations

import time

import numpy as np

from assetmap.geometry.frame_points import FrameGeometry
from assetmap.perception.protocol import FrameContext, Segmenter
from assetmap.perception.structure import FrameStructure, StructureConfig, StructureModel
from assetmap.stages.contracts import PerceptionUpdate
from assetmap.tracking.slots import SlotTracker, TrackerConfig
from assetmap.types import Frame


class StructureStage:
    """Owns the run's ``StructureModel`` (floor height, wall planes)."""

    def __init__(self, config: StructureConfig):
        self.model = StructureModel(config)

    def update(self, frame: Frame, geometry: FrameGeometry) -> FrameStructure:
        """Refine the floor and walls with one frame; returns the structure it sees."""
        pts = geometry.points_world[geometry.valid]
        nrm = geometry.normals_world[geometry.valid]
        self.model.update_floor(pts, nrm, camera_z=float(frame.T_world_cam[2, 3]))
        # Seeded by the frame, so a resumed run finds the same planes as an uninterrupted one.
        walls = self.model.update_walls(pts, nrm, frame.T_world_cam[:3, 3], seed=frame.index)
        return FrameStructure(self.model, walls)


class FramePerception:
    """A per-frame segmenter feeding the slot tracker."""

    def __init__(self, segmenter: Segmenter, tracker: TrackerConfig):
        self.segmenter = segmenter
        self.tracker = SlotTracker(tracker)

    def add(self, frame: Frame, context: FrameContext) -> PerceptionUpdate:
        t0 = time.perf_counter()
        detections = self.segmenter.segment(frame, context)
        t1 = time.perf_counter()
        g = context.geometry
        rgb = frame.rgb[:: g.stride, :: g.stride]
        per_detection = []
        for det in detections:
            sel = det.mask[:: g.stride, :: g.stride] & g.valid
            pts = g.points_world[sel]
            keep = ~context.structure.mask(pts)
            per_detection.append((pts[keep], rgb[sel][keep]))
        changed = self.tracker.update(frame, detections, per_detection)
        associated = sum(len(p) >= self.tracker.config.min_detection_points for p, _ in per_detection)
        return PerceptionUpdate(len(detections), int(associated), frozenset(changed), t1 - t0,
                                time.perf_counter() - t1)

    def scene_points(self) -> tuple[np.ndarray, np.ndarray]:
        """All slots' points (N, 3) world and their observation counts (N,), in slot order."""
        states = [self.tracker.slots[k] for k in sorted(self.tracker.slots)]
        if not states:
            return np.zeros((0, 3), np.float32), np.zeros(0, np.int64)
        return np.vstack([s.points() for s in states]), np.concatenate([s.counts for s in states])

    def slot_arrays(self) -> dict[str, np.ndarray]:
        """Every slot's points for ``slots.npz``: ``points`` (N, 3) float32 world,
        ``colors`` (N, 3) uint8, ``slot_ids`` (N,) int32, ``counts`` (N,) int32."""
        points, counts = self.scene_points()
        states = [self.tracker.slots[k] for k in sorted(self.tracker.slots)]
        return {
            "points": points,
            "colors": np.vstack([s.colors() for s in states]) if states else np.zeros((0, 3), np.uint8),
            "slot_ids": np.repeat(np.array([s.slot_id for s in states], np.int32),
                                  [s.n_points for s in states]).astype(np.int32),
            "counts": counts.astype(np.int32),
        }
