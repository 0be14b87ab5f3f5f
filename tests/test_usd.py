"""map.usda: schemas and attributes, pose round-trip against map.json, PyBullet from USD alone."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from assetmap.export.usd import (
    load_map_usd,
    mesh_from_usd,
    read_map_usd,
    write_asset_usd,
    write_map_usd,
)
from assetmap.physics import ColliderCache, DecompositionConfig, SettleConfig, settle
from assetmap.physics.scenes import make_object, mesh_for_box_assets
from assetmap.types import SceneMap

pxr = pytest.importorskip("pxr")


@pytest.fixture(scope="module")
def mesh_for():
    return mesh_for_box_assets()


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    # Convex hulls keep this module fast; the decomposition is tested in test_physics.
    return SettleConfig(cache_dir=tmp_path_factory.mktemp("collision"), decomposition=DecompositionConfig(method="hull"))


@pytest.fixture(scope="module")
def settled(cfg, mesh_for):
    scene = SceneMap([
        make_object(0, "box_table", 0.0, 0.0, 0.0, 0.3),
        make_object(1, "box_chair", 1.1, 0.2, 0.02, 2.5, scale=(1.05, 1.0, 0.95)),
        make_object(2, "box_cabinet", -1.6, 1.2, 0.0, -1.2),
        make_object(7, "box_door", 3.0, -1.0, 0.0, np.pi / 2),
    ], metadata={"scene": "usd-test"})
    return settle(scene, mesh_for, cfg, colliders=ColliderCache(cfg.cache_dir, cfg.decomposition)).scene_map


@pytest.fixture()
def written(tmp_path, settled, mesh_for):
    out = tmp_path / "out"
    settled.save(out / "map.json")
    write_map_usd(settled, out / "map.usda", lambda asset_id: None, mesh_for=mesh_for)
    return out


def test_stage_has_every_prim_schema_and_attribute(written, settled):
    from pxr import Usd, UsdGeom, UsdPhysics, UsdSemantics

    stage = Usd.Stage.Open(str(written / "map.usda"))
    assert stage.GetDefaultPrim().GetPath() == "/World"
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    scene = UsdPhysics.Scene(stage.GetPrimAtPath("/World/PhysicsScene"))
    assert scene and tuple(scene.GetGravityDirectionAttr().Get()) == (0.0, 0.0, -1.0)
    assert scene.GetGravityMagnitudeAttr().Get() == pytest.approx(9.81)
    ground = stage.GetPrimAtPath("/World/GroundPlane/CollisionPlane")
    assert ground.IsA(UsdGeom.Plane) and ground.HasAPI(UsdPhysics.CollisionAPI)
    assert UsdGeom.Plane(ground).GetAxisAttr().Get() == "Z"

    objects = [p for p in stage.GetPrimAtPath("/World").GetChildren() if p.GetName().startswith("object_")]
    assert [p.GetName() for p in objects] == [f"object_{o.object_id}" for o in settled.objects]
    for prim, obj in zip(objects, settled.objects, strict=True):
        assert prim.IsA(UsdGeom.Xform)
        for api in (UsdPhysics.RigidBodyAPI, UsdPhysics.CollisionAPI, UsdPhysics.MeshCollisionAPI, UsdPhysics.MassAPI):
            assert prim.HasAPI(api), (prim, api)
        assert UsdPhysics.MeshCollisionAPI(prim).GetApproximationAttr().Get() == "convexDecomposition"
        mass = UsdPhysics.MassAPI(prim).GetMassAttr().Get()
        assert mass == pytest.approx(obj.provenance["physics"]["mass_kg"], rel=1e-6)
        assert UsdPhysics.RigidBodyAPI(prim).GetKinematicEnabledAttr().Get() == (obj.category == "door")
        assert UsdSemantics.LabelsAPI(prim, "class").GetLabelsAttr().Get() == [obj.category]
        assert prim.GetAttribute("semantic:Semantics:params:semanticType").Get() == "class"
        assert prim.GetAttribute("semantic:Semantics:params:semanticData").Get() == obj.category
        # Isaac Sim's (unregistered here) Semantics schema is authored by name.
        assert "SemanticsAPI:Semantics" in prim.GetMetadata("apiSchemas").ApplyOperations([])
        assert prim.GetAttribute("assetmap:assetId").Get() == obj.asset_id
        assert prim.GetAttribute("assetmap:category").Get() == obj.category
        assert prim.GetAttribute("assetmap:confidence").Get() == pytest.approx(obj.confidence, abs=1e-6)
        corners = obj.box.corners()
        assert np.allclose(prim.GetAttribute("boundingBoxMin").Get(), corners.min(0), atol=1e-6)
        assert np.allclose(prim.GetAttribute("boundingBoxMax").Get(), corners.max(0), atol=1e-6)
        ops = [op.GetOpName() for op in UsdGeom.Xformable(prim).GetOrderedXformOps()]
        assert ops == ["xformOp:translate", "xformOp:orient", "xformOp:scale"]
        assert prim.GetAttribute("xformOp:translate").GetTypeName() == "double3"
        assert prim.GetAttribute("xformOp:orient").GetTypeName() == "quatd"
        # The referenced asset composed: its mesh carries the collider schemas too.
        meshes = [c for c in Usd.PrimRange(prim) if c.IsA(UsdGeom.Mesh)]
        assert meshes and all(m.HasAPI(UsdPhysics.CollisionAPI) for m in meshes)
        # The world transform USD computes equals the map's pose (with scale).
        M = np.asarray(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(0)).T
        S = np.diag([*obj.scale, 1.0])
        np.testing.assert_allclose(M, obj.T_world_object @ S, atol=1e-9)


def test_poses_round_trip_against_map_json(written):
    json_map = SceneMap.load(written / "map.json")
    records = read_map_usd(written / "map.usda")
    assert len(records) == len(json_map.objects)
    for rec, obj in zip(records, json_map.objects, strict=True):
        assert rec["object_id"] == obj.object_id and rec["asset_id"] == obj.asset_id
        np.testing.assert_allclose(rec["T_world_object"], obj.T_world_object, atol=1e-6)
        np.testing.assert_allclose(rec["scale"], obj.scale, atol=1e-6)
        np.testing.assert_allclose(rec["box"]["center"], obj.box.center, atol=1e-6)
        np.testing.assert_allclose(rec["box"]["size"], obj.box.size, atol=1e-6)
        assert rec["label"] == obj.label and rec["labels"] == [obj.category]
        assert not rec["asset_ref"].startswith("/") and rec["asset_ref"].startswith("./assets/")


def test_output_folder_moves_as_a_whole(written, tmp_path):
    from pxr import Usd, UsdGeom

    moved = tmp_path / "elsewhere" / "copy"
    shutil.move(str(written), str(moved))
    stage = Usd.Stage.Open(str(moved / "map.usda"))
    for rec in read_map_usd(moved / "map.usda"):
        assert rec["asset_path"].startswith(str(moved))
        prim = stage.GetPrimAtPath(rec["prim_path"])
        assert any(c.IsA(UsdGeom.Mesh) for c in Usd.PrimRange(prim))


def test_existing_asset_usd_is_copied_next_to_the_map(tmp_path, mesh_for):
    lib = tmp_path / "library" / "usd"
    src = write_asset_usd(mesh_for("box_cabinet"), lib / "box_cabinet.usda", "box_cabinet", "storage", "cabinet")
    scene = SceneMap([make_object(0, "box_cabinet", 0.5, 0.5, 0.0)])
    out = write_map_usd(scene, tmp_path / "out" / "map.usda", {"box_cabinet": src}.get)
    rec = read_map_usd(out)[0]
    assert rec["asset_ref"] == "./assets/box_cabinet/box_cabinet.usda"
    copied = tmp_path / "out" / "assets" / "box_cabinet" / "box_cabinet.usda"
    assert copied.read_bytes() == src.read_bytes()
    mesh = mesh_from_usd(copied)
    np.testing.assert_allclose(mesh.bounds, mesh_for("box_cabinet").bounds, atol=1e-6)


def test_scene_loaded_from_usd_alone_is_at_rest_in_pybullet(written, settled, cfg):
    scene, mesh_for = load_map_usd(written / "map.usda")
    assert [o.asset_id for o in scene.objects] == [o.asset_id for o in settled.objects]
    for a, b in zip(scene.objects, settled.objects, strict=True):
        np.testing.assert_allclose(a.box.center, b.box.center, atol=1e-5)
    result = settle(scene, mesh_for, cfg)
    assert result.at_rest
    assert max(m.translation_m for m in result.motions) < 0.01
    assert max(m.rotation_deg for m in result.motions) < 1.0


def test_missing_asset_and_bad_paths_are_clear_errors(tmp_path, settled):
    with pytest.raises(ValueError, match="has no USD file"):
        write_map_usd(settled, tmp_path / "map.usda", lambda asset_id: None)
    with pytest.raises(ValueError, match="expected a .usda"):
        write_map_usd(settled, tmp_path / "map.txt", lambda asset_id: None)
    with pytest.raises(ValueError, match="not found"):
        read_map_usd(tmp_path / "nope.usda")
