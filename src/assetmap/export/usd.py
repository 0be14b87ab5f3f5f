"""``map.usda``: the map as an OpenUSD stage that Isaac Sim opens and simulates as is.

Layout (``docs/format-usd.md`` describes every attribute)::

    /World                       Xform, defaultPrim; upAxis Z, metersPerUnit 1
      PhysicsScene               UsdPhysics.Scene, gravity -z 9.81 m/s^2
      GroundPlane                Xform
        CollisionPlane           Plane (axis Z) with CollisionAPI
      object_<id>                Xform referencing its asset USD (relative path),
                                 translate/orient/scale ops, RigidBodyAPI, MassAPI,
                                 CollisionAPI, MeshCollisionAPI, LabelsAPI:class,
                                 Isaac Sim Semantics attributes, boundingBoxMin/Max,
                                 assetmap:* custom attributes

Asset USDs are **copied** into ``<out>/assets/<asset_id>/`` together with the files
they depend on (sublayers, references, textures), and referenced by a path relative
to ``map.usda``, so the output folder can be moved or zipped as a whole. An asset with
no USD file gets one written there from its mesh.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.se3 import from_quat_wxyz, make_transform, quat_wxyz, yaw_of
from assetmap.types import MapObject, SceneMap

log = logging.getLogger(__name__)

__all__ = [
    "AssetUsdFor",
    "load_map_usd",
    "mesh_from_usd",
    "read_map_usd",
    "write_asset_usd",
    "write_map_usd",
]

#: Asset id -> path of its USD file (None when the asset has none).
AssetUsdFor = Callable[[str], "str | Path | None"]

_DENSITY_FALLBACK_KG_M3 = 300.0
_BOX_FILL_FALLBACK = 0.25  # share of a box that a piece of furniture's hull fills, roughly
_APPROXIMATIONS = ("convexDecomposition", "convexHull", "boundingCube", "meshSimplification", "none")


def _safe(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_]", "_", name)
    return s if s and not s[0].isdigit() else f"_{s}"


def write_asset_usd(mesh: trimesh.Trimesh, out_path: str | Path, asset_id: str,
                    category: str = "", label: str = "") -> Path:
    """A minimal asset USD: ``/<asset_id>`` Xform (defaultPrim) holding one Mesh.

    The mesh is written in the asset frame (z up, metres) as triangles.
    """
    from pxr import Sdf, Usd, UsdGeom, Vt

    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f".{out_path.stem}.{os.getpid()}.tmp{out_path.suffix}")
    stage = Usd.Stage.CreateNew(str(tmp))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    root = UsdGeom.Xform.Define(stage, f"/{_safe(asset_id)}")
    stage.SetDefaultPrim(root.GetPrim())
    root.GetPrim().CreateAttribute("assetmap:assetId", Sdf.ValueTypeNames.String, custom=True).Set(asset_id)
    if category:
        root.GetPrim().CreateAttribute("assetmap:category", Sdf.ValueTypeNames.String, custom=True).Set(category)
    if label:
        root.GetPrim().CreateAttribute("assetmap:label", Sdf.ValueTypeNames.String, custom=True).Set(label)
    geom = UsdGeom.Mesh.Define(stage, root.GetPath().AppendChild("mesh"))
    verts = np.asarray(mesh.vertices, dtype=np.float32)
    faces = np.asarray(mesh.faces, dtype=np.int32)
    geom.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(verts))
    geom.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, dtype=np.int32)))
    geom.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.reshape(-1)))
    geom.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    lo, hi = verts.min(0), verts.max(0)
    geom.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([lo, hi])))
    stage.GetRootLayer().Save()
    del stage
    os.replace(tmp, out_path)
    return out_path


def _copy_asset(src: Path, dest_dir: Path) -> Path:
    """Copy an asset USD and what it depends on into ``dest_dir``; the new path of ``src``.

    Dependencies inside the asset's folder keep their relative layout. A dependency
    outside it cannot be copied without rewriting paths, so such an asset is flattened
    into one self-contained layer instead.
    """
    from pxr import Usd, UsdUtils

    src = src.resolve()
    layers, assets, unresolved = UsdUtils.ComputeAllDependencies(str(src))
    if unresolved:
        log.warning("%s: unresolved dependencies %s", src, list(unresolved))
    files = [Path(layer.realPath) for layer in layers if layer.realPath] + [Path(a) for a in assets]
    base = src.parent
    dest_dir.mkdir(parents=True, exist_ok=True)
    if all(base in f.resolve().parents or f.resolve() == src for f in files):
        for f in files:
            rel = f.resolve().relative_to(base)
            (dest_dir / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, dest_dir / rel)
        return dest_dir / src.name
    log.info("%s: depends on files outside its folder, flattening it into one layer", src)
    flat = dest_dir / (src.stem + ".usda")
    Usd.Stage.Open(str(src)).Flatten().Export(str(flat))
    return flat


def _resolve_assets(assets: Any) -> AssetUsdFor:
    if callable(assets):
        return assets
    if hasattr(assets, "__getitem__") and not isinstance(assets, (str, Path)):  # an AssetLibrary
        return lambda asset_id: assets[asset_id].usd_path
    from assetmap.assets.library import AssetLibrary  # its catalog knows each asset's USD

    lib = AssetLibrary.load(Path(assets))
    return lambda asset_id: lib[asset_id].usd_path


def _mass(obj: MapObject) -> float:
    phys = obj.provenance.get("physics", {}) if isinstance(obj.provenance, dict) else {}
    if "mass_kg" in phys:
        return float(phys["mass_kg"])
    return max(0.2, obj.box.volume * _BOX_FILL_FALLBACK * _DENSITY_FALLBACK_KG_M3)


def _is_static(obj: MapObject, static_categories: tuple[str, ...]) -> bool:
    phys = obj.provenance.get("physics", {}) if isinstance(obj.provenance, dict) else {}
    return bool(phys.get("static", obj.category in static_categories))


def write_map_usd(
    scene_map: SceneMap,
    out_path: str | Path,
    assets: AssetUsdFor | str | Path | Any,
    *,
    mesh_for: Callable[[str], trimesh.Trimesh] | None = None,
    approximation: str = "convexDecomposition",
    static_categories: tuple[str, ...] = ("door",),
    ground_size_m: float = 100.0,
) -> Path:
    """Write ``map.usda`` (atomically) with its assets copied under ``<out>/assets/``.

    Args:
        scene_map: the map to write.
        out_path: the ``.usda`` file to write (its folder receives ``assets/``).
        assets: asset id -> asset USD path, an ``AssetLibrary``, or the root folder of one.
        mesh_for: asset id -> mesh, used to write an asset USD for assets without one.
        approximation: ``physics:approximation`` of the colliders
            ("convexDecomposition" or "convexHull" for dynamic bodies).
        static_categories: categories written as kinematic bodies when the object's
            ``provenance["physics"]`` does not say (doors).
        ground_size_m: side of the ground plane, metres.

    Returns:
        ``out_path``.
    """
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics, UsdSemantics

    if approximation not in _APPROXIMATIONS:
        raise ValueError(f"write_map_usd: approximation must be one of {_APPROXIMATIONS}, got {approximation!r}")
    out_path = Path(out_path)
    if out_path.suffix not in (".usda", ".usd", ".usdc"):
        raise ValueError(f"{out_path}: expected a .usda / .usd / .usdc file name")
    out_dir = out_path.parent
    out_dir.mkdir(parents=True, exist_ok=True)
    usd_for = _resolve_assets(assets)

    # Asset files first: the stage's references must resolve while we author overs on meshes.
    asset_file: dict[str, Path] = {}
    for obj in scene_map.objects:
        if obj.asset_id in asset_file:
            continue
        dest = out_dir / "assets" / _safe(obj.asset_id)
        src = usd_for(obj.asset_id)
        if src is not None and Path(src).exists():
            src = Path(src).resolve()
            inside = out_dir.resolve() in src.parents
            asset_file[obj.asset_id] = src if inside else _copy_asset(src, dest)
        elif mesh_for is not None:
            asset_file[obj.asset_id] = write_asset_usd(mesh_for(obj.asset_id), dest / f"{_safe(obj.asset_id)}.usda",
                                                       obj.asset_id, obj.category, obj.label)
        else:
            raise ValueError(f"object {obj.object_id}: asset {obj.asset_id!r} has no USD file "
                             f"({src}) and no mesh_for was given to write one")

    tmp = out_dir / f".{out_path.stem}.{os.getpid()}.tmp{out_path.suffix}"
    stage = Usd.Stage.CreateNew(str(tmp))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdPhysics.SetStageKilogramsPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    world.GetPrim().SetCustomDataByKey("assetmap:schema", "assetmap.map/1")
    world.GetPrim().SetCustomDataByKey("assetmap:nObjects", len(scene_map.objects))

    scene = UsdPhysics.Scene.Define(stage, "/World/PhysicsScene")
    scene.CreateGravityDirectionAttr(Gf.Vec3f(0.0, 0.0, -1.0))
    scene.CreateGravityMagnitudeAttr(9.81)

    UsdGeom.Xform.Define(stage, "/World/GroundPlane")
    plane = UsdGeom.Plane.Define(stage, "/World/GroundPlane/CollisionPlane")
    plane.CreateAxisAttr(UsdGeom.Tokens.z)
    plane.CreateWidthAttr(float(ground_size_m))
    plane.CreateLengthAttr(float(ground_size_m))
    plane.CreatePurposeAttr(UsdGeom.Tokens.default_)
    UsdPhysics.CollisionAPI.Apply(plane.GetPrim())

    used: set[str] = set()
    for obj in scene_map.objects:
        name = f"object_{obj.object_id}"
        if name in used:
            raise ValueError(f"map has two objects with id {obj.object_id}")
        used.add(name)
        xf = UsdGeom.Xform.Define(stage, f"/World/{name}")
        prim = xf.GetPrim()
        rel = os.path.relpath(asset_file[obj.asset_id], out_dir).replace(os.sep, "/")
        if not rel.startswith("."):
            rel = "./" + rel
        prim.GetReferences().AddReference(rel)

        T = obj.T_world_object
        xf.ClearXformOpOrder()
        xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*T[:3, 3].tolist()))
        w, x, y, z = quat_wxyz(T[:3, :3])
        xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(float(w), float(x), float(y), float(z)))
        xf.AddScaleOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*obj.scale.tolist()))

        static = _is_static(obj, static_categories)
        body = UsdPhysics.RigidBodyAPI.Apply(prim)
        body.CreateRigidBodyEnabledAttr(True)
        body.CreateKinematicEnabledAttr(static)
        UsdPhysics.MassAPI.Apply(prim).CreateMassAttr(float(_mass(obj)))
        _collider(prim, approximation)
        for child in Usd.PrimRange(prim):
            if child != prim and child.IsA(UsdGeom.Mesh):
                _collider(child, approximation)

        labels = UsdSemantics.LabelsAPI.Apply(prim, "class")
        labels.CreateLabelsAttr([obj.category])
        prim.AddAppliedSchema("SemanticsAPI:Semantics")
        prim.CreateAttribute("semantic:Semantics:params:semanticType", Sdf.ValueTypeNames.String).Set("class")
        prim.CreateAttribute("semantic:Semantics:params:semanticData", Sdf.ValueTypeNames.String).Set(obj.category)

        corners = obj.box.corners()
        prim.CreateAttribute("boundingBoxMin", Sdf.ValueTypeNames.Float3, custom=True).Set(
            Gf.Vec3f(*corners.min(0).tolist()))
        prim.CreateAttribute("boundingBoxMax", Sdf.ValueTypeNames.Float3, custom=True).Set(
            Gf.Vec3f(*corners.max(0).tolist()))
        for attr, typ, value in [
            ("assetmap:objectId", Sdf.ValueTypeNames.Int, int(obj.object_id)),
            ("assetmap:assetId", Sdf.ValueTypeNames.String, obj.asset_id),
            ("assetmap:category", Sdf.ValueTypeNames.String, obj.category),
            ("assetmap:label", Sdf.ValueTypeNames.String, obj.label),
            ("assetmap:confidence", Sdf.ValueTypeNames.Float, float(obj.confidence)),
            ("assetmap:boxCenter", Sdf.ValueTypeNames.Double3, Gf.Vec3d(*obj.box.center.tolist())),
            ("assetmap:boxSize", Sdf.ValueTypeNames.Double3, Gf.Vec3d(*obj.box.size.tolist())),
            ("assetmap:boxYaw", Sdf.ValueTypeNames.Double, float(obj.box.yaw)),
        ]:
            prim.CreateAttribute(attr, typ, custom=True).Set(value)
    if scene_map.structure:
        from assetmap.export.structure import add_structure_to_stage

        add_structure_to_stage(stage, scene_map.structure)
    stage.GetRootLayer().Save()
    del stage
    os.replace(tmp, out_path)
    log.info("wrote %s (%d objects, %d assets)", out_path, len(scene_map.objects), len(asset_file))
    return out_path


def _collider(prim: Any, approximation: str) -> None:
    from pxr import UsdPhysics

    UsdPhysics.CollisionAPI.Apply(prim).CreateCollisionEnabledAttr(True)
    UsdPhysics.MeshCollisionAPI.Apply(prim).CreateApproximationAttr(approximation)


def _get(prim: Any, name: str, default: Any = None) -> Any:
    attr = prim.GetAttribute(name)
    if not attr or not attr.HasAuthoredValue():
        return default
    return attr.Get()


def _reference_path(prim: Any) -> str | None:
    refs = prim.GetMetadata("references")
    if refs is None:
        return None
    items = list(refs.prependedItems) + list(refs.appendedItems) + list(refs.explicitItems)
    return items[0].assetPath if items else None


def read_map_usd(path: str | Path) -> list[dict[str, Any]]:
    """The objects of a ``map.usda`` as plain dicts, in prim order.

    Each dict has ``prim_path``, ``object_id``, ``asset_ref`` (as authored, relative),
    ``asset_path`` (absolute), ``T_world_object`` ((4, 4) rigid pose, no scale),
    ``scale`` ((3,)), ``category``, ``label``, ``labels`` (LabelsAPI ``class``),
    ``semantic_type`` / ``semantic_data`` (Isaac Sim attributes), ``asset_id``,
    ``confidence``, ``bbox_min`` / ``bbox_max`` ((3,) world), ``mass_kg``, ``static``,
    ``approximation``, ``box`` (the map's oriented box: center, size, yaw).
    """
    from pxr import Usd, UsdGeom, UsdPhysics, UsdSemantics

    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: USD file not found")
    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise ValueError(f"{path}: not a USD stage")
    if UsdGeom.GetStageUpAxis(stage) != UsdGeom.Tokens.z or UsdGeom.GetStageMetersPerUnit(stage) != 1.0:
        raise ValueError(f"{path}: expected upAxis Z and metersPerUnit 1")
    world = stage.GetPrimAtPath("/World")
    if not world:
        raise ValueError(f"{path}: no /World prim")
    out = []
    for prim in world.GetChildren():
        if not prim.GetName().startswith("object_"):
            continue
        t = np.array(_get(prim, "xformOp:translate", (0.0, 0.0, 0.0)), dtype=np.float64)
        q = _get(prim, "xformOp:orient")
        R = np.eye(3) if q is None else from_quat_wxyz([q.GetReal(), *q.GetImaginary()])
        scale = np.array(_get(prim, "xformOp:scale", (1.0, 1.0, 1.0)), dtype=np.float64)
        ref = _reference_path(prim)
        labels_api = UsdSemantics.LabelsAPI(prim, "class")
        labels = list(labels_api.GetLabelsAttr().Get() or []) if labels_api.GetLabelsAttr() else []
        body = UsdPhysics.RigidBodyAPI(prim)
        out.append({
            "prim_path": str(prim.GetPath()),
            "object_id": int(_get(prim, "assetmap:objectId", int(prim.GetName().split("_")[-1]))),
            "asset_ref": ref,
            "asset_path": str((path.parent / ref).resolve()) if ref else None,
            "T_world_object": make_transform(R, t),
            "scale": scale,
            "asset_id": _get(prim, "assetmap:assetId", ""),
            "category": _get(prim, "assetmap:category", labels[0] if labels else ""),
            "label": _get(prim, "assetmap:label", ""),
            "labels": [str(v) for v in labels],
            "semantic_type": _get(prim, "semantic:Semantics:params:semanticType"),
            "semantic_data": _get(prim, "semantic:Semantics:params:semanticData"),
            "confidence": float(_get(prim, "assetmap:confidence", 1.0)),
            "bbox_min": np.array(_get(prim, "boundingBoxMin", (0, 0, 0)), dtype=np.float64),
            "bbox_max": np.array(_get(prim, "boundingBoxMax", (0, 0, 0)), dtype=np.float64),
            "mass_kg": _get(prim, "physics:mass"),
            "static": bool(body.GetKinematicEnabledAttr().Get()) if body else False,
            "approximation": _get(prim, "physics:approximation"),
            "box": {
                "center": list(_get(prim, "assetmap:boxCenter", (0, 0, 0))),
                "size": list(_get(prim, "assetmap:boxSize", (0, 0, 0))),
                "yaw": float(_get(prim, "assetmap:boxYaw", yaw_of(R))),
            },
        })
    return out


def mesh_from_usd(path: str | Path) -> trimesh.Trimesh:
    """All meshes under an asset USD's default prim, in that prim's frame, as one mesh.

    Polygons are fan-triangulated; the default prim's own transform is not applied (a
    map's object prim replaces it with the object's pose).
    """
    from pxr import Usd, UsdGeom

    path = Path(path)
    stage = Usd.Stage.Open(str(path)) if path.exists() else None
    if stage is None:
        raise ValueError(f"{path}: cannot open asset USD")
    root = stage.GetDefaultPrim() or next(iter(stage.GetPseudoRoot().GetChildren()), None)
    if root is None:
        raise ValueError(f"{path}: asset USD has no prims")
    mpu = UsdGeom.GetStageMetersPerUnit(stage)
    cache = UsdGeom.XformCache()
    parts = []
    for prim in Usd.PrimRange(root):
        if not prim.IsA(UsdGeom.Mesh):
            continue
        mesh = UsdGeom.Mesh(prim)
        pts = np.asarray(mesh.GetPointsAttr().Get(), dtype=np.float64).reshape(-1, 3)
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get(), dtype=np.int64)
        idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), dtype=np.int64)
        if len(pts) == 0 or len(counts) == 0:
            continue
        M = np.asarray(cache.ComputeRelativeTransform(prim, root)[0], dtype=np.float64)  # row-vector form
        pts = pts @ M[:3, :3] + M[3, :3]
        tris = []
        start = 0
        for c in counts:
            face = idx[start:start + c]
            tris.extend([face[0], face[k], face[k + 1]] for k in range(1, c - 1))
            start += c
        parts.append(trimesh.Trimesh(pts * mpu, np.asarray(tris, dtype=np.int64), process=False))
    if not parts:
        raise ValueError(f"{path}: asset USD holds no mesh")
    return trimesh.util.concatenate(parts)


def load_map_usd(path: str | Path) -> tuple[SceneMap, Callable[[str], trimesh.Trimesh]]:
    """A map and its meshes from a ``map.usda`` alone (meshes read from the referenced asset USDs).

    Returns the :class:`SceneMap` (boxes recomputed from the meshes) and an
    ``asset_id -> mesh`` callable to settle or render it with.
    """
    records = read_map_usd(path)
    meshes: dict[str, trimesh.Trimesh] = {}
    objects = []
    for r in records:
        if not r["asset_path"]:
            raise ValueError(f"{path}: {r['prim_path']} references no asset")
        asset_id = r["asset_id"] or Path(r["asset_path"]).stem
        if asset_id not in meshes:
            meshes[asset_id] = mesh_from_usd(r["asset_path"])
        T, s = r["T_world_object"], r["scale"]
        verts = np.asarray(meshes[asset_id].vertices) * s @ T[:3, :3].T + T[:3, 3]
        box = OrientedBox.from_points(verts, yaw=yaw_of(T[:3, :3]))
        objects.append(MapObject(
            object_id=r["object_id"], asset_id=asset_id, category=r["category"], label=r["label"],
            T_world_object=T, scale=s, box=box, confidence=r["confidence"],
            asset_path=r["asset_ref"] or "",
            provenance={"physics": {"mass_kg": r["mass_kg"], "static": r["static"]}}))
    return SceneMap(objects=objects, metadata={"source": str(path)}), meshes.__getitem__
