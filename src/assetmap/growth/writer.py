"""A generated mesh written into the library as an asset of its own.

The mesh is put in the library frame (z up, origin at the footprint centre on the floor,
front +x, true scale), drawn into a thumbnail, and written as one folder
``<library>/observed/<id>/`` (``<id>.glb``, ``<id>.usda``, ``thumbnail.png``,
``observation.json``) through a temporary folder renamed into place; the catalog, written
atomically last, is what adds it (:meth:`AssetLibrary.add_asset_folder`). Its catalog
entry has ``source: "observed"`` and an ``observed`` record: the run and slot(s) it came
from and the generator that made it.
"""

from __future__ import annotations

import io
import json
import logging
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh

from assetmap.growth.canonical import canonical_frame, recentre, to_asset_frame
from assetmap.growth.protocol import GeneratedMesh, Observation

log = logging.getLogger(__name__)

FOLDER = "observed"
"""Library sub-folder of the assets made from observation."""
SOURCE = "observed"
"""Their catalog ``source``."""


@dataclass(frozen=True)
class WrittenAsset:
    """An asset written into the library.

    Attributes:
        asset_id: its id.
        T_world_asset: (4, 4) where the generated mesh stood in the world (before the refit).
        mesh: its mesh in the library frame.
        parts: the generator's collider parts in the library frame (may be empty).
    """

    asset_id: str
    T_world_asset: np.ndarray
    mesh: trimesh.Trimesh
    parts: list[trimesh.Trimesh]


def library_frame(generated: GeneratedMesh, observation: Observation) -> tuple[trimesh.Trimesh, np.ndarray]:
    """The generated mesh in the library frame, and T_world_asset placing it where it was.

    The generator's own frame (``info["T_world_asset"]``) is kept when it gives one; else
    the footprint's axes with +x toward the cameras (:func:`canonical_frame`). The origin
    is moved to the footprint centre at the mesh's base.
    """
    hint = generated.info.get("T_world_asset")
    if hint is not None:
        T = np.asarray(hint, np.float64)
    else:
        T = canonical_frame(generated.mesh_world.vertices, observation.floor_z,
                            observation.camera_positions() if observation.views else None)
    return recentre(to_asset_frame(generated.mesh_world, T), T)


def thumbnail_png(mesh: trimesh.Trimesh, size_px: int = 256) -> bytes:
    """A 3/4 front view of an asset-frame mesh, PNG bytes."""
    from PIL import Image

    from assetmap.assets.render import render_view

    m = mesh.copy()
    if m.visual.kind is None:
        m.visual.face_colors = [180, 180, 180, 255]
    buf = io.BytesIO()
    Image.fromarray(render_view(m, size_px, size_px, -35.0, 25.0).rgb).save(buf, format="PNG")
    return buf.getvalue()


def write_asset(library, generated: GeneratedMesh, observation: Observation, category: str, label: str,
                provenance: dict[str, Any]) -> WrittenAsset:
    """Write ``generated`` into ``library`` (see the module docstring); returns its id,
    the world pose of the mesh it was made from, and its library-frame mesh."""
    mesh, T = library_frame(generated, observation)
    asset_id = library.free_id(f"observed_{category}")
    while (library.root / FOLDER / asset_id).exists():  # an orphan left by a killed write
        asset_id = library.free_id(f"{asset_id}_x")
    record = {
        "generator": generated.generator, **provenance,
        "slot": int(observation.slot_id), "slots": [int(s) for s in observation.slot_ids],
        "points": int(observation.n_points), "label": observation.label,
    }
    params = {"family": "observed", "symmetry": "none", "glass_faces": [], "generator": generated.generator}
    details = {"observed": record, "T_world_asset": np.round(T, 6).tolist(), "generator_info": generated.info}
    files = {"thumbnail.png": thumbnail_png(mesh),
             "observation.json": (json.dumps(_jsonable(details), indent=1) + "\n").encode("utf-8")}
    library.add_asset_folder(asset_id, mesh, category, label, params, SOURCE, FOLDER, files=files,
                             extra={"observed": record})
    log.info("added %s (%s, %d faces) to %s from slot %d", asset_id, category, len(mesh.faces), library.root,
             observation.slot_id)
    T_asset_world = np.linalg.inv(T)
    parts = [p.copy().apply_transform(T_asset_world) for p in generated.parts_world]
    return WrittenAsset(asset_id, T, mesh, parts)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj
