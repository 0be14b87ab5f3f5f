"""Yaw-only registration of an asset to a slot's points.

Furniture stands upright on the floor, so the pose has three free parameters (x, y,
yaw; z is the floor height, optionally solved too) and an optional uniform scale.

1. **Starts**: FPFH features + Open3D fast global registration (FGR) give one start,
   projected to yaw-only; ``n_yaw_starts`` uniform yaws give the others, each with the
   translation that aligns the slot centroid with the centroid of the asset surface
   that faces the slot's cameras (a partial view's centroid is biased to the camera).
2. **Coarse ICP** from every start on a subsample of the slot, with shrinking
   correspondence distances; the best ``refine_top`` go on.
3. **Fine ICP**: yaw-only ICP: slot points are matched to their nearest asset sample
   (in the asset frame, within ``icp_distance_m``), plus visible asset samples to their
   nearest slot point (``reverse_weight``); the yaw and translation are solved by one
   Gauss-Newton step of point-to-plane on the asset's normals with a small point term
   (default; on the procedural library it converged where point-to-point stalled on large
   flat faces), or in closed form (2D Procrustes) for ``icp_metric="point_to_point"``.
   Forward matching slot -> asset means a partial observation only has to lie on the
   asset's surface: it is not pulled toward parts of the asset that were not seen.
4. **Score** each refined fit and keep the best:
   ``score = fitness * (1 - (rmse / inlier_m) ** 2) * coverage ** coverage_exponent``
   (the first two factors are the mean over slot points of ``max(0, 1 - (d / inlier_m) ** 2)``) where *fitness* is the fraction of slot points within ``inlier_m`` of the asset
   surface, *rmse* the RMS distance of those inliers and *coverage* the fraction of the
   asset surface that the slot's cameras would have seen (inside their field of view,
   facing them and not self-occluded, by ray casting the mesh) that has a slot point
   within ``inlier_m``. Fitness penalises an asset too small for the points, coverage
   one with parts that should have been seen and were not.
5. Optional uniform **scale search**: steps 1-4 are run at every scale, the best kept.
6. **Per-axis scale** (:func:`refine_scale`, for a slot's few best candidates): each asset is
   stretched or shrunk along its own axes to the observation, kept when it scores better.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from assetmap.geometry.se3 import check_transform, yaw_transform
from assetmap.geometry.voxels import voxel_downsample
from assetmap.registration.config import RegistrationConfig
from assetmap.registration.model import AssetModel, _fpfh
from assetmap.types import Registration

log = logging.getLogger(__name__)

__all__ = ["MIN_SLOT_POINTS", "CoarseFit", "SlotCloud", "is_accepted", "prepare_slot", "refine_scale", "register",
           "register_coarse", "register_finish", "registration_score"]

MIN_SLOT_POINTS = 20
"""Fewest slot points (after downsampling) that registration accepts."""


@dataclass
class SlotCloud:
    """A slot's points prepared once for registering many candidate assets.

    Attributes:
        points: (N, 3) float64 world-frame points (a random subset of ``dense``, at most
            ``max_slot_points``) for the fine ICP and fitness.
        coarse: (n, 3) float64 subset of ``points`` for the coarse ICP iterations.
        tree: k-d tree over ``dense``, all points at the config's voxel size (coverage and
            asset -> slot pairs need the full density).
        dense: (D, 3) float64 all points at the config's voxel size.
        floor_z: floor height under the slot, metres.
        cams: (V, 4, 4) camera-to-world poses used for visibility (may be empty).
    """

    points: np.ndarray
    coarse: np.ndarray
    tree: cKDTree
    floor_z: float
    cams: np.ndarray
    dense: np.ndarray
    _fpfh: dict = field(default_factory=dict, repr=False)

    @property
    def centroid(self) -> np.ndarray:
        return self.dense.mean(axis=0)

    def fpfh(self, voxel_m: float):
        if voxel_m not in self._fpfh:
            eye = self.cams[:, :3, 3].mean(axis=0) if len(self.cams) else None
            self._fpfh[voxel_m] = _fpfh(self.dense, voxel_m, None, eye)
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
    dense = down
    if len(down) > config.max_slot_points:
        down = down[np.sort(rng.choice(len(down), config.max_slot_points, replace=False))]
    n_coarse = min(len(down), config.coarse_points)
    coarse = down[np.sort(rng.choice(len(down), n_coarse, replace=False))]
    cams = np.asarray([check_transform(v, f"{name}: view {i}") for i, v in enumerate(views)]).reshape(-1, 4, 4)
    if len(cams) > config.max_visibility_views:
        cams = cams[np.linspace(0, len(cams) - 1, config.max_visibility_views).round().astype(int)]
    return SlotCloud(down, coarse, cKDTree(dense), floor_z, cams, dense)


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
    return register_finish(slot, model, register_coarse(slot, model, config), config, asset_id or model.asset_id)


@dataclass(frozen=True)
class CoarseFit:
    """A registration after its coarse stage (cheap), before the fine ICP.

    Attributes:
        score: the best start's quick score (fit on a subsample, facing coverage): what
            candidates are pre-ranked by.
        states: (scale, yaw, translation) of the starts that go on to the fine stage.
    """

    score: float
    states: tuple[tuple[float, float, np.ndarray], ...]


def register_coarse(slot: SlotCloud, model: AssetModel, config: RegistrationConfig,
                    hint: tuple[float, np.ndarray] | None = None) -> CoarseFit:
    """The coarse stage of :func:`register` (all starts, successive halving), at every scale.
    ``hint``: (yaw, translation) of a pose known beforehand (a mesh made from these very
    points stands where it was made): it joins the fine stage's starts at unit scale as it
    is, and is judged like them."""
    best, states = 0.0, []
    if hint is not None:
        yaw, t = float(hint[0]), np.asarray(hint[1], np.float64).reshape(3)
        best = float(_quick_scores(slot, model, np.array([yaw]), t[None], 1.0, config)[0])
        states.append((1.0, yaw, t))
    for scale in [1.0] + [float(x) for x in config.scales if x != 1.0]:
        for score, yaw, t in _coarse(slot, model, scale, config):
            best = max(best, score)
            states.append((scale, yaw, t))
    return CoarseFit(best, tuple(states))


def register_finish(slot: SlotCloud, model: AssetModel, coarse: CoarseFit, config: RegistrationConfig,
                    aid: str) -> Registration:
    """The fine stage of :func:`register`: per scale, the first third of the fine ICP from
    each coarse state, then the best of them finishes and is scored exactly."""
    n_fine = max(config.icp_iterations - config.coarse_iterations, 1)
    n_wide = min(5, n_fine // 3)  # a few at twice the ICP distance first: the coarse pass ends wider
    fine_iters = [2 * config.icp_distance_m] * n_wide + [config.icp_distance_m] * (n_fine - n_wide)
    head, tail = fine_iters[: len(fine_iters) // 3], fine_iters[len(fine_iters) // 3:]
    best: tuple[float, Registration] | None = None
    for scale in dict.fromkeys(st[0] for st in coarse.states):
        starts = [st for st in coarse.states if st[0] == scale]
        yaws, ts = _icp_batch(slot.points, model, np.array([st[1] for st in starts]),
                              np.array([st[2] for st in starts]), scale, head, config.fit_z, slot, config)
        best_start = int(np.argmax(_quick_scores(slot, model, yaws, ts, scale, config, slot.points)))
        yaw0, t0 = float(yaws[best_start]), ts[best_start]
        cand = _refine_and_score(slot, model, yaw0, t0, scale, tail, config, aid)
        if best is None or cand[0] > best[0]:
            best = cand
    assert best is not None
    return best[1]


def refine_scale(slot: SlotCloud, asset, reg: Registration, config: RegistrationConfig | None = None,
                 rng: np.random.Generator | None = None,
                 free: Callable[[np.ndarray], np.ndarray] | None = None) -> Registration:
    """``reg`` with a per-axis scale fitted to the slot (:func:`_fit_scale`), or ``reg``
    itself when that does not score better. :func:`~assetmap.registration.rerank.rank_candidates`
    applies it to a slot's few best candidates at their own size (``scale_candidates``),
    so a stretched asset of the wrong kind rarely gets the chance to cover what a
    better-shaped one explains. ``free``: (N, 3) world points -> (N,) bool, seen empty
    (the world volume): the asset shrinks out of it."""
    config = config or RegistrationConfig()
    model = _as_model(asset, config, rng if rng is not None else np.random.default_rng(0), reg.asset_id)
    scaled_score, scaled = _fit_scale(slot, model, reg, config, reg.asset_id, free)
    return scaled if scaled_score > registration_score(reg, config) else reg


# -- internals ----------------------------------------------------------------------------


def _coarse(slot: SlotCloud, model: AssetModel, scale: float,
            config: RegistrationConfig) -> list[tuple[float, float, np.ndarray]]:
    """The ``refine_top`` best (quick score, yaw, translation) after the coarse pass over all starts.

    Successive halving: every start runs the first third of the coarse schedule, the
    better half the next third, and so on, so bad starts cost little. Large assets start
    farther off (their partial view is far from their centre), so distances widen with
    the footprint.
    """
    states = _yaw_starts(slot, model, scale, config)
    extent = (model.points.max(axis=0) - model.points.min(axis=0)) * scale
    widen = max(1.0, float(np.hypot(extent[0], extent[1])) / config.coarse_reference_m)
    schedule = _schedule([d * widen for d in config.coarse_distances_m], config.coarse_iterations)
    chunks = [list(c) for c in np.array_split(np.asarray(schedule), 3)] if schedule else [[]]
    for i, chunk in enumerate(chunks):
        yaws, ts = _icp_batch(slot.coarse, model, np.array([y for y, _ in states]),
                              np.array([t for _, t in states]), scale, chunk, config.fit_z, slot, config)
        scores = _quick_scores(slot, model, yaws, ts, scale, config)
        ranked = [(float(q), float(y), t) for q, y, t in zip(scores, yaws, ts, strict=True)]
        ranked.sort(key=lambda c: -c[0])
        keep = config.refine_top if i == len(chunks) - 1 else max(config.refine_top, (len(ranked) + 1) // 2)
        states = [(y, t) for _, y, t in ranked[:keep]]
    return ranked[: config.refine_top]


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
    """(N, 3) world points in the frame of an asset at (yaw, t) and ``scale``."""
    return _rotate(P - t, np.cos(yaw), -np.sin(yaw)) / scale


def _icp(P: np.ndarray, model: AssetModel, yaw: float, t: np.ndarray, scale: float,
         distances: Sequence[float], fit_z: bool, slot: SlotCloud | None = None,
         config: RegistrationConfig | None = None, exact_last: int = 0) -> tuple[float, np.ndarray]:
    """Yaw-only ICP: point-to-point (closed-form weighted 2D Procrustes) or point-to-plane
    (one Gauss-Newton step per iteration on the asset's normals, plus a small point term).

    Pairs are slot point -> nearest asset sample; when ``slot`` has cameras, also
    asset samples the cameras would see -> nearest slot point (weight
    ``reverse_weight``), which stops a partial view from sliding along a flat face.
    The visible set is refreshed every third iteration (it changes slowly). Nearest
    samples come from the model's lookup table, except in the last ``exact_last``
    iterations (exact k-d tree).
    """
    t = np.asarray(t, dtype=np.float64).copy()
    reverse = slot is not None and config is not None and config.reverse_weight > 0 and len(slot.cams) > 0
    plane = config is not None and config.icp_metric == "point_to_plane" and model.has_normals
    vis_sel = None
    for it, d_max in enumerate(distances):
        q = _to_asset(P, yaw, t, scale)
        if it >= len(distances) - exact_last:
            dist, idx = model.tree.query(q, distance_upper_bound=d_max / _smin(scale))
        else:
            dist, idx = model.nearest(q, d_max / _smin(scale))
        ok = dist < np.inf
        n_fwd = int(ok.sum())
        if n_fwd < 3:
            break
        mi = idx[ok]
        M = model.points[mi] * scale
        N = model.normals[mi] if plane else None
        Pk = P[ok]
        w = np.ones(n_fwd)
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        if reverse:
            if vis_sel is None or it % 3 == 0:
                # At most half as many reverse pairs as forward ones (their query is the costly one).
                vis_sel = np.flatnonzero(_facing(slot, model, R, t, scale, config))[: max(len(P) // 2, 20)]
            if len(vis_sel):
                vp = model.sub_points[vis_sel] * scale
                dr, ir = slot.tree.query(vp @ R.T + t, distance_upper_bound=d_max)
                okr = dr < np.inf
                n_rev = int(okr.sum())
                if n_rev:
                    M = np.concatenate([M, vp[okr]])
                    Pk = np.concatenate([Pk, slot.dense[ir[okr]]])
                    if plane:
                        N = np.concatenate([N, model.sub_normals[vis_sel][okr]])
                    w = np.concatenate([w, np.full(n_rev, config.reverse_weight * n_fwd / n_rev)])
        if plane:
            yaw, t, done = _plane_step(yaw, t, R, M, N, Pk, w, fit_z, config.plane_point_weight)
        else:
            w = w / w.sum()
            mc, pc = w @ M, w @ Pk
            A, B = M[:, :2] - mc[:2], Pk[:, :2] - pc[:2]
            num = float(w @ (B[:, 1] * A[:, 0] - B[:, 0] * A[:, 1]))
            den = float(w @ (B[:, 0] * A[:, 0] + B[:, 1] * A[:, 1]))
            yaw, t, done = _update(yaw, t, num, den, mc, pc, fit_z)
        if done:
            break
    return yaw, t


def _plane_step(yaw: float, t: np.ndarray, R: np.ndarray, M: np.ndarray, N: np.ndarray, Pk: np.ndarray,
                w: np.ndarray, fit_z: bool, point_weight: float) -> tuple[float, np.ndarray, bool]:
    """One weighted Gauss-Newton step of yaw-only point-to-plane ICP.

    Residuals: n_i . (R m_i + t - p_i) for every pair (asset normal n_i), plus
    ``sqrt(point_weight)`` times the horizontal point-to-point residual, which keeps
    directions no plane constrains (a view of a single face) from drifting.
    Unknowns: (d yaw, d tx, d ty[, d tz]).
    """
    Mw = M @ R.T + t
    Nw = N @ R.T
    rel = Mw - t  # rotation arm
    dM = np.stack([-rel[:, 1], rel[:, 0]], axis=1)  # d(Mw_xy)/d yaw
    diff = Mw - Pk
    k = 4 if fit_z else 3
    J1 = np.zeros((len(M), k))
    J1[:, 0] = Nw[:, 0] * dM[:, 0] + Nw[:, 1] * dM[:, 1]
    J1[:, 1], J1[:, 2] = Nw[:, 0], Nw[:, 1]
    if fit_z:
        J1[:, 3] = Nw[:, 2]
    r1 = np.einsum("ij,ij->i", Nw, diff)
    sw = np.sqrt(point_weight)
    Jx = np.zeros((len(M), k))
    Jy = np.zeros((len(M), k))
    Jx[:, 0], Jx[:, 1] = sw * dM[:, 0], sw
    Jy[:, 0], Jy[:, 2] = sw * dM[:, 1], sw
    J = np.concatenate([J1, Jx, Jy])
    r = np.concatenate([r1, sw * diff[:, 0], sw * diff[:, 1]])
    ww = np.concatenate([w, w, w])
    H = (J * ww[:, None]).T @ J + 1e-9 * np.eye(k)
    g = (J * ww[:, None]).T @ r
    delta = -np.linalg.solve(H, g)
    new_yaw = float(yaw + delta[0])
    new_t = t.copy()
    new_t[0] += delta[1]
    new_t[1] += delta[2]
    if fit_z:
        new_t[2] += delta[3]
    return new_yaw, new_t, bool(abs(delta[0]) < 2e-4 and np.linalg.norm(delta[1:]) < 2e-4)


def _update(yaw: float, t: np.ndarray, num: float, den: float, mc: np.ndarray, pc: np.ndarray,
            fit_z: bool) -> tuple[float, np.ndarray, bool]:
    """Closed-form yaw and translation from the weighted cross terms; and whether it converged."""
    new_yaw = float(np.arctan2(num, den))
    c, s = np.cos(new_yaw), np.sin(new_yaw)
    new_t = t.copy()
    new_t[0] = pc[0] - (c * mc[0] - s * mc[1])
    new_t[1] = pc[1] - (s * mc[0] + c * mc[1])
    if fit_z:
        new_t[2] = pc[2] - mc[2]
    dyaw = abs((new_yaw - yaw + np.pi) % (2 * np.pi) - np.pi)
    return new_yaw, new_t, bool(dyaw < 2e-4 and np.linalg.norm(new_t - t) < 2e-4)


def _facing(slot: SlotCloud, model: AssetModel, R: np.ndarray, t: np.ndarray, scale: float,
            config: RegistrationConfig) -> np.ndarray:
    """(S,) bool over ``model.sub``: asset samples inside a slot camera's field of view and facing it (no occlusion test)."""
    pw = (model.sub_points * scale) @ R.T + t
    return _in_view(slot, pw, model.sub_normals @ R.T if model.has_normals else None, config)


def _in_view(slot: SlotCloud, pw: np.ndarray, nw: np.ndarray | None, config: RegistrationConfig) -> np.ndarray:
    """(N,) bool: world points ``pw`` inside some slot camera's field of view and range,
    facing it when their normals ``nw`` are given."""
    if len(slot.cams) == 0:
        return np.zeros(len(pw), bool)
    tan_h, tan_v = np.tan(np.radians(config.camera_hfov_deg) / 2), np.tan(np.radians(config.camera_vfov_deg) / 2)
    # Camera coordinates of every point in every view, by one product: (N, V, 3).
    R_wc, c_w = slot.cams[:, :3, :3], slot.cams[:, :3, 3]
    pc = (pw @ R_wc.transpose(1, 0, 2).reshape(3, -1)).reshape(len(pw), len(slot.cams), 3) - np.einsum("vj,vjk->vk", c_w, R_wc)
    z = pc[..., 2]
    ok = (z > 0.05) & (np.abs(pc[..., 0]) < tan_h * z) & (np.abs(pc[..., 1]) < tan_v * z) & (z < config.max_range_m)
    if nw is not None:
        ok &= nw @ c_w.T > np.einsum("ij,ij->i", nw, pw)[:, None]  # facing: n . (camera - point) > 0
    return ok.any(axis=1)


def _fit(P: np.ndarray, model: AssetModel, yaw: float, t: np.ndarray, scale: float,
         inlier_m: float, exact: bool = True) -> tuple[float, float]:
    """(fitness, inlier rmse) of slot points against the posed asset surface (``exact``:
    k-d tree, else the model's approximate lookup table)."""
    q = _to_asset(P, yaw, t, scale)
    if exact:
        dist, _ = model.tree.query(q, distance_upper_bound=inlier_m / _smin(scale))
    else:
        dist, _ = model.nearest(q, inlier_m / _smin(scale))
    dist = dist * _smin(scale)
    ok = dist < inlier_m
    if not ok.any():
        return 0.0, inlier_m
    return float(ok.mean()), float(np.sqrt(np.mean(dist[ok] ** 2)))


# -- several starts at once ---------------------------------------------------------------
# The coarse stage runs a handful of short ICPs from every start of every candidate; each
# iteration is a few small array operations, so their per-call cost dominates. These run
# all starts of one candidate (same points, scale and schedule) in one set of operations
# per iteration, each start following the iterations :func:`_icp` would run for it.


def _rotations(yaws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cos, sin) of (S,) yaws, each (S, 1) for broadcasting over points."""
    return np.cos(yaws)[:, None], np.sin(yaws)[:, None]


def _rotate(X: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points ``X`` (..., 3) turned about z by the yaws of cosines ``c`` and sines ``s``,
    which broadcast against ``X[..., 0]``: (S, 1) turns shared (N, 3) points by each of S
    yaws, (S, N, 3); (N,) turns each point by its own, (N, 3)."""
    out = np.empty(np.broadcast_shapes(X.shape[:-1], np.shape(c)) + (3,))
    out[..., 0] = c * X[..., 0] - s * X[..., 1]
    out[..., 1] = s * X[..., 0] + c * X[..., 1]
    out[..., 2] = X[..., 2]
    return out


def _to_asset_batch(P: np.ndarray, yaws: np.ndarray, ts: np.ndarray, scale: float) -> np.ndarray:
    """:func:`_to_asset` of (N, 3) world points for every (yaw, t): (S, N, 3)."""
    c, s = _rotations(yaws)
    return _rotate(P[None, :, :] - ts[:, None, :], c, -s) / scale


def _facing_batch(slot: SlotCloud, model: AssetModel, yaws: np.ndarray, ts: np.ndarray, scale: float,
                  config: RegistrationConfig, samples: slice = slice(None)) -> np.ndarray:
    """:func:`_facing` for every (yaw, t): (S, M) bool over ``model.sub`` (or over its
    ``samples``)."""
    sub_points, sub_normals = model.sub_points[samples], model.sub_normals[samples]
    if len(slot.cams) == 0:
        return np.zeros((len(yaws), len(sub_points)), bool)
    c, s = _rotations(yaws)
    pw = (_rotate(sub_points * scale, c, s) + ts[:, None, :]).reshape(-1, 3)
    nw = _rotate(sub_normals, c, s).reshape(-1, 3) if model.has_normals else None
    return _in_view(slot, pw, nw, config).reshape(len(yaws), len(sub_points))


def _first_facing(slot: SlotCloud, model: AssetModel, yaws: np.ndarray, ts: np.ndarray, scale: float,
                  config: RegistrationConfig, n: int) -> np.ndarray:
    """(S, M) bool: the first ``n`` facing samples of ``model.sub`` (in index order) for
    each (yaw, t); tested a block of samples at a time until each start has its ``n``."""
    out = np.zeros((len(yaws), len(model.sub_points)), bool)
    count = np.zeros(len(yaws), np.int64)  # facing samples taken so far, per start
    need = np.arange(len(yaws))
    lo, block = 0, 4 * n
    while len(need) and lo < len(model.sub_points):
        hi = min(lo + block, len(model.sub_points))
        found = _facing_batch(slot, model, yaws[need], ts[need], scale, config, slice(lo, hi))
        found &= np.cumsum(found, axis=1) + count[need, None] <= n
        out[need, lo:hi] = found
        count[need] += found.sum(axis=1)
        need = need[count[need] < n]
        lo = hi
    return out


def _icp_batch(P: np.ndarray, model: AssetModel, yaws: np.ndarray, ts: np.ndarray, scale: float,
               distances: Sequence[float], fit_z: bool, slot: SlotCloud,
               config: RegistrationConfig) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_icp` (lookup-table nearest samples, no exact iterations) from (S,) yaws and
    (S, 3) translations at once: the refined (yaws, translations). Point-to-plane only;
    point-to-point runs each start through :func:`_icp`."""
    yaws = np.asarray(yaws, dtype=np.float64).copy()
    ts = np.asarray(ts, dtype=np.float64).reshape(-1, 3).copy()
    if config.icp_metric != "point_to_plane" or not model.has_normals:
        for i in range(len(yaws)):
            yaws[i], ts[i] = _icp(P, model, yaws[i], ts[i], scale, distances, fit_z, slot, config)
        return yaws, ts
    n, k = len(P), 4 if fit_z else 3
    reverse = config.reverse_weight > 0 and len(slot.cams) > 0
    n_vis = max(n // 2, 20)  # at most half as many reverse pairs as forward ones, as in _icp
    vis = np.zeros((len(yaws), len(model.sub_points)), bool)
    active = np.ones(len(yaws), bool)
    sw = np.sqrt(config.plane_point_weight)
    for it, d_max in enumerate(distances):
        act = np.flatnonzero(active)
        if not len(act):
            break
        dist, idx = model.nearest(_to_asset_batch(P, yaws[act], ts[act], scale).reshape(-1, 3), d_max / scale)
        ok = np.isfinite(dist).reshape(len(act), n)
        n_fwd = ok.sum(axis=1)
        active[act[n_fwd < 3]] = False  # lost its pairs: stays where it is
        keep = n_fwd >= 3
        act, ok, n_fwd = act[keep], ok[keep], n_fwd[keep]
        if not len(act):
            break
        row, col = np.nonzero(ok)
        mi = idx.reshape(-1, n)[keep][row, col]
        sid, M, N, Pk, w = row, model.points[mi] * scale, model.normals[mi], P[col], np.ones(len(row))
        if reverse:
            if it % 3 == 0:
                vis[act] = _first_facing(slot, model, yaws[act], ts[act], scale, config, n_vis)
            vrow, vcol = np.nonzero(vis[act])
            if len(vrow):
                vp = model.sub_points[vcol] * scale
                world = _rotate(vp, np.cos(yaws[act])[vrow], np.sin(yaws[act])[vrow]) + ts[act][vrow]
                dr, ir = slot.tree.query(world, distance_upper_bound=d_max)
                okr = np.isfinite(dr)
                n_rev = np.bincount(vrow[okr], minlength=len(act))
                if okr.any():
                    rrow = vrow[okr]
                    sid = np.concatenate([sid, rrow])
                    M = np.concatenate([M, vp[okr]])
                    N = np.concatenate([N, model.sub_normals[vcol[okr]]])
                    Pk = np.concatenate([Pk, slot.dense[ir[okr]]])
                    w = np.concatenate([w, config.reverse_weight * n_fwd[rrow] / n_rev[rrow]])
        delta = _plane_steps(yaws[act], ts[act], sid, M, N, Pk, w, fit_z, sw, k)
        yaws[act] += delta[:, 0]
        ts[act, 0] += delta[:, 1]
        ts[act, 1] += delta[:, 2]
        if fit_z:
            ts[act, 2] += delta[:, 3]
        active[act[(np.abs(delta[:, 0]) < 2e-4) & (np.linalg.norm(delta[:, 1:], axis=1) < 2e-4)]] = False
    return yaws, ts


def _plane_steps(yaws: np.ndarray, ts: np.ndarray, sid: np.ndarray, M: np.ndarray, N: np.ndarray,
                 Pk: np.ndarray, w: np.ndarray, fit_z: bool, sw: float, k: int) -> np.ndarray:
    """:func:`_plane_step` for several starts: pair ``i`` belongs to start ``sid[i]``;
    returns each start's (d yaw, d tx, d ty[, d tz]).

    The normal equations are summed per start from per-pair products: the plane row
    ``a = (n . dM, nx, ny[, nz])`` gives ``a a^T`` and ``a r``; the two horizontal point
    rows (weight ``sw ** 2``) give fixed patterns in ``dM`` and the offsets."""
    c, s = np.cos(yaws)[sid], np.sin(yaws)[sid]
    rel, nw = _rotate(M, c, s), _rotate(N, c, s)
    diff = rel + ts[sid] - Pk
    dmx, dmy = -rel[:, 1], rel[:, 0]  # d(R m)_xy / d yaw
    a = np.stack([nw[:, 0] * dmx + nw[:, 1] * dmy, nw[:, 0], nw[:, 1], nw[:, 2]][:k])  # (k, P)
    r = np.einsum("ij,ij->i", nw, diff)
    upper = np.triu_indices(k)
    rows = np.concatenate([a[upper[0]] * a[upper[1]], a * r,
                           np.stack([dmx * dmx + dmy * dmy, dmx, dmy, np.ones(len(M)),
                                     dmx * diff[:, 0] + dmy * diff[:, 1], diff[:, 0], diff[:, 1]])])
    one_hot = np.zeros((len(M), len(yaws)))
    one_hot[np.arange(len(M)), sid] = w
    sums = (rows @ one_hot).T  # (S, quantities): every start's weighted sums
    n_up = len(upper[0])
    H = np.zeros((len(yaws), k, k))
    H[:, upper[0], upper[1]] = sums[:, :n_up]
    H[:, upper[1], upper[0]] = sums[:, :n_up]
    g = sums[:, n_up:n_up + k].copy()
    pw = sw * sw
    sq, sx, sy, sw1, gq, gx, gy = (sums[:, n_up + k + i] * pw for i in range(7))
    H[:, 0, 0] += sq
    H[:, 0, 1] += sx
    H[:, 1, 0] += sx
    H[:, 0, 2] += sy
    H[:, 2, 0] += sy
    H[:, 1, 1] += sw1
    H[:, 2, 2] += sw1
    g[:, 0] += gq
    g[:, 1] += gx
    g[:, 2] += gy
    H += 1e-9 * np.eye(k)
    return -np.linalg.solve(H, g[:, :, None])[:, :, 0]


def _quick_scores(slot: SlotCloud, model: AssetModel, yaws: np.ndarray, ts: np.ndarray, scale: float,
                  config: RegistrationConfig, points: np.ndarray | None = None) -> np.ndarray:
    """The registration score of each (yaw, t) on ``points`` (default: the coarse
    subsample), with coverage from facing samples only (no ray casting): (S,)."""
    P = slot.coarse if points is None else points
    inlier = config.inlier_m
    dist, _ = model.nearest(_to_asset_batch(P, yaws, ts, scale).reshape(-1, 3), inlier / scale)
    dist = dist.reshape(len(yaws), len(P)) * scale
    ok = dist < inlier
    count = ok.sum(axis=1)
    rmse = np.where(count > 0, np.sqrt(np.where(ok, dist, 0.0) ** 2 @ np.ones(len(P)) / np.maximum(count, 1)), inlier)
    quality = ok.mean(axis=1) * (1 - (rmse / inlier) ** 2)
    if len(slot.cams) == 0:
        return quality
    vis = _facing_batch(slot, model, yaws, ts, scale, config)
    vrow, vcol = np.nonzero(vis)
    world = _rotate(model.sub_points[vcol] * scale, np.cos(yaws)[vrow], np.sin(yaws)[vrow]) + ts[vrow]
    dr, _ = slot.tree.query(world, distance_upper_bound=inlier)
    n_vis = vis.sum(axis=1)
    near = np.bincount(vrow[np.isfinite(dr)], minlength=len(yaws))
    coverage = near / np.maximum(n_vis, 1)
    return np.where(n_vis > 0, quality * coverage ** config.coverage_exponent, 0.0)


def _refine_and_score(slot: SlotCloud, model: AssetModel, yaw: float, t: np.ndarray, scale: float,
                      iters: list[float], config: RegistrationConfig, aid: str) -> tuple[float, Registration]:
    yaw, t = _icp(slot.points, model, yaw, t, scale, iters, config.fit_z, slot, config, config.exact_iterations)
    fit, rmse = _fit(slot.points, model, yaw, t, scale, config.inlier_m)
    T = yaw_transform(yaw, t)
    coverage = _coverage(slot, model, T, scale, config)
    reg = Registration(aid, T, np.broadcast_to(scale, (3,)).copy(), fit, rmse, coverage)
    return registration_score(reg, config), reg


def _smin(scale) -> float:
    """The smallest axis scale (distance bounds in the asset frame)."""
    return float(np.min(scale))


def _fit_scale(slot: SlotCloud, model: AssetModel, reg: Registration, config: RegistrationConfig,
               aid: str, free: Callable[[np.ndarray], np.ndarray] | None = None) -> tuple[float, Registration]:
    """Per-axis scale of a placed asset, fitted to the observation (objects that are not
    exact copies of an asset: another length of sofa, a taller shelf).

    Alternates a least-squares scale update, in the asset frame, on the same pairs as ICP
    (slot points to their nearest asset sample: the asset grows to reach what was seen;
    visible asset samples to their nearest slot point: it shrinks where nothing was seen;
    with ``free``, visible samples the sensor saw through, to their nearest slot point
    however far: it shrinks out of observed free space), about the pairs' centroid
    horizontally and about the floor vertically, pulled toward 1 by ``scale_prior``; with
    short pose ICP runs between. Returns the rescored result.
    """
    lo, hi = config.scale_range
    yaw = float(np.arctan2(reg.T_world_asset[1, 0], reg.T_world_asset[0, 0]))
    t = reg.T_world_asset[:3, 3].copy()
    c, s_ = np.cos(yaw), np.sin(yaw)
    # Start from the extents: an observation wider than the asset (or a top seen higher)
    # says how much bigger it is; the pairs below refine it both ways.
    R = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
    q = (slot.dense - t) @ R
    q_lo, q_hi = np.percentile(q, 0.5, axis=0), np.percentile(q, 99.5, axis=0)
    m_lo, m_hi = model.points.min(axis=0), model.points.max(axis=0)
    scale = np.ones(3)
    lateral = _seen_across(slot, R)
    for a in range(2):
        span = m_hi[a] - m_lo[a]
        if span > 0.05:
            ratio = (q_hi[a] - q_lo[a]) / span
            # Narrower than the asset only counts along an axis some camera saw across
            # (its full width in view); a partial view says nothing about what it missed.
            scale[a] = np.clip(ratio if lateral[a] else max(1.0, ratio), lo, hi)
    if m_hi[2] > 0.05 and q_hi[2] > 0.5 * m_hi[2]:
        scale[2] = np.clip(q_hi[2] / m_hi[2], lo, hi)
    yaw, t = _icp(slot.points, model, yaw, t, scale, [2 * config.icp_distance_m] * 4, config.fit_z, slot, config)
    c, s_ = np.cos(yaw), np.sin(yaw)
    for _ in range(config.scale_rounds):
        R = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        q = (slot.points - t) @ R  # slot points in the asset frame (unscaled axes)
        dist, mi = model.tree.query(q / scale, distance_upper_bound=2 * config.icp_distance_m / _smin(scale))
        ok = np.isfinite(dist)
        Q, M = [q[ok]], [model.points[mi[ok]]]
        vis = np.flatnonzero(_facing(slot, model, R, t, scale, config))
        if len(vis):
            vp = model.sub_points[vis]
            dr, ir = slot.tree.query((vp * scale) @ R.T + t, distance_upper_bound=2 * config.icp_distance_m)
            okr = np.isfinite(dr)
            Q.append((slot.dense[ir[okr]] - t) @ R)
            M.append(vp[okr])
            if free is not None and (~okr).any():
                wp = (vp[~okr] * scale) @ R.T + t
                through = free(wp)
                if through.any():
                    _, nearest = slot.tree.query(wp[through])
                    Q.append((slot.dense[nearest] - t) @ R)
                    M.append(vp[~okr][through])
        Q, M = np.concatenate(Q), np.concatenate(M)
        if len(Q) < 20:
            break
        new = np.ones(3)
        for a in range(3):
            if a < 2:
                mq, mm = Q[:, a] - Q[:, a].mean(), M[:, a] - M[:, a].mean()
            else:
                mq, mm = Q[:, a], M[:, a]  # about the floor: the asset keeps standing on it
            den = float(mm @ mm)
            if den < 1e-6:
                continue
            lam = config.scale_prior * den
            new[a] = float(np.clip((mq @ mm + lam) / (den + lam), lo, hi))
        # Keep the pairs' horizontal centre where it was while the asset grows or shrinks.
        centre = M[:, :2].mean(axis=0)
        t[:2] += R[:2, :2] @ (centre * (scale[:2] - new[:2]))
        scale = new
        yaw, t = _icp(slot.points, model, yaw, t, scale, [config.icp_distance_m] * 6, config.fit_z, slot, config)
        c, s_ = np.cos(yaw), np.sin(yaw)
    fit, rmse = _fit(slot.points, model, yaw, t, scale, config.inlier_m)
    T = yaw_transform(yaw, t)
    out = Registration(aid, T, scale, fit, rmse, _coverage(slot, model, T, scale, config))
    return registration_score(out, config), out


def _seen_across(slot: SlotCloud, R: np.ndarray) -> np.ndarray:
    """(2,) bool: whether some camera looked across the asset's x (y) axis (within 60 deg
    of perpendicular to it), so that the slot's extent along it is the object's."""
    out = np.zeros(2, bool)
    if len(slot.cams) == 0:
        return out
    d = slot.centroid[:2] - slot.cams[:, :2, 3]
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    for a in range(2):
        out[a] = bool(np.any(np.abs(d @ R[:2, a]) < 0.5))
    return out


def _visible(slot: SlotCloud, model: AssetModel, T_world_asset: np.ndarray, scale: float,
             config: RegistrationConfig) -> np.ndarray:
    """(S,) bool over ``model.sub``: asset samples a slot camera would have seen (FOV, facing, not self-occluded)."""
    if len(slot.cams) == 0:
        return np.ones(len(model.sub_points), bool)
    R, t = T_world_asset[:3, :3], T_world_asset[:3, 3]
    if model.scene is None:
        return _facing(slot, model, R, t, scale, config)
    vis = np.zeros(len(model.sub_points), bool)
    for T_wc in slot.cams:
        one = SlotCloud(slot.points, slot.coarse, slot.tree, slot.floor_z, T_wc[None], slot.dense)
        ok = _facing(one, model, R, t, scale, config) & ~vis
        if not ok.any():
            continue
        # Ray from the camera to each candidate sample, in the (unscaled) asset frame.
        c_a = (R.T @ (T_wc[:3, 3] - t)) / scale
        d = model.sub_points[ok] - c_a
        L = np.linalg.norm(d, axis=1)
        t_hit, _, _ = model.scene.cast(np.broadcast_to(c_a, d.shape), d / L[:, None])
        idx = np.flatnonzero(ok)
        vis[idx[t_hit >= L - 1.5 * config.voxel_m / _smin(scale)]] = True
    return vis


def _coverage(slot: SlotCloud, model: AssetModel, T_world_asset: np.ndarray, scale: float,
              config: RegistrationConfig) -> float:
    vis = _visible(slot, model, T_world_asset, scale, config)
    if not vis.any():
        return 0.0
    pw = (model.sub_points[vis] * scale) @ T_world_asset[:3, :3].T + T_world_asset[:3, 3]
    dist, _ = slot.tree.query(pw, distance_upper_bound=config.inlier_m)
    return float(np.isfinite(dist).mean())


def _yaw_starts(slot: SlotCloud, model: AssetModel, scale: float,
                config: RegistrationConfig) -> list[tuple[float, np.ndarray]]:
    """(yaw, translation) starts: FGR's projected to yaw-only, then uniform yaws."""
    starts = []
    pc = slot.centroid
    if config.use_fgr:
        fgr = _fgr_start(slot, model, scale, config)
        if fgr is not None:
            starts.append(fgr)
    dirs = np.zeros((0, 2))
    if len(slot.cams):
        d = slot.cams[:, :2, 3] - pc[:2]
        dirs = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    u = v = None
    if len(dirs):
        u = dirs.mean(axis=0)
        if np.linalg.norm(u) > 1e-6:
            u /= np.linalg.norm(u)
            v = np.array([-u[1], u[0]])
            su, sv = slot.dense[:, :2] @ u, slot.dense[:, :2] @ v
            front_s = float(np.percentile(su, 98))
            lateral_s = 0.5 * float(np.percentile(sv, 2) + np.percentile(sv, 98))
        else:
            u = None
    yaws = 2 * np.pi * np.arange(config.n_yaw_starts) / config.n_yaw_starts
    c, s = np.cos(yaws), np.sin(yaws)
    R2 = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (Y, 2, 2)
    if u is not None:
        # Align the asset's front-most extent toward the cameras and its lateral centre
        # with the slot's: a partial view shows its near face and full width reliably.
        m2 = (model.sub_points[:, :2] * scale) @ R2.transpose(0, 2, 1)  # (Y, M, 2)
        mu, mv = m2 @ u, m2 @ v
        front_m = np.percentile(mu, 98, axis=1)
        lateral_m = 0.5 * (np.percentile(mv, 2, axis=1) + np.percentile(mv, 98, axis=1))
        txy = u * (front_s - front_m)[:, None] + v * (lateral_s - lateral_m)[:, None]
    else:
        txy = pc[:2] - R2 @ (model.sub_points[:, :2].mean(axis=0) * scale)
    for yaw, (x, y) in zip(yaws, txy, strict=True):
        starts.append((float(yaw), np.array([x, y, slot.floor_z])))
    return starts


def _fgr_start(slot: SlotCloud, model: AssetModel, scale: float, config: RegistrationConfig) -> tuple[float, np.ndarray] | None:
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
    mc = mc * scale
    c, s = np.cos(yaw), np.sin(yaw)
    t = np.array([anchor[0] - (c * mc[0] - s * mc[1]), anchor[1] - (s * mc[0] + c * mc[1]), slot.floor_z])
    return yaw, t
