"""A frame's depth as an organised grid of world points and normals.

Computed once per frame (every ``stride``-th pixel) and shared by the stages that read
the frame's geometry: structure (floor and walls), the geometric segmenter, and the
tracker's per-detection points.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np
import scipy.ndimage as ndi

from assetmap.geometry.camera import CameraIntrinsics, pixel_rays

if TYPE_CHECKING:
    from assetmap.types import Frame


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
        normals = grid_normals(pts, valid)
        return cls(stride, pts.astype(np.float32), normals.astype(np.float32), valid)


def grid_normals(pts: np.ndarray, valid: np.ndarray, smooth: int = 5, step: int = 2) -> np.ndarray:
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


@lru_cache(maxsize=4)
def _strided_rays(width, height, fx, fy, cx, cy, stride) -> np.ndarray:
    """(h, w, 3) float32 z = 1 rays of every ``stride``-th pixel (read-only, shared)."""
    rays = pixel_rays(CameraIntrinsics(width, height, fx, fy, cx, cy))[::stride, ::stride].astype(np.float32)
    rays.flags.writeable = False
    return rays
