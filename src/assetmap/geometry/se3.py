"""Rigid transforms as 4x4 homogeneous matrices.

Names carry frames: ``T_a_b`` maps points expressed in frame ``b`` into frame ``a``,
so ``T_a_c = T_a_b @ T_b_c``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

_ORTHO_TOL = 1e-4


def check_transform(T: np.ndarray, name: str = "transform") -> np.ndarray:
    """Validate a 4x4 rigid transform and return it as float64.

    Raises ``ValueError`` naming ``name`` when the shape is wrong, a value is not
    finite, the bottom row is not ``[0, 0, 0, 1]`` or the rotation is not orthonormal
    with determinant +1.
    """
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name}: expected shape (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name}: contains non-finite values")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError(f"{name}: bottom row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=_ORTHO_TOL) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: rotation part is not a proper rotation matrix")
    return T


def make_transform(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """Build ``T`` from a (3, 3) rotation and a (3,) translation (identity where None)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert(T_a_b: np.ndarray) -> np.ndarray:
    """Return ``T_b_a`` for a rigid ``T_a_b`` (exact, no general matrix inverse)."""
    R = T_a_b[:3, :3]
    t = T_a_b[:3, 3]
    T_b_a = np.eye(4)
    T_b_a[:3, :3] = R.T
    T_b_a[:3, 3] = -R.T @ t
    return T_b_a


def compose(*transforms: np.ndarray) -> np.ndarray:
    """``compose(T_a_b, T_b_c, ...)`` is ``T_a_b @ T_b_c @ ...``."""
    out = np.eye(4)
    for T in transforms:
        out = out @ T
    return out


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Map (N, 3) points from frame ``b`` to frame ``a``; keeps the input dtype."""
    points_b = np.asarray(points_b)
    R = T_a_b[:3, :3].astype(points_b.dtype, copy=False)
    t = T_a_b[:3, 3].astype(points_b.dtype, copy=False)
    return points_b @ R.T + t


def rot_z(yaw: float) -> np.ndarray:
    """(3, 3) rotation about +z by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_transform(yaw: float, t: np.ndarray | None = None) -> np.ndarray:
    """Rigid transform rotating about +z by ``yaw`` and translating by ``t``."""
    return make_transform(rot_z(yaw), t)


def yaw_of(R: np.ndarray) -> float:
    """Heading of a rotation: angle of its x axis projected on the xy plane (radians)."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap radians into [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix, with w >= 0."""
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


def from_quat_wxyz(q: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of a (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle between two rotations, degrees."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
