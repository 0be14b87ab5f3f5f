"""Map objects as rigid bodies: colliders, masses, boxes; and the backend by name."""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
import trimesh

from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.se3 import transform_points, yaw_of
from assetmap.physics.collision import ColliderCache
from assetmap.physics.config import SettleConfig
from assetmap.physics.protocol import Physics, RigidBody
from assetmap.types import MapObject, SceneMap

log = logging.getLogger(__name__)

__all__ = ["MeshFor", "build_bodies", "make_physics", "memoized", "object_box", "object_mesh"]

#: Asset id -> its mesh (z up, metres, origin at the footprint centre on the floor).
MeshFor = Callable[[str], trimesh.Trimesh]

_UPRIGHT_TOL = 1e-6


def make_physics(config: SettleConfig) -> Physics:
    """The backend named by ``config.backend``."""
    if config.backend == "pybullet":
        from assetmap.physics.pybullet_backend import PyBulletPhysics

        return PyBulletPhysics(config)
    raise ValueError(f"unknown physics backend {config.backend!r} (known: 'pybullet')")


def is_upright(T: np.ndarray) -> bool:
    """Whether a pose is yaw-only (its z axis is world z)."""
    return abs(T[2, 2] - 1.0) < _UPRIGHT_TOL


def object_mesh(mesh_for: MeshFor, obj: MapObject) -> trimesh.Trimesh:
    """The asset mesh of a map object, with a clear error when the library lacks it."""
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
    """Rigid bodies of the map's objects and the seconds spent decomposing colliders.

    Mass = collider volume x scale product x the category's density (at least
    ``min_mass_kg``); categories in ``static_categories`` are static.
    """
    bodies, decomposition_s = [], 0.0
    for obj in scene_map.objects:
        if np.any(obj.scale <= 0) or not np.all(np.isfinite(obj.scale)):
            raise ValueError(f"object {obj.object_id}: scale must be positive, got {obj.scale.tolist()}")
        parts = colliders.get(obj.asset_id, object_mesh(mesh_for, obj))
        decomposition_s += parts.seconds if not parts.cached else 0.0
        mass = max(config.min_mass_kg, parts.volume_m3 * float(np.prod(obj.scale)) * config.density(obj.category))
        bodies.append(RigidBody(
            key=obj.object_id, parts=parts, T_world_object=obj.T_world_object.copy(), scale=obj.scale.copy(),
            mass_kg=mass, static=obj.category in config.static_categories,
            upright=config.upright and is_upright(obj.T_world_object), hull_vertices=colliders.vertices(parts)))
    n_new = sum(1 for b in {b.parts.key: b for b in bodies}.values() if not b.parts.cached)
    if n_new:
        log.info("decomposed %d new asset colliders in %.2f s (cached in %s)", n_new, decomposition_s,
                 colliders.cache_dir)
    return bodies, decomposition_s


def object_box(mesh: trimesh.Trimesh, T_world_object: np.ndarray, scale: np.ndarray) -> OrientedBox:
    """Oriented box (of the object's heading) around the placed, scaled asset mesh."""
    verts_world = transform_points(T_world_object, np.asarray(mesh.vertices, dtype=np.float64) * scale)
    return OrientedBox.from_points(verts_world, yaw=yaw_of(T_world_object[:3, :3]))
