"""The library frame of a new asset: z up, metres, origin at the footprint centre on the
floor, front +x (the side the cameras saw most).

The footprint's axes are those its vertical faces' normals agree on (box-like objects),
else those of its smallest-area bounding rectangle (from the edges of the convex hull of
the points' xy, robust extents at the 1st-99th percentile); of the four outward
directions, +x is the one that points most toward the cameras.
"""

from __future__ import annotations

import numpy as np
import trimesh


def footprint_yaw(points_xy: np.ndarray, cameras_xy: np.ndarray | None = None,
                  normals_xy: np.ndarray | None = None) -> float:
    """Yaw (radians) of the asset's +x axis in the world for (N, 2) world xy points.

    ``normals_xy`` (N, 2): the points' normals projected on the floor; when their
    directions agree on two perpendicular axes (the faces of a box-like object), those
    are the axes; otherwise the smallest-area rectangle's. ``cameras_xy`` (V, 2): the
    cameras that saw the object; +x points toward them (None: the rectangle's longer
    side is the front, as for the library's furniture).
    """
    xy = np.asarray(points_xy, np.float64).reshape(-1, 2)
    if len(xy) < 3:
        return 0.0
    best = _normal_axes(normals_xy) if normals_xy is not None else None
    if best is None:
        best, best_area = 0.0, np.inf
        for a in _hull_edge_angles(xy):
            c, s = np.cos(a), np.sin(a)
            u = xy @ np.array([c, s])
            v = xy @ np.array([-s, c])
            area = np.ptp(np.percentile(u, [1, 99])) * np.ptp(np.percentile(v, [1, 99]))
            if area < best_area - 1e-9:
                best, best_area = float(a), area
    centre = _rect_centre(xy, best)
    dirs = best + np.array([0.0, 0.5, 1.0, 1.5]) * np.pi
    if cameras_xy is not None and len(cameras_xy):
        to_cams = np.asarray(cameras_xy, np.float64).reshape(-1, 2) - centre
        to_cams /= np.maximum(np.linalg.norm(to_cams, axis=1, keepdims=True), 1e-9)
        score = [float(np.sum(to_cams @ np.array([np.cos(d), np.sin(d)]))) for d in dirs]
        return float(_wrap(dirs[int(np.argmax(score))]))
    c, s = np.cos(best), np.sin(best)
    width_u = np.ptp(xy @ np.array([c, s]))
    width_v = np.ptp(xy @ np.array([-s, c]))
    # The front of a wide object faces along its shorter side's normal.
    return float(_wrap(best + np.pi / 2 if width_u > width_v else best))


def frame_of(points_world: np.ndarray, floor_z: float, yaw: float) -> np.ndarray:
    """(4, 4) T_world_asset: yaw about z, origin at the centre of the points' footprint
    rectangle (in the yawed axes) at ``floor_z``."""
    pts = np.asarray(points_world, np.float64).reshape(-1, 3)
    R = rot_z(yaw)
    local = pts @ R
    centre_local = (local.min(0) + local.max(0)) / 2
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = R @ np.array([centre_local[0], centre_local[1], 0.0])
    T[2, 3] = floor_z
    return T


def canonical_frame(points_world: np.ndarray, floor_z: float, cameras_world: np.ndarray | None = None,
                    normals_world: np.ndarray | None = None) -> np.ndarray:
    """T_world_asset of an object from (N, 3) world points on it (and their normals; see
    the module docstring)."""
    pts = np.asarray(points_world, np.float64).reshape(-1, 3)
    cams = None if cameras_world is None else np.asarray(cameras_world, np.float64).reshape(-1, 3)[:, :2]
    nxy = None if normals_world is None else np.asarray(normals_world, np.float64).reshape(-1, 3)
    if nxy is not None:
        nxy = nxy[:, :2] * (np.abs(nxy[:, 2]) < 0.5)[:, None]  # the vertical faces' normals only
    return frame_of(pts, floor_z, footprint_yaw(pts[:, :2], cams, nxy))


def _normal_axes(normals_xy: np.ndarray, min_agreement: float = 0.5) -> float | None:
    """The angle (mod 90 degrees) of the two perpendicular axes the horizontal normals
    point along, when at least ``min_agreement`` of their weight agrees (else None)."""
    n = np.asarray(normals_xy, np.float64).reshape(-1, 2)
    length = np.linalg.norm(n, axis=1)
    n, length = n[length > 0.3], length[length > 0.3]
    if len(n) < 20:
        return None
    theta = np.arctan2(n[:, 1], n[:, 0])
    resultant = np.sum(length * np.exp(4j * theta)) / np.sum(length)
    if abs(resultant) < min_agreement:
        return None
    return float(np.angle(resultant) / 4) % (np.pi / 2)


def to_asset_frame(mesh_world: trimesh.Trimesh, T_world_asset: np.ndarray) -> trimesh.Trimesh:
    """A copy of ``mesh_world`` in the asset frame of ``T_world_asset``."""
    m = mesh_world.copy()
    m.apply_transform(np.linalg.inv(T_world_asset))
    return m


def recentre(mesh: trimesh.Trimesh, T_world_asset: np.ndarray) -> tuple[trimesh.Trimesh, np.ndarray]:
    """Move an asset-frame mesh so its footprint centre is the origin and its base z = 0;
    returns the mesh and the T_world_asset that keeps it where it was in the world."""
    lo, hi = mesh.bounds
    shift = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
    m = mesh.copy()
    m.apply_translation(-shift)
    T = np.array(T_world_asset, np.float64)
    T[:3, 3] = T[:3, 3] + T[:3, :3] @ shift
    return m, T


def rot_z(yaw: float) -> np.ndarray:
    """(3, 3) rotation about z by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _hull_edge_angles(xy: np.ndarray) -> np.ndarray:
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):  # collinear points
        d = xy[np.argmax(np.linalg.norm(xy - xy[0], axis=1))] - xy[0]
        return np.array([np.arctan2(d[1], d[0]) % (np.pi / 2)])
    edges = np.roll(hull, -1, axis=0) - hull
    return np.unique(np.round(np.arctan2(edges[:, 1], edges[:, 0]) % (np.pi / 2), 6))


def _rect_centre(xy: np.ndarray, angle: float) -> np.ndarray:
    R = rot_z(angle)[:2, :2]
    local = xy @ R
    return R @ ((local.min(0) + local.max(0)) / 2)


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)
