"""Settling a map with physics, and handing objects that moved into free space back.

``settle`` turns every map object into a rigid body (convex collider of its asset,
scaled, mass = collider volume x category density), lets the backend de-penetrate and
drop them, and returns the map with the new poses and boxes plus, per object, how far
it moved. With the observed points it also says which objects moved into *free
space*: the paper's footnote re-ranks those clusters, so that another candidate that
fits the points may represent the cluster, then settles again
(:func:`settle_with_reranking`).
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import trimesh

from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.se3 import rotation_angle_deg, transform_points, yaw_of
from assetmap.physics.collision import ColliderCache
from assetmap.physics.config import SettleConfig
from assetmap.physics.protocol import Physics, RigidBody, Structure
from assetmap.types import MapObject, SceneMap

log = logging.getLogger(__name__)

__all__ = [
    "MeshFor",
    "ObjectMotion",
    "SettleResult",
    "build_bodies",
    "make_physics",
    "memoized",
    "object_box",
    "settle",
    "settle_with_reranking",
]

#: Asset id -> its mesh (z up, metres, origin at the footprint centre on the floor).
MeshFor = Callable[[str], trimesh.Trimesh]

_UPRIGHT_TOL = 1e-6


@dataclass
class ObjectMotion:
    """How one object moved while settling.

    Attributes:
        object_id: the map object.
        translation_m: distance its origin moved, metres.
        rotation_deg: geodesic angle it turned, degrees.
        static: it was held fixed (a door, a static category).
        points_before: observed points inside its padded box before settling (None: no points given).
        points_after: the same after settling.
        moved_to_free_space: it lost most of its observed points (see ``SettleConfig.free_space_threshold``).
    """

    object_id: int
    translation_m: float
    rotation_deg: float
    static: bool = False
    points_before: int | None = None
    points_after: int | None = None
    moved_to_free_space: bool = False


@dataclass
class SettleResult:
    """A settled map and what settling did.

    Attributes:
        scene_map: the map with settled poses and recomputed boxes (the input is untouched).
        motions: one entry per object, in map order.
        moved_to_free_space: ids of the objects that moved into free space.
        at_rest: every dynamic object rested within the time limit.
        simulated_time_s: simulated seconds.
        settle_s: wall-clock seconds of the simulation (colliders excluded).
        decomposition_s: wall-clock seconds spent decomposing colliders (0 when all cached).
        max_speed_mps: highest speed seen (a large value means the scene exploded).
        rounds: settle / re-rank rounds taken (1 without re-ranking).
    """

    scene_map: SceneMap
    motions: list[ObjectMotion]
    moved_to_free_space: list[int]
    at_rest: bool
    simulated_time_s: float
    settle_s: float
    decomposition_s: float
    max_speed_mps: float
    rounds: int = 1
    history: list[dict[str, Any]] = field(default_factory=list)

    @property
    def mean_displacement_m(self) -> float:
        moving = [m.translation_m for m in self.motions if not m.static]
        return float(np.mean(moving)) if moving else 0.0

    def motion(self, object_id: int) -> ObjectMotion:
        for m in self.motions:
            if m.object_id == object_id:
                return m
        raise KeyError(object_id)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (the map itself is saved separately)."""
        moving = [m for m in self.motions if not m.static]
        return {
            "n_objects": len(self.motions),
            "at_rest": self.at_rest,
            "rounds": self.rounds,
            "simulated_time_s": self.simulated_time_s,
            "settle_s": self.settle_s,
            "decomposition_s": self.decomposition_s,
            "max_speed_mps": self.max_speed_mps,
            "mean_displacement_m": self.mean_displacement_m,
            "max_displacement_m": max((m.translation_m for m in moving), default=0.0),
            "max_rotation_deg": max((m.rotation_deg for m in moving), default=0.0),
            "moved_to_free_space": list(self.moved_to_free_space),
            "motions": [m.__dict__.copy() for m in self.motions],
            "history": self.history,
        }


def make_physics(config: SettleConfig) -> Physics:
    """The backend named by ``config.backend``."""
    if config.backend == "pybullet":
        from assetmap.physics.pybullet_backend import PyBulletPhysics

        return PyBulletPhysics(config)
    raise ValueError(f"unknown physics backend {config.backend!r} (known: 'pybullet')")


def _is_upright(T: np.ndarray) -> bool:
    return abs(T[2, 2] - 1.0) < _UPRIGHT_TOL


def _mesh(mesh_for: MeshFor, obj: MapObject) -> trimesh.Trimesh:
    try:
        mesh = mesh_for(obj.asset_id)
    except KeyError:
        raise ValueError(f"object {obj.object_id}: asset {obj.asset_id!r} is not in the library") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"object {obj.object_id}: mesh of asset {obj.asset_id!r} is a "
                         f"{type(mesh).__name__}, expected trimesh.Trimesh")
    return mesh


def memoized(mesh_for: MeshFor) -> MeshFor:
    """``mesh_for`` loading each asset once per call."""
    cache: dict[str, trimesh.Trimesh] = {}

    def get(asset_id: str) -> trimesh.Trimesh:
        if asset_id not in cache:
            cache[asset_id] = mesh_for(asset_id)
        return cache[asset_id]

    return get


def build_bodies(scene_map: SceneMap, mesh_for: MeshFor, config: SettleConfig,
                 colliders: ColliderCache) -> tuple[list[RigidBody], float]:
    """Rigid bodies of the map's objects and the seconds spent decomposing colliders."""
    bodies, decomposition_s = [], 0.0
    for obj in scene_map.objects:
        if np.any(obj.scale <= 0) or not np.all(np.isfinite(obj.scale)):
            raise ValueError(f"object {obj.object_id}: scale must be positive, got {obj.scale.tolist()}")
        parts = colliders.get(obj.asset_id, _mesh(mesh_for, obj))
        decomposition_s += parts.seconds if not parts.cached else 0.0
        mass = max(config.min_mass_kg, parts.volume_m3 * float(np.prod(obj.scale)) * config.density(obj.category))
        bodies.append(RigidBody(
            key=obj.object_id, parts=parts, T_world_object=obj.T_world_object.copy(), scale=obj.scale.copy(),
            mass_kg=mass, static=obj.category in config.static_categories,
            upright=config.upright and _is_upright(obj.T_world_object)))
    n_new = sum(1 for b in {b.parts.key: b for b in bodies}.values() if not b.parts.cached)
    if n_new:
        log.info("decomposed %d new asset colliders in %.2f s (cached in %s)", n_new, decomposition_s,
                 colliders.cache_dir)
    return bodies, decomposition_s


def object_box(mesh: trimesh.Trimesh, T_world_object: np.ndarray, scale: np.ndarray) -> OrientedBox:
    """Oriented box (of the object's heading) around the placed, scaled asset mesh."""
    verts_world = transform_points(T_world_object, np.asarray(mesh.vertices, dtype=np.float64) * scale)
    return OrientedBox.from_points(verts_world, yaw=yaw_of(T_world_object[:3, :3]))


def _grown(box: OrientedBox, margin_m: float) -> OrientedBox:
    return OrientedBox(box.center, box.size + 2 * margin_m, box.R_world_box)


def _count_inside(box: OrientedBox, points: np.ndarray | None) -> int | None:
    if points is None:
        return None
    return int(np.count_nonzero(box.contains(points))) if len(points) else 0


def _check_points(points: np.ndarray | None, what: str) -> np.ndarray | None:
    if points is None:
        return None
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{what}: expected (N, 3) points, got {points.shape}")
    return points[np.all(np.isfinite(points), axis=1)]


def settle(
    scene_map: SceneMap,
    mesh_for: MeshFor,
    config: SettleConfig | None = None,
    structure: Sequence[Structure] | None = None,
    *,
    points_world: np.ndarray | None = None,
    object_points: Mapping[int, np.ndarray] | None = None,
    colliders: ColliderCache | None = None,
    physics: Physics | None = None,
) -> SettleResult:
    """Forward-simulate the map's objects until they rest.

    Args:
        scene_map: the reconciled map (not modified).
        mesh_for: asset id -> mesh (asset frame); e.g. ``AssetLibrary.mesh``.
        config: settling parameters (defaults: :class:`SettleConfig`).
        structure: static walls / pillars in the world frame (boxes or meshes).
        points_world: (N, 3) observed points, world frame, metres; with
            ``object_points`` the per-object points take precedence.
        object_points: object id -> (M, 3) points observed for that object (its slot).
        colliders: a collider cache to share between calls (default: one built from
            ``config.cache_dir`` and ``config.decomposition``).
        physics: backend (default: the one ``config.backend`` names).

    Returns:
        The settled map (poses, boxes and ``provenance["physics"]`` updated), per-object
        motions and the ids of the objects that moved into free space.
    """
    config = config or SettleConfig()
    colliders = colliders or ColliderCache(config.cache_dir, config.decomposition)
    physics = physics or make_physics(config)
    mesh_for = memoized(mesh_for)
    points_world = _check_points(points_world, "settle: points_world")
    per_object = {int(k): _check_points(v, f"settle: object_points[{k}]") for k, v in (object_points or {}).items()}

    t0 = time.perf_counter()
    bodies, decomposition_s = build_bodies(scene_map, mesh_for, config, colliders)
    t_bodies = time.perf_counter() - t0
    outcome = physics.simulate(bodies, list(structure or ()))

    objects, motions, free = [], [], []
    for obj, body in zip(scene_map.objects, bodies, strict=True):
        T_new = outcome.T_world_object[obj.object_id]
        mesh = _mesh(mesh_for, obj)
        box = object_box(mesh, T_new, obj.scale)
        pts = per_object.get(obj.object_id, points_world)
        before = _count_inside(_grown(obj.box, config.free_space_margin_m), pts)
        after = _count_inside(_grown(box, config.free_space_margin_m), pts)
        moved_free = bool(before and after is not None and after < config.free_space_threshold * before)
        motion = ObjectMotion(
            object_id=obj.object_id,
            translation_m=float(np.linalg.norm(T_new[:3, 3] - obj.T_world_object[:3, 3])),
            rotation_deg=rotation_angle_deg(obj.T_world_object[:3, :3], T_new[:3, :3]),
            static=body.static, points_before=before, points_after=after, moved_to_free_space=moved_free)
        motions.append(motion)
        if moved_free:
            free.append(obj.object_id)
        provenance = copy.deepcopy(obj.provenance)
        provenance["physics"] = {
            "backend": physics.name, "mass_kg": body.mass_kg, "static": body.static,
            "collider": body.parts.method, "collider_parts": body.parts.n_parts,
            "translation_m": motion.translation_m, "rotation_deg": motion.rotation_deg,
            "moved_to_free_space": moved_free,
        }
        objects.append(replace(obj, T_world_object=T_new, box=box, provenance=provenance))

    metadata = copy.deepcopy(scene_map.metadata)
    metadata["settle"] = {"backend": physics.name, "at_rest": outcome.at_rest,
                          "simulated_time_s": outcome.simulated_time_s, "moved_to_free_space": free}
    settled = SceneMap(objects=objects, metadata=metadata, T_world_source=scene_map.T_world_source.copy())
    log.info("settled %d objects in %.3f s (%.2f s simulated, at rest: %s); %d moved into free space",
             len(objects), outcome.wall_time_s, outcome.simulated_time_s, outcome.at_rest, len(free))
    return SettleResult(
        scene_map=settled, motions=motions, moved_to_free_space=free, at_rest=outcome.at_rest,
        simulated_time_s=outcome.simulated_time_s, settle_s=outcome.wall_time_s + t_bodies - decomposition_s,
        decomposition_s=decomposition_s, max_speed_mps=outcome.max_speed_mps)


#: (settled map, ids that moved into free space) -> map to settle next, where the
#: reconciliation replaced those objects by the next-ranked candidates of their
#: clusters (keeping their object ids so their observed points still apply), or None
#: when it has no better candidate.
Rerank = Callable[[SceneMap, list[int]], SceneMap | None]


def settle_with_reranking(
    scene_map: SceneMap,
    mesh_for: MeshFor,
    rerank: Rerank,
    config: SettleConfig | None = None,
    structure: Sequence[Structure] | None = None,
    *,
    points_world: np.ndarray | None = None,
    object_points: Mapping[int, np.ndarray] | None = None,
    max_rounds: int = 3,
    colliders: ColliderCache | None = None,
) -> SettleResult:
    """Settle, hand objects that moved into free space to ``rerank``, settle again.

    Stops when nothing moved into free space, ``rerank`` returns None, or after
    ``max_rounds`` settles. The result is the last settle's, with ``rounds`` and a
    per-round ``history``.
    """
    if max_rounds < 1:
        raise ValueError(f"settle_with_reranking: max_rounds must be >= 1, got {max_rounds}")
    config = config or SettleConfig()
    colliders = colliders or ColliderCache(config.cache_dir, config.decomposition)
    history: list[dict[str, Any]] = []
    current = scene_map
    decomposition_s = 0.0
    for round_ in range(1, max_rounds + 1):
        result = settle(current, mesh_for, config, structure, points_world=points_world,
                        object_points=object_points, colliders=colliders)
        decomposition_s += result.decomposition_s
        history.append({"round": round_, "moved_to_free_space": list(result.moved_to_free_space),
                        "mean_displacement_m": result.mean_displacement_m, "settle_s": result.settle_s})
        if not result.moved_to_free_space or round_ == max_rounds:
            break
        nxt = rerank(result.scene_map, list(result.moved_to_free_space))
        if nxt is None:
            break
        current = nxt
    result.rounds = round_
    result.history = history
    result.decomposition_s = decomposition_s
    return result
