"""`assetmap view`: a run written as a rerun recording, and read back."""

from __future__ import annotations

import json

import numpy as np
import pytest

from assetmap.geometry.boxes import OrientedBox
from assetmap.types import MapObject, SceneMap

rerun = pytest.importorskip("rerun", reason="rerun-sdk (the viz extra) is not installed")


def fake_run(run_dir, seq, library) -> int:
    """A run folder whose map holds the sequence's library objects at their true poses."""
    gt = json.loads((seq / "gt" / "objects.json").read_text())["objects"]
    objects = []
    for o in gt:
        if o.get("asset_id") in library:
            objects.append(MapObject(len(objects), o["asset_id"], o["category"], o["label"],
                                     np.asarray(o["T_world_object"]), np.ones(3), OrientedBox.from_dict(o["box"])))
    SceneMap(objects, {"source": str(seq)}).save(run_dir / "map.json")
    rng = np.random.default_rng(0)
    np.savez(run_dir / "slots.npz", points=rng.normal(size=(50, 3)).astype(np.float32),
             colors=np.zeros((50, 3), np.uint8), slot_ids=np.zeros(50, np.int32), counts=np.ones(50, np.int32))
    return len(objects)


def test_view_writes_a_recording_with_every_entity(library, library_dir, synth_sequence, tmp_path):
    from rerun.chunk import RrdReader

    from assetmap.cli import main

    seq = synth_sequence("small_office", seed=1, frames=24)
    n = fake_run(tmp_path, seq, library)
    assert n > 0
    rc = main(["view", str(tmp_path), "--assets", str(library_dir), "--max-frames", "5"])
    assert rc == 0
    paths = {str(chunk.entity_path) for chunk in RrdReader(tmp_path / "run.rrd").stream()}
    assert {"/world/boxes", "/world/slots", "/world/trajectory", "/world/camera/image/rgb",
            "/world/camera/image/depth"} <= paths
    assert sum(p.startswith("/world/objects/") for p in paths) == n


def test_view_of_a_folder_without_a_map_is_a_clear_error(tmp_path):
    from assetmap.cli import main

    assert main(["view", str(tmp_path)]) == 2
