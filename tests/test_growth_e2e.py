"""Open-set growth end to end on the small office: a library without storage maps the
bookshelf with an asset made from observation, a second sequence of the same room finds
it again, and the grown library still loads, indexes and renders. Also the SAM 3D
adapter through the whole growth stage with a fake model."""

from __future__ import annotations

import json

import numpy as np
import pytest

from assetmap.assets.library import AssetLibrary, build_library
from assetmap.geometry.boxes import OrientedBox, iou3d

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def ctd_library(tmp_path_factory):
    root = tmp_path_factory.mktemp("ctd")
    build_library(root, categories=["chair", "table", "door"])
    return root


def _storage_box(seq) -> OrientedBox:
    gt = json.loads((seq / "gt" / "objects.json").read_text())["objects"]
    (storage,) = [o for o in gt if o["category"] == "storage"]
    return OrientedBox.from_dict(storage["box"])


def _observed_objects(run_dir):
    scene = json.loads((run_dir / "map.json").read_text())
    return [o for o in scene["objects"] if o["asset_id"].startswith("observed_")]


def test_small_office_grows_the_storage_unit_and_finds_it_again(ctd_library, synth_sequence, tmp_path):
    from assetmap.cli import main
    from assetmap.retrieval.embedder import make_embedder
    from assetmap.retrieval.index import AssetIndex
    from assetmap.synth.sequence import SynthConfig, synthesize

    seq = synth_sequence("small_office", seed=0)
    before = AssetLibrary.load(ctd_library).catalog_hash()
    grown_dir = tmp_path / "grown"
    assert main(["run", str(seq), "--assets", str(ctd_library), "--out", str(tmp_path / "run1"),
                 "--grow-into", str(grown_dir)]) == 0
    assert AssetLibrary.load(ctd_library).catalog_hash() == before  # --grow-into leaves LIB untouched

    report = json.loads((tmp_path / "run1" / "report.json").read_text())
    assets = report["growth"]["assets"]
    assert 1 <= len(assets) <= 3, report["growth"]  # the bookshelf, and maybe clutter (a plant)
    assert all(a["category"] == "unknown" and a["watertight"] and a["faces"] <= 5000 for a in assets)
    assert all(a["refit"] is not None and a["refit"]["fitness"] > 0.8 for a in assets)
    box = _storage_box(seq)
    placed = _observed_objects(tmp_path / "run1")
    assert sorted(o["asset_id"] for o in placed) == sorted(a["asset_id"] for a in assets)
    on_storage = max(placed, key=lambda o: iou3d(OrientedBox.from_dict(o["box"]), box))
    assert iou3d(OrientedBox.from_dict(on_storage["box"]), box) >= 0.5
    (grown,) = [a for a in assets if a["asset_id"] == on_storage["asset_id"]]
    # Made at the size of the very points it is refitted to: the refit keeps that scale.
    assert all(np.allclose(o["scale"], 1.0) for o in placed), [o["scale"] for o in placed]

    lib = AssetLibrary.load(grown_dir)
    entry = lib.entry(grown["asset_id"])
    assert entry["source"] == "observed" and entry["observed"]["slot"] == grown["slot_id"]
    assert (grown_dir / entry["files"]["thumbnail.png"]).is_file()
    # The grown library loads, its saved index is fresh (one asset more), and it renders.
    embedder = make_embedder()
    assert AssetIndex.stale_reason(lib, embedder) is None
    index = AssetIndex.load(grown_dir, embedder.name)
    assert sorted(index.asset_ids) == sorted(lib.ids)
    assert len(lib) == len(AssetLibrary.load(ctd_library)) + len(assets)
    assert main(["assets", "sheet", str(grown_dir), "--out", str(tmp_path / "sheet.png"), "--cell-px", "48"]) == 0

    # Another trajectory through the same room, mapped with the grown library (no growth).
    seq2 = tmp_path / "seq2"
    synthesize(SynthConfig(scene="small_office", seed=0, trajectory_seed=1, previews=False, scene_files=False), seq2)
    assert main(["run", str(seq2), "--assets", str(grown_dir), "--out", str(tmp_path / "run2")]) == 0
    again = [o for o in _observed_objects(tmp_path / "run2") if o["asset_id"] == grown["asset_id"]]
    assert len(again) == 1
    assert iou3d(OrientedBox.from_dict(again[0]["box"]), _storage_box(seq2)) >= 0.5
    assert "growth" not in json.loads((tmp_path / "run2" / "report.json").read_text())


def test_sam3d_through_the_growth_stage_with_a_fake_model(ctd_library, synth_sequence, tmp_path, monkeypatch):
    """The generator protocol end to end: the sam3d backend (availability and loading
    replaced by a fake model that returns the hull of the masked pointmap) is given the
    run's own frames, makes the bookshelf's asset where the bookshelf stands, which is
    written, indexed and refitted like the observed generator's (the hull of a front
    view is too poor a shape for the registration to keep: the real model's is not)."""
    import assetmap.growth.sam3d as sam3d
    from assetmap import backends
    from assetmap.cli import main
    from test_growth import FakeSam3d

    fake = FakeSam3d(quaternion=(0.95, 0.0, 0.3, 0.0), scale=0.7, hull=True)
    made = []
    generate = sam3d.Sam3dGenerator.generate

    def recording(self, observation):
        out = generate(self, observation)
        made.append(out.mesh_world)
        return out

    monkeypatch.setattr(sam3d.Sam3dGenerator, "generate", recording)
    monkeypatch.setattr(sam3d.Sam3dGenerator, "availability", classmethod(lambda cls, config: backends.Availability(True)))
    monkeypatch.setattr(sam3d, "load_pipeline", lambda path, compile_model=False: fake)
    monkeypatch.setattr(sam3d, "weights_request",
                        lambda config: type("W", (), {"require": lambda self: tmp_path / "pipeline.yaml"})())
    seq = synth_sequence("small_office", seed=0)
    assert main(["run", str(seq), "--assets", str(ctd_library), "--out", str(tmp_path / "run"),
                 "--grow-into", str(tmp_path / "grown"), "--generator", "sam3d", "--no-settle"]) == 0
    assert fake.calls and fake.calls[0]["rgba"].shape[-1] == 4
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["growth"]["generated"] >= 1
    assert all(a["generator"] == "sam3d" for a in report["growth"]["assets"])
    rgba = fake.calls[0]["rgba"]
    assert rgba.shape == (480, 640, 4) and (rgba[..., 3] > 0).sum() > 5000  # a full frame and its mask
    # Every asset kept is the sam3d generator's, indexed; one of the meshes the model made
    # (taken from its output axes to the world) stands where the bookshelf does.
    lib = AssetLibrary.load(tmp_path / "grown")
    from assetmap.retrieval.index import AssetIndex

    indexed = AssetIndex.load(tmp_path / "grown", "geometric").asset_ids
    for a in report["growth"]["assets"]:
        assert lib.entry(a["asset_id"])["observed"]["generator"] == "sam3d" and a["asset_id"] in indexed
    assert len(made) == report["growth"]["generated"]
    near = [float(np.linalg.norm(m.bounds.mean(0)[:2] - _storage_box(seq).center[:2])) for m in made]
    assert min(near) < 0.25, near
