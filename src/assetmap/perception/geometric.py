"""The embedded class-agnostic segmenter: objects are what is left of the depth once
floor and walls are removed, broken at depth discontinuities into connected parts.

Needs no weights: depth, intrinsics and the camera pose are enough. Labels and track
ids are left ``None``; association happens in 3D (``assetmap.tracking``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.ndimage as ndi

from assetmap.geometry.camera import pixel_rays
from assetmap.perception.structure import StructureConfig, StructureModel
from assetmap.types import Detection, Frame


@dataclass
class GeometricSegmenterConfig:
    """Parameters of the geometric segmenter."""

    stride: int = 2
    """Work on every stride-th pixel (2: 320 x 240 for a 640 x 480 frame)."""
    max_range_m: float = 4.0
    """Ignore depth beyond this range (noisy, and seen again closer later)."""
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
    structure: StructureConfig = field(default_factory=StructureConfig)
    """Floor and wall recognition."""

    def setup(self, structure: StructureModel | None = None) -> GeometricSegmenter:
        return GeometricSegmenter(self, structure)


@dataclass
class FrameGeometry:
    """A frame's strided world points and normals, shared by segmentation and tracking.

    Attributes:
        stride: pixel stride.
        points_world: (h, w, 3) float32, world frame; undefined where ``valid`` is False.
        normals_world: (h, w, 3) float32 unit normals (zero where unknown).
        valid: (h, w) bool pixels with valid depth in range.
    """

    stride: int
    points_world: np.ndarray
    normals_world: np.ndarray
    valid: np.ndarray

    @classmethod
    def compute(cls, frame: Frame, stride: int, max_range_m: float) -> FrameGeometry:
        K = frame.intrinsics
        rays = _strided_rays(K.width, K.height, K.fx, K.fy, K.cx, K.cy, stride)
        z = frame.depth_m[::stride, ::stride]
        valid = (z > 0) & (z < max_range_m)
        pts_cam = rays * z[..., None]
        R = frame.T_world_cam[:3, :3].astype(np.float32)
        t = frame.T_world_cam[:3, 3].astype(np.float32)
        pts = pts_cam @ R.T + t
        normals = _normals(pts, valid)
        return cls(stride, pts.astype(np.float32), normals.astype(np.float32), valid)


def _normals(pts: np.ndarray, valid: np.ndarray, smooth: int = 5, step: int = 2) -> np.ndarray:
    """(h, w, 3) unit normals of an organised point grid; zero where unknown.

    Sensor noise makes neighbour differences unreliable, so the points are first
    averaged over a ``smooth`` x ``smooth`` window (valid pixels only), then the normal
    is the cross product of central differences ``step`` samples apart.
    """
    w = valid.astype(np.float32)
    wsum = ndi.uniform_filter(w, smooth, mode="constant")
    sm = np.empty_like(pts)
    for i in range(3):
        sm[..., i] = ndi.uniform_filter(np.where(valid, pts[..., i], 0.0), smooth, mode="constant")
    sm /= np.maximum(wsum, 1e-6)[..., None]
    ok = valid & (wsum > 0.6)
    s = step
    normals = np.zeros_like(pts)
    dx = sm[s:-s, 2 * s:] - sm[s:-s, : -2 * s]
    dy = sm[2 * s:, s:-s] - sm[: -2 * s, s:-s]
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    good = (norm[..., 0] > 1e-9) & ok[s:-s, 2 * s:] & ok[s:-s, : -2 * s] & ok[2 * s:, s:-s] & ok[: -2 * s, s:-s]
    normals[s:-s, s:-s] = np.where(good[..., None], n / np.maximum(norm, 1e-12), 0.0)
    return normals


_RAY_CACHE: dict[tuple, np.ndarray] = {}


def _strided_rays(width, height, fx, fy, cx, cy, stride) -> np.ndarray:
    key = (width, height, fx, fy, cx, cy, stride)
    if key not in _RAY_CACHE:
        from assetmap.geometry.camera import CameraIntrinsics

        rays = pixel_rays(CameraIntrinsics(width, height, fx, fy, cx, cy))[::stride, ::stride]
        _RAY_CACHE.clear()
        _RAY_CACHE[key] = rays.astype(np.float32)
    return _RAY_CACHE[key]


class GeometricSegmenter:
    """Class-agnostic instance masks from depth (the embedded default ``Segmenter``)."""

    name = "geometric"

    def __init__(self, config: GeometricSegmenterConfig, structure: StructureModel | None = None):
        self.config = config
        self.structure = structure or StructureModel(config.structure)
        self.frame_walls: list = []  # the last frame's own wall fits

    def segment(self, frame: Frame, geometry: FrameGeometry | None = None) -> list[Detection]:
        """Instance masks of one frame (full resolution, blocky at the stride)."""
        cfg = self.config
        g = geometry or FrameGeometry.compute(frame, cfg.stride, cfg.max_range_m)
        pts = g.points_world[g.valid]
        nrm = g.normals_world[g.valid]
        self.structure.update_floor(pts, nrm, camera_z=float(frame.T_world_cam[2, 3]))
        self.frame_walls = self.structure.update_walls(pts, nrm, frame.T_world_cam[:3, 3], seed=frame.index)
        object_px = g.valid.copy()
        object_px[g.valid] = ~self.structure.structure_mask(pts, self.frame_walls)
        object_px &= ~_depth_edges(frame.depth_m[:: cfg.stride, :: cfg.stride], cfg.edge_abs_m, cfg.edge_rel)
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
            mask = np.repeat(np.repeat(comp, cfg.stride, 0), cfg.stride, 1)[: full_shape[0], : full_shape[1]]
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
