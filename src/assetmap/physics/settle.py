"""Settling: a constrained correction of a map that is already nearly right.

``settle`` takes the reconciled map and moves its objects as little as physics asks:

1. **Duplicates first.** Two objects of one category whose boxes share more than
   ``duplicate_overlap`` of the smaller are one object seen twice: the one with less
   evidence (confidence x observed points) is dropped, so de-penetration never pushes
   two copies of one object apart.
2. **The optimisation** (:mod:`assetmap.physics.solve`) on the backend's contact
   queries: every object rests on the floor or on its support, and penetrating pairs
   separate by the smallest motion (horizontal, along the contact normals, with small
   yaw changes), split by mass, yaw inertia and the observed points (a soft
   constraint), and never beyond ``max_translation_m`` / ``max_rotation_deg``. Doors
   and other static categories are held.
3. **Anything that would need more is not moved.** A pair still penetrating names the
   object with less evidence; an object whose support is out of reach names itself.
   Those objects are *unresolved*: ``settle_with_reranking`` hands them to the
   reconciliation (``rerank``) for another candidate, and what is still unresolved at
   the end is dropped, with the reason recorded.
4. **Acceptance.** A settled pose is refused (the object is held where it was in x, y
   and yaw, still resting on its support, and the others settled around it) when its
   horizontal motion takes the object into observed free space (``free_space``), out of
   the observed room (``room``) or off its observed points.
5. **Rest check.** The settled scene is simulated under gravity (``rest_check_s``);
   objects that explode (faster than ``explosion_speed_mps``) or do not stay put are
   held at their pre-settling poses and the scene is settled again.

The result carries a typed record per object (motion, support, status and reason)
and the plausibility before and after (penetrating pairs and depths on the mesh
colliders, floating objects, support gaps).
"""

from __future__ import annotations

import copy
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

import numpy as np
import trimesh

from assetmap.geometry.boxes import OrientedBox, intersection_volume
from assetmap.geometry.se3 import rotation_angle_deg, transform_points
from assetmap.physics.bodies import (
    MeshFor,
    build_bodies,
    make_physics,
    memoized,
    object_box,
    object_mesh,
)
from assetmap.physics.collision import ColliderCache
from assetmap.physics.config import SettleConfig
from assetmap.physics.plausibility import ObjectPlausibility, Plausibility, measure_plausibility
from assetmap.physics.protocol import (
    FLOOR,
    BodyKey,
    ContactQueries,
    Physics,
    RigidBody,
    Structure,
    Wall,
)
from assetmap.physics.solve import SolveOutcome, SolverBody, SolverSettings, motion_metric, solve
from assetmap.types import MapObject, SceneMap

log = logging.getLogger(__name__)

__all__ = [
    "FreeSpace",
    "MeshFor",
    "ObjectRecord",
    "Rerank",
    "RestCheck",
    "RoundRecord",
    "SettleResult",
    "SettleTimings",
    "Status",
    "build_bodies",
    "make_physics",
    "object_box",
    "rest_check",
    "settle",
    "settle_with_reranking",
]

#: (N, 3) world points -> (N,) bool: the point was observed to be empty.
FreeSpace = Callable[[np.ndarray], np.ndarray]

#: (settled map, ids of the unresolved objects) -> the map to settle next, in which the
#: reconciliation replaced those objects by the next-ranked candidates of their clusters
#: (keeping their object ids, so their observed points still apply; the poses are the
#: candidates' own, not settled), or None when it has no other candidate for any of
#: them. The reasons are in the settled map's ``provenance["physics"]["reason"]``.
Rerank = Callable[[SceneMap, list[int]], SceneMap | None]

_MOVED_M = 1e-4
_MOVED_DEG = 1e-3
_NORMAL_NEIGHBOURS = 10


class Status(StrEnum):
    """What settling did with an object."""

    SETTLED = "settled"
    """At rest on its support, moved within the caps (possibly not at all)."""
    HELD = "held"
    """Kept where it was: a static category or an object that exploded, at its
    pre-settling pose; an object whose settled pose was refused, in x, y and yaw (it
    still rests on its support)."""
    DROPPED = "dropped"
    """Removed from the map: a duplicate, or it could not be settled within the caps."""


@dataclass
class ObjectRecord:
    """What settling did with one object.

    Attributes:
        object_id: the map object.
        asset_id: its asset (after re-ranking, when that replaced it).
        category: its category.
        status: settled, held or dropped.
        reason: why it was held or dropped ("" when settled).
        support: "floor", "object <id>", or "" (held or dropped).
        static: of a static category.
        translation_m: distance its origin moved, metres.
        rotation_deg: angle it turned, degrees.
        reranked_from: assets it had before re-ranking replaced them, oldest first.
        rerank_reasons: why each re-ranking was asked for.
        walls_ignored: structure indices of walls its observed points contradict (points
            seen behind them), which did not push it.
        points_fit_before: fraction of its observed points within ``points_fit_m`` of
            its surface before settling (None: no points given).
        points_fit_after: the same at its final pose.
        before: its contacts before settling.
        after: its contacts after settling (None when dropped).
    """

    object_id: int
    asset_id: str
    category: str
    status: Status
    reason: str = ""
    support: str = ""
    static: bool = False
    translation_m: float = 0.0
    rotation_deg: float = 0.0
    reranked_from: list[str] = field(default_factory=list)
    rerank_reasons: list[str] = field(default_factory=list)
    walls_ignored: list[int] = field(default_factory=list)
    points_fit_before: float | None = None
    points_fit_after: float | None = None
    before: ObjectPlausibility | None = None
    after: ObjectPlausibility | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "object_id": self.object_id, "asset_id": self.asset_id, "category": self.category,
            "status": self.status.value, "reason": self.reason, "support": self.support, "static": self.static,
            "translation_m": self.translation_m, "rotation_deg": self.rotation_deg,
            "reranked_from": list(self.reranked_from), "rerank_reasons": list(self.rerank_reasons),
            "walls_ignored": list(self.walls_ignored),
            "points_fit_before": self.points_fit_before, "points_fit_after": self.points_fit_after,
            "before": None if self.before is None else self.before.to_dict(),
            "after": None if self.after is None else self.after.to_dict(),
        }


@dataclass
class RestCheck:
    """The settled scene simulated under gravity.

    Attributes:
        simulated_s: simulated seconds.
        displacement_m: object id -> distance its origin moved, metres.
        rotation_deg: object id -> angle it turned, degrees.
        max_speed_mps: object id -> its highest speed, m/s.
        tolerance_m, tolerance_deg: what counts as staying put.
        explosion_speed_mps: what counts as exploding.
        wall_time_s: wall-clock seconds (not in :meth:`to_dict`).
    """

    simulated_s: float
    displacement_m: dict[int, float]
    rotation_deg: dict[int, float]
    max_speed_mps: dict[int, float]
    tolerance_m: float
    tolerance_deg: float
    explosion_speed_mps: float
    wall_time_s: float = 0.0

    @property
    def exploded(self) -> list[int]:
        return sorted(k for k, v in self.max_speed_mps.items() if v > self.explosion_speed_mps)

    @property
    def moved(self) -> list[int]:
        return sorted(k for k in self.displacement_m if self.displacement_m[k] > self.tolerance_m
                      or self.rotation_deg[k] > self.tolerance_deg)

    @property
    def at_rest(self) -> bool:
        return not self.moved and not self.exploded

    def to_dict(self) -> dict[str, Any]:
        return {
            "simulated_s": self.simulated_s, "at_rest": self.at_rest,
            "max_displacement_m": max(self.displacement_m.values(), default=0.0),
            "max_rotation_deg": max(self.rotation_deg.values(), default=0.0),
            "max_speed_mps": max(self.max_speed_mps.values(), default=0.0),
            "moved": self.moved, "exploded": self.exploded,
        }


@dataclass(frozen=True)
class RoundRecord:
    """One settle round of :func:`settle_with_reranking`.

    Attributes:
        round: 1, 2, ...
        unresolved: object id -> why it could not be settled within the caps.
        reranked: ids the reconciliation replaced after this round.
    """

    round: int
    unresolved: dict[int, str]
    reranked: list[int]

    def to_dict(self) -> dict[str, Any]:
        return {"round": self.round, "unresolved": {str(k): v for k, v in sorted(self.unresolved.items())},
                "reranked": list(self.reranked)}


@dataclass
class SettleTimings:
    """Wall-clock seconds of settling (for timings.json; never in map.json).

    Attributes:
        settle_s: everything but decomposing new colliders.
        decomposition_s: decomposing colliders not in the cache.
        solve_s: the optimisation (all rounds and re-solves).
        rest_check_s: the rest-check simulations.
        plausibility_s: measuring plausibility before and after.
    """

    settle_s: float = 0.0
    decomposition_s: float = 0.0
    solve_s: float = 0.0
    rest_check_s: float = 0.0
    plausibility_s: float = 0.0

    def add(self, other: SettleTimings) -> None:
        for name in ("settle_s", "decomposition_s", "solve_s", "rest_check_s", "plausibility_s"):
            setattr(self, name, getattr(self, name) + getattr(other, name))

    def to_dict(self) -> dict[str, float]:
        return {"settle_s": self.settle_s, "decomposition_s": self.decomposition_s, "solve_s": self.solve_s,
                "rest_check_s": self.rest_check_s, "plausibility_s": self.plausibility_s}


@dataclass
class SettleResult:
    """A settled map and what settling did.

    Attributes:
        scene_map: the settled map (dropped objects removed; the input is untouched).
        records: one per object of the input map (and any re-ranking brought), by id.
        before: plausibility of the input map.
        after: plausibility of the settled map.
        rest: the final rest check (None with ``rest_check_s = 0``).
        rounds: settle rounds (1 without re-ranking).
        history: one record per round.
        timings: wall-clock seconds (kept out of :meth:`to_dict`).
        backend: the physics backend's name.
    """

    scene_map: SceneMap
    records: list[ObjectRecord]
    before: Plausibility
    after: Plausibility
    rest: RestCheck | None
    rounds: int = 1
    history: list[RoundRecord] = field(default_factory=list)
    timings: SettleTimings = field(default_factory=SettleTimings)
    backend: str = "pybullet"

    def record(self, object_id: int) -> ObjectRecord:
        for r in self.records:
            if r.object_id == object_id:
                return r
        raise KeyError(object_id)

    motion = record

    @property
    def motions(self) -> list[ObjectRecord]:
        """The records (each has ``translation_m``, ``rotation_deg``, ``static``)."""
        return self.records

    def ids(self, status: Status) -> list[int]:
        return [r.object_id for r in self.records if r.status == status]

    @property
    def dropped(self) -> list[int]:
        return self.ids(Status.DROPPED)

    @property
    def held(self) -> list[int]:
        return self.ids(Status.HELD)

    @property
    def at_rest(self) -> bool:
        return self.rest is None or self.rest.at_rest

    @property
    def _kept_moving(self) -> list[ObjectRecord]:
        return [r for r in self.records if r.status != Status.DROPPED and not r.static]

    @property
    def mean_displacement_m(self) -> float:
        moving = [r.translation_m for r in self._kept_moving]
        return float(np.mean(moving)) if moving else 0.0

    @property
    def max_translation_m(self) -> float:
        return max((r.translation_m for r in self._kept_moving), default=0.0)

    @property
    def max_rotation_deg(self) -> float:
        return max((r.rotation_deg for r in self._kept_moving), default=0.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary, identical across identical runs (no wall-clock times)."""
        return {
            "backend": self.backend,
            "n_objects": len(self.records),
            "n_kept": len(self.scene_map.objects),
            "n_dropped": len(self.dropped),
            "n_held": len(self.held),
            "rounds": self.rounds,
            "at_rest": self.at_rest,
            "mean_displacement_m": self.mean_displacement_m,
            "max_translation_m": self.max_translation_m,
            "max_rotation_deg": self.max_rotation_deg,
            "dropped": {str(r.object_id): r.reason for r in self.records if r.status == Status.DROPPED},
            "held": {str(r.object_id): r.reason for r in self.records if r.status == Status.HELD},
            "rest": None if self.rest is None else self.rest.to_dict(),
            "history": [h.to_dict() for h in self.history],
            "objects": [r.to_dict() for r in self.records],
        }

    def report(self) -> dict[str, Any]:
        """``{"before", "after", "settle"}``: the map's ``metadata["physics"]``, read by
        ``assetmap eval`` (the per-object records are in ``to_dict()``)."""
        summary = self.to_dict()
        summary.pop("objects")
        return {"before": self.before.to_dict(), "after": self.after.to_dict(), "settle": summary}


# -- inputs --------------------------------------------------------------------------


def _check_points(points: np.ndarray | None, what: str) -> np.ndarray | None:
    if points is None:
        return None
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{what}: expected (N, 3) points, got {points.shape}")
    return points[np.all(np.isfinite(points), axis=1)]


def _object_points(object_points: Mapping[int, np.ndarray] | None, points_world: np.ndarray | None,
                   ids: Sequence[int]) -> dict[int, np.ndarray | None]:
    out: dict[int, np.ndarray | None] = {}
    for k in ids:
        pts = None
        if object_points is not None:
            try:
                pts = object_points[k]
            except KeyError:
                pts = None
        out[k] = _check_points(pts, f"settle: object_points[{k}]") if pts is not None else points_world
    return out


def _subsample(points: np.ndarray, n: int) -> np.ndarray:
    if len(points) <= n:
        return points
    return points[np.linspace(0, len(points) - 1, n).astype(np.int64)]


def _normals(points: np.ndarray) -> np.ndarray:
    """(N, 3) unit normals of a point cloud by PCA of each point's neighbours."""
    from scipy.spatial import cKDTree

    k = min(_NORMAL_NEIGHBOURS, len(points))
    if k < 3:
        return np.zeros_like(points)
    _, idx = cKDTree(points).query(points, k=k)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", nb, nb))
    return vecs[:, :, 0]  # the direction of least spread


def _footprint(box: OrientedBox) -> Any:
    from shapely.geometry import Polygon

    c = box.corners()[:4, :2]
    return Polygon(c)


def _outside_fraction(box: OrientedBox, room: Any) -> float:
    fp = _footprint(box)
    if fp.area <= 0:
        return 0.0
    return float(1.0 - fp.intersection(room).area / fp.area)


def _check_free_space(free_space: FreeSpace, points: np.ndarray, what: str) -> np.ndarray:
    out = np.asarray(free_space(points))
    if out.shape != (len(points),):
        raise ValueError(f"{what}: free_space must return ({len(points)},) bools, got shape {out.shape}")
    return out.astype(bool)


# -- one round -------------------------------------------------------------------------


@dataclass
class _Round:
    """What one settle round decided."""

    poses: dict[int, np.ndarray]
    support: dict[int, str]
    unresolved: dict[int, str]
    duplicates: dict[int, str]
    held: dict[int, str]
    rest: RestCheck | None
    bodies: dict[int, RigidBody]
    fit_before: dict[int, float | None]
    fit_after: dict[int, float | None]
    walls_ignored: dict[int, list[int]]
    before: Plausibility | None
    after: Plausibility
    timings: SettleTimings


class _Settler:
    """Shared inputs of the rounds of one settle call."""

    def __init__(self, mesh_for: MeshFor, config: SettleConfig, structure: Sequence[Structure],
                 points_world: np.ndarray | None, object_points: Mapping[int, np.ndarray] | None,
                 free_space: FreeSpace | None, room: Any, colliders: ColliderCache, physics: Physics):
        self.mesh_for = memoized(mesh_for)
        self.cfg = config
        self.structure = list(structure)
        self.points_world = _check_points(points_world, "settle: points_world")
        self.object_points = object_points
        self.free_space = free_space
        self.room = room
        self.colliders = colliders
        self.physics = physics
        self._samples: dict[str, np.ndarray] = {}
        self._fit_scenes: dict[tuple[str, tuple[float, ...]], Any] = {}

    def settings(self) -> SolverSettings:
        c = self.cfg
        return SolverSettings(max_translation_m=c.max_translation_m, max_rotation_rad=math.radians(c.max_rotation_deg),
                              tolerance_m=c.penetration_tolerance_m, conflict_depth_m=c.max_penetration_m,
                              max_sweeps=c.max_sweeps, support_overlap=c.support_overlap, floor_z=c.floor_z,
                              yield_ratio=c.yield_ratio)

    def surface_samples(self, obj: MapObject) -> np.ndarray:
        if obj.asset_id not in self._samples:
            mesh = object_mesh(self.mesh_for, obj)
            pts, _ = trimesh.sample.sample_surface(mesh, self.cfg.surface_samples, seed=0)
            self._samples[obj.asset_id] = np.asarray(pts, dtype=np.float64)
        return self._samples[obj.asset_id] * obj.scale

    def points_fit(self, obj: MapObject, T: np.ndarray, points: np.ndarray | None) -> float | None:
        """Fraction of ``points`` (world) within ``points_fit_m`` of the object's surface at T
        (exact point-to-triangle distances: surface samples would leave a large sofa's
        points centimetres from the nearest sample)."""
        if points is None or not len(points):
            return None
        import open3d as o3d

        key = (obj.asset_id, tuple(np.round(obj.scale, 6)))
        if key not in self._fit_scenes:
            mesh = object_mesh(self.mesh_for, obj)
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(np.asarray(mesh.vertices * obj.scale, np.float32),
                                np.asarray(mesh.faces, np.uint32))
            self._fit_scenes[key] = scene
        local = ((points - T[:3, 3]) @ T[:3, :3]).astype(np.float32)
        d = self._fit_scenes[key].compute_distance(o3d.core.Tensor(local)).numpy()
        return float(np.mean(d <= self.cfg.points_fit_m))

    def box(self, obj: MapObject, T: np.ndarray) -> OrientedBox:
        return object_box(object_mesh(self.mesh_for, obj), T, obj.scale)

    # -- decisions ---------------------------------------------------------------------

    @staticmethod
    def evidence(obj: MapObject, points: np.ndarray | None, fit: float | None,
                 body: RigidBody) -> tuple[float, float, float, int]:
        """Sort key: more evidence first kept (confidence x the observed ``points`` its
        surface explains at its pose, ``fit`` being their fraction; then confidence, then
        mass); ties to the lower id.

        Explained points, not observed ones: two objects fitted to one slot share its
        points, and the one whose surface lies on them is the better explanation.
        """
        if points is not None and fit is not None:
            n = len(points) * fit
        else:
            n = int(obj.provenance.get("n_points", 0) or 0)
        return (float(obj.confidence) * n, float(obj.confidence), float(body.mass_kg), -obj.object_id)

    def duplicates(self, objects: list[MapObject], rank: dict[int, tuple]) -> dict[int, str]:
        out: dict[int, str] = {}
        for i, a in enumerate(objects):
            for b in objects[i + 1:]:
                if a.category != b.category or a.object_id in out or b.object_id in out:
                    continue
                smaller = min(a.box.volume, b.box.volume)
                if smaller <= 0:
                    continue
                share = intersection_volume(a.box, b.box) / smaller
                if share < self.cfg.duplicate_overlap:
                    continue
                keep, lose = (a, b) if rank[a.object_id] >= rank[b.object_id] else (b, a)
                out[lose.object_id] = (f"duplicate of object {keep.object_id} ({keep.asset_id}): their boxes "
                                       f"share {share:.0%} of the smaller")
        return out

    def refusal(self, obj: MapObject, T0: np.ndarray, T: np.ndarray, points: np.ndarray | None,
                fit0: float | None) -> str:
        """Why a settled pose is refused ("" when accepted); ``fit0`` is ``points_fit`` at T0."""
        cfg = self.cfg
        fit1 = self.points_fit(obj, T, points)
        if fit0 is not None and fit1 is not None and fit1 < cfg.points_kept * fit0:
            return (f"the move leaves its observed points ({fit1:.0%} within {cfg.points_fit_m * 100:.0f} cm "
                    f"of its surface, {fit0:.0%} before)")
        if self.free_space is not None:
            s = self.surface_samples(obj)
            what = f"settle: free_space for object {obj.object_id}"
            f0 = float(np.mean(_check_free_space(self.free_space, transform_points(T0, s), what)))
            f1 = float(np.mean(_check_free_space(self.free_space, transform_points(T, s), what)))
            if f1 - f0 > cfg.free_space_tolerance:
                return f"the move puts {f1:.0%} of its surface in observed free space ({f0:.0%} before)"
        if self.room is not None:
            box0, box1 = self.box(obj, T0), self.box(obj, T)
            o0, o1 = _outside_fraction(box0, self.room), _outside_fraction(box1, self.room)
            if o1 - o0 > cfg.room_tolerance:
                return f"the move puts {o1:.0%} of its footprint outside the observed room ({o0:.0%} before)"
        return ""

    def contradicted_walls(self, points: np.ndarray | None) -> list[int]:
        """Structure indices of the walls that many of an object's observed points lie behind."""
        if points is None or not len(points):
            return []
        out = []
        for idx, s in enumerate(self.structure):
            if not isinstance(s, Wall):
                continue
            box, n_in = s.box, s.inward
            along = np.abs(box.R_world_box.T @ n_in)
            face = float(n_in @ box.center + along @ (box.size / 2))
            local = (points - box.center) @ box.R_world_box
            lateral = along < 0.5
            within = np.all(np.abs(local[:, lateral]) <= box.size[lateral] / 2, axis=1)
            behind = within & (points @ n_in < face - self.cfg.points_fit_m)
            if np.count_nonzero(behind) > self.cfg.wall_points_behind * len(points):
                out.append(idx)
        return out

    def rest_check(self, bodies: Sequence[RigidBody]) -> RestCheck:
        cfg = self.cfg
        out = self.physics.simulate(bodies, (), cfg.rest_check_s)
        disp, rot = {}, {}
        for b in bodies:
            T1 = out.T_world_object[b.key]
            disp[b.key] = float(np.linalg.norm(T1[:3, 3] - b.T_world_object[:3, 3]))
            rot[b.key] = rotation_angle_deg(b.T_world_object[:3, :3], T1[:3, :3])
        return RestCheck(out.simulated_time_s, disp, rot, dict(out.max_speed_mps), cfg.rest_tolerance_m,
                         cfg.rest_tolerance_deg, cfg.explosion_speed_mps, out.wall_time_s)

    def blame(self, outcome: SolveOutcome, queries: ContactQueries, bodies: Mapping[int, RigidBody],
              objects: Mapping[int, MapObject], rank: Mapping[int, tuple]) -> dict[int, str]:
        """The objects a solve could not settle within the caps, with the reason: those
        whose support is out of reach, and of each pair still penetrating the one with
        less evidence (a wall always wins), deepest pairs first."""
        cfg = self.cfg
        out = dict(outcome.failures)
        needs = f"not freed within {cfg.max_translation_m:.2f} m / {cfg.max_rotation_deg:g} deg"
        for c in sorted(outcome.conflicts, key=lambda c: (-c.depth_m, c.a, str(c.b))):
            if c.a in out or (isinstance(c.b, int) and c.b in out):
                continue
            depth = _initial_depth(queries, bodies, outcome.T_world_object, c.a, c.b)
            if isinstance(c.b, int):
                lose, keep = (c.a, c.b) if rank[c.a] < rank[c.b] else (c.b, c.a)
                out[lose] = f"{depth * 100:.0f} cm into object {keep} ({objects[keep].category}): {needs}"
            else:
                out[c.a] = f"{depth * 100:.0f} cm into a wall: {needs}"
        return out

    def refusals(self, ids: Sequence[int], bodies: Mapping[int, RigidBody], objects: Mapping[int, MapObject],
                 outcome: SolveOutcome, points: Mapping[int, np.ndarray | None],
                 fit_before: Mapping[int, float | None]) -> dict[int, str]:
        """The objects whose settled poses are refused, with the reason. Only the
        horizontal part of a motion is judged: resting on the support is physics, not a
        choice."""
        out = {}
        for k in ids:
            T0, T = bodies[k].T_world_object, outcome.T_world_object[k].copy()
            T[2, 3] = T0[2, 3]
            step = float(np.linalg.norm(T[:3, 3] - T0[:3, 3]))
            turn = rotation_angle_deg(T0[:3, :3], T[:3, :3])
            if step < _MOVED_M and turn < _MOVED_DEG:
                continue
            why = self.refusal(objects[k], T0, T, points[k], fit_before[k])
            if why:
                out[k] = f"settled pose refused (a move of {step * 100:.1f} cm, {turn:.1f} deg): {why}"
        return out

    # -- the round -----------------------------------------------------------------------

    def run(self, scene_map: SceneMap, measure_before: bool) -> _Round:
        """One round on ``scene_map``; with ``measure_before`` also the plausibility of
        the map as given. The plausibility after is of the map this round would leave
        (duplicates gone, unresolved objects gone or, with ``drop_unresolved=False``,
        at their pre-settling poses)."""
        cfg = self.cfg
        timings = SettleTimings()
        t_start = time.perf_counter()
        bodies_list, timings.decomposition_s = build_bodies(scene_map, self.mesh_for, cfg, self.colliders)
        bodies = {b.key: b for b in bodies_list}
        objects = {o.object_id: o for o in scene_map.objects}
        ids = [o.object_id for o in scene_map.objects]
        observed = _object_points(self.object_points, self.points_world, ids)
        points = {k: (_subsample(v, cfg.max_points) if v is not None and len(v) else None)
                  for k, v in observed.items()}
        fit_before = {k: self.points_fit(objects[k], bodies[k].T_world_object, points[k]) for k in ids}
        rank = {k: self.evidence(objects[k], observed[k], fit_before[k], bodies[k]) for k in ids}

        duplicates = self.duplicates(scene_map.objects, rank)
        held = {k: "static category" for k in ids if bodies[k].static}
        fixed = set(held)  # held entirely; the others in ``held`` still rest on their support
        unresolved: dict[int, str] = {}
        metrics = {}
        for k in ids:
            b = bodies[k]
            sub = points[k]
            metrics[k] = motion_metric(b.mass_kg, b.hull_vertices * b.scale, b.T_world_object, cfg.yaw_stiffness,
                                       sub, _normals(sub) if sub is not None else None, cfg.points_weight,
                                       len(observed[k]) if observed[k] is not None else None)

        walls_ignored = {k: self.contradicted_walls(points[k]) for k in ids}
        for k in ids:
            if walls_ignored[k]:
                log.info("settling: object %d's observed points lie behind walls %s: those walls do not push it",
                         k, walls_ignored[k])
        settings = self.settings()
        rest: RestCheck | None = None
        rest_rounds = 2
        poses = {k: bodies[k].T_world_object.copy() for k in ids}
        support: dict[int, str] = {}
        t_solve = 0.0
        before: Plausibility | None = None
        with self.physics.queries(bodies_list, self.structure) as queries:
            if measure_before:
                t0 = time.perf_counter()
                before = measure_plausibility(queries, bodies_list, self.structure, floor_z=cfg.floor_z)
                timings.plausibility_s += time.perf_counter() - t0
            for _ in range(2 * len(ids) + rest_rounds + 2):
                active = [k for k in ids if k not in duplicates and k not in unresolved]
                t0 = time.perf_counter()
                outcome = solve([SolverBody(k, bodies[k].T_world_object, bodies[k].hull_vertices * bodies[k].scale,
                                            metrics[k], fixed=k in fixed, hold_xy=k in held,
                                            static=bodies[k].static,
                                            ignored_structure=frozenset(walls_ignored[k]), evidence=rank[k][0])
                                 for k in active],
                                queries, self.structure, settings)
                t_solve += time.perf_counter() - t0
                new = self.blame(outcome, queries, bodies, objects, rank)
                if new:
                    unresolved.update(new)
                    continue
                refused = self.refusals([k for k in active if k not in held], bodies, objects, outcome, points,
                                        fit_before)
                if refused:
                    held.update(refused)
                    continue
                poses = {k: outcome.T_world_object[k].copy() for k in active}
                support = {k: ("floor" if s == FLOOR else f"object {s}") for k, s in outcome.support.items()}
                if cfg.rest_check_s <= 0 or not active:
                    break
                settled = [replace(bodies[k], T_world_object=poses[k]) for k in active]
                rest = self.rest_check(settled)
                timings.rest_check_s += rest.wall_time_s
                bad = {k: f"exploded in the rest check ({rest.max_speed_mps[k]:.1f} m/s)" for k in rest.exploded}
                for k in rest.moved:
                    bad.setdefault(k, f"not at rest: moved {rest.displacement_m[k] * 100:.1f} cm, turned "
                                      f"{rest.rotation_deg[k]:.1f} deg in the rest check")
                bad = {k: v for k, v in bad.items() if not bodies[k].static}
                if not bad:
                    break
                fresh = {k: v for k, v in bad.items() if k not in held}
                if fresh and rest_rounds > 0:
                    rest_rounds -= 1
                    held.update(fresh)  # their pre-settling poses are kept; the others settle around them
                    fixed.update(fresh)
                else:
                    unresolved.update(bad)
                log.warning("settling: rest check failed for objects %s", sorted(bad))
            else:
                log.warning("settling: gave up re-solving after %d attempts", 2 * len(ids) + rest_rounds + 2)
            for k in list(unresolved) + list(duplicates):
                poses[k] = bodies[k].T_world_object.copy()
            kept = [k for k in ids if k not in duplicates and (k not in unresolved or not cfg.drop_unresolved)]
            t0 = time.perf_counter()
            after = measure_plausibility(queries, [replace(bodies[k], T_world_object=poses[k]) for k in kept],
                                         self.structure, floor_z=cfg.floor_z)
            timings.plausibility_s += time.perf_counter() - t0
        timings.solve_s = t_solve
        fit_after = {k: self.points_fit(objects[k], poses[k], points[k]) for k in ids}
        timings.settle_s = time.perf_counter() - t_start - timings.decomposition_s
        return _Round(poses=poses, support=support, unresolved=unresolved, duplicates=duplicates,
                      held={k: v for k, v in held.items() if k not in unresolved and k not in duplicates},
                      rest=rest, bodies=bodies, fit_before=fit_before, fit_after=fit_after, walls_ignored=walls_ignored,
                      before=before, after=after, timings=timings)


def _initial_depth(queries: ContactQueries, bodies: Mapping[int, RigidBody], poses: Mapping[int, np.ndarray],
                   a: int, b: BodyKey) -> float:
    """Penetration depth of a pair at the pre-settling poses, metres (the scene is left
    at ``poses``)."""
    pair = [a, b] if isinstance(b, int) else [a]
    for k in pair:
        queries.set_pose(k, bodies[k].T_world_object)
    depth = max(0.0, -min((c.distance_m for c in queries.closest(a, b, 0.0)), default=0.0))
    for k in pair:
        queries.set_pose(k, poses[k])
    return depth


def _apply(scene_map: SceneMap, r: _Round, settler: _Settler, keep_unresolved: bool) -> SceneMap:
    """The map of a round: settled poses, boxes and ``provenance["physics"]``; duplicates
    dropped, unresolved objects dropped unless ``keep_unresolved`` (then at their
    pre-settling poses)."""
    objects = []
    for obj in scene_map.objects:
        k = obj.object_id
        if k in r.duplicates or (k in r.unresolved and not keep_unresolved):
            continue
        b = r.bodies[k]
        T = r.poses[k]
        status, reason = _status(k, r, keep_unresolved)
        provenance = copy.deepcopy(obj.provenance)
        provenance["physics"] = {
            "backend": settler.physics.name, "mass_kg": b.mass_kg, "static": b.static,
            "collider": b.parts.method, "collider_parts": b.parts.n_parts,
            "status": status.value, "reason": reason, "support": r.support.get(k, ""),
            "translation_m": float(np.linalg.norm(T[:3, 3] - obj.T_world_object[:3, 3])),
            "rotation_deg": rotation_angle_deg(obj.T_world_object[:3, :3], T[:3, :3]),
        }
        objects.append(replace(obj, T_world_object=T.copy(), box=_moved_box(obj.box, obj.T_world_object, T),
                               provenance=provenance))
    return SceneMap(objects=objects, metadata=copy.deepcopy(scene_map.metadata),
                    T_world_source=scene_map.T_world_source.copy())


def _moved_box(box: OrientedBox, T0: np.ndarray, T1: np.ndarray) -> OrientedBox:
    """The object's box carried by its motion from pose T0 to T1 (the same box when it
    did not move), so the map's boxes change only by what settling did."""
    if np.array_equal(T0, T1):
        return box
    G = T1 @ np.linalg.inv(T0)
    return OrientedBox(G[:3, :3] @ box.center + G[:3, 3], box.size, G[:3, :3] @ box.R_world_box)


def _status(k: int, r: _Round, keep_unresolved: bool) -> tuple[Status, str]:
    if k in r.duplicates:
        return Status.DROPPED, r.duplicates[k]
    if k in r.unresolved:
        return (Status.HELD, r.unresolved[k]) if keep_unresolved else (Status.DROPPED, r.unresolved[k])
    if k in r.held:
        return Status.HELD, r.held[k]
    return Status.SETTLED, ""


# -- entry points ----------------------------------------------------------------------


def settle(
    scene_map: SceneMap,
    mesh_for: MeshFor,
    config: SettleConfig | None = None,
    structure: Sequence[Structure] | None = None,
    *,
    points_world: np.ndarray | None = None,
    object_points: Mapping[int, np.ndarray] | None = None,
    free_space: FreeSpace | None = None,
    room: Any = None,
    colliders: ColliderCache | None = None,
    physics: Physics | None = None,
) -> SettleResult:
    """Settle a map in one round (no re-ranking): see the module docstring.

    Args:
        scene_map: the reconciled map (not modified).
        mesh_for: asset id -> mesh (asset frame); e.g. ``AssetLibrary.mesh``.
        config: settling parameters (defaults: :class:`SettleConfig`).
        structure: static walls (:func:`~assetmap.physics.walls.walls_to_structure`),
            pillars or meshes in the world frame.
        points_world: (N, 3) observed points, world frame, metres; ``object_points``
            take precedence for the objects they name.
        object_points: object id -> (M, 3) points observed for that object (its slot).
        free_space: (N, 3) world points -> (N,) bool, True where observed empty.
        room: shapely Polygon of the observed floor (world x, y): no object moves out.
        colliders: a collider cache to share between calls (default: one built from
            ``config.cache_dir`` and ``config.decomposition``).
        physics: backend (default: the one ``config.backend`` names).

    Returns:
        The settled map (objects that cannot be settled within the caps dropped, or held
        with ``drop_unresolved=False``) and what happened to every object.
    """
    return settle_with_reranking(scene_map, mesh_for, None, config, structure, points_world=points_world,
                                 object_points=object_points, free_space=free_space, room=room, max_rounds=1,
                                 colliders=colliders, physics=physics)


def settle_with_reranking(
    scene_map: SceneMap,
    mesh_for: MeshFor,
    rerank: Rerank | None,
    config: SettleConfig | None = None,
    structure: Sequence[Structure] | None = None,
    *,
    points_world: np.ndarray | None = None,
    object_points: Mapping[int, np.ndarray] | None = None,
    free_space: FreeSpace | None = None,
    room: Any = None,
    max_rounds: int = 3,
    colliders: ColliderCache | None = None,
    physics: Physics | None = None,
) -> SettleResult:
    """Settle; hand the objects that cannot be settled within the caps to ``rerank``
    (another candidate for each); settle what it returns; drop what is left.

    Each round settles the map ``rerank`` returned from its own (pre-settling) poses.
    It stops when nothing is unresolved, ``rerank`` is None or returns None, or after
    ``max_rounds`` rounds; objects still unresolved are then dropped (or held at their
    pre-settling poses with ``drop_unresolved=False``). ``object_points`` is read again
    every round, so a mapping that follows the reconciliation's current map works.
    Arguments as :func:`settle`.
    """
    if max_rounds < 1:
        raise ValueError(f"settle_with_reranking: max_rounds must be >= 1, got {max_rounds}")
    config = config or SettleConfig()
    colliders = colliders or ColliderCache(config.cache_dir, config.decomposition)
    physics = physics or make_physics(config)
    structure = list(structure or ())
    settler = _Settler(mesh_for, config, structure, points_world, object_points, free_space, room, colliders,
                       physics)
    timings = SettleTimings()
    before: Plausibility | None = None
    history: list[RoundRecord] = []
    reranked_from: dict[int, list[str]] = {}
    rerank_reasons: dict[int, list[str]] = {}
    current = scene_map
    for round_ in range(1, max_rounds + 1):
        r = settler.run(current, measure_before=round_ == 1)
        before = before or r.before
        timings.add(r.timings)
        last = round_ == max_rounds or not r.unresolved or rerank is None
        nxt = None
        if not last:
            ids = sorted(r.unresolved)
            log.info("settling round %d: %d objects cannot be settled within the caps: %s", round_, len(ids),
                     "; ".join(f"{k}: {r.unresolved[k]}" for k in ids))
            nxt = rerank(_apply(current, r, settler, keep_unresolved=True), ids)
        if nxt is None:
            history.append(RoundRecord(round_, dict(r.unresolved), []))
            break
        old = {o.object_id: o.asset_id for o in current.objects}
        changed = [o.object_id for o in nxt.objects if o.object_id in old and old[o.object_id] != o.asset_id]
        for k in changed:
            reranked_from.setdefault(k, []).append(old[k])
            rerank_reasons.setdefault(k, []).append(r.unresolved.get(k, "re-ranked with another object"))
        history.append(RoundRecord(round_, dict(r.unresolved), sorted(changed)))
        current = nxt

    settled = _apply(current, r, settler, keep_unresolved=not config.drop_unresolved)
    after = r.after
    assert before is not None  # measured in round 1

    records = []
    ids_first = {o.object_id for o in scene_map.objects}
    for obj in current.objects:
        k = obj.object_id
        status, reason = _status(k, r, keep_unresolved=not config.drop_unresolved)
        T = r.poses[k]
        records.append(ObjectRecord(
            object_id=k, asset_id=obj.asset_id, category=obj.category, status=status, reason=reason,
            support=r.support.get(k, "") if status != Status.DROPPED else "", static=r.bodies[k].static,
            translation_m=float(np.linalg.norm(T[:3, 3] - obj.T_world_object[:3, 3])),
            rotation_deg=rotation_angle_deg(obj.T_world_object[:3, :3], T[:3, :3]),
            reranked_from=reranked_from.get(k, []), rerank_reasons=rerank_reasons.get(k, []),
            walls_ignored=r.walls_ignored.get(k, []),
            points_fit_before=r.fit_before[k], points_fit_after=r.fit_after[k] if status != Status.DROPPED else None,
            before=before.per_object.get(k) if k in ids_first else None,
            after=after.per_object.get(k) if status != Status.DROPPED else None))
    present = {o.object_id for o in current.objects}
    for obj in scene_map.objects:  # gone during re-ranking (the reconciliation removed them)
        if obj.object_id not in present:
            records.append(ObjectRecord(obj.object_id, obj.asset_id, obj.category, Status.DROPPED,
                                        "removed by re-ranking", before=before.per_object.get(obj.object_id)))
    records.sort(key=lambda rec: rec.object_id)

    result = SettleResult(scene_map=settled, records=records, before=before, after=after, rest=r.rest,
                          rounds=len(history), history=history, timings=timings, backend=physics.name)
    settled.metadata["settle"] = {k: v for k, v in result.to_dict().items() if k != "objects"}
    log.info("settled %d objects in %.3f s (%d rounds): %d dropped, %d held; largest motion %.3f m, %.1f deg; "
             "pairs > %.0f mm %d -> %d, floating %d -> %d", len(records), timings.settle_s, len(history),
             len(result.dropped), len(result.held), result.max_translation_m, result.max_rotation_deg,
             before.penetration_tolerance_m * 1e3, before.n_interpenetrating_pairs, after.n_interpenetrating_pairs,
             before.n_floating, after.n_floating)
    return result


def rest_check(
    scene_map: SceneMap,
    mesh_for: MeshFor,
    config: SettleConfig | None = None,
    *,
    duration_s: float = 2.0,
    colliders: ColliderCache | None = None,
    physics: Physics | None = None,
) -> RestCheck:
    """Simulate a map under gravity for ``duration_s`` from its poses and measure how
    far each object moves (e.g. a map read back from map.usda: it should stay put)."""
    config = config or SettleConfig()
    colliders = colliders or ColliderCache(config.cache_dir, config.decomposition)
    physics = physics or make_physics(config)
    bodies, _ = build_bodies(scene_map, memoized(mesh_for), config, colliders)
    settler = _Settler(mesh_for, replace(config, rest_check_s=duration_s), (), None, None, None, None, colliders,
                       physics)
    return settler.rest_check(bodies)
