"""Yaw-only registration of an asset to a slot's points.

Furniture stands upright on the floor, so the pose has three free parameters (x, y,
yaw; z is the floor height, optionally solved too) and an optional uniform scale.

1. **Starts**: FPFH features + Open3D fast global registration (FGR) give one start,
   projected to yaw-only; ``n_yaw_starts`` uniform yaws give the others, each with the
   translation that aligns the slot centroid with the centroid of the asset surface
   that faces the slot's cameras (a partial view's centroid is biased to the camera).
2. **Coarse ICP** from every start on a subsample of the slot, with shrinking
   correspondence distances; the best ``refine_top`` go on.
3. **Fine ICP**: yaw-only point-to-point ICP: slot points are matched to their nearest
   asset sample (k-d tree in the asset frame, within ``icp_distance_m``) and the yaw and
   translation solved in closed form (2D Procrustes). Matching goes slot -> asset, so a
   partial observation only has to lie on the asset's surface: it is never pulled
   toward the parts of the asset that were not seen.
4. **Score** each refined fit and keep the best:
   ``score = fitness * (1 - (rmse / inlier_m) ** 2) * coverage ** coverage_exponent``
   (the first two factors are the mean over slot points of ``max(0, 1 - (d / inlier_m) ** 2)``) where *fitness* is the fraction of slot points within ``inlier_m`` of the asset
   surface, *rmse* the RMS distance of those inliers and *coverage* the fraction of the
   asset surface that the slot's cameras would have seen (inside their field of view,
   facing them and not self-occluded, by ray casting the mesh) that has a slot point
   within ``inlier_m``. Fitness penalises an asset too small for the points, coverage
   one with parts that should have been seen and were not.
5. Optional uniform **scale search**: every refined start is also refined at each scale.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from assetmap.geometry.se3 import check_transform, yaw_transform
from assetmap.geometry.voxels import voxel_downsample
from assetmap.registration.config import RegistrationConfig
from assetmap.registration.model import AssetModel, _fpfh
from assetmap.types import Registration

log = logging.getLogger(__name__)

__all__ = ["MIN_SLOT_POINTS", "SlotCloud", "is_accepted", "prepare_slot", "register", "registration_score"]

MIN_SLOT_POINTS = 20
"""Fewest slot points (after downsampling) that registration accepts."""


@dataclass
class SlotCloud:
    """A slot's points prepared once for registering many candidate assets.

    Attributes:
        points: (N, 3) float64 world-frame points at the config's voxel size.
        coarse: (n, 3) float64 subset of ``points`` for the coarse ICP iterations.
        tree: k-d tree over ``points``.
        floor_z: floor height under the slot, metres.
        cams: (V, 4, 4) camera-to-world poses used for visibility (may be empty).
    """

    points: np.ndarray
    coarse: np.ndarray
    tree: cKDTree
    floor_z: float
    cams: np.ndarray
    _fpfh: dict = field(default_factory=dict, repr=False)

    @property
    def centroid(self) -> np.ndarray:
        return self.points.mean(axis=0)

    def fpfh(self, voxel_m: float):
        if voxel_m not in self._fpfh:
            eye = self.cams[:, :3, 3].mean(axis=0) if len(self.cams) else None
            self._fpfh[voxel_m] = _fpfh(self.points, voxel_m, None, eye)
        return self._fpfh[voxel_m]


def prepare_slot(points_world: np.ndarray, config: RegistrationConfig | None = None,
                 views: Sequence[np.ndarray] = (), rng: np.random.Generator | None = None,
                 name: str = "slot") -> SlotCloud:
    """Validate, downsample and index a slot's (N, 3) world-frame points.

    ``views`` are the (4, 4) camera-to-world poses that observed the slot (for
    visibility-aware coverage); ``name`` is used in error messages.
    """
    config = config or RegistrationConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    pts = np.asarray(points_world, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{name}: points must be (N, 3), got {pts.shape}")
    if len(pts) == 0:
        raise ValueError(f"{name}: no points to register")
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"{name}: points contain non-finite values")
    floor_z = float(np.percentile(pts[:, 2], 0.5)) if config.floor_z is None else float(config.floor_z)
    down, _ = voxel_downsample(pts, config.voxel_m)
    down = down.astype(np.float64)
    if len(down) < MIN_SLOT_POINTS:
        raise ValueError(f"{name}: too few points to register ({len(down)} after {config.voxel_m} m voxels, "
                         f"need {MIN_SLOT_POINTS})")
    if len(down) > config.max_slot_points:
        down = down[np.sort(rng.choice(len(down), config.max_slot_points, replace=False))]
    n_coarse = min(len(down), config.coarse_points)
    coarse = down[np.sort(rng.choice(len(down), n_coarse, replace=False))]
    cams = np.asarray([check_transform(v, f"{name}: view {i}") for i, v in enumerate(views)]).reshape(-1, 4, 4)
    if len(cams) > config.max_visibility_views:
        cams = cams[np.linspace(0, len(cams) - 1, config.max_visibility_views).round().astype(int)]
    return SlotCloud(down, coarse, cKDTree(down), floor_z, cams)


def registration_score(reg: Registration, config: RegistrationConfig | None = None) -> float:
    """``fitness * (1 - (rmse / inlier_m) ** 2) * coverage ** coverage_exponent``, in [0, 1]."""
    c = config or RegistrationConfig()
    quality = reg.fitness * max(0.0, 1.0 - (reg.rmse / c.inlier_m) ** 2)
    return float(quality * max(reg.coverage, 0.0) ** c.coverage_exponent)


def is_accepted(reg: Registration, config: RegistrationConfig | None = None) -> bool:
    """Whether a registration passes the fitness threshold."""
    return reg.fitness >= (config or RegistrationConfig()).min_fitness


def register(slot_points_world: np.ndarray | SlotCloud, asset, config: RegistrationConfig | None = None,
             rng: np.random.Generator | None = None, *, views: Sequence[np.ndarray] = (),
             asset_id: str | None = None) -> Registration:
    """Place an asset on a slot's points (yaw-only; see the module docstring).

    Args:
        slot_points_world: (N, 3) world-frame points, or a :class:`SlotCloud` from
            :func:`prepare_slot` (then ``views`` is ignored).
        asset: an :class:`AssetModel`, a ``trimesh.Trimesh`` (asset frame) or (M, 3)
            asset-frame surface samples.
        config: registration settings.
        rng: random generator (subsampling, mesh sampling); deterministic given a seed.
        views: (4, 4) camera-to-world poses that observed the slot.
        asset_id: id recorded in the result (defaults to the model's).

    Returns:
        The best :class:`Registration` found; check :func:`is_accepted` (fitness
        threshold) before using it.
    """
    config = config or RegistrationConfig()
    rng = rng if rng is not None else np.random.default_rng(0)
    slot = slot_points_world if isinstance(slot_points_world, SlotCloud) else \
        prepare_slot(slot_points_world, config, views, rng)
    model = _as_model(asset, config, rng, asset_id)
    aid = asset_id or model.asset_id

    starts = _yaw_starts(slot, model, config)
    coarse_iters = _schedule(config.coarse_distances_m, config.coarse_iterations)
    coarse = []
    for yaw, t in starts:
        yaw, t = _icp(slot.coarse, model, yaw, t, 1.0, coarse_iters, config.fit_z, slot, config)
        fit, rmse = _fit(slot.coarse, model, yaw, t, 1.0, config.inlier_m)
        coarse.append((fit * (1 - (rmse / config.inlier_m) ** 2), yaw, t))
    coarse.sort(key=lambda c: -c[0])
    fine_iters = [config.icp_distance_m] * max(config.icp_iterations - config.coarse_iterations, 1)

    # A scaled asset moves its faces away from the unscaled fit: re-converge from wider first.
    scale_iters = [2 * config.icp_distance_m] * 5 + fine_iters
    scales = [1.0] + [float(x) for x in config.scales if x != 1.0]
    best: tuple[float, Registration] | None = None
    for _, yaw0, t0 in coarse[: config.refine_top]:
        for s in scales:
            cand = _refine_and_score(slot, model, yaw0, t0, s, fine_iters if s == 1.0 else scale_iters, config, aid)
            if best is None or cand[0] > best[0]:
                best = cand
    assert best is not None
    return best[1]


# -- internals ----------------------------------------------------------------------------


def _as_model(asset, config: RegistrationConfig, rng: np.random.Generator, asset_id: str | None) -> AssetModel:
    if isinstance(asset, AssetModel):
        return asset
    if isinstance(asset, np.ndarray):
        return AssetModel.from_points(asset, config, asset_id or "asset")
    if hasattr(asset, "faces"):
        return AssetModel.from_mesh(asset, config, asset_id or "asset", rng)
    raise ValueError(f"register: asset must be an AssetModel, a trimesh or (M, 3) points, got {type(asset).__name__}")


def _schedule(distances: Sequence[float], iterations: int) -> list[float]:
    if iterations <= 0:
        return []
    d = np.asarray(distances, dtype=np.float64)
    return [float(d[min(i * len(d) // iterations, len(d) - 1)]) for i in range(iterations)]


def _to_asset(P: np.ndarray, yaw: float, t: np.ndarray, scale: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    d = P - t
    q = np.empty_like(d)
    q[:, 0] = c * d[:, 0] + s * d[:, 1]
    q[:, 1] = -s * d[:, 0] + c * d[:, 1]
    q[:, 2] = d[:, 2]
    return q / scale


def _icp(P: np.ndarray, model: AssetModel, yaw: float, t: np.ndarray, scale: float,
         distances: Sequence[float], fit_z: bool, slot: SlotCloud | None = None,
         config: RegistrationConfig | None = None) -> tuple[float, np.ndarray]:
    """Yaw-only point-to-point ICP (closed-form weighted 2D Procrustes per iteration).

    Pairs are slot point -> nearest asset sample; when ``slot`` has cameras, also
    asset samples the cameras would see -> nearest slot point (weight
    ``reverse_weight``), which stops a partial view from sliding along a flat face.
    """
    t = np.asarray(t, dtype=np.float64).copy()
    reverse = slot is not None and config is not None and config.reverse_weight > 0 and len(slot.cams) > 0
    for d_max in distances:
        q = _to_asset(P, yaw, t, scale)
        dist, idx = model.tree.query(q, distance_upper_bound=d_max / scale)
        ok = np.isfinite(dist)
        if ok.sum() < 3:
            break
        M = model.points[idx[ok]] * scale
        Pk = P[ok]
        w = np.ones(len(M))
        if reverse:
            T = yaw_transform(yaw, t)
            vis = _facing(slot, model, T, scale, config)
            if vis.sum() > len(P):  # as many reverse pairs as forward ones at most
                vis[np.flatnonzero(vis)[len(P):]] = False
            if vis.any():
                mw = (model.sub_points[vis] * scale) @ T[:3, :3].T + T[:3, 3]
                dr, ir = slot.tree.query(mw, distance_upper_bound=d_max)
                okr = np.isfinite(dr)
                if okr.any():
                    M = np.concatenate([M, model.sub_points[vis][okr] * scale])
                    Pk = np.concatenate([Pk, slot.points[ir[okr]]])
                    wr = config.reverse_weight * ok.sum() / max(okr.sum(), 1)
                    w = np.concatenate([w, np.full(int(okr.sum()), wr)])
        w = w / w.sum()
        mc, pc = w @ M, w @ Pk
        A, B = M[:, :2] - mc[:2], Pk[:, :2] - pc[:2]
        num = float(w @ (B[:, 1] * A[:, 0] - B[:, 0] * A[:, 1]))
        den = float(w @ (B[:, 0] * A[:, 0] + B[:, 1] * A[:, 1]))
        new_yaw = float(np.arctan2(num, den))
        c, s = np.cos(new_yaw), np.sin(new_yaw)
        new_t = t.copy()
        new_t[0] = pc[0] - (c * mc[0] - s * mc[1])
        new_t[1] = pc[1] - (s * mc[0] + c * mc[1])
        if fit_z:
            new_t[2] = pc[2] - mc[2]
        converged = abs(np.angle(np.exp(1j * (new_yaw - yaw)))) < 1e-4 and np.linalg.norm(new_t - t) < 1e-4
        yaw, t = new_yaw, new_t
        if converged:
            break
    return yaw, t


def _facing(slot: SlotCloud, model: AssetModel, T_world_asset: np.ndarray, scale: float,
            config: RegistrationConfig) -> np.ndarray:
    """(S,) bool over ``model.sub``: asset samples inside a slot camera's field of view and facing it (no occlusion test)."""
    R, t = T_world_asset[:3, :3], T_world_asset[:3, 3]
    pw = (model.sub_points * scale) @ R.T + t
    has_normals = bool(np.any(model.normals))
    nw = model.sub_normals @ R.T
    tan_h, tan_v = np.tan(np.radians(config.camera_hfov_deg) / 2), np.tan(np.radians(config.camera_vfov_deg) / 2)
    vis = np.zeros(len(pw), bool)
    for T_wc in slot.cams:
        c = T_wc[:3, 3]
        pc = (pw - c) @ T_wc[:3, :3]
        z = pc[:, 2]
        ok = (z > 0.05) & (np.abs(pc[:, 0]) < tan_h * z) & (np.abs(pc[:, 1]) < tan_v * z) & (z < config.max_range_m)
        if has_normals:
            ok &= np.einsum("ij,ij->i", nw, c - pw) > 0
        vis |= ok
    return vis


def _fit(P: np.ndarray, model: AssetModel, yaw: float, t: np.ndarray, scale: float,
         inlier_m: float) -> tuple[float, float]:
    """(fitness, inlier rmse) of slot points against the posed asset surface."""
    dist, _ = model.tree.query(_to_asset(P, yaw, t, scale), distance_upper_bound=inlier_m / scale)
    ok = np.isfinite(dist)
    if not ok.any():
        return 0.0, inlier_m
    return float(ok.mean()), float(np.sqrt(np.mean((dist[ok] * scale) ** 2)))


def _refine_and_score(slot: SlotCloud, model: AssetModel, yaw: float, t: np.ndarray, scale: float,
                      iters: list[float], config: RegistrationConfig, aid: str) -> tuple[float, Registration]:
    yaw, t = _icp(slot.points, model, yaw, t, scale, iters, config.fit_z, slot, config)
    fit, rmse = _fit(slot.points, model, yaw, t, scale, config.inlier_m)
    T = yaw_transform(yaw, t)
    coverage = _coverage(slot, model, T, scale, config)
    reg = Registration(aid, T, np.full(3, scale), fit, rmse, coverage)
    return registration_score(reg, config), reg


def _visible(slot: SlotCloud, model: AssetModel, T_world_asset: np.ndarray, scale: float,
             config: RegistrationConfig) -> np.ndarray:
    """(S,) bool over ``model.sub``: asset samples a slot camera would have seen (FOV, facing, not self-occluded)."""
    if len(slot.cams) == 0:
        return np.ones(len(model.sub_points), bool)
    if model.scene is None:
        return _facing(slot, model, T_world_asset, scale, config)
    R, t = T_world_asset[:3, :3], T_world_asset[:3, 3]
    vis = np.zeros(len(model.sub_points), bool)
    for T_wc in slot.cams:
        one = SlotCloud(slot.points, slot.coarse, slot.tree, slot.floor_z, T_wc[None])
        ok = _facing(one, model, T_world_asset, scale, config) & ~vis
        if not ok.any():
            continue
        # Ray from the camera to each candidate sample, in the (unscaled) asset frame.
        c_a = (R.T @ (T_wc[:3, 3] - t)) / scale
        d = model.sub_points[ok] - c_a
        L = np.linalg.norm(d, axis=1)
        t_hit, _, _ = model.scene.cast(np.broadcast_to(c_a, d.shape), d / L[:, None])
        idx = np.flatnonzero(ok)
        vis[idx[t_hit >= L - 1.5 * config.voxel_m / scale]] = True
    return vis


def _coverage(slot: SlotCloud, model: AssetModel, T_world_asset: np.ndarray, scale: float,
              config: RegistrationConfig) -> float:
    vis = _visible(slot, model, T_world_asset, scale, config)
    if not vis.any():
        return 0.0
    pw = (model.sub_points[vis] * scale) @ T_world_asset[:3, :3].T + T_world_asset[:3, 3]
    dist, _ = slot.tree.query(pw, distance_upper_bound=config.inlier_m)
    return float(np.isfinite(dist).mean())


def _yaw_starts(slot: SlotCloud, model: AssetModel, config: RegistrationConfig) -> list[tuple[float, np.ndarray]]:
    """(yaw, translation) starts: FGR's projected to yaw-only, then uniform yaws."""
    starts = []
    pc = slot.centroid
    if config.use_fgr:
        fgr = _fgr_start(slot, model, config)
        if fgr is not None:
            starts.append(fgr)
    dirs = np.zeros((0, 2))
    if len(slot.cams):
        d = slot.cams[:, :2, 3] - pc[:2]
        dirs = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    has_normals = bool(np.any(model.normals))
    for k in range(config.n_yaw_starts):
        yaw = 2 * np.pi * k / config.n_yaw_starts
        c, s = np.cos(yaw), np.sin(yaw)
        R2 = np.array([[c, -s], [s, c]])
        sel = np.ones(len(model.sub_points), bool)
        if len(dirs) and has_normals:
            n_world = model.sub_normals[:, :2] @ R2.T
            facing = (n_world @ dirs.T > 0.2).any(axis=1)
            if facing.sum() >= 10:
                sel = facing
        mc = model.sub_points[sel, :2].mean(axis=0)
        t = np.array([*(pc[:2] - R2 @ mc), slot.floor_z])
        starts.append((yaw, t))
    return starts


def _fgr_start(slot: SlotCloud, model: AssetModel, config: RegistrationConfig) -> tuple[float, np.ndarray] | None:
    import open3d as o3d

    reg = o3d.pipelines.registration
    src_pc, src_f = model.fpfh(config.fpfh_voxel_m)
    tgt_pc, tgt_f = slot.fpfh(config.fpfh_voxel_m)
    if len(src_pc.points) < 10 or len(tgt_pc.points) < 10:
        return None
    opt = reg.FastGlobalRegistrationOption(
        maximum_correspondence_distance=config.fgr_max_correspondence * config.fpfh_voxel_m)
    T = np.asarray(reg.registration_fgr_based_on_feature_matching(src_pc, tgt_pc, src_f, tgt_f, opt).transformation)
    if not np.all(np.isfinite(T)) or T[2, 2] < np.cos(np.radians(45)):
        return None  # not near upright: its yaw means nothing
    yaw = float(np.arctan2(T[1, 0], T[0, 0]))
    mc = model.points.mean(axis=0)
    anchor = T[:3, :3] @ mc + T[:3, 3]  # keep where FGR put the model's centroid
    c, s = np.cos(yaw), np.sin(yaw)
    t = np.array([anchor[0] - (c * mc[0] - s * mc[1]), anchor[1] - (s * mc[0] + c * mc[1]), slot.floor_z])
    return yaw, t
