"""``assetmap convert``: readers -> the project's folder format, with gravity alignment."""

from __future__ import annotations

import numpy as np
import pytest

from assetmap.cli import main
from assetmap.io.atomic import read_json
from assetmap.io.folder import FolderSource
from assetmap.io.open import open_source
from assetmap.io.tum import TumSource
from test_io_rosbag import expected_T_world_cam, write_bag
from test_io_tum import FIXTURE, make_tum, needs_fixture


def test_convert_tum_roundtrip(tmp_path):
    seq = make_tum(tmp_path / "in")
    out = tmp_path / "out"
    assert main(["convert", str(seq), "--out", str(out), "--format", "tum", "--stride", "2"]) == 0
    conv = FolderSource(out)
    ref = list(TumSource(seq, stride=2))
    assert len(conv) == len(ref) == 3
    assert open_source(out).__class__ is FolderSource  # detected as the folder format
    for a, b in zip(conv, ref, strict=True):
        np.testing.assert_allclose(a.T_world_cam, b.T_world_cam, atol=1e-9)
        np.testing.assert_array_equal(a.rgb, b.rgb)
        np.testing.assert_allclose(a.depth_m, b.depth_m, atol=5e-4)  # millimetre PNG
        assert a.stamp == pytest.approx(b.stamp)
    meta = read_json(out / "sequence.json")["metadata"]
    assert meta["converted_from"]["reader"] == "TumSource" and "gravity" not in meta


def test_convert_bag_with_a_given_up_vector(tmp_path):
    bag = write_bag(tmp_path / "bag", n=4)
    out = tmp_path / "seq"
    assert main(["convert", str(bag), "--out", str(out), "--up", "0", "-1", "0", "--max-frames", "3"]) == 0
    frames = list(FolderSource(out))
    assert len(frames) == 3
    g = read_json(out / "sequence.json")["metadata"]["gravity"]
    T = np.array(g["T_world_source"])
    assert g["method"] == "given" and not g["already_z_up"]
    np.testing.assert_allclose(T[:3, :3] @ [0, -1, 0], [0, 0, 1], atol=1e-9)
    np.testing.assert_allclose(frames[1].T_world_cam, T @ expected_T_world_cam(frames[1].stamp - 100.0), atol=3e-3)


def test_convert_refuses_bad_requests(tmp_path, capsys):
    seq = make_tum(tmp_path / "in", n=2)
    assert main(["convert", str(seq), "--out", str(tmp_path / "o"), "--rgb-topic", "/x"]) == 2
    assert "only apply to bags" in capsys.readouterr().err
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    assert main(["convert", str(seq), "--out", str(tmp_path / "full")]) == 2
    assert "not empty" in capsys.readouterr().err


@needs_fixture
def test_convert_real_fixture_with_gravity_keeps_the_mocap_frame(tmp_path):
    out = tmp_path / "cab"
    assert main(["convert", str(FIXTURE), "--out", str(out), "--align-gravity", "--max-frames", "20"]) == 0
    g = read_json(out / "sequence.json")["metadata"]["gravity"]
    assert g["already_z_up"] and g["tilt_deg"] < 1.0
    np.testing.assert_array_equal(np.array(g["T_world_source"]), np.eye(4))
    a, b = next(iter(FolderSource(out))), next(iter(TumSource(FIXTURE)))
    np.testing.assert_allclose(a.T_world_cam, b.T_world_cam, atol=1e-9)
