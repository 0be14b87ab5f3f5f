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
    assert settled.objects[0].T_world_object[2, 3] == pytest.approx(0.0, abs=0.005)
    physics = settled.metadata["physics"]
    assert physics["before"]["n_floating"] == 1 and physics["after"]["n_floating"] == 0
    assert physics["before"]["n_interpenetrating_pairs"] == 1 and physics["after"]["n_interpenetrating_pairs"] == 0
    report = json.loads((out / "physics.json").read_text())
    assert len(report["motions"]) == 2 and report["settle"]["at_rest"]
    assert (out / "assets" / "box_table" / "box_table.usda").is_file()
    assert "@./assets/box_chair/box_chair.usda@" in (out / "map.usda").read_text()
    assert any((library.root / ".collision").glob("box_chair-*.obj"))  # colliders cached beside the library


def test_settle_command_rejects_a_folder_without_catalog(tmp_path):
    SceneMap([]).save(tmp_path / "map.json")
    assert main(["settle", str(tmp_path / "map.json"), "--assets", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
