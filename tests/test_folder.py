"""The sequence folder format: round trip, interrupted writes, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.io.folder import (
    FolderSequenceWriter,
    FolderSource,
    encode_depth,
    load_gt_objects,
    write_gt_objects,
)
from assetmap.io.source import FrameSource
from assetmap.types import Frame

K = CameraIntrinsics(32, 24, 30.0, 30.0, 16.0, 12.0)


def _frame(i: int, rng: np.random.Generator) -> Frame:
    depth = rng.uniform(0.3, 5.0, K.shape).astype(np.float32)
    depth[0, :5] = 0.0
    T = np.eye(4)
    T[:3, 3] = [0.1 * i, -0.2 * i, 0.4]
    rgb = rng.integers(0, 256, (*K.shape, 3), dtype=np.uint8)
    return Frame(index=i, stamp=0.5 * i, rgb=rgb, depth_m=depth, intrinsics=K, T_world_cam=T)


def _write(tmp_path, n=4, close=True):
    rng = np.random.default_rng(0)
    frames = [_frame(i, rng) for i in range(n)]
    w = FolderSequenceWriter(tmp_path / "seq", K, name="t", source="unit")
    for f in frames:
        gt = f.T_world_cam.copy()
        gt[0, 3] += 0.01
        w.write(f, T_world_cam_gt=gt, instances=(f.depth_m > 2).astype(np.uint16) * 7)
    if close:
        w.close()
    return frames, w


def test_round_trip(tmp_path):
    frames, _ = _write(tmp_path)
    src = FolderSource(tmp_path / "seq")
    assert isinstance(src, FrameSource)
    assert len(src) == 4 and src.intrinsics == K
    for f, g in zip(frames, src, strict=True):
        assert np.array_equal(f.rgb, g.rgb)
        # Millimetre quantisation.
        assert np.abs(f.depth_m - g.depth_m).max() <= 0.0005 + 1e-6
        assert np.array_equal(g.depth_m == 0, f.depth_m == 0)
        assert np.allclose(f.T_world_cam, g.T_world_cam)
        assert g.stamp == pytest.approx(f.stamp)
    gt = src.gt_poses()
    assert gt.shape == (4, 4, 4) and gt[2, 0, 3] == pytest.approx(frames[2].T_world_cam[0, 3] + 0.01)
    inst = src.instance_mask(1)
    assert inst.dtype == np.uint16 and set(np.unique(inst)) <= {0, 7}
    assert not (tmp_path / "seq" / "frames.jsonl").exists()


def test_stride_and_max_frames(tmp_path):
    frames, _ = _write(tmp_path, n=7)
    src = FolderSource(tmp_path / "seq", stride=2, max_frames=3)
    got = [f.index for f in src]
    assert got == [0, 2, 4] and len(src) == 3
    assert np.allclose(src.gt_poses()[1][:3, 3], frames[2].T_world_cam[:3, 3] + [0.01, 0, 0])


def test_interrupted_writer_is_readable(tmp_path):
    _write(tmp_path, n=3, close=False)
    meta = json.loads((tmp_path / "seq" / "sequence.json").read_text())
    assert meta["complete"] is False and meta["frames"] == []
    # A half-written journal line at the end (the crash) is ignored.
    with open(tmp_path / "seq" / "frames.jsonl", "a") as f:
        f.write('{"index": 3, "rgb": "rgb/0000')
    with pytest.raises(ValueError, match=r"sequence\.json: the sequence is incomplete.*3 frames.*allow_incomplete"):
        FolderSource(tmp_path / "seq")
    src = FolderSource(tmp_path / "seq", allow_incomplete=True)
    assert len(src) == 3 and not src.complete
    assert [f.index for f in src] == [0, 1, 2]


def test_encode_depth_limits():
    d = np.array([[0.0, -1.0, np.nan, np.inf, 1.2344, 70.0]], dtype=np.float32)
    assert encode_depth(d).tolist() == [[0, 0, 0, 0, 1234, 0]]


def test_gt_objects_round_trip_and_errors(tmp_path):
    objs = [{"id": 1, "category": "chair", "label": "stool", "box": {"center": [0, 0, 0.2], "size": [1, 1, 0.4], "yaw": 0.3}}]
    write_gt_objects(tmp_path / "gt" / "objects.json", objs)
    assert load_gt_objects(tmp_path)[0]["label"] == "stool"
    with pytest.raises(ValueError, match="no 'box'"):
        write_gt_objects(tmp_path / "x.json", [{"id": 1, "category": "chair"}])
    (tmp_path / "bad.json").write_text('{"schema": "other"}')
    with pytest.raises(ValueError, match="bad.json.*schema"):
        load_gt_objects(tmp_path / "bad.json")
    with pytest.raises(ValueError, match="not found"):
        load_gt_objects(tmp_path / "missing.json")


def test_errors_name_file_and_frame(tmp_path):
    _write(tmp_path, n=3)
    seq = tmp_path / "seq"
    (seq / "depth" / "000001.png").unlink()
    with pytest.raises(ValueError, match=r"frame 1.*000001\.png.*not found"):
        list(FolderSource(seq))
    (seq / "rgb" / "000002.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"frame 2.*000002\.png: not a PNG file"):
        FolderSource(seq)[2]
    Image.fromarray(np.zeros((10, 10, 3), np.uint8)).save(seq / "rgb" / "000000.png")
    with pytest.raises(ValueError, match=r"frame 0.*10x10.*32x24"):
        FolderSource(seq)[0]


def test_bad_sequence_files(tmp_path):
    with pytest.raises(ValueError, match="not found"):
        FolderSource(tmp_path / "nope")
    (tmp_path / "s").mkdir()
    with pytest.raises(ValueError, match="sequence file not found"):
        FolderSource(tmp_path / "s")
    (tmp_path / "s" / "sequence.json").write_text("{bad json")
    with pytest.raises(ValueError, match="not valid JSON"):
        FolderSource(tmp_path / "s")
    (tmp_path / "s" / "sequence.json").write_text(json.dumps({"schema": "assetmap.sequence/1", "frames": []}))
    with pytest.raises(ValueError, match="intrinsics"):
        FolderSource(tmp_path / "s")
    _write(tmp_path, n=1)
    with pytest.raises(ValueError, match="stride"):
        FolderSource(tmp_path / "seq", stride=0)


def test_writer_rejects_size_mismatch(tmp_path):
    w = FolderSequenceWriter(tmp_path / "seq", CameraIntrinsics(16, 12, 10, 10, 8, 6))
    with pytest.raises(ValueError, match="size"):
        w.write(_frame(0, np.random.default_rng(0)))
    w.close()


def test_background_writer_matches_foreground(tmp_path):
    rng = np.random.default_rng(1)
    frames = [_frame(i, rng) for i in range(5)]
    for name, bg in (("fg", False), ("bg", True)):
        with FolderSequenceWriter(tmp_path / name, K, background=bg) as w:
            for f in frames:
                w.write(f, instances=np.full(K.shape, 3, np.uint16))
    a, b = FolderSource(tmp_path / "fg"), FolderSource(tmp_path / "bg")
    assert len(a) == len(b) == 5
    for fa, fb in zip(a, b, strict=True):
        assert np.array_equal(fa.rgb, fb.rgb) and np.array_equal(fa.depth_m, fb.depth_m)
    assert (b.instance_mask(4) == 3).all()
