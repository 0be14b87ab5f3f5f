"""Revisit detection: a keyframe that sees a place an older keyframe saw.

Candidates are older keyframes near the new one (position and heading, from the
current estimates), far enough back along the path, whose image holds a good share of
the new keyframe's points at a consistent depth (the view overlap, a geometric check
on the stored depth that tolerates the drift a loop is meant to remove). Each candidate
is verified by registering the two keyframes' point clouds (point-to-plane ICP,
coarse to fine); a loop is a registration that fits, is well conditioned, and moves
the new keyframe by no more than the drift the path between them allows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from assetmap.fusion.volume import Keyframe
from assetmap.geometry.se3 import invert, rot_z
from assetmap.localization.config import LoopConfig


@dataclass(frozen=True)
class LoopMatch:
    """A verified revisit.

    Attributes:
        old: node id of the older keyframe.
        new: node id of the new keyframe.
        T_old_new: (4, 4) the new keyframe's camera in the old one's (registered).
        fitness: share of the new keyframe's points matched.
        rmse_m: inlier RMSE, metres.
        correction_m: how far the registration moves the new keyframe from its estimate.
        information: (6, 6) Open3D-order information of the registration.
    """

    old: int
    new: int
    T_old_new: np.ndarray
    fitness: float
    rmse_m: float
    correction_m: float
    information: np.ndarray


def keyframe_points(kf: Keyframe, max_depth_m: float = 4.0) -> np.ndarray:
    """(N, 3) float64 camera-frame points of a keyframe's stored depth."""
    d = kf.depth_m.astype(np.float64)
    v, u = np.nonzero((d > 0.1) & (d < max_depth_m))
    z = d[v, u]
    K = kf.K
    return np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], 1)


def view_overlap(points_cam: np.ndarray, T_world_cam: np.ndarray, other: Keyframe,
                 tolerance_m: float = 0.3) -> float:
    """Share of (N, 3) camera-frame points (posed by ``T_world_cam``) that ``other``'s
    image holds at a depth within ``tolerance_m`` of theirs."""
    if len(points_cam) == 0:
        return 0.0
    T = invert(other.T_world_cam) @ T_world_cam
    p = points_cam @ T[:3, :3].T + T[:3, 3]
    z = p[:, 2]
    front = z > 0.1
    zs = np.where(front, z, 1.0)
    u = np.floor(other.K[0, 0] * p[:, 0] / zs + other.K[0, 2] + 0.5).astype(int)
    v = np.floor(other.K[1, 1] * p[:, 1] / zs + other.K[1, 2] + 0.5).astype(int)
    h, w = other.depth_m.shape
    inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    d = np.zeros(len(p), np.float32)
    d[inside] = other.depth_m[v[inside], u[inside]]
    return float(np.count_nonzero(inside & (d > 0) & (np.abs(d - z) < tolerance_m)) / len(p))


def candidates(keyframes: list[Keyframe], new: int, travel_m: np.ndarray, config: LoopConfig) -> list[int]:
    """Node ids of older keyframes that may see what keyframe ``new`` sees, most
    overlapping first (at most ``max_candidates``)."""
    kf = keyframes[new]
    c = kf.T_world_cam[:3, 3]
    heading = kf.T_world_cam[:3, 2]
    pts = keyframe_points(kf)[::4]
    scored = []
    for j in range(new):
        if travel_m[new] - travel_m[j] < config.min_travel_m:
            break  # travel is cumulative: every later one is closer along the path
        other = keyframes[j]
        if np.linalg.norm(other.T_world_cam[:3, 3] - c) > config.radius_m:
            continue
        h2 = other.T_world_cam[:3, 2]
        cos = float(heading[:2] @ h2[:2] / max(1e-9, np.linalg.norm(heading[:2]) * np.linalg.norm(h2[:2])))
        if cos < np.cos(np.radians(config.max_heading_deg)):
            continue
        overlap = view_overlap(pts, kf.T_world_cam, other)
        if overlap >= config.min_overlap:
            scored.append((-overlap, j))
    return [j for _, j in sorted(scored)[: config.max_candidates]]


def verify(keyframes: list[Keyframe], old: int, new: int, travel_between_m: float, config: LoopConfig,
           planar: bool) -> LoopMatch | None:
    """Register keyframe ``new`` to keyframe ``old``; the match when it is a loop."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    a, b = keyframes[old], keyframes[new]
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(keyframe_points(b))).voxel_down_sample(0.04)
    tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(keyframe_points(a))).voxel_down_sample(0.04)
    if len(src.points) < 200 or len(tgt.points) < 200:
        return None
    tgt.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.12, max_nn=24))
    T_init = invert(a.T_world_cam) @ b.T_world_cam
    T = T_init
    est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=config.icp_distance_m / 2))
    for dist in (3 * config.icp_distance_m, 2 * config.icp_distance_m, config.icp_distance_m,
                 config.icp_distance_m / 2):
        T = reg.registration_icp(src, tgt, dist, T, est, reg.ICPConvergenceCriteria(max_iteration=20)).transformation
    res = reg.evaluate_registration(src, tgt, config.icp_distance_m / 2, T)
    if planar:
        T = _planar(T, T_init, a.T_world_cam)
        res = reg.evaluate_registration(src, tgt, config.icp_distance_m / 2, T)
    if res.fitness < config.min_fitness or res.inlier_rmse > config.max_rmse_m:
        return None
    info = reg.get_information_matrix_from_point_clouds(src, tgt, config.icp_distance_m / 2, T)
    n = max(1, len(np.asarray(res.correspondence_set)))
    dims = [2, 3, 4] if planar else list(range(6))
    if np.linalg.eigvalsh(info[np.ix_(dims, dims)] / n)[0] < 0.01:
        return None  # degenerate (a corridor seen along its axis, a blank wall)
    moved = a.T_world_cam @ T
    correction = float(np.linalg.norm(moved[:3, 3] - b.T_world_cam[:3, 3]))
    if correction > config.max_correction_m + config.max_correction_per_m * travel_between_m:
        return None
    return LoopMatch(old, new, T, float(res.fitness), float(res.inlier_rmse), correction, info)


def _planar(T_old_new: np.ndarray, T_init: np.ndarray, T_world_old: np.ndarray) -> np.ndarray:
    """Keep only the x, y and yaw (world frame) of a registration's change to ``T_init``."""
    W_new = T_world_old @ T_old_new
    W_init = T_world_old @ T_init
    C = W_new @ invert(W_init)  # world-frame correction
    yaw = float(np.arctan2(C[1, 0], C[0, 0]))
    P = np.eye(4)
    P[:3, :3] = rot_z(yaw)
    c = W_init[:3, 3]
    P[:3, 3] = np.r_[W_new[:2, 3], c[2]] - P[:3, :3] @ c  # the camera lands on the registered x, y
    return invert(T_world_old) @ P @ W_init
