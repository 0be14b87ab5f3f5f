"""Gravity alignment: make a sequence's world frame z-up with the floor at z = 0.

Many datasets (7-Scenes, ScanNet, visual odometry in a bag) express poses in a frame
whose z is not up. ``estimate_gravity`` finds the floor plane in a few frames' depth
and returns ``T_world_source``, the transform from the source's world frame to a z-up
world; ``AlignedSource`` applies it to every pose. A source that is already z-up
(floor normal within ``z_up_tolerance_deg`` of +z, e.g. TUM's motion-capture frame) is
left as it is: the identity, so maps stay in the sequence's own frame.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from assetmap.geometry.camera import CameraIntrinsics, unproject_depth
from assetmap.geometry.se3 import check_transform
from assetmap.io.source import FrameSource
from assetmap.types import Frame

log = logging.getLogger(__name__)


@dataclass
class GravityConfig:
    """How the floor plane is found and what the alignment does with it."""

    pixel_stride: int = 8
    """Use every n-th pixel of each depth image in both directions."""
    max_depth_m: float = 6.0
    """Ignore depth beyond this range (noisy far away), metres."""
    low_fraction: float = 0.4
    """Fit the floor to this lowest fraction of the points along the prior up direction."""
    max_tilt_deg: float = 45.0
    """Largest angle between the floor normal and the cameras' mean up (-y) direction, degrees."""
    inlier_m: float = 0.02
    """RANSAC inlier distance to the plane, metres."""
    iterations: int = 300
    """RANSAC hypotheses per plane."""
    max_planes: int = 3
    """Planes extracted one after the other (floor, table tops, steps) before choosing."""
    max_points: int = 40000
    """Random subsample of the points used, for speed."""
    min_inliers: int = 200
    """Smallest plane accepted, points."""
    z_up_tolerance_deg: float = 2.0
    """A floor normal this close to +z means the source is already z-up, degrees."""
    keep_z_up: bool = True
    """Return the identity for an already z-up source (no rotation, no shift)."""
    floor_to_zero: bool = True
    """When rotating a non-z-up source, also translate so the floor is at z = 0."""


@dataclass
class GravityEstimate:
    """Result of gravity alignment.

    Attributes:
        T_world_source: (4, 4) maps the source's world frame to the z-up world.
        up_source: (3,) unit up vector (floor normal) in the source world frame.
        floor_height_m: floor offset along ``up_source`` in the source frame, metres
            (the floor is ``{p : up_source . p = floor_height_m}``).
        tilt_deg: angle between ``up_source`` and the source's +z, degrees.
        n_inliers: floor-plane inliers (0 for a given up vector).
        method: ``"floor"`` (estimated) or ``"given"`` (up vector supplied).
        already_z_up: the source was z-up within tolerance and was left as it is.
    """

    T_world_source: np.ndarray
    up_source: np.ndarray
    floor_height_m: float | None
    tilt_deg: float
    n_inliers: int
    method: str
    already_z_up: bool

    def to_dict(self) -> dict:
        """JSON-ready form (recorded in ``map.json`` / ``sequence.json`` provenance)."""
        return {
            "T_world_source": np.round(self.T_world_source, 9).tolist(),
            "up_source": np.round(self.up_source, 9).tolist(),
            "floor_height_m": None if self.floor_height_m is None else round(float(self.floor_height_m), 6),
            "tilt_deg": round(float(self.tilt_deg), 4),
            "n_inliers": int(self.n_inliers),
            "method": self.method,
            "already_z_up": bool(self.already_z_up),
        }


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) smallest rotation taking unit vector ``a`` onto unit vector ``b``."""
    a = np.asarray(a, float) / np.linalg.norm(a)
    b = np.asarray(b, float) / np.linalg.norm(b)
    v = np.cross(a, b)
    c = float(np.dot(a, b))
    if c < -1.0 + 1e-12:
        # Opposite: rotate pi about any axis orthogonal to a.
        axis = np.cross(a, [1.0, 0.0, 0.0])
        if np.linalg.norm(axis) < 1e-6:
            axis = np.cross(a, [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def gravity_from_up(
    up_source: np.ndarray,
    floor_height_m: float | None = None,
    config: GravityConfig | None = None,
    n_inliers: int = 0,
    method: str = "given",
) -> GravityEstimate:
    """Alignment from a known up vector (and optionally the floor offset along it).

    Args:
        up_source: (3,) up direction in the source world frame (need not be unit).
        floor_height_m: floor offset along the unit up vector, metres; None = no shift.
        config: tolerance and shift options (``GravityConfig`` defaults when None).
    """
    cfg = config or GravityConfig()
    up = np.asarray(up_source, dtype=np.float64).reshape(-1)
    if up.shape != (3,) or not np.all(np.isfinite(up)) or np.linalg.norm(up) < 1e-9:
        raise ValueError(f"gravity: up vector must be a finite non-zero 3-vector, got {up_source!r}")
    up = up / np.linalg.norm(up)
    tilt = float(np.degrees(np.arccos(np.clip(up[2], -1.0, 1.0))))
    T = np.eye(4)
    z_up = tilt <= cfg.z_up_tolerance_deg
    if z_up and cfg.keep_z_up:
        pass
    else:
        T[:3, :3] = rotation_between(up, [0.0, 0.0, 1.0])
        if cfg.floor_to_zero and floor_height_m is not None:
            T[2, 3] = -float(floor_height_m)
    return GravityEstimate(T, up, floor_height_m, tilt, n_inliers, method, bool(z_up and cfg.keep_z_up))


def _gather_points(frames: Iterable[Frame], cfg: GravityConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    points, centres, downs = [], [], []
    for f in frames:
        d = np.where(f.depth_m <= cfg.max_depth_m, f.depth_m, 0.0)
        points.append(unproject_depth(d, f.intrinsics, T_world_cam=f.T_world_cam, stride=cfg.pixel_stride))
        centres.append(f.T_world_cam[:3, 3])
        downs.append(f.T_world_cam[:3, 1])
    if not points:
        raise ValueError("gravity: no frames to estimate the floor from")
    return np.concatenate(points).astype(np.float64), np.asarray(centres), np.asarray(downs)


def _ransac_plane(
    pts: np.ndarray, prior_up: np.ndarray, cfg: GravityConfig, rng: np.random.Generator
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Best plane (unit normal along ``prior_up``, offset, inlier mask) or None."""
    n = pts.shape[0]
    if n < max(3, cfg.min_inliers):
        return None
    idx = rng.integers(0, n, size=(cfg.iterations, 3))
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-9
    normals[ok] /= norm[ok, None]
    flip = normals @ prior_up < 0
    normals[flip] *= -1
    cos_tilt = np.cos(np.radians(cfg.max_tilt_deg))
    ok &= normals @ prior_up >= cos_tilt
    if not ok.any():
        return None
    normals, a = normals[ok], a[ok]
    offsets = np.einsum("ij,ij->i", normals, a)
    counts = np.array([np.count_nonzero(np.abs(pts @ nrm - off) < cfg.inlier_m) for nrm, off in zip(normals, offsets, strict=True)])
    best = int(np.argmax(counts))
    if counts[best] < cfg.min_inliers:
        return None
    return _refine(pts, normals[best], float(offsets[best]), prior_up, cfg)


def _refine(
    pts: np.ndarray, nrm: np.ndarray, off: float, prior_up: np.ndarray, cfg: GravityConfig
) -> tuple[np.ndarray, float, np.ndarray]:
    """Least-squares plane on the inliers, repeated so that the inlier set settles."""
    inl = np.abs(pts @ nrm - off) < cfg.inlier_m
    for _ in range(3):
        q = pts[inl]
        centroid = q.mean(axis=0)
        _, _, vt = np.linalg.svd(q - centroid, full_matrices=False)
        nrm = vt[2] if vt[2] @ prior_up >= 0 else -vt[2]
        off = float(nrm @ centroid)
        inl = np.abs(pts @ nrm - off) < cfg.inlier_m
    return nrm, off, inl


def estimate_gravity(
    frames: Iterable[Frame],
    config: GravityConfig | None = None,
    rng: np.random.Generator | None = None,
) -> GravityEstimate:
    """Estimate the up vector from the floor plane seen in ``frames``.

    The cameras' mean "up" (-y of the OpenCV camera) is the prior. Planes are extracted
    by RANSAC from the lowest points along it; of the planes with a normal within
    ``max_tilt_deg`` of the prior and every camera above them, the lowest one that holds
    at least a third of the largest one's inliers is the floor.

    Args:
        frames: a few posed frames spread over the sequence (source world frame).
        config: options; ``GravityConfig()`` when None.
        rng: random generator for RANSAC; ``default_rng(0)`` when None (deterministic).

    Raises:
        ValueError: no frames, or no plane that can be the floor.
    """
    cfg = config or GravityConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    pts, centres, downs = _gather_points(frames, cfg)
    prior_up = -downs.mean(axis=0)
    if np.linalg.norm(prior_up) < 1e-6:
        raise ValueError("gravity: the cameras' down directions cancel out; give the up vector instead")
    prior_up /= np.linalg.norm(prior_up)
    if pts.shape[0] > cfg.max_points:
        pts = pts[rng.choice(pts.shape[0], cfg.max_points, replace=False)]
    h = pts @ prior_up
    low = pts[h <= np.quantile(h, cfg.low_fraction)] if pts.shape[0] else pts
    planes = []
    rest = low
    for _ in range(cfg.max_planes):
        found = _ransac_plane(rest, prior_up, cfg, rng)
        if found is None:
            break
        nrm, off, inl = found
        above = centres @ nrm - off
        planes.append((nrm, off, int(inl.sum()), bool(np.all(above > 0))))
        rest = rest[~inl]
    candidates = [p for p in planes if p[3]]
    if not candidates:
        raise ValueError(
            f"gravity: no floor plane found in {pts.shape[0]} points ({len(planes)} planes, none below "
            "all cameras within the tilt limit); give the up vector instead"
        )
    biggest = max(p[2] for p in candidates)
    floor = min((p for p in candidates if p[2] >= biggest / 3), key=lambda p: p[1])
    # Refit on all the points: the low-point cut along the prior up would clip the
    # upper half of a noisy or slightly tilted floor and bias it down.
    nrm, off, inl = _refine(pts, floor[0], floor[1], prior_up, cfg)
    count = int(inl.sum())
    # Offsets are along each plane's own normal; they are comparable because all normals
    # lie within max_tilt of the prior, and the lowest is the floor.
    est = gravity_from_up(nrm, off, cfg, n_inliers=count, method="floor")
    log.info(
        "gravity: floor normal %.2f deg from +z, height %.3f m, %d inliers%s",
        est.tilt_deg, off, count, " (already z-up: identity)" if est.already_z_up else "",
    )
    return est


def frames_for_gravity(source: FrameSource, n: int = 12) -> list[Frame]:
    """Up to ``n`` frames spread evenly over ``source`` (iterates it once)."""
    total = len(source)
    if total == 0:
        return []
    keep = set(np.linspace(0, total - 1, min(n, total)).round().astype(int).tolist())
    return [f for i, f in enumerate(source) if i in keep]


class AlignedSource:
    """A ``FrameSource`` whose poses are ``T_world_source @ T_source_cam``.

    Attributes:
        source: the wrapped source.
        T_world_source: (4, 4) the transform applied (record it with the map).
        estimate: the ``GravityEstimate`` it came from, if any.
    """

    def __init__(self, source: FrameSource, T_world_source: np.ndarray, estimate: GravityEstimate | None = None) -> None:
        self.source = source
        self.T_world_source = check_transform(T_world_source, "AlignedSource: T_world_source")
        self.estimate = estimate

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.source.intrinsics

    def __len__(self) -> int:
        return len(self.source)

    def __iter__(self) -> Iterator[Frame]:
        for f in self.source:
            yield dataclasses.replace(f, T_world_cam=self.T_world_source @ f.T_world_cam)


def recorded_T_world_source(source: FrameSource) -> np.ndarray:
    """The gravity transform a source's poses carry, for ``SceneMap.T_world_source``.

    An ``AlignedSource`` gives its own; a folder written by ``assetmap convert
    --align-gravity`` has it in ``sequence.json`` under ``metadata.gravity``; anything
    else is taken as already in its own z-up frame (identity).
    """
    if isinstance(source, AlignedSource):
        return source.T_world_source.copy()
    gravity = (getattr(source, "metadata", None) or {}).get("gravity")
    if isinstance(gravity, dict) and "T_world_source" in gravity:
        return check_transform(gravity["T_world_source"], f"{getattr(source, 'path', 'source')}: metadata.gravity.T_world_source")
    return np.eye(4)
