"""The whole map as one GLB: every placed asset mesh at its pose and scale."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from assetmap.io.atomic import atomic_write_bytes
from assetmap.types import SceneMap

# glTF is y-up; the map is z-up. This turns z-up into y-up for the file.
T_GLTF_WORLD = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [0, -1.0, 0, 0], [0, 0, 0, 1.0]])


def write_map_glb(scene: SceneMap, mesh_for, path: str | Path) -> Path:
    """Write ``scene`` as a GLB (y-up, as glTF requires) with one node per object.

    ``mesh_for(asset_id) -> trimesh.Trimesh`` supplies the asset meshes (asset frame).
    """
    out = trimesh.Scene()
    for obj in scene.objects:
        mesh = mesh_for(obj.asset_id).copy()
        if not np.allclose(obj.scale, 1.0):
            mesh.apply_transform(np.diag([*obj.scale, 1.0]))
        out.add_geometry(mesh, node_name=f"object_{obj.object_id}", geom_name=f"object_{obj.object_id}",
                         transform=T_GLTF_WORLD @ obj.T_world_object)
    return atomic_write_bytes(path, out.export(file_type="glb") if out.geometry else _empty_glb())


def _empty_glb() -> bytes:
    """A valid GLB holding one scene with no nodes (an empty map is a valid result;
    trimesh refuses to export an empty scene)."""
    import json
    import struct

    doc = json.dumps({"asset": {"version": "2.0", "generator": "assetmap"}, "scene": 0,
                      "scenes": [{"nodes": []}]}, separators=(",", ":")).encode()
    doc += b" " * (-len(doc) % 4)  # chunks are 4-byte aligned, JSON padded with spaces
    chunk = struct.pack("<II", len(doc), 0x4E4F534A) + doc  # "JSON"
    return struct.pack("<III", 0x46546C67, 2, 12 + len(chunk)) + chunk  # "glTF", version 2
