"""The on-disk asset library: build, catalog, GLB/USD round trips, importing, bad input."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import pytest
import trimesh

from assetmap.assets.library import (
    T_ZUP_FROM_GLTF,
    AssetLibrary,
    build_library,
    import_folder_catalog,
)
from assetmap.assets.procedural import generate, library_specs

FURNITURE = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "furniture"


@pytest.fixture(scope="session")
def lib0(tmp_path_factory) -> AssetLibrary:
    return build_library(tmp_path_factory.mktemp("lib0"), seed=0)


def test_catalog_hash_deterministic(lib0, tmp_path):
    again = build_library(tmp_path / "again", seed=0)
    other = build_library(tmp_path / "other", seed=1)
    assert again.catalog_hash() == lib0.catalog_hash()
    assert other.catalog_hash() != lib0.catalog_hash()
    assert AssetLibrary.load(lib0.root).catalog_hash() == lib0.catalog_hash()
    # Paths in the catalog are relative: the hash does not depend on where the library lives.
    assert json.loads((lib0.root / "catalog.json").read_text())["assets"][0]["mesh"].startswith("meshes/")


def test_category_counts(lib0):
    lib = AssetLibrary.load(lib0.root)
    assert len(lib.by_category("chair")) >= 27
    assert len(lib.by_category("table")) >= 24
    assert sum(len(lib.by_category(c)) for c in ("door", "monitor", "other")) >= 7
    assert len(lib.by_category("storage")) >= 5
    assert "office_chair_00" in lib and "nope" not in lib
    assert lib["round_table_00"].params["symmetry"] == "inf"
    with pytest.raises(KeyError, match="nope"):
        lib["nope"]


def test_glb_round_trip_geometry_and_colours(lib0):
    lib = AssetLibrary.load(lib0.root)
    for asset_id, family, params in library_specs(0):
        ref = generate(family, params).mesh
        m = lib.mesh(asset_id)
        assert m.vertices.shape == ref.vertices.shape, asset_id
        np.testing.assert_allclose(m.vertices, ref.vertices, atol=1e-5, err_msg=asset_id)
        np.testing.assert_array_equal(m.faces, ref.faces)
        np.testing.assert_array_equal(m.visual.face_colors, ref.visual.face_colors, err_msg=asset_id)
        np.testing.assert_allclose(m.extents, lib[asset_id].extents, atol=1e-4)
        assert abs(m.bounds[0, 2]) < 1e-5
    door_params = next(p for aid, _, p in library_specs(0) if aid == "door_00")
    np.testing.assert_array_equal(lib.mesh("door_00").metadata["glass"], generate("door", door_params).glass)
    assert lib.mesh("door_00").metadata["glass"].sum() > 0 and lib.mesh("door_01").metadata["glass"].sum() == 0


def test_glb_file_is_gltf_y_up(lib0):
    # Read without our conversion: glTF axes, so the tall axis of a door is +Y.
    raw = trimesh.load(lib0.root / "meshes" / "door_01.glb", force="mesh", process=False)
    assert np.argmax(raw.extents) == 1 and raw.bounds[0, 1] == pytest.approx(0.0, abs=1e-5)


def test_usd_reads_back(lib0):
    from pxr import Usd, UsdGeom

    for asset in list(lib0)[::5] + [lib0["door_00"]]:
        stage = Usd.Stage.Open(str(asset.usd_path))
        assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
        assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
        prim = stage.GetDefaultPrim()
        assert prim and prim.GetAttribute("assetmap:category").Get() == asset.category
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(prim.GetPath().AppendChild("mesh")))
        ref = lib0.mesh(asset.asset_id)
        assert len(mesh.GetPointsAttr().Get()) == len(ref.vertices)
        assert len(mesh.GetFaceVertexIndicesAttr().Get()) == 3 * len(ref.faces)
        colors = np.array(UsdGeom.PrimvarsAPI(mesh).GetPrimvar("displayColor").Get())
        assert colors.shape == (len(ref.faces), 3)
        np.testing.assert_allclose(colors * 255, ref.visual.face_colors[:, :3], atol=0.6)
        ext = np.array(mesh.GetExtentAttr().Get())
        np.testing.assert_allclose(ext[1] - ext[0], asset.extents, atol=1e-4)
    door_stage = Usd.Stage.Open(str(lib0["door_00"].usd_path))
    subsets = UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Mesh(door_stage.GetPrimAtPath("/door_00/mesh")))
    assert [s.GetPrim().GetName() for s in subsets] == ["glass"]
    assert len(subsets[0].GetIndicesAttr().Get()) == int(lib0.mesh("door_00").metadata["glass"].sum())


def _y_up_chair() -> trimesh.Trimesh:
    """A glTF-style (+Y up, front +Z) blocky chair: seat, back at -Z, 1.0 m tall, off-centre."""
    seat = trimesh.creation.box([0.5, 0.45, 0.5], trimesh.transformations.translation_matrix([3, 0.225, 1]))
    back = trimesh.creation.box([0.5, 0.55, 0.06], trimesh.transformations.translation_matrix([3, 0.725, 0.78]))
    m = trimesh.util.concatenate([seat, back])
    m.visual.face_colors = np.tile([200, 30, 40, 255], (len(m.faces), 1))
    return m


def test_import_y_up_glb(tmp_path):
    path = tmp_path / "chair.glb"
    path.write_bytes(_y_up_chair().export(file_type="glb"))
    lib = AssetLibrary.create(tmp_path / "lib")
    a = lib.import_mesh(path, "chair", label="test chair")
    m = lib.mesh(a.asset_id)
    np.testing.assert_allclose(m.extents, [0.5, 0.5, 1.0], atol=1e-5)  # z up now
    assert m.bounds[0, 2] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(m.bounds.mean(axis=0)[:2], 0.0, atol=1e-6)
    high = m.vertices[:, 2] > 0.6  # the back was at -Z in glTF: behind the seat, at -x here
    assert m.vertices[high, 0].mean() < -0.15
    assert tuple(m.visual.face_colors[0]) == (200, 30, 40, 255)
    again = AssetLibrary.load(lib.root)
    assert again[a.asset_id].label == "test chair" and again[a.asset_id].params["up_axis"] == "y"
    b = again.import_mesh(path, "chair")  # same stem: a new id
    assert b.asset_id != a.asset_id and len(AssetLibrary.load(lib.root)) == 2
    with pytest.raises(ValueError, match="already in library"):
        again.import_mesh(path, "chair", asset_id=a.asset_id)


def test_import_rotation_matches_conversion():
    # glTF +Y -> +Z (up), glTF +Z -> +X (front).
    R = T_ZUP_FROM_GLTF[:3, :3]
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, 1])
    np.testing.assert_allclose(R @ [0, 0, 1], [1, 0, 0])
    assert np.linalg.det(R) == pytest.approx(1.0)


def test_import_bad_inputs(tmp_path):
    lib = AssetLibrary.create(tmp_path / "lib")
    empty = tmp_path / "empty.obj"
    empty.write_text("# nothing\nv 0 0 0\n")
    with pytest.raises(ValueError, match=r"empty\.obj.*empty"):
        lib.import_mesh(empty, "chair")
    nan = tmp_path / "nan.obj"
    nan.write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    with pytest.raises(ValueError, match=r"nan\.obj.*non-finite"):
        lib.import_mesh(nan, "chair")
    cm = tmp_path / "cm_table.ply"
    trimesh.creation.box([120.0, 80.0, 75.0]).export(cm)
    with pytest.raises(ValueError, match=r"cm_table\.ply.*scale=0\.01"):
        lib.import_mesh(cm, "table")
    a = lib.import_mesh(cm, "table", scale=0.01)
    np.testing.assert_allclose(a.extents, [1.2, 0.8, 0.75], atol=1e-6)  # .ply: z up already
    garbage = tmp_path / "broken.glb"
    garbage.write_bytes(b"glTF\x02\x00\x00\x00garbage")
    with pytest.raises(ValueError, match=r"broken\.glb"):
        lib.import_mesh(garbage, "chair")
    with pytest.raises(ValueError, match="missing.glb"):
        lib.import_mesh(tmp_path / "missing.glb", "chair")
    with pytest.raises(ValueError, match="unknown category"):
        lib.import_mesh(cm, "spaceship", scale=0.01)
    assert len(AssetLibrary.load(lib.root)) == 1


def test_load_bad_catalogs(tmp_path, lib0, caplog):
    with pytest.raises(ValueError, match="not found"):
        AssetLibrary.load(tmp_path / "nowhere")
    (tmp_path / "nocat").mkdir()
    with pytest.raises(ValueError, match=r"nocat/catalog\.json.*not found"):
        AssetLibrary.load(tmp_path / "nocat")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "catalog.json").write_text("{ not json")
    with pytest.raises(ValueError, match=r"bad/catalog\.json.*not valid JSON"):
        AssetLibrary.load(bad)
    (bad / "catalog.json").write_text(json.dumps({"schema": "other/9", "assets": []}))
    with pytest.raises(ValueError, match="unsupported catalog schema"):
        AssetLibrary.load(bad)
    (bad / "catalog.json").write_text(json.dumps([1, 2]))
    with pytest.raises(ValueError, match="'assets' list"):
        AssetLibrary.load(bad)
    # Missing mesh files and malformed entries: warn and skip, with a count.
    cat = json.loads((lib0.root / "catalog.json").read_text())
    cat["assets"][0]["mesh"] = "meshes/gone.glb"
    del cat["assets"][1]["category"]
    cat["assets"].append("junk")
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "meshes").symlink_to(lib0.root / "meshes")
    (partial / "catalog.json").write_text(json.dumps(cat))
    with caplog.at_level(logging.WARNING):
        lib = AssetLibrary.load(partial)
    assert len(lib) == len(lib0) - 2 and len(lib.skipped) == 3
    assert "skipped 3 of" in caplog.text and "gone.glb" in caplog.text


@pytest.mark.skipif(not (FURNITURE / "catalog.json").is_file(), reason="shared furniture data not present")
def test_import_real_furniture(tmp_path):
    lib = AssetLibrary.create(tmp_path / "lib")
    src = json.loads((FURNITURE / "catalog.json").read_text())["models"]
    added = import_folder_catalog(FURNITURE, lib, limit=4)
    assert len(added) == 4
    for a, m in zip(added, src[:4], strict=True):
        # glTF extents [x, y (up), z] become ours [z, x, y]: up is z, height preserved.
        ex = np.array(m["extents_m"])
        np.testing.assert_allclose(a.extents, [ex[2], ex[0], ex[1]], atol=0.01, err_msg=m["file"])
        mesh = lib.mesh(a.asset_id)
        assert mesh.bounds[0, 2] == pytest.approx(0.0, abs=1e-5)
        assert a.params["third_party"]["licence"] == m["licence"]
    assert added[0].category == "storage" and added[2].label in ("stool", "chair")
    assert (lib.root / "third_party" / "ATTRIBUTION.md").is_file()
    assert len(AssetLibrary.load(lib.root)) == 4
