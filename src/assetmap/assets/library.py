"""The on-disk asset library: ``catalog.json`` + one GLB and one USD file per asset.

Layout of a library folder ``root``::

    root/catalog.json          schema "assetmap.catalog/1" (see docs/format-catalog.md)
    root/meshes/<id>.glb       glTF binary, the glTF convention (+Y up, front +Z)
    root/usd/<id>.usda         OpenUSD, upAxis Z, metersPerUnit 1, front +X

In memory every mesh is in the library frame: z up, metres, origin at the footprint
centre on the floor, front +x. GLB files are written and read through the same fixed
rotation (:data:`T_ZUP_FROM_GLTF`), so a write/read round trip is exact to float32.
Paths in the catalog are relative to ``root``; :class:`~assetmap.types.Asset` objects hold
absolute paths.
"""

from __future__ import annotations

import hashlib
import json
import logging
import re
import shutil
from collections import OrderedDict
from collections.abc import Callable, Collection, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from assetmap.io.atomic import atomic_write_bytes, atomic_write_text, read_json, write_json
from assetmap.types import Asset

log = logging.getLogger(__name__)

CATALOG_NAME = "catalog.json"
CATALOG_SCHEMA = "assetmap.catalog/1"
#: Categories an asset may have (``clutter`` only for synthetic scene filler; ``unknown``
#: for an asset made from an observation the segmenter gave no label).
CATEGORIES = ("chair", "table", "door", "storage", "monitor", "other", "clutter", "unknown")
#: Categories whose objects stand on other furniture (a monitor on a desk), not on the
#: floor: registration that stands every asset on the floor never places them.
RAISED_CATEGORIES = frozenset({"monitor"})
#: Where an asset came from (the catalog's ``source``): generated here, imported from a
#: mesh file, or made from a run's observations (:mod:`assetmap.growth`).
SOURCES = ("procedural", "import", "observed")
#: Meshes larger than this along any axis are refused (usually a centimetre/millimetre model).
MAX_EXTENT_M = 20.0
#: An imported asset's largest side must be at least this, metres (smaller: a scale mistake).
MIN_EXTENT_M = 0.02
MESH_SUFFIXES = (".glb", ".gltf", ".obj", ".ply", ".off", ".stl")

# glTF is +Y up with the front toward +Z; the library is +Z up with the front toward +X.
# Rx(+90 deg) takes +Y to +Z (and +Z to -Y); Rz(+90 deg) then takes -Y to +X.
T_ZUP_FROM_GLTF = np.array(
    [[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
)
T_GLTF_FROM_ZUP = T_ZUP_FROM_GLTF.T.copy()

ProgressFn = Callable[[int, int, str], None]


# ----------------------------------------------------------------------------- mesh I/O


def _face_colors(g: trimesh.Trimesh) -> np.ndarray:
    """(F, 4) uint8 face colours of any trimesh visual (textures sampled, materials' base colour)."""
    vis = g.visual
    try:
        if vis.kind == "texture":
            mat = vis.material
            image = getattr(mat, "baseColorTexture", None) or getattr(mat, "image", None)
            if vis.uv is not None and image is not None:
                vc = np.asarray(vis.to_color().vertex_colors, dtype=np.uint8)
                if vc.shape == (len(g.vertices), 4):
                    return trimesh.visual.color.vertex_to_face_color(vc, g.faces).astype(np.uint8)
            main = np.asarray(getattr(mat, "main_color", [180, 180, 180, 255]), dtype=np.float64).reshape(-1)[:4]
            if isinstance(mat, trimesh.visual.material.PBRMaterial):
                main[:3] = _linear_to_srgb(main[:3] / 255.0) * 255.0  # glTF factors are linear
            return np.tile(np.clip(main, 0, 255).round().astype(np.uint8), (len(g.faces), 1))
        if vis.kind in ("face", "vertex"):
            fc = np.asarray(vis.face_colors, dtype=np.uint8)
            if fc.shape == (len(g.faces), 4):
                return fc
    except Exception:  # trimesh visuals raise many types on odd materials
        log.debug("could not convert visual of %s to colours", g, exc_info=True)
    return np.tile(np.array([180, 180, 180, 255], dtype=np.uint8), (len(g.faces), 1))


def _linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear RGB in [0, 1] to display sRGB in [0, 1]."""
    c = np.clip(c, 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)


def _scene_to_mesh(loaded: trimesh.Scene | trimesh.Trimesh, path: Path) -> trimesh.Trimesh:
    """Flatten a loaded scene into one mesh (node transforms applied) with face colours."""
    if isinstance(loaded, trimesh.Trimesh):
        parts = [(np.eye(4), loaded)]
    elif isinstance(loaded, trimesh.Scene):
        parts = []
        for node in loaded.graph.nodes_geometry:
            T, geom_name = loaded.graph[node]
            g = loaded.geometry[geom_name]
            if isinstance(g, trimesh.Trimesh) and len(g.faces):
                parts.append((np.asarray(T, dtype=np.float64), g))
    else:
        raise ValueError(f"{path}: not a triangle mesh (got {type(loaded).__name__})")
    verts, faces, colors = [], [], []
    nv = 0
    for T, g in parts:
        v = np.asarray(g.vertices, dtype=np.float64)
        verts.append(v @ T[:3, :3].T + T[:3, 3])
        faces.append(np.asarray(g.faces, dtype=np.int64) + nv)
        colors.append(_face_colors(g))
        nv += len(v)
    if not faces:
        raise ValueError(f"{path}: mesh is empty (no triangles)")
    V = np.concatenate(verts)
    F = np.concatenate(faces)
    # Faces flipped by a mirroring node transform keep the winding they had; fine for rendering.
    return trimesh.Trimesh(vertices=V, faces=F, face_colors=np.concatenate(colors), process=False)


def read_mesh_file(path: str | Path) -> trimesh.Trimesh:
    """Read any mesh file trimesh understands into one mesh in the file's own axes (no rotation)."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: mesh file not found")
    try:
        loaded = trimesh.load(str(path), force="scene", process=False)
    except Exception as e:  # trimesh raises many types on corrupt files
        raise ValueError(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None
    return _scene_to_mesh(loaded, path)


def read_glb(path: str | Path) -> trimesh.Trimesh:
    """Read a library GLB (glTF axes) into the library frame (z up, front +x)."""
    mesh = read_mesh_file(path)
    mesh.apply_transform(T_ZUP_FROM_GLTF)
    return mesh


def glb_bytes(mesh: trimesh.Trimesh) -> bytes:
    """GLB of a library-frame mesh, converted to glTF axes; colours written per vertex, so
    faces of different colours must not share vertices (see ``_split_shared_vertices``)."""
    m = trimesh.Trimesh(
        vertices=np.asarray(mesh.vertices, dtype=np.float64),
        faces=np.asarray(mesh.faces),
        face_colors=_face_colors(mesh),
        process=False,
    )
    m.apply_transform(T_GLTF_FROM_ZUP)
    return m.export(file_type="glb")


def _split_shared_vertices(m: trimesh.Trimesh) -> trimesh.Trimesh:
    """Duplicate vertices shared by faces of different colours, so vertex colours equal face colours."""
    fc = m.visual.face_colors
    key = np.concatenate([m.faces.reshape(-1, 1), np.repeat(fc, 3, axis=0).astype(np.int64)], axis=1)
    uniq, inverse = np.unique(key, axis=0, return_inverse=True)
    verts = m.vertices[uniq[:, 0]]
    return trimesh.Trimesh(vertices=verts, faces=inverse.reshape(-1, 3), face_colors=fc, process=False)


def usd_text(mesh: trimesh.Trimesh, asset_id: str, category: str, label: str, glass: np.ndarray | None = None) -> str:
    """A ``.usda`` layer of one asset: defaultPrim Xform, upAxis Z, metersPerUnit 1.

    The mesh prim ``/<id>/mesh`` has points, faceVertexCounts, faceVertexIndices, extent,
    a uniform (per-face) ``primvars:displayColor``, a ``glass`` GeomSubset when ``glass`` has
    True faces, a semantic label (UsdSemantics ``class``) and a collision API.
    """
    from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdPhysics, UsdSemantics, Vt

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    name = Tf.MakeValidIdentifier(asset_id)
    root = UsdGeom.Xform.Define(stage, f"/{name}")
    prim = root.GetPrim()
    stage.SetDefaultPrim(prim)
    Usd.ModelAPI(prim).SetKind("component")
    prim.CreateAttribute("assetmap:assetId", Sdf.ValueTypeNames.String, custom=True).Set(asset_id)
    prim.CreateAttribute("assetmap:category", Sdf.ValueTypeNames.String, custom=True).Set(category)
    prim.CreateAttribute("assetmap:label", Sdf.ValueTypeNames.String, custom=True).Set(label)
    labels = UsdSemantics.LabelsAPI.Apply(prim, "class")
    labels.CreateLabelsAttr().Set(Vt.TokenArray(list(dict.fromkeys([category, label]))))

    geom = UsdGeom.Mesh.Define(stage, f"/{name}/mesh")
    V = np.ascontiguousarray(mesh.vertices, dtype=np.float32)
    F = np.ascontiguousarray(mesh.faces, dtype=np.int32)
    geom.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(V))
    geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(F), 3, dtype=np.int32)))
    geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(F.reshape(-1)))
    lo, hi = V.min(axis=0), V.max(axis=0)
    geom.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    geom.CreateDoubleSidedAttr(False)
    colors = _face_colors(mesh)[:, :3].astype(np.float32) / 255.0
    pv = UsdGeom.PrimvarsAPI(geom).CreatePrimvar(
        "displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.uniform
    )
    pv.Set(Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(colors)))
    if glass is not None and np.any(glass):
        UsdGeom.Subset.CreateGeomSubset(
            geom, "glass", UsdGeom.Tokens.face, Vt.IntArray.FromNumpy(np.flatnonzero(glass).astype(np.int32)),
            "assetmap:material", UsdGeom.Tokens.nonOverlapping,
        )
    UsdPhysics.CollisionAPI.Apply(geom.GetPrim())
    UsdPhysics.MeshCollisionAPI.Apply(geom.GetPrim()).CreateApproximationAttr().Set(
        UsdPhysics.Tokens.convexDecomposition
    )
    return stage.GetRootLayer().ExportToString()


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _recentre(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2.0, -(lo[1] + hi[1]) / 2.0, -lo[2]])
    return mesh


def _safe_id(text: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_").lower()
    return s or "asset"


# ----------------------------------------------------------------------------- the library


class AssetLibrary:
    """A folder of assets described by ``catalog.json``.

    Attributes:
        root: the library folder.
        assets: the loaded entries (absolute ``mesh_path`` / ``usd_path``).
        skipped: ids (or indices) of catalog entries skipped on load, with the reason.
    """

    def __init__(self, root: str | Path, assets: list[Asset] | None = None, meta: dict[str, Any] | None = None,
                 cache_size: int = 64) -> None:
        self.root = Path(root)
        self.assets: list[Asset] = list(assets or [])
        self.meta: dict[str, Any] = dict(meta or {})
        self.skipped: list[tuple[str, str]] = []
        self._by_id = {a.asset_id: a for a in self.assets}
        self._entries: dict[str, dict[str, Any]] = {}
        self._cache: OrderedDict[str, trimesh.Trimesh] = OrderedDict()
        self._cache_size = int(cache_size)

    # --- loading ---------------------------------------------------------------------

    @classmethod
    def load(cls, root: str | Path) -> AssetLibrary:
        """Read ``root/catalog.json``.

        Raises:
            ValueError: no such folder or catalog, invalid JSON, wrong schema. Entries that
                are malformed or whose mesh file is missing are skipped with a warning and
                listed in ``skipped``.
        """
        root = Path(root)
        path = root / CATALOG_NAME
        if not root.is_dir():
            raise ValueError(f"{root}: asset library folder not found")
        if not path.is_file():
            raise ValueError(f"{path}: asset catalog not found (build one with `assetmap assets build --out {root}`)")
        data = read_json(path, "asset catalog")
        if not isinstance(data, dict) or not isinstance(data.get("assets"), list):
            raise ValueError(f"{path}: asset catalog must be an object with an 'assets' list")
        schema = data.get("schema")
        if schema != CATALOG_SCHEMA:
            raise ValueError(f"{path}: unsupported catalog schema {schema!r} (expected {CATALOG_SCHEMA!r})")
        meta = {k: v for k, v in data.items() if k != "assets"}
        lib = cls(root, meta=meta)
        for i, entry in enumerate(data["assets"]):
            try:
                asset = lib._asset_from_entry(entry)
            except (ValueError, KeyError, TypeError) as e:
                name = entry.get("id", f"#{i}") if isinstance(entry, dict) else f"#{i}"
                lib.skipped.append((str(name), str(e)))
                continue
            if asset.asset_id in lib._by_id:
                lib.skipped.append((asset.asset_id, "duplicate id"))
                continue
            lib.assets.append(asset)
            lib._by_id[asset.asset_id] = asset
            lib._entries[asset.asset_id] = entry
        if lib.skipped:
            log.warning("%s: skipped %d of %d catalog entries (first: %s: %s)", path, len(lib.skipped),
                        len(data["assets"]), *lib.skipped[0])
        return lib

    @classmethod
    def create(cls, root: str | Path) -> AssetLibrary:
        """Open the library at ``root``, or start an empty one there (writes ``catalog.json``)."""
        root = Path(root)
        if (root / CATALOG_NAME).is_file():
            return cls.load(root)
        root.mkdir(parents=True, exist_ok=True)
        lib = cls(root, meta={"generator": None})
        lib.save()
        return lib

    def _asset_from_entry(self, entry: Any) -> Asset:
        if not isinstance(entry, dict):
            raise ValueError("entry is not an object")
        for key in ("id", "category", "label", "mesh", "extents"):
            if key not in entry:
                raise ValueError(f"missing field {key!r}")
        mesh_path = self.root / entry["mesh"]
        if not mesh_path.is_file():
            raise ValueError(f"mesh file {mesh_path} not found")
        usd = entry.get("usd")
        usd_path = self.root / usd if usd else None
        if usd_path is not None and not usd_path.is_file():
            log.warning("%s: USD file %s not found; asset %s has no USD", self.root, usd_path, entry["id"])
            usd_path = None
        params = dict(entry.get("params") or {})
        params.setdefault("symmetry", entry.get("symmetry", "none"))
        params.setdefault("glass_faces", entry.get("glass_faces", []))
        return Asset(asset_id=str(entry["id"]), category=str(entry["category"]), label=str(entry["label"]),
                     mesh_path=mesh_path, usd_path=usd_path, extents=np.asarray(entry["extents"], dtype=np.float64),
                     params=params)

    # --- container -------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.assets)

    def __iter__(self) -> Iterator[Asset]:
        return iter(self.assets)

    def __contains__(self, asset_id: object) -> bool:
        return asset_id in self._by_id

    def __getitem__(self, asset_id: str) -> Asset:
        try:
            return self._by_id[asset_id]
        except KeyError:
            raise KeyError(f"asset {asset_id!r} not in library {self.root}") from None

    @property
    def ids(self) -> list[str]:
        return [a.asset_id for a in self.assets]

    def entry(self, asset_id: str) -> dict[str, Any]:
        """The asset's catalog entry (a copy): paths, extents, counts, hash, source, params."""
        self[asset_id]
        return json.loads(json.dumps(self._entries[asset_id]))

    def by_category(self, category: str) -> list[Asset]:
        return [a for a in self.assets if a.category == category]

    def categories(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for a in self.assets:
            out[a.category] = out.get(a.category, 0) + 1
        return out

    def mesh(self, asset_id: str) -> trimesh.Trimesh:
        """The asset's mesh in the library frame (z up, front +x), with face colours and
        ``metadata["glass"]``. Cached (LRU); a fresh copy is returned, safe to modify."""
        asset = self[asset_id]
        m = self._cache.get(asset_id)
        if m is None:
            m = read_glb(asset.mesh_path)
            m.metadata["glass"] = glass_mask_of(asset, len(m.faces))
            self._cache[asset_id] = m
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(asset_id)
        out = m.copy()
        out.metadata["glass"] = m.metadata["glass"].copy()
        return out

    # --- writing ---------------------------------------------------------------------

    def catalog(self) -> dict[str, Any]:
        """The catalog content as written to ``catalog.json``."""
        out = {"schema": CATALOG_SCHEMA, "units": "metres", "up_axis": "Z", "front_axis": "+X",
               "origin": "footprint centre on the floor", "mesh_axes": "glTF (+Y up, front +Z)"}
        out.update({k: v for k, v in self.meta.items() if k not in out})
        out["assets"] = [self._entries[a.asset_id] for a in self.assets]
        return out

    def catalog_hash(self) -> str:
        """sha256 of the canonical catalog content (sorted keys, no whitespace); includes mesh hashes."""
        text = json.dumps(self.catalog(), sort_keys=True, separators=(",", ":"), allow_nan=False)
        return _sha256(text.encode("utf-8"))

    def save(self) -> Path:
        """Write ``catalog.json`` atomically."""
        return write_json(self.root / CATALOG_NAME, self.catalog())

    def add_mesh(self, asset_id: str, mesh: trimesh.Trimesh, category: str, label: str,
                 params: dict[str, Any], source: str, save: bool = True) -> Asset:
        """Write a library-frame mesh as GLB + USD and add (or replace) its catalog entry."""
        self._check_category(asset_id, category)
        glass = glass_mask_from_params(params, len(mesh.faces))
        mesh = _split_shared_vertices(mesh)  # face order kept, so glass ranges stay valid
        glb = glb_bytes(mesh)
        rel_mesh = f"meshes/{asset_id}.glb"
        rel_usd = f"usd/{asset_id}.usda"
        atomic_write_bytes(self.root / rel_mesh, glb)
        atomic_write_text(self.root / rel_usd, usd_text(mesh, asset_id, category, label, glass))
        entry = _entry(asset_id, mesh, glb, category, label, params, source, rel_mesh, rel_usd)
        return self._put(entry, save)

    def add_asset_folder(self, asset_id: str, mesh: trimesh.Trimesh, category: str, label: str,
                         params: dict[str, Any], source: str, folder: str,
                         files: dict[str, bytes] | None = None, extra: dict[str, Any] | None = None) -> Asset:
        """Add an asset as one folder ``root/<folder>/<asset_id>/`` (``<id>.glb``, ``<id>.usda``
        and ``files``, named relative to it), atomically.

        Every file is written into a temporary folder beside the target, which is renamed
        into place in one step; then ``catalog.json`` is saved (atomically), and only that
        makes the asset part of the library. A write killed at any point leaves the library
        as it was, at most with a folder no catalog entry names (:meth:`remove_orphans`
        clears those). ``extra``: more fields of the catalog entry (e.g. where the asset
        came from); file paths under ``files`` are recorded in ``entry["files"]``.

        Raises:
            ValueError: an unknown category, an id already in the library or on disk.
        """
        import os
        import tempfile

        self._check_category(asset_id, category)
        if asset_id in self or (self.root / folder / asset_id).exists():
            raise ValueError(f"{self.root}: asset {asset_id!r} already exists")
        glass = glass_mask_from_params(params, len(mesh.faces))
        mesh = _split_shared_vertices(mesh)
        glb = glb_bytes(mesh)
        contents = {f"{asset_id}.glb": glb,
                    f"{asset_id}.usda": usd_text(mesh, asset_id, category, label, glass).encode("utf-8")}
        for name, data in (files or {}).items():
            if "/" in name or name.startswith(".") or name in contents:
                raise ValueError(f"asset {asset_id!r}: bad file name {name!r}")
            contents[name] = data
        parent = self.root / folder
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{asset_id}-", dir=parent))
        try:
            for name, data in contents.items():
                with open(tmp / name, "wb") as f:
                    f.write(data)
                    f.flush()
                    os.fsync(f.fileno())
            os.replace(tmp, parent / asset_id)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        base = f"{folder}/{asset_id}"
        entry = _entry(asset_id, mesh, glb, category, label, params, source, f"{base}/{asset_id}.glb",
                       f"{base}/{asset_id}.usda")
        if files:
            entry["files"] = {name: f"{base}/{name}" for name in files}
        entry.update(_jsonable(extra or {}))
        return self._put(entry, save=True)

    def remove_asset_folder(self, asset_id: str, folder: str) -> None:
        """Take out an asset added by :meth:`add_asset_folder`: its catalog entry first
        (``catalog.json`` saved atomically), then its folder (a kill in between leaves an
        orphan folder, which :meth:`remove_orphans` clears)."""
        entry = self.entry(asset_id)
        base = Path(entry["mesh"]).parent
        if base != Path(folder) / asset_id:
            raise ValueError(f"{self.root}: asset {asset_id!r} is not a folder asset of {folder}/")
        self.assets = [a for a in self.assets if a.asset_id != asset_id]
        del self._by_id[asset_id], self._entries[asset_id]
        self._cache.pop(asset_id, None)
        self.save()
        shutil.rmtree(self.root / base, ignore_errors=True)

    def remove_orphans(self, folder: str) -> list[Path]:
        """Delete what killed :meth:`add_asset_folder` calls left in ``root/<folder>``: temporary
        folders, and asset folders no catalog entry uses. Returns the removed paths. Call it
        when no other process adds assets to this library."""
        parent = self.root / folder
        if not parent.is_dir():
            return []
        used = {Path(e["mesh"]).parent.name for e in self._entries.values() if str(e.get("mesh", "")).startswith(
            f"{folder}/")}
        removed = []
        for p in sorted(parent.iterdir()):
            if p.is_dir() and not p.is_symlink() and (p.name.startswith(".tmp-") or p.name not in used):
                shutil.rmtree(p, ignore_errors=True)
                removed.append(p)
        if removed:
            log.info("%s: removed %d folders left by interrupted asset writes", parent, len(removed))
        return removed

    def free_id(self, base: str) -> str:
        """``base``, or ``base_2``, ``base_3``... : the first id not in the library."""
        return self._free_id(_safe_id(base))

    def _check_category(self, asset_id: str, category: str) -> None:
        if category not in CATEGORIES:
            raise ValueError(f"asset {asset_id!r}: unknown category {category!r}; use one of {', '.join(CATEGORIES)}")

    def _put(self, entry: dict[str, Any], save: bool) -> Asset:
        asset_id = entry["id"]
        asset = self._asset_from_entry(entry)
        if asset_id in self._by_id:
            self.assets = [a for a in self.assets if a.asset_id != asset_id]
        self.assets.append(asset)
        self._by_id[asset_id] = asset
        self._entries[asset_id] = entry
        self._cache.pop(asset_id, None)
        if save:
            self.save()
        return asset

    def import_mesh(self, path: str | Path, category: str, label: str | None = None, up_axis: str = "auto",
                    scale: float | None = None, asset_id: str | None = None, params: dict[str, Any] | None = None,
                    save: bool = True) -> Asset:
        """Import an external mesh (GLB/GLTF/OBJ/PLY/OFF/STL) into the library.

        The mesh is rotated to z up (``up_axis="y"``: glTF/OBJ convention, the file's +Z
        front becomes +x; ``"z"``: kept; ``"auto"``: ``y`` for .glb/.gltf/.obj, ``z`` for
        .ply/.off/.stl), scaled by ``scale``, re-centred to the footprint centre on the
        floor, then written as GLB + USD and added to ``catalog.json`` (atomically).

        Raises:
            ValueError naming the file: unreadable or empty mesh, non-finite vertices, a
            flat mesh, a largest side outside 2 cm - 20 m after ``scale`` (over: pass
            ``scale=0.01`` for centimetres; under: the scale is too small), unknown
            category, an ``asset_id`` already in the library.
        """
        path = Path(path)
        if category not in CATEGORIES:
            raise ValueError(f"{path}: unknown category {category!r}; use one of {', '.join(CATEGORIES)}")
        if up_axis not in ("auto", "y", "z"):
            raise ValueError(f"{path}: up_axis must be 'auto', 'y' or 'z', got {up_axis!r}")
        if scale is not None and not (isinstance(scale, (int, float)) and np.isfinite(scale) and scale > 0):
            raise ValueError(f"{path}: scale must be a positive number, got {scale}")
        if asset_id is not None and asset_id in self:
            raise ValueError(f"{path}: asset id {asset_id!r} is already in library {self.root}")
        try:
            mesh = read_mesh_file(path)
        except ValueError as e:
            if str(e).startswith(str(path)):
                raise
            raise ValueError(f"{path}: malformed mesh ({e})") from None
        except (IndexError, KeyError, TypeError, AttributeError) as e:  # damaged files reach trimesh's internals
            raise ValueError(f"{path}: malformed mesh ({type(e).__name__}: {e})") from None
        V = np.asarray(mesh.vertices)
        F = np.asarray(mesh.faces)
        if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
            raise ValueError(f"{path}: malformed mesh (vertices {V.shape}, faces {F.shape})")
        bad = ~np.all(np.isfinite(V), axis=1)
        if bad.any():
            raise ValueError(f"{path}: mesh has {int(bad.sum())} non-finite (NaN/inf) vertices")
        if len(F) == 0:
            raise ValueError(f"{path}: mesh is empty (no triangles)")
        if F.min() < 0 or F.max() >= len(V):
            raise ValueError(f"{path}: face indices reach {int(F.max())} but the mesh has {len(V)} vertices (corrupt file)")
        axis = up_axis
        if axis == "auto":
            axis = "y" if path.suffix.lower() in (".glb", ".gltf", ".obj") else "z"
        if axis == "y":
            mesh.apply_transform(T_ZUP_FROM_GLTF)
        if scale is not None:
            mesh.apply_scale(float(scale))
        ext = np.asarray(mesh.extents, dtype=np.float64)
        if np.any(ext > MAX_EXTENT_M):
            raise ValueError(
                f"{path}: extents {np.round(ext, 2).tolist()} m exceed {MAX_EXTENT_M:g} m; this looks like "
                "centimetres (pass scale=0.01) or millimetres (scale=0.001)"
            )
        if ext.max() < MIN_EXTENT_M:
            hint = f" after scale={scale:g}" if scale is not None else ""
            raise ValueError(
                f"{path}: largest side {ext.max():.3g} m{hint} is under {MIN_EXTENT_M * 100:g} cm; "
                "furniture is 2 cm - 20 m: check the scale (1 for metres, 0.01 for centimetres, 0.001 for millimetres)"
            )
        if np.any(ext <= 1e-6):
            raise ValueError(f"{path}: mesh is flat (extents {np.round(ext, 4).tolist()} m); need a 3D object")
        _recentre(mesh)
        aid = asset_id or self._free_id(_safe_id(path.stem))
        info = {"family": "imported", "source_file": path.name, "up_axis": axis, "scale": float(scale or 1.0),
                "symmetry": "none", "glass_faces": []}
        info.update(params or {})
        return self.add_mesh(aid, mesh, category, label or path.stem.replace("_", " "), info, source="import",
                             save=save)

    def _free_id(self, base: str) -> str:
        if base not in self:
            return base
        i = 2
        while f"{base}_{i}" in self:
            i += 1
        return f"{base}_{i}"


def _entry(asset_id: str, mesh: trimesh.Trimesh, glb: bytes, category: str, label: str, params: dict[str, Any],
           source: str, rel_mesh: str, rel_usd: str) -> dict[str, Any]:
    """The catalog entry of an asset written as ``glb`` (its hash) and a USD file."""
    ext = np.asarray(mesh.extents, dtype=np.float64)
    return {
        "id": asset_id, "category": category, "label": label, "source": source,
        "mesh": rel_mesh, "usd": rel_usd,
        "extents": [round(float(v), 5) for v in ext],
        "n_vertices": int(len(mesh.vertices)), "n_faces": int(len(mesh.faces)),
        "symmetry": str(params.get("symmetry", "none")),
        "glass_faces": [list(map(int, r)) for r in params.get("glass_faces", [])],
        "sha256": _sha256(glb),
        "params": _jsonable(params),
    }


def glass_mask_from_params(params: dict[str, Any], n_faces: int) -> np.ndarray:
    from assetmap.assets.procedural import glass_mask

    return glass_mask(params, n_faces)


def glass_mask_of(asset: Asset, n_faces: int) -> np.ndarray:
    """(n_faces,) bool glass mask of a library asset (from its ``glass_faces`` ranges)."""
    return glass_mask_from_params(asset.params, n_faces)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, float) and not np.isfinite(obj):
        raise ValueError(f"parameter value {obj} is not finite")
    return obj


# ----------------------------------------------------------------------------- building


def build_library(out_dir: str | Path, seed: int = 0, progress: ProgressFn | None = None,
                  categories: Collection[str] | None = None) -> AssetLibrary:
    """Generate the standard procedural library (``library_specs(seed)``) into ``out_dir``.

    Writes ``meshes/*.glb``, ``usd/*.usda`` and ``catalog.json``; an existing catalog in
    ``out_dir`` is replaced. ``progress(done, total, asset_id)`` is called per asset.
    ``categories``: only the assets of these categories (the same ids and parameters as in
    the whole library); an unknown category, or one the library has no asset of, is a
    ValueError.
    """
    from assetmap import __version__
    from assetmap.assets.procedural import FAMILIES, generate, library_specs

    out = Path(out_dir)
    specs = library_specs(seed)
    generator: dict[str, Any] = {"name": "assetmap.assets.procedural", "seed": int(seed), "version": __version__}
    if categories is not None:
        wanted = sorted(set(categories))
        have = {FAMILIES[family].category for _, family, _ in specs}
        bad = [c for c in wanted if c not in have]
        if not wanted or bad:
            raise ValueError(f"--categories: {', '.join(bad) or 'none given'}; the procedural library has "
                             f"{', '.join(sorted(have))}")
        specs = [s for s in specs if FAMILIES[s[1]].category in wanted]
        generator["categories"] = wanted
    out.mkdir(parents=True, exist_ok=True)
    lib = AssetLibrary(out, meta={"generator": generator})
    for i, (asset_id, family, params) in enumerate(specs):
        a = generate(family, params)
        lib.add_mesh(asset_id, a.mesh, a.category, a.label, a.params, source="procedural", save=False)
        if progress is not None:
            progress(i + 1, len(specs), asset_id)
    lib.save()
    log.info("built %d assets in %s (seed %d): %s", len(lib), out, seed, lib.categories())
    return lib


# ----------------------------------------------------------------------------- third-party folder

#: Category of the shared furniture catalog -> (our category, default fine label).
FURNITURE_CATEGORIES: dict[str, tuple[str, str]] = {
    "chair": ("chair", "chair"), "sofa": ("chair", "couch"), "table": ("table", "table"),
    "desk": ("table", "desk"), "door": ("door", "door"), "cabinet": ("storage", "cabinet"),
    "shelf": ("storage", "shelf"), "bed": ("other", "bed"), "monitor": ("monitor", "monitor"),
    "other": ("other", "object"),
}
#: Sub-category -> fine label (where it names one of ours).
FURNITURE_LABELS: dict[str, str] = {
    "armchair": "lounge chair", "lounge_chair": "lounge chair", "recliner": "lounge chair",
    "bar_stool": "barstool", "stool": "stool", "office_chair": "office chair",
    "coffee_table": "coffee table", "round_table": "round table", "console_table": "side table",
    "nightstand": "drawer unit", "hutch_cabinet_with_shelves": "cabinet", "tv_stand": "cabinet",
    "door_frame_only": "door",
}


def import_folder_catalog(source: str | Path, library: AssetLibrary, limit: int | None = None,
                          progress: ProgressFn | None = None) -> list[Asset]:
    """Import a folder of third-party models described by its own ``catalog.json``
    (the format of ``shared/data/furniture``: ``models[].file``, ``category``, ``subcategory``,
    ``name``, ``licence``; glTF +Y up, metres), mapping categories to ours.

    Models that fail are skipped with a warning (count logged). ``ATTRIBUTION.md`` and
    ``LICENSES/`` of the source are copied to ``<library>/third_party/`` to travel with the copies.
    """
    src = Path(source)
    cat_path = src / "catalog.json" if src.is_dir() else src
    data = read_json(cat_path, "furniture catalog")
    models = data.get("models") if isinstance(data, dict) else None
    if not isinstance(models, list):
        raise ValueError(f"{cat_path}: expected an object with a 'models' list")
    base = cat_path.parent
    todo = models[:limit] if limit is not None else models
    added: list[Asset] = []
    failed: list[str] = []
    for i, m in enumerate(todo):
        try:
            file = base / m["file"]
            cat, label = FURNITURE_CATEGORIES.get(m.get("category", "other"), ("other", "object"))
            label = FURNITURE_LABELS.get(m.get("subcategory") or "", label)
            if cat == "other" and "bench" in str(m.get("name", "")).lower():
                cat, label = "chair", "bench"  # benches are filed under "other" there; ours are chairs
            aid = library._free_id(_safe_id(f"{m.get('source', 'ext')}_{m.get('name', file.stem)}"))
            note = {k: m[k] for k in ("source", "source_repo", "source_path", "licence", "category", "subcategory",
                                      "name", "scale_note") if k in m}
            added.append(library.import_mesh(file, cat, label=label, up_axis="y", asset_id=aid,
                                             params={"third_party": note}, save=False))
        except (ValueError, KeyError, TypeError) as e:
            failed.append(f"{m.get('file', i) if isinstance(m, dict) else i}: {e}")
        if progress is not None:
            progress(i + 1, len(todo), str(m.get("file", i)) if isinstance(m, dict) else str(i))
    library.save()
    for extra in ("ATTRIBUTION.md", "LICENSES"):
        p = base / extra
        dst = library.root / "third_party" / extra
        if p.is_dir():
            shutil.copytree(p, dst, dirs_exist_ok=True)
        elif p.is_file():
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(p, dst)
    if failed:
        log.warning("%s: %d of %d models not imported (first: %s)", cat_path, len(failed), len(todo), failed[0])
    log.info("imported %d models from %s into %s", len(added), cat_path, library.root)
    return added
