"""The embedded class-agnostic segmenter: objects are what is left of the depth once
floor and walls are removed, broken at depth discontinuities into connected parts.

Needs no weights: depth, intrinsics and the camera pose are enough. Labels and track
ids are left ``None``; association happens in 3D (``assetmap.tracking``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.ndimage as ndi

from assetmap.backends import Availability
from assetmap.perception.protocol import FrameContext
from assetmap.types import Detection, Frame


@dataclass
class GeometricSegmenterConfig:
    """Parameters of the geometric segmenter."""

    edge_abs_m: float = 0.04
    """A depth jump between neighbours larger than this plus ``edge_rel`` x depth is an edge."""
    edge_rel: float = 0.03
    """Relative part of the depth-edge threshold."""
    min_pixels: int = 120
    """Smallest component kept, in strided pixels."""
    min_extent_m: float = 0.12
    """Smallest largest-dimension of a component kept, metres."""
    max_extent_m: float = 4.0
    """Components larger than this in any horizontal direction are structure."""


class GeometricSegmenter:
    """Class-agnostic instance masks from depth (the embedded default ``Segmenter``).

    Reads the frame's strided geometry and its structure (floor and walls, found by the
    structure stage before segmentation) from the ``FrameContext``.
    """

    name = "geometric-2d"

    def __init__(self, config: GeometricSegmenterConfig | None = None):
        self.config = config or GeometricSegmenterConfig()

    @classmethod
    def availability(cls, config) -> Availability:
        return Availability(True)

    @classmethod
    def from_config(cls, config, context) -> GeometricSegmenter:
        return cls(config.segmenter.geometric_2d)

    def segment(self, frame: Frame, context: FrameContext) -> list[Detection]:
        """Instance masks of one frame (full resolution, blocky at the stride)."""
        cfg = self.config
        g = context.geometry
        object_px = g.valid.copy()
        object_px[g.valid] = ~context.structure.mask(g.points_world[g.valid])
        object_px &= ~_depth_edges(frame.depth_m[:: g.stride, :: g.stride], cfg.edge_abs_m, cfg.edge_rel)
        labels, n = ndi.label(object_px)
        if n == 0:
            return []
        counts = np.bincount(labels.ravel(), minlength=n + 1)
        detections = []
        full_shape = frame.depth_m.shape
        for lab in np.flatnonzero(counts >= cfg.min_pixels):
            if lab == 0:
                continue
            comp = labels == lab
            p = g.points_world[comp]
            lo, hi = p.min(0), p.max(0)
            ext = hi - lo
            if ext.max() < cfg.min_extent_m or max(ext[0], ext[1]) > cfg.max_extent_m:
                continue
            mask = np.repeat(np.repeat(comp, g.stride, 0), g.stride, 1)[: full_shape[0], : full_shape[1]]
            score = float(min(1.0, comp.sum() / (4.0 * cfg.min_pixels)))
            detections.append(Detection(mask=mask, score=score))
        return detections


def _depth_edges(depth: np.ndarray, abs_m: float, rel: float) -> np.ndarray:
    """(h, w) bool: pixels next to a depth jump (either side) or next to invalid depth."""
    edges = np.zeros(depth.shape, dtype=bool)
    thr_x = abs_m + rel * np.minimum(depth[:, 1:], depth[:, :-1])
    jump_x = np.abs(depth[:, 1:] - depth[:, :-1]) > thr_x
    thr_y = abs_m + rel * np.minimum(depth[1:], depth[:-1])
    jump_y = np.abs(depth[1:] - depth[:-1]) > thr_y
    edges[:, 1:] |= jump_x
    edges[:, :-1] |= jump_x
    edges[1:] |= jump_y
    edges[:-1] |= jump_y
    return edges
