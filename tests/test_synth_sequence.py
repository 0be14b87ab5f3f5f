"""`assetmap synth` end to end: the folder it writes reads back and agrees with itself."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from assetmap.cli import main
from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.camera import unproject_depth
from assetmap.io.folder import FolderSource, load_gt_objects


def _digest(seq) -> str:
    h = hashlib.sha256()
    for name in sorted(p.relative_to(seq).as_posix() for p in seq.rglob("*.png") if p.parent.name in ("rgb", "depth")):
        h.update((seq / name).read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def clean_seq(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "office"
    assert main(["synth", "--scene", "small_office", "--seed", "3", "--out", str(out), "--frames", "6", "--clean"]) == 0
    return out


def test_files_written(clean_seq):
    for rel in ("sequence.json", "gt/objects.json", "gt/poses.json", "scene.usda", "scene.glb",
                "preview.png", "frames.png", "synth_config.json", "rgb/000005.png", "gt/instances/000005.png"):
        assert (clean_seq / rel).is_file(), rel


def test_clean_sequence_is_consistent(clean_seq):
    src = FolderSource(clean_seq)
    objects = {o["id"]: o for o in load_gt_objects(clean_seq)}
    assert len(src) == 6
    gt = src.gt_poses()
    checked = 0
    for k, frame in enumerate(src):
        assert np.allclose(frame.T_world_cam, gt[k])  # --clean: no odometry drift
        inst = src.instance_mask(k)
        for i in np.unique(inst):
            if i == 0 or np.count_nonzero(inst == i) < 100:
                continue
            box = OrientedBox.from_dict(objects[int(i)]["box"])
            pts = unproject_depth(frame.depth_m, src.intrinsics, mask=inst == i, T_world_cam=frame.T_world_cam)
            # mm quantisation of the PNG depth.
            assert box.contains(pts, margin=0.01).mean() > 0.995
            checked += 1
    assert checked >= 3


def test_usd_has_every_object(clean_seq):
    from pxr import Usd

    stage = Usd.Stage.Open(str(clean_seq / "scene.usda"))
    prims = [p for p in stage.GetPrimAtPath("/World/Objects").GetChildren()]
    assert len(prims) == len(load_gt_objects(clean_seq))
    p = prims[0]
    assert p.GetAttribute("boundingBoxMax").Get() is not None
    assert p.GetAttribute("semantics:labels:class").Get()[0] in {"chair", "table", "door", "storage", "clutter", "monitor", "other"}


@pytest.mark.slow
def test_noisy_run_deterministic_and_drifting(tmp_path):
    args = ["synth", "--scene", "small_office", "--seed", "4", "--frames", "3"]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    assert main(["synth", "--scene", "small_office", "--seed", "5", "--frames", "3", "--out", str(tmp_path / "c")]) == 0
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b") != _digest(tmp_path / "c")
    src = FolderSource(tmp_path / "a")
    gt = src.gt_poses()
    odo = np.array([f.T_world_cam for f in src])
    assert np.allclose(odo[0], gt[0]) and not np.allclose(odo[-1], gt[-1])


def test_cli_bad_input(tmp_path):
    assert main(["synth", "--out", str(tmp_path / "x"), "--frames", "0"]) == 2
    assert main(["synth", "--out", str(tmp_path / "x"), "--variant-fraction", "2"]) == 2
