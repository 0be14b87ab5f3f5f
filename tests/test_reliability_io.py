"""Regression tests of issue 13 (reliability) for the readers, inputs and writers.

One test per defect found by the probe of bad inputs: incomplete sequences (item 3),
depth units (item 4), crashes and errors not naming the file (item 5), and the smaller
defects (item 6). The fixtures are small; the real TUM cabinet is read from
``../shared/data`` when present (never copied into the repository).
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from assetmap.cli import main
from assetmap.io.atomic import atomic_write_bytes, read_json, remove_stale_tmp, write_json
from assetmap.io.folder import FolderSequenceWriter, FolderSource
from assetmap.io.open import open_source
from assetmap.io.rosbag import RosbagSource
from assetmap.io.tum import TumSource
from assetmap.types import Frame
from fuzz import fixtures as fx
from test_io_rosbag import expected_T_world_cam, write_bag
from test_io_tum import FIXTURE, make_tum, needs_fixture


def _patch_json(path: Path, **changes) -> None:
    data = json.loads(path.read_text())
    data.update(changes)
    path.write_text(json.dumps(data))


# --- item 3: a failed convert leaves the sequence incomplete ------------------------------


def test_failed_convert_is_marked_incomplete_and_refused(tmp_path, capsys):
    seq = make_tum(tmp_path / "in", n=6)
    bad = sorted((seq / "depth").glob("*.png"))[3]
    bad.write_bytes(bad.read_bytes()[: len(bad.read_bytes()) // 2])  # cut in half, as in the report
    out = tmp_path / "out"
    assert main(["convert", str(seq), "--out", str(out)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "conversion stopped after 3 frames; the sequence is marked incomplete" in err
    meta = read_json(out / "sequence.json")
    assert meta["complete"] is False and len(meta["frames"]) == 3
    assert bad.name in meta["error"]
    assert not (out / "frames.jsonl").exists()
    with pytest.raises(ValueError, match=r"sequence\.json: the sequence is incomplete.*3 frames.*allow_incomplete"):
        open_source(out)
    src = open_source(out, allow_incomplete=True)
    assert len(src) == 3 and not src.complete
    assert [f.index for f in src] == [0, 1, 2]


def test_writer_marks_incomplete_on_any_exception(tmp_path):
    K = fx.K
    frames = fx.frames()
    with pytest.raises(KeyboardInterrupt), FolderSequenceWriter(tmp_path / "s", K) as w:
        for k, (stamp, T, rgb, depth, _inst) in enumerate(frames[:3]):
            w.write(Frame(k, stamp, rgb, depth, K, T))
        raise KeyboardInterrupt
    meta = read_json(tmp_path / "s" / "sequence.json")
    assert meta["complete"] is False and meta["error"] == "KeyboardInterrupt" and len(meta["frames"]) == 3
    # A clean exit still marks it complete.
    with FolderSequenceWriter(tmp_path / "ok", K) as w:
        w.write(Frame(0, 0.0, frames[0][2], frames[0][3], K, frames[0][1]))
    assert read_json(tmp_path / "ok" / "sequence.json")["complete"] is True


def test_background_write_failure_marks_incomplete(tmp_path, monkeypatch):
    import assetmap.io.folder as folder

    K = fx.K
    frames = fx.frames()
    calls = {"n": 0}
    real = folder._write_png

    def failing(path, array, compress_level=1):
        calls["n"] += 1
        if calls["n"] == 5:  # frame 2's rgb
            raise OSError(28, "No space left on device")
        real(path, array, compress_level)

    monkeypatch.setattr(folder, "_write_png", failing)
    with pytest.raises(OSError), FolderSequenceWriter(tmp_path / "s", K, background=True) as w:
        for k, (stamp, T, rgb, depth, _inst) in enumerate(frames):
            w.write(Frame(k, stamp, rgb, depth, K, T))
    meta = read_json(tmp_path / "s" / "sequence.json")
    assert meta["complete"] is False and "No space left" in meta["error"]
    assert [f["index"] for f in meta["frames"]] == [0, 1]  # only the frames whose images are all on disk


# --- item 4: depth units ----------------------------------------------------------------


def test_folder_source_checks_the_depth_median(tmp_path):
    seq = fx.build_folder(tmp_path)
    _patch_json(seq / "sequence.json", depth_scale=1.0)  # millimetres read as metres
    with pytest.raises(ValueError, match=r"000000\.png.*median depth 2\d{3}\.\d m looks like millimetres"):
        list(FolderSource(seq))


@pytest.mark.parametrize(("scale", "likely"), [(5000.0, "1000 units per metre \\(millimetres\\), not 5000"),
                                               (200.0, "1000 units per metre \\(millimetres\\), not 200")])
def test_folder_depth_scale_off_by_5x_is_refused(tmp_path, scale, likely):
    seq = fx.build_folder(tmp_path)
    src = FolderSource(seq)
    list(src)
    assert src.unit_check.verdict == "ok"
    _patch_json(seq / "sequence.json", depth_scale=scale)
    with pytest.raises(ValueError, match=f"depth looks 5.0x too .*the likely depth scale is {likely}; "
                                         r"fix depth_scale in .*sequence\.json"):
        list(FolderSource(seq))


@pytest.mark.parametrize("build", ["scannet", "7scenes"])
def test_scannet_and_sevenscenes_check_the_scale_against_the_motion(tmp_path, build):
    path = fx.build_scannet(tmp_path) if build == "scannet" else fx.build_sevenscenes(tmp_path)
    opts = {"intrinsics": fx.K} if build == "7scenes" else {}
    src = open_source(path, **opts)
    list(src)
    assert src.unit_check.verdict == "ok"
    # 32 x 24 pixels: the estimate is coarse, but within 1.5x of the true 1000 units per metre.
    for scale, way in ((5000.0, "small"), (200.0, "large")):
        with pytest.raises(ValueError, match=f"too {way} .*camera motion") as e:
            list(open_source(path, depth_scale=scale, **opts))
        likely = float(re.search(r"likely depth scale is ([\d.]+) units per metre", str(e.value)).group(1))
        assert 1000 / 1.5 < likely < 1000 * 1.5, str(e.value)
        assert re.search(r"pose/\d\.txt|frame-\d+\.pose\.txt", str(e.value))  # the pose files are named


def test_bag_depth_scale_off_by_5x_is_refused(tmp_path):
    bag = write_bag(tmp_path / "b", n=8, depth_fn=lambda k, t: fx.render(expected_T_world_cam(t))[1])
    src = RosbagSource(bag)
    list(src)
    assert src.unit_check.verdict == "ok"
    with pytest.raises(ValueError, match=r"too small .*for the camera motion.*likely depth scale is 0\.001 m per unit .*not 0\.0002"):
        list(RosbagSource(bag, depth_scale=0.0002))
    # check_units=False reads it (an escape hatch for unusual scenes); the median check still runs.
    assert len(list(RosbagSource(bag, depth_scale=0.0002, check_units=False))) == 8


def test_unit_check_passes_static_and_featureless_scenes(tmp_path):
    # A static camera (RealSense, poses none) and constant-depth planes give no evidence:
    # no refusal, whatever the scale.
    bag = write_bag(tmp_path / "rs.bag", ros1=True, n=5, realsense=True, poses="none")
    src = RosbagSource(bag, poses="none", depth_scale=0.0005)
    assert len(list(src)) == 5 and src.unit_check.verdict == "pending"


def _tum_cabinet_in_millimetres(root: Path, n: int = 12) -> Path:
    """The cabinet's first frames as a TUM folder whose depth PNGs hold millimetres."""
    seq = root / "rgbd_dataset_freiburg3_cabinet_mm"
    (seq / "depth").mkdir(parents=True)
    rgb_rows = [r for r in (FIXTURE / "rgb.txt").read_text().splitlines() if r and not r.startswith("#")][:n]
    depth_rows = [r for r in (FIXTURE / "depth.txt").read_text().splitlines() if r and not r.startswith("#")][:n]
    (seq / "rgb.txt").write_text("\n".join(f"{r.split()[0]} {FIXTURE / r.split()[1]}" for r in rgb_rows) + "\n")
    for r in depth_rows:
        raw = np.asarray(Image.open(FIXTURE / r.split()[1])).astype(np.float64)
        Image.fromarray(np.round(raw / 5.0).astype(np.uint16)).save(seq / r.split()[1])
    (seq / "depth.txt").write_text("\n".join(depth_rows) + "\n")
    shutil.copy(FIXTURE / "groundtruth.txt", seq / "groundtruth.txt")
    return seq


@needs_fixture
def test_tum_millimetre_pngs_read_at_one_5000th_are_refused(tmp_path):
    seq = _tum_cabinet_in_millimetres(tmp_path)
    with pytest.raises(ValueError, match=r"depth looks 5\.0x too small .*camera height.*the likely depth scale is "
                                         r"1000 units per metre \(millimetres\), not 5000"):
        list(TumSource(seq))
    assert len(list(TumSource(seq, depth_scale=1000.0))) == 12  # the right scale reads


@needs_fixture
def test_real_cabinet_passes_and_5x_scales_are_refused(tmp_path):
    src = TumSource(FIXTURE)
    assert len(list(src)) == 58 and src.unit_check.verdict == "ok"
    with pytest.raises(ValueError, match=r"5\.0x too large.*likely depth scale is 5000 units per metre.*not 1000"):
        list(TumSource(FIXTURE, depth_scale=1000.0))
    # The same on a folder converted from it, with depth_scale 5000 on its millimetre PNGs.
    out = tmp_path / "cab"
    assert main(["convert", str(FIXTURE), "--out", str(out), "--max-frames", "12"]) == 0
    assert read_json(out / "sequence.json")["metadata"]["floor_z"] == 0.0  # TUM's floor, recorded
    _patch_json(out / "sequence.json", depth_scale=5000.0)
    with pytest.raises(ValueError, match=r"5\.0x too small.*likely depth scale is 1000 units per metre.*not 5000; "
                                         r"fix depth_scale in .*cab/sequence\.json"):
        list(FolderSource(out))


# --- item 5: no crash, every error names the file ----------------------------------------


def test_tum_stamp_without_a_path(tmp_path):
    seq = make_tum(tmp_path, n=2)
    (seq / "rgb.txt").write_text("# x\n10.0 rgb/10.000000.png\n11.0\n")
    with pytest.raises(ValueError, match=r"rgb\.txt:3: 1 fields, expected timestamp path"):
        TumSource(seq)


@pytest.mark.parametrize("content", ["[640, 480]", '{"width": 640}', '{"width": "640", "height": 480, "fx": 1, '
                                     '"fy": 1, "cx": 1, "cy": 1}', "\xff\xfe binary"])
def test_tum_bad_intrinsics_json(tmp_path, content):
    seq = make_tum(tmp_path, n=2)
    (seq / "intrinsics.json").write_bytes(content.encode("latin-1"))
    with pytest.raises(ValueError, match=r"intrinsics\.json"):
        TumSource(seq)


@pytest.mark.parametrize(("change", "message"), [
    ({"intrinsics": [640, 480, 500, 500, 320, 240]}, r"sequence\.json: intrinsics: Input should be a valid dictionary"),
    ({"depth_scale": "1000"}, r"sequence\.json: depth_scale: Input should be a valid number"),
    ({"depth_scale": [1000]}, r"sequence\.json: depth_scale: Input should be a valid number"),
    ({"metadata": [1, 2]}, r"sequence\.json: metadata: Input should be a valid dictionary"),
    ({"complete": "yes"}, r"sequence\.json: complete: Input should be a valid boolean"),
])
def test_sequence_json_of_the_wrong_types(tmp_path, change, message):
    seq = fx.build_folder(tmp_path)
    _patch_json(seq / "sequence.json", **change)
    with pytest.raises(ValueError, match=message):
        FolderSource(seq)


@pytest.mark.parametrize(("field", "value", "message"), [
    ("rgb", 5, r"frames\[1\]\.rgb: Input should be a valid string \(got 5\)"),
    ("rgb", "/etc/passwd", r"frames\[1\]\.rgb: Value error, must be a path inside the sequence folder"),
    ("T_world_cam", [[1, 0, 0]], r"frames\[1\]\.T_world_cam\[0\]: List should have at least 4 items"),
    ("stamp", None, None),
])
def test_frame_entries_of_the_wrong_types(tmp_path, field, value, message):
    seq = fx.build_folder(tmp_path)
    meta = json.loads((seq / "sequence.json").read_text())
    if value is None:  # optional: without stamps, a frame's stamp is its index
        for f in meta["frames"]:
            del f[field]
    else:
        meta["frames"][1][field] = value
    (seq / "sequence.json").write_text(json.dumps(meta))
    if message is None:
        assert [f.stamp for f in FolderSource(seq)] == [0.0, 1.0, 2.0, 3.0, 4.0]
    else:
        with pytest.raises(ValueError, match=message):
            FolderSource(seq)


@pytest.mark.parametrize(("line", "message"), [
    ("[1, 2]", r"frames\.jsonl:2: expected a JSON object, got list"),
    ("7", r"frames\.jsonl:2: expected a JSON object, got int"),
    ('{"index": 9, "rgb": 3, "depth": "d.png", "T_world_cam": []}', r"frames\.jsonl:2: rgb: Input should be a valid string"),
    ("{not json", r"frames\.jsonl:2: not a JSON line"),
])
def test_journal_lines_that_are_not_frames(tmp_path, line, message):
    seq = fx.build_folder(tmp_path, complete=False)
    lines = (seq / "frames.jsonl").read_text().splitlines()
    lines.insert(1, line)
    (seq / "frames.jsonl").write_text("\n".join(lines) + "\n")
    with pytest.raises(ValueError, match=message):
        FolderSource(seq, allow_incomplete=True)


def test_binary_lists_and_matrices_name_the_file_and_line(tmp_path):
    seq = make_tum(tmp_path / "t", n=2)
    (seq / "depth.txt").write_bytes(b"# depth\n10.01 depth/10.010000.png\n\x89PNG\xff\xfe\n")
    with pytest.raises(ValueError, match=r"depth\.txt:3: TUM list is not UTF-8 text"):
        TumSource(seq)
    scene = fx.build_scannet(tmp_path / "s")
    (scene / "pose" / "2.txt").write_bytes(b"1 0 0 0\n\xff\xd8\xff\xe0")
    with pytest.raises(ValueError, match=r"pose/2\.txt:2: matrix file is not UTF-8 text"):
        open_source(scene)


def test_damaged_and_random_bags_name_the_bag(tmp_path):
    bag = write_bag(tmp_path / "b2", n=3)
    (bag / "metadata.yaml").write_bytes(b"rosbag2_bagfile_information:\n  version: \xff\xfe\x00\x01")
    with pytest.raises(ValueError, match=r"b2: cannot read the bag"):
        RosbagSource(bag)
    rng = np.random.default_rng(0)
    junk = tmp_path / "random.bag"
    junk.write_bytes(rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(ValueError, match=r"random\.bag: cannot read the bag"):
        open_source(junk)
    rosbag_v2 = tmp_path / "fake.bag"
    rosbag_v2.write_bytes(b"#ROSBAG V2.0\n" + rng.integers(0, 256, 4096, dtype=np.uint8).tobytes())
    with pytest.raises(ValueError, match=r"fake\.bag: cannot read the bag"):
        open_source(rosbag_v2)


def test_png_damage_that_pil_decodes_silently_is_refused(tmp_path):
    # PIL stops once it has the pixels and skips the image data's CRC: find a flipped
    # byte that PIL decodes into different pixels without an error, and check the
    # reader refuses it.
    seq = fx.build_folder(tmp_path)
    path = seq / "depth" / "000002.png"
    good = path.read_bytes()
    ref = np.asarray(Image.open(path))
    silent = None
    for pos in range(60, len(good) - 20):
        b = bytearray(good)
        b[pos] ^= 0x10
        try:
            import io

            with Image.open(io.BytesIO(bytes(b))) as im:
                arr = np.asarray(im)
        except Exception:  # PIL refused it: not the case we look for
            continue
        if arr.shape == ref.shape and not np.array_equal(arr, ref):
            silent = bytes(b)
            break
    assert silent is not None, "no silently decoded damage found in this PNG"
    path.write_bytes(silent)
    with pytest.raises(ValueError, match=r"000002\.png: PNG chunk b'IDAT' at byte \d+ fails its CRC"):
        list(FolderSource(seq))


# --- item 6: smaller defects ---------------------------------------------------------------


def test_tum_lines_out_of_order_and_duplicated_are_sorted_and_counted(tmp_path, caplog):
    seq = make_tum(tmp_path, n=5)
    ref = list(TumSource(seq))
    for name in ("rgb.txt", "depth.txt", "groundtruth.txt"):
        lines = (seq / name).read_text().splitlines()
        body = lines[1:]
        body = body[::-1] + body[:2]  # reversed, two lines repeated
        (seq / name).write_text("\n".join(lines[:1] + body) + "\n")
    with caplog.at_level(logging.WARNING, logger="assetmap.io.tum"):
        src = TumSource(seq)
    got = list(src)
    assert [f.stamp for f in got] == [f.stamp for f in ref]
    for a, b in zip(got, ref, strict=True):
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth_m, b.depth_m)
        np.testing.assert_allclose(a.T_world_cam, b.T_world_cam, atol=1e-12)
    assert src.fixes["rgb.txt"].duplicates == 2 and src.fixes["rgb.txt"].out_of_order > 0
    assert src.fixes["groundtruth.txt"].duplicates == 2
    assert "rgb.txt: 2 duplicated lines dropped" in caplog.text
    assert "lines were out of time order; sorted" in caplog.text


def test_tum_conflicting_lines_are_refused(tmp_path):
    seq = make_tum(tmp_path, n=3)
    with open(seq / "rgb.txt", "a") as f:
        f.write("10.000000 rgb/11.000000.png\n")  # a second image at an existing stamp
    with pytest.raises(ValueError, match=r"rgb\.txt:\d+: timestamp 10\.000000 also lists"):
        TumSource(seq)
    seq = make_tum(tmp_path / "b", n=3)
    with open(seq / "rgb.txt", "a") as f:
        f.write("12.5 rgb/11.000000.png\n")  # one image at two stamps: a duplicated frame
    with pytest.raises(ValueError, match=r"rgb\.txt:\d+: 'rgb/11\.000000\.png' is already listed"):
        TumSource(seq)


def test_nonunit_quaternions_are_counted(tmp_path, caplog):
    seq = make_tum(tmp_path, n=3)
    lines = (seq / "groundtruth.txt").read_text().splitlines()
    for i in (5, 6, 7):
        v = lines[i].split()
        v[4:8] = [f"{float(x) * 1.01:.8f}" for x in v[4:8]]  # norm 1.01
        lines[i] = " ".join(v)
    (seq / "groundtruth.txt").write_text("\n".join(lines) + "\n")
    with caplog.at_level(logging.WARNING, logger="assetmap.io.tum"):
        src = TumSource(seq)
    assert src.fixes["groundtruth.txt"].nonunit_quaternions == 3
    assert "3 quaternions were off unit norm by more than 0.001; normalised" in caplog.text


def test_bag_nonunit_quaternions_and_out_of_order_colour_are_counted(tmp_path):
    from rosbags.rosbag2 import Reader, Writer
    from rosbags.typesys import Stores, get_typestore

    bag = write_bag(tmp_path / "b", n=5)
    src = RosbagSource(bag)
    assert src.n_nonunit_quaternions == 0 and src.n_out_of_order == 0
    # Rewrite the bag with every TF quaternion scaled by 1.01 and one colour message repeated.
    ts = get_typestore(Stores.ROS2_HUMBLE)
    out = tmp_path / "b_bad"
    with Reader(bag) as r, Writer(out, version=9) as w:
        conns = {c.id: w.add_connection(c.topic, c.msgtype, typestore=ts) for c in r.connections}
        repeated = False
        for c, t, raw in r.messages():
            if c.topic == "/tf":
                msg = ts.deserialize_cdr(raw, c.msgtype)
                for tr in msg.transforms:
                    q = tr.transform.rotation
                    q.x, q.y, q.z, q.w = (1.01 * q.x, 1.01 * q.y, 1.01 * q.z, 1.01 * q.w)
                raw = ts.serialize_cdr(msg, c.msgtype)
            w.write(conns[c.id], t, raw)
            if c.topic == "/camera/color/image_raw" and not repeated:
                w.write(conns[c.id], t + 1, raw)  # the same colour message (same stamp) twice
                repeated = True
    bad = RosbagSource(out)
    frames = list(bad)
    assert bad.n_nonunit_quaternions > 0 and bad.n_out_of_order == 1
    assert len(frames) == 5 and all(b.stamp > a.stamp for a, b in zip(frames, frames[1:], strict=False))


def _err(capsys) -> str:
    return " ".join(capsys.readouterr().err.split())


def test_assets_import_refuses_sizes_outside_2cm_to_20m(tmp_path, capsys):
    mesh = fx.build_mesh(tmp_path / "m", "obj")
    assert main(["assets", "import", str(mesh), "--library", str(tmp_path / "lib"), "--category", "chair",
                 "--scale", "1e-5"]) == 2
    assert "is under 2 cm" in _err(capsys)
    assert main(["assets", "import", str(mesh), "--library", str(tmp_path / "lib"), "--category", "chair",
                 "--scale", "100"]) == 2
    assert "exceed 20 m" in _err(capsys)
    assert main(["assets", "import", str(mesh), "--library", str(tmp_path / "lib"), "--category", "chair",
                 "--scale", "-1"]) == 2
    assert main(["assets", "import", str(mesh), "--library", str(tmp_path / "lib"), "--category", "chair"]) == 0


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_standalone_ros2_storage_files_are_read(tmp_path, storage):
    folder = write_bag(tmp_path / "bag", n=4, storage=storage)
    ref = list(RosbagSource(folder))
    suffix = ".mcap" if storage == "mcap" else ".db3"
    alone = tmp_path / f"recording{suffix}"
    shutil.copy(next(folder.glob(f"*{suffix}")), alone)
    src = open_source(alone)
    got = list(src)
    assert isinstance(src, RosbagSource) and len(got) == len(ref) == 4
    for a, b in zip(got, ref, strict=True):
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth_m, b.depth_m)
        np.testing.assert_allclose(a.T_world_cam, b.T_world_cam, atol=1e-12)
    # The file inside a bag folder still opens the whole bag (its metadata.yaml).
    assert len(list(open_source(next(folder.glob(f"*{suffix}"))))) == 4


def test_eval_refuses_nan_scale_and_duplicate_ids(tmp_path, capsys):
    root = fx.build_eval(tmp_path)
    assert main(["eval", str(root / "map.json"), str(root), "--out", str(tmp_path / "e")]) == 0
    data = json.loads((root / "map.json").read_text())
    bad = json.loads(json.dumps(data))
    bad["objects"][1]["scale"] = [1.0, float("nan"), 1.0]
    (root / "nan.json").write_text(json.dumps(bad))  # Python writes NaN, which is not JSON
    assert main(["eval", str(root / "nan.json"), str(root), "--out", str(tmp_path / "e2")]) == 2
    assert "map file is not valid JSON (NaN is not a JSON number)" in _err(capsys)
    bad["objects"][1]["scale"] = [1.0, -2.0, 1.0]
    (root / "neg.json").write_text(json.dumps(bad))
    assert main(["eval", str(root / "neg.json"), str(root), "--out", str(tmp_path / "e3")]) == 2
    assert "malformed object entry: object 2: scale must be 1 or 3 positive numbers" in _err(capsys)
    dup = json.loads(json.dumps(data))
    dup["objects"][2]["id"] = dup["objects"][0]["id"]
    (root / "dup.json").write_text(json.dumps(dup))
    assert main(["eval", str(root / "dup.json"), str(root), "--out", str(tmp_path / "e4")]) == 2
    assert "duplicate object id 1" in _err(capsys)


def test_remove_stale_tmp_and_failed_atomic_writes(tmp_path, monkeypatch):
    out = tmp_path / "run"
    out.mkdir()
    orphans = [out / ".map.json.k3j_x9a2.tmp", out / ".checkpoint.npz.abcdefgh.tmp"]
    keep = [out / "map.json", out / ".hidden.tmp", out / "notes.tmp", out / ".map.json.toolongname.tmp"]
    for p in orphans + keep:
        p.write_text("x")
    (out / "sub").mkdir()
    nested = out / "sub" / ".slots.npz.q1w2e3r4.tmp"
    nested.write_text("x")
    assert remove_stale_tmp(out) == sorted(orphans)
    assert all(p.exists() for p in keep) and nested.exists()
    assert remove_stale_tmp(out, recursive=True) == [nested]
    assert remove_stale_tmp(tmp_path / "missing") == []

    def fail(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", fail)
    with pytest.raises(OSError):
        write_json(out / "map.json", {"a": 1})
    with pytest.raises(OSError):
        atomic_write_bytes(out / "x.bin", b"123")
    assert sorted(out.glob(".*.tmp")) == sorted(p for p in keep if p.name.endswith(".tmp") and p.name.startswith("."))
    assert (out / "map.json").read_text() == "x"  # the old file is kept whole


# --- found by the 10,000-variant fuzz campaign ----------------------------------------------


def test_fuzz_campaign_findings(tmp_path, capsys):
    # An object id of -1e309 (JSON for -inf): OverflowError in int().
    root = fx.build_eval(tmp_path / "e")
    data = json.loads((root / "map.json").read_text())
    (root / "map.json").write_text(json.dumps(data).replace('"id": 1,', '"id": -1e309,', 1))
    assert main(["eval", str(root / "map.json"), str(root), "--out", str(tmp_path / "out")]) == 2
    assert "malformed object entry: cannot convert float infinity to integer" in _err(capsys)
    # A path component longer than the file system allows: OSError from is_file().
    seq = fx.build_folder(tmp_path / "f")
    meta = json.loads((seq / "sequence.json").read_text())
    meta["frames"][0]["instances"] = "a" * 300 + ".png"
    (seq / "sequence.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match=r"sequence\.json: frames\[0\] \(frame 0\): .*aaaa\.png: cannot open instance mask file"):
        FolderSource(seq).instance_mask(0)
    # A TUM list line holding only a separator: IndexError.
    tum = fx.build_tum(tmp_path / "t")
    lines = (tum / "depth.txt").read_text().splitlines()
    (tum / "depth.txt").write_text("\n".join([*lines[:2], ",", *lines[2:]]) + "\n")
    with pytest.raises(ValueError, match=r"depth\.txt:3: no timestamp"):
        TumSource(tum)
