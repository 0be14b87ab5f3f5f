"""``assetmap settle``: a map and a library in, a settled map, USD and report out."""

from __future__ import annotations

import json

import pytest

from assetmap.cli import main
from assetmap.physics.scenes import BOX_ASSETS, make_object
from assetmap.types import SceneMap


@pytest.fixture()
def library(tmp_path):
    from assetmap.assets.library import AssetLibrary

    lib = AssetLibrary.create(tmp_path / "lib")
    for asset_id in ("box_table", "box_chair"):
        category, label, build = BOX_ASSETS[asset_id]
        lib.add_mesh(asset_id, build(), category, label, {}, source="test", save=False)
    lib.save()
    return lib


def test_settle_command_writes_settled_map_usd_and_report(tmp_path, library):
    scene = SceneMap([make_object(0, "box_table", 0.0, 0.0, 0.10), make_object(1, "box_chair", 0.775, 0.0, 0.0)])
    scene.save(tmp_path / "map.json")
    out = tmp_path / "settled"
    assert main(["settle", str(tmp_path / "map.json"), "--assets", str(library.root), "--out", str(out)]) == 0

    settled = SceneMap.load(out / "map.json")
    assert settled.objects[0].T_world_object[2, 3] == pytest.approx(0.0, abs=1e-6)
    physics = settled.metadata["physics"]
    assert physics["before"]["n_floating"] == 1 and physics["after"]["n_floating"] == 0
    assert physics["before"]["n_interpenetrating_pairs"] == 1 and physics["after"]["n_interpenetrating_pairs"] == 0
    assert physics["settle"]["max_translation_m"] == pytest.approx(0.10, abs=0.01)
    report = json.loads((out / "physics.json").read_text())
    assert [o["status"] for o in report["objects"]] == ["settled", "settled"] and report["settle"]["at_rest"]
    assert "settle_s" not in (out / "map.json").read_text()
    assert json.loads((out / "timings.json").read_text())["settle"]["settle_s"] > 0
    assert (out / "assets" / "box_table" / "box_table.usda").is_file()
    assert "@./assets/box_chair/box_chair.usda@" in (out / "map.usda").read_text()
    assert any((library.root / ".collision").glob("box_chair-*.obj"))  # colliders cached beside the library


def test_settle_command_reads_slots_and_walls_of_a_run(tmp_path, library):
    import numpy as np

    # The chair's back is 5 cm into the map's wall x = 0; its slot's points say where it is.
    chair = make_object(0, "box_chair", 0.225 - 0.05, 0.0, 0.0)
    chair.provenance["slot_id"] = 7
    wall = {"normal": [1.0, 0.0, 0.0], "offset": 0.0, "u_range": [-2.0, 2.0], "z_range": [0.0, 2.4],
            "n_observations": 5}
    SceneMap([chair], metadata={"walls": [wall], "floor_z": 0.0}).save(tmp_path / "map.json")
    rng = np.random.default_rng(0)
    points = chair.box.center + rng.uniform(-0.5, 0.5, (300, 3)) * chair.box.size
    np.savez(tmp_path / "slots.npz", points=points.astype(np.float32), slot_ids=np.full(300, 7, np.int32))
    out = tmp_path / "settled"
    assert main(["settle", str(tmp_path / "map.json"), "--assets", str(library.root), "--out", str(out),
                 "--no-usd"]) == 0
    report = json.loads((out / "physics.json").read_text())
    assert report["before"]["max_structure_penetration_m"] == pytest.approx(0.05, abs=0.003)
    assert report["after"]["max_structure_penetration_m"] < 0.003
    assert report["objects"][0]["points_fit_before"] is not None
    assert not (out / "map.usda").exists()


def test_settle_command_rejects_a_folder_without_catalog(tmp_path):
    SceneMap([]).save(tmp_path / "map.json")
    assert main(["settle", str(tmp_path / "map.json"), "--assets", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
