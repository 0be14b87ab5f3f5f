"""Absolute yaw from a frame's own walls: the building's axes as a compass.

Rooms and corridors are rectilinear, so the horizontal normals of a frame's vertical
surfaces (walls, door frames, cabinets set against walls) point along two perpendicular
directions, the building's axes. Two uses:

1. **The axes**, measured on the first frames, whose poses the odometry still knows to a
   fraction of a degree (``ManhattanConfig.axes_max_sigma_deg``): each frame's estimate
   weighted by its own precision and the odometry's yaw uncertainty since the first frame.
   One frame measures them to 0.15-0.3 degrees (standard deviation over the frames of the
   synthetic hallway, office and lounge on their true poses). Before, the axes were
   those of the first wall landmark, fitted on a fused map that had already turned with
   the odometry's yaw drift (1.8 degrees on hallway seed 1, whose pose was 0.8 degrees
   off when it was established), and every later landmark was snapped to them.
2. **A yaw observation per frame.** The frame's vertical normals at the predicted pose,
   folded modulo 90 degrees about the axes, give the prediction's yaw error directly,
   whatever the map holds. It is fused with the odometry prior (a Kalman update of the
   yaw alone) before the frame is aligned to the map, so where walls are seen the yaw
   does not drift further from the truth than the axes' own error.

Normals within ``window_deg`` of an axis are the inliers; furniture at other angles is
ignored. A frame with too few inliers (open space, a non-rectilinear room) observes
nothing and keeps its prior.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from assetmap.geometry.frame_points import grid_normals
from assetmap.types import Frame

QUARTER = np.pi / 2


@dataclass
class ManhattanConfig:
    """The building's axes and the per-frame yaw observation they give."""

    enabled: bool = True
    """Measure the axes on the first frames and observe every frame's yaw against them
    (off: the axes are the first wall landmark's, and yaw comes from the map alone)."""
    stride: int = 8
    """Pixels taken for the normals: every stride-th in both directions."""
    max_range_m: float = 4.0
    """Depth beyond this is too noisy for normals, metres."""
    vertical_max_nz: float = 0.15
    """A normal is horizontal (a vertical surface's) when its world z is below this."""
    min_rise_m: float = 0.3
    """Only surface points this far above the camera count, metres: walls and doors rise
    above furniture (seats and tables below 0.8 m from a knee-height camera), whose faces
    may stand at any angle."""
    min_normals: int = 300
    """Inlier normals a frame needs to observe its yaw (a single tall cabinet standing at
    5 degrees gave 166 on the lounge)."""
    axes_min_normals: int = 500
    """Inlier normals a frame needs to measure the axes (which every later frame relies on)."""
    min_agreement: float = 0.5
    """The axes are taken only when this share of the horizontal normals' weight agrees
    (the length of their mean direction, folded modulo 90 degrees)."""
    window_deg: float = 6.0
    """A normal within this of an axis (at the predicted pose) is an inlier, degrees;
    the window is then narrowed to ``window_deg / 2`` around the inliers' median."""
    effective_normals: int = 30
    """The inliers count as at most this many independent observations (neighbouring
    normals share their smoothing window and the wall's flatness)."""
    sigma_floor_deg: float = 0.15
    """The yaw observation is never taken as more certain than this, degrees."""
    max_innovation: float = 3.0
    """An observation further from the prediction than this many standard deviations of
    the two together is not used (a frame whose vertical surfaces are mostly off-axis)."""
    axes_max_sigma_deg: float = 1.0
    """Frames measure the axes while the odometry's yaw uncertainty since the first frame
    is below this, degrees; each frame's estimate is weighted by that and its own
    precision (frames tracked on the map are not taken as better: in the first 8 frames
    of the hallway and the lounge they drifted 0.3-1 degree) ..."""
    axes_max_frames: int = 8
    """... and for at most this many frames; then the axes are fixed and every later frame
    observes its yaw against them."""
    axes_search_frames: int = 30
    """When none of those frames saw walls enough, the first of this many frames that does
    sets the axes alone; when none does, the first wall landmark sets them (and frames
    observe nothing)."""


@dataclass(frozen=True)
class YawObservation:
    """The prediction's yaw error seen from the frame's walls.

    Attributes:
        offset_rad: how far the frame's walls are turned from the axes (the frame should
            be turned by ``-offset_rad``), radians.
        sigma_rad: its standard deviation, radians.
        inliers: normals within the window.
    """

    offset_rad: float
    sigma_rad: float
    inliers: int


def vertical_normals(frame: Frame, T_world_cam: np.ndarray, config: ManhattanConfig) -> np.ndarray:
    """(N, 2) horizontal world-frame normals of ``frame``'s vertical surfaces seen from
    ``T_world_cam``: unit length in 3D, only those whose z is under ``vertical_max_nz``
    and whose surface point is ``min_rise_m`` above the camera."""
    s = config.stride
    K = frame.intrinsics
    z = frame.depth_m[::s, ::s].astype(np.float64)
    v, u = np.mgrid[0:K.height:s, 0:K.width:s]
    valid = (z > 0.1) & (z < config.max_range_m)
    pts = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], -1)
    T = np.asarray(T_world_cam, np.float64)
    n = grid_normals(pts, valid)[valid] @ T[:3, :3].T
    rise = pts[valid] @ T[2, :3]  # height above the camera centre
    keep = (np.linalg.norm(n, axis=1) > 0.5) & (np.abs(n[:, 2]) < config.vertical_max_nz) & (rise > config.min_rise_m)
    return n[keep, :2]


def folded(normals_xy: np.ndarray, axis_rad: float) -> np.ndarray:
    """(N,) each normal's angle from the nearest axis, in [-45, 45) degrees, radians."""
    theta = np.arctan2(normals_xy[:, 1], normals_xy[:, 0])
    return (theta - axis_rad + QUARTER / 2) % QUARTER - QUARTER / 2


def measure_axes(normals_xy: np.ndarray, config: ManhattanConfig) -> tuple[float, float] | None:
    """The axes' direction modulo 90 degrees (radians, in [0, pi/2)) of a frame's vertical
    normals and its standard deviation (radians), or None when too few of them agree."""
    if len(normals_xy) < config.axes_min_normals:
        return None
    theta = np.arctan2(normals_xy[:, 1], normals_xy[:, 0])
    resultant = np.mean(np.exp(4j * theta))
    if abs(resultant) < config.min_agreement:
        return None
    axis = float(np.angle(resultant) / 4) % QUARTER
    obs = observe_yaw(normals_xy, axis, config)
    if obs is None or obs.inliers < config.axes_min_normals:
        return None
    return float((axis + obs.offset_rad) % QUARTER), obs.sigma_rad


def observe_yaw(normals_xy: np.ndarray, axis_rad: float, config: ManhattanConfig) -> YawObservation | None:
    """The yaw offset of a frame's vertical normals from the axes, or None when fewer than
    ``min_normals`` lie within the window."""
    r = folded(normals_xy, axis_rad)
    window = np.radians(config.window_deg)
    inl = r[np.abs(r) < window]
    if len(inl) < config.min_normals:
        return None
    centre = float(np.median(inl))
    inl = r[np.abs(r - centre) < window / 2]
    if len(inl) < config.min_normals:
        return None
    offset = float(np.mean(inl))
    spread = float(np.std(inl))
    sigma = max(np.radians(config.sigma_floor_deg), spread / np.sqrt(min(len(inl), config.effective_normals)))
    return YawObservation(offset, sigma, len(inl))


def turned(T_world_cam: np.ndarray, yaw_rad: float) -> np.ndarray:
    """``T_world_cam`` turned by ``yaw_rad`` about the world z axis through its centre."""
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = np.array(T_world_cam, np.float64, copy=True)
    out[:3, :3] = Rz @ out[:3, :3]
    return out
