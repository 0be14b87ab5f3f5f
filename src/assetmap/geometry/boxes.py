"""Oriented 3D boxes: containment, exact intersection volume and IoU.

A box is its centre (3,), full size (3,) and ``R_world_box`` (3, 3): the box's local
axes expressed in world coordinates. Furniture boxes are yaw-only (local z = world z),
for which the intersection is the area of the footprints' intersection polygon times
the overlap of the z-intervals; any other pair is intersected exactly as convex
polyhedra (half-space intersection).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError

from assetmap.geometry.se3 import rot_z, yaw_of

# Local corner signs, ordered: bottom face counter-clockwise, then the top face.
_CORNER_SIGNS = np.array(
    [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1],
     [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]],
    dtype=np.float64,
)
_UPRIGHT_TOL = 1e-6


@dataclass(frozen=True)
class OrientedBox:
    """An oriented box in the world frame.

    Attributes:
        center: (3,) metres, world frame.
        size: (3,) full extents along the box's local x, y, z axes, metres.
        R_world_box: (3, 3) rotation whose columns are the box axes in world frame.
    """

    center: np.ndarray
    size: np.ndarray
    R_world_box: np.ndarray

    def __post_init__(self) -> None:
        center = np.asarray(self.center, dtype=np.float64).reshape(-1)
        size = np.asarray(self.size, dtype=np.float64).reshape(-1)
        R = np.asarray(self.R_world_box, dtype=np.float64)
        if center.shape != (3,) or size.shape != (3,):
            raise ValueError(f"OrientedBox: center and size must have 3 values, got {center.shape}, {size.shape}")
        if R.shape != (3, 3):
            raise ValueError(f"OrientedBox: R_world_box must be (3, 3), got {R.shape}")
        if not (np.all(np.isfinite(center)) and np.all(np.isfinite(size)) and np.all(np.isfinite(R))):
            raise ValueError("OrientedBox: non-finite center, size or rotation")
        if np.any(size < 0):
            raise ValueError(f"OrientedBox: size must be non-negative, got {size.tolist()}")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-4):
            raise ValueError("OrientedBox: R_world_box is not orthonormal")
        object.__setattr__(self, "center", center)
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "R_world_box", R)

    @classmethod
    def from_yaw(cls, center, size, yaw: float) -> OrientedBox:
        """A box rotated by ``yaw`` radians about world +z."""
        return cls(np.asarray(center, float), np.asarray(size, float), rot_z(yaw))

    @classmethod
    def from_points(cls, points: np.ndarray, yaw: float = 0.0) -> OrientedBox:
        """Tightest box of the given yaw around (N, 3) points."""
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ValueError(f"OrientedBox.from_points: expected (N>0, 3) points, got {points.shape}")
        R = rot_z(yaw)
        local = points @ R
        lo, hi = local.min(0), local.max(0)
        return cls(R @ ((lo + hi) / 2), hi - lo, R)

    @property
    def yaw(self) -> float:
        """Heading of the box's local x axis (radians)."""
        return yaw_of(self.R_world_box)

    @property
    def volume(self) -> float:
        sx, sy, sz = self.size
        return float(sx * sy * sz)

    @property
    def is_upright(self) -> bool:
        """True when the box's local z axis is world z (a yaw-only box)."""
        return abs(abs(self.R_world_box[2, 2]) - 1.0) < _UPRIGHT_TOL

    def corners(self) -> np.ndarray:
        """(8, 3) world-frame corners: bottom face counter-clockwise, then top."""
        return self.center + (_CORNER_SIGNS * (self.size / 2)) @ self.R_world_box.T

    def contains(self, points: np.ndarray, margin: float = 1e-9) -> np.ndarray:
        """(N,) bool: which world points lie inside the box (faces included)."""
        points = np.atleast_2d(np.asarray(points, dtype=np.float64))
        local = (points - self.center) @ self.R_world_box
        return np.all(np.abs(local) <= self.size / 2 + margin, axis=1)

    def padded(self, horizontal_m: float) -> OrientedBox:
        """The box with ``horizontal_m`` added to each horizontal extent."""
        size = self.size.copy()
        # The box axis closest to world z keeps its height; the other two grow.
        vertical_axis = int(np.argmax(np.abs(self.R_world_box[2])))
        for axis in range(3):
            if axis != vertical_axis:
                size[axis] += horizontal_m
        return OrientedBox(self.center, size, self.R_world_box)

    def to_dict(self) -> dict:
        return {
            "center": [float(v) for v in self.center],
            "size": [float(v) for v in self.size],
            "yaw": self.yaw,
            "R_world_box": self.R_world_box.tolist(),
        }

    @classmethod
    def from_dict(cls, d: dict) -> OrientedBox:
        if "R_world_box" in d:
            return cls(d["center"], d["size"], d["R_world_box"])
        return cls.from_yaw(d["center"], d["size"], float(d.get("yaw", 0.0)))


def _footprint(box: OrientedBox) -> np.ndarray:
    """(4, 2) counter-clockwise footprint of an upright box."""
    ex = box.R_world_box[:2, 0] * box.size[0] / 2
    ey = box.R_world_box[:2, 1] * box.size[1] / 2
    c = box.center[:2]
    poly = np.array([c - ex - ey, c + ex - ey, c + ex + ey, c - ex + ey])
    signed = _polygon_signed_area2(poly)
    return poly if signed >= 0 else poly[::-1]


def _clip_polygon(subject: np.ndarray, clip: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: intersection of two convex counter-clockwise polygons."""
    output = subject
    n = len(clip)
    for i in range(n):
        if len(output) == 0:
            break
        a, b = clip[i], clip[(i + 1) % n]
        edge = b - a
        rel = output - a
        side = edge[0] * rel[:, 1] - edge[1] * rel[:, 0]  # >= 0: inside (left of edge)
        nxt = np.concatenate([output[1:], output[:1]])
        side_nxt = np.concatenate([side[1:], side[:1]])
        pts = []
        for p, q, sp, sq in zip(output, nxt, side, side_nxt, strict=True):
            if sp >= 0:
                pts.append(p)
            if (sp >= 0) != (sq >= 0):
                t = sp / (sp - sq)
                pts.append(p + t * (q - p))
        output = np.array(pts) if pts else np.zeros((0, 2))
    return output


def _polygon_signed_area2(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return float(np.dot(x, np.concatenate([y[1:], y[:1]])) - np.dot(y, np.concatenate([x[1:], x[:1]])))


def _polygon_area(poly: np.ndarray) -> float:
    if len(poly) < 3:
        return 0.0
    x, y = poly[:, 0], poly[:, 1]
    xn, yn = np.concatenate([x[1:], x[:1]]), np.concatenate([y[1:], y[:1]])
    return float(0.5 * abs(np.dot(x, yn) - np.dot(y, xn)))


def _halfspaces(box: OrientedBox) -> np.ndarray:
    """(6, 4) half-spaces ``A x + b <= 0`` of the box, as scipy expects them."""
    rows = []
    for axis in range(3):
        n = box.R_world_box[:, axis]
        h = box.size[axis] / 2
        c = float(n @ box.center)
        rows.append(np.r_[n, -(c + h)])
        rows.append(np.r_[-n, c - h])
    return np.array(rows)


def _polyhedral_intersection_volume(a: OrientedBox, b: OrientedBox) -> float:
    from scipy.optimize import linprog  # here, not at the top: scipy.optimize takes 0.5 s to import

    hs = np.vstack([_halfspaces(a), _halfspaces(b)])
    A, offsets = hs[:, :3], hs[:, 3]
    # Chebyshev centre: the point deepest inside both boxes, and how deep it is.
    norms = np.linalg.norm(A, axis=1)
    res = linprog(
        c=[0, 0, 0, -1],
        A_ub=np.c_[A, norms],
        b_ub=-offsets,
        bounds=[(None, None)] * 3 + [(0, None)],
        method="highs",
    )
    if not res.success or res.x[3] <= 1e-9:
        return 0.0
    try:
        verts = HalfspaceIntersection(hs, res.x[:3]).intersections
        return float(ConvexHull(verts).volume)
    except QhullError:
        return 0.0


def intersection_volume(a: OrientedBox, b: OrientedBox) -> float:
    """Exact volume (m^3) of the intersection of two oriented boxes."""
    if a.volume <= 0 or b.volume <= 0:
        return 0.0
    # Quick reject on bounding spheres.
    if np.linalg.norm(a.center - b.center) > (np.linalg.norm(a.size) + np.linalg.norm(b.size)) / 2:
        return 0.0
    if a.is_upright and b.is_upright:
        za = (a.center[2] - a.size[2] / 2, a.center[2] + a.size[2] / 2)
        zb = (b.center[2] - b.size[2] / 2, b.center[2] + b.size[2] / 2)
        dz = min(za[1], zb[1]) - max(za[0], zb[0])
        if dz <= 0:
            return 0.0
        return _polygon_area(_clip_polygon(_footprint(a), _footprint(b))) * dz
    return _polyhedral_intersection_volume(a, b)


def iou3d(a: OrientedBox, b: OrientedBox) -> float:
    """Exact 3D intersection over union of two oriented boxes, in [0, 1]."""
    inter = intersection_volume(a, b)
    union = a.volume + b.volume - inter
    return float(inter / union) if union > 0 else 0.0
