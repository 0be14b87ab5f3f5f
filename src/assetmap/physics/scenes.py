"""Small box-built furniture and scenes for tests and benchmarks of settling.

These stand in for the asset library where a test must not depend on it: a chair, a
table, a cabinet and a door made of boxes, following the asset conventions (z up,
metres, origin at the footprint centre on the floor, front facing +x).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

from assetmap.geometry.se3 import yaw_transform
from assetmap.types import MapObject, SceneMap

__all__ = ["BOX_ASSETS", "box_asset", "grid_scene", "make_object", "mesh_for_box_assets"]


def _box(extents: list[float], center: list[float]) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    return m


def _chair() -> trimesh.Trimesh:
    parts = [_box([0.45, 0.45, 0.05], [0, 0, 0.45])]
    parts += [_box([0.04, 0.04, 0.425], [sx * 0.2, sy * 0.2, 0.2125]) for sx in (-1, 1) for sy in (-1, 1)]
    parts.append(_box([0.04, 0.45, 0.45], [-0.205, 0, 0.7]))  # back rest: front opens to +x
    return trimesh.util.concatenate(parts)


def _monitor() -> trimesh.Trimesh:
    parts = [_box([0.22, 0.25, 0.02], [0, 0, 0.01]),  # foot
             _box([0.04, 0.04, 0.14], [-0.02, 0, 0.09]),  # neck
             _box([0.05, 0.55, 0.33], [-0.02, 0, 0.32])]  # screen, facing +x
    return trimesh.util.concatenate(parts)


def _table() -> trimesh.Trimesh:
    parts = [_box([1.2, 0.8, 0.04], [0, 0, 0.74])]
    parts += [_box([0.05, 0.05, 0.72], [sx * 0.55, sy * 0.35, 0.36]) for sx in (-1, 1) for sy in (-1, 1)]
    return trimesh.util.concatenate(parts)


#: asset id -> (category, label, mesh builder)
BOX_ASSETS: dict[str, tuple[str, str, Callable[[], trimesh.Trimesh]]] = {
    "box_chair": ("chair", "chair", _chair),
    "box_table": ("table", "table", _table),
    "box_cabinet": ("storage", "cabinet", lambda: _box([0.5, 0.8, 1.0], [0, 0, 0.5])),
    "box_door": ("door", "door", lambda: _box([0.05, 0.9, 2.0], [0, 0, 1.0])),
    "box_monitor": ("monitor", "monitor", _monitor),
}


def box_asset(asset_id: str) -> trimesh.Trimesh:
    """Mesh of one of :data:`BOX_ASSETS` (a new copy each call)."""
    try:
        return BOX_ASSETS[asset_id][2]()
    except KeyError:
        raise KeyError(asset_id) from None


def mesh_for_box_assets() -> Callable[[str], trimesh.Trimesh]:
    """``asset_id -> mesh`` over :data:`BOX_ASSETS`, each mesh built once."""
    meshes = {k: v[2]() for k, v in BOX_ASSETS.items()}

    def mesh_for(asset_id: str) -> trimesh.Trimesh:
        return meshes[asset_id]

    return mesh_for


def make_object(object_id: int, asset_id: str, x: float, y: float, z: float = 0.0, yaw: float = 0.0,
                scale: float | tuple[float, float, float] = 1.0) -> MapObject:
    """A map object of a box asset at ``(x, y, z)`` with heading ``yaw`` (radians)."""
    from assetmap.physics.settle import object_box

    category, label, _ = BOX_ASSETS[asset_id]
    T = yaw_transform(yaw, [x, y, z])
    s = np.broadcast_to(np.asarray(scale, dtype=np.float64), (3,)).copy()
    return MapObject(object_id=object_id, asset_id=asset_id, category=category, label=label,
                     T_world_object=T, scale=s, box=object_box(box_asset(asset_id), T, s),
                     confidence=0.9)


def grid_scene(n: int, rng: np.random.Generator, spacing_m: float = 1.6, jitter_m: float = 0.05,
               drop_m: float = 0.05) -> SceneMap:
    """``n`` objects on a grid: chairs, tables, cabinets and monitors on tables.

    Every object gets a random heading, a horizontal jitter and starts up to ``drop_m``
    above (or a quarter of that below) its support, so settling has work to do.
    """
    ids = ["box_chair", "box_table", "box_cabinet", "box_chair"]
    cols = int(np.ceil(np.sqrt(n)))
    objects: list[MapObject] = []
    k = 0
    while len(objects) < n:
        i, j = divmod(k, cols)
        x, y = i * spacing_m, j * spacing_m
        asset = ids[k % len(ids)]
        x += rng.uniform(-jitter_m, jitter_m)
        y += rng.uniform(-jitter_m, jitter_m)
        z = rng.uniform(-drop_m / 4, drop_m)
        yaw = rng.uniform(-np.pi, np.pi)
        objects.append(make_object(len(objects), asset, x, y, z, yaw))
        if asset == "box_table" and len(objects) < n:
            objects.append(make_object(len(objects), "box_monitor", x, y, 0.76 + rng.uniform(0.0, drop_m), yaw))
        k += 1
    return SceneMap(objects=objects[:n], metadata={"scene": f"grid_{n}"})
