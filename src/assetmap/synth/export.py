"""Write a synthetic scene as GLB (one mesh, face colours) and USDA (structure + objects)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from assetmap.geometry.se3 import quat_wxyz
from assetmap.io.atomic import atomic_write_bytes, atomic_write_text
from assetmap.synth.scenes import Scene

# glTF is y up; the scene is z up.
_Z_UP_TO_Y_UP = np.array([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)


def write_scene_glb(scene: Scene, path: str | Path) -> Path:
    """The whole scene (structure + objects) as one GLB, converted to glTF's y-up axes."""
    mesh = scene.to_trimesh()
    mesh.apply_transform(_Z_UP_TO_Y_UP)
    data = trimesh.exchange.gltf.export_glb(trimesh.Scene(mesh))
    return atomic_write_bytes(path, data)


def _mesh_prim(stage, path: str, mesh: trimesh.Trimesh, glass: np.ndarray | None = None) -> None:
    from pxr import Gf, Sdf, UsdGeom, Vt

    m = UsdGeom.Mesh.Define(stage, path)
    m.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(np.asarray(mesh.vertices, dtype=np.float32)))
    m.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(mesh.faces), 3, dtype=np.int32)))
    m.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(np.asarray(mesh.faces, dtype=np.int32).ravel()))
    m.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    cols = np.asarray(mesh.visual.face_colors)[:, :3].astype(np.float32) / 255.0
    pv = UsdGeom.PrimvarsAPI(m).CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.uniform)
    pv.Set(Vt.Vec3fArray.FromNumpy(cols))
    if glass is not None and glass.any():
        op = UsdGeom.PrimvarsAPI(m).CreatePrimvar("displayOpacity", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform)
        op.Set(Vt.FloatArray.FromNumpy(np.where(glass, 0.25, 1.0).astype(np.float32)))
    lo, hi = mesh.bounds
    m.CreateExtentAttr([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))])


def write_scene_usda(scene: Scene, path: str | Path) -> Path:
    """A USDA stage: ``/World/Structure/*`` meshes and one ``/World/Objects/object_<id>`` Xform
    per object (translate + orient, semantic class label, GT box as ``boundingBoxMin/Max``)."""
    from pxr import Gf, Sdf, Usd, UsdGeom, UsdSemantics

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    world.GetPrim().SetCustomDataByKey("assetmap:scene", scene.name)
    world.GetPrim().SetCustomDataByKey("assetmap:seed", int(scene.seed))
    UsdGeom.Scope.Define(stage, "/World/Structure")
    for part in scene.structure:
        _mesh_prim(stage, f"/World/Structure/{part.name}", part.mesh, part.glass)
    UsdGeom.Scope.Define(stage, "/World/Objects")
    for o in scene.objects:
        xf = UsdGeom.Xform.Define(stage, f"/World/Objects/object_{o.id}")
        t = o.T_world_object[:3, 3]
        q = quat_wxyz(o.T_world_object[:3, :3])
        xf.AddTranslateOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Vec3d(*map(float, t)))
        xf.AddOrientOp(UsdGeom.XformOp.PrecisionDouble).Set(Gf.Quatd(float(q[0]), Gf.Vec3d(*map(float, q[1:]))))
        prim = xf.GetPrim()
        labels = UsdSemantics.LabelsAPI.Apply(prim, "class")
        labels.CreateLabelsAttr().Set([o.category])
        prim.CreateAttribute("semantic:label", Sdf.ValueTypeNames.String).Set(o.label)
        prim.CreateAttribute("assetmap:family", Sdf.ValueTypeNames.String).Set(o.family)
        prim.CreateAttribute("assetmap:asset_id", Sdf.ValueTypeNames.String).Set(o.asset_id or "")
        prim.CreateAttribute("assetmap:variant_of", Sdf.ValueTypeNames.String).Set(o.is_variant_of or "")
        lo, hi = o.mesh.bounds
        prim.CreateAttribute("boundingBoxMin", Sdf.ValueTypeNames.Float3).Set(Gf.Vec3f(*map(float, lo)))
        prim.CreateAttribute("boundingBoxMax", Sdf.ValueTypeNames.Float3).Set(Gf.Vec3f(*map(float, hi)))
        _mesh_prim(stage, f"/World/Objects/object_{o.id}/mesh", o.mesh, o.glass)
    return atomic_write_text(path, stage.GetRootLayer().ExportToString())
