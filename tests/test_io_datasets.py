"""ScanNet and 7-Scenes readers on tiny generated folders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from assetmap.geometry.se3 import make_transform
from assetmap.io.open import detect_format, open_source, select_indices
from assetmap.io.scannet import ScanNetSource
from assetmap.io.sevenscenes import SEVENSCENES_INTRINSICS, SevenScenesSource


def pose(k: int) -> np.ndarray:
    return make_transform(Rotation.from_euler("xyz", [0.1 * k, 0.2, -0.3 * k]).as_matrix(), [k, 2.0 * k, 0.5])


def write_matrix(path: Path, M: np.ndarray) -> None:
    path.write_text("\n".join(" ".join(f"{v:.9g}" for v in row) for row in M) + "\n")


def make_scannet(root: Path, n: int = 5, bad: tuple[int, ...] = (2,), depth_intrinsics: bool = True) -> Path:
    scene = root / "scene0000_00"
    for sub in ("color", "depth", "pose", "intrinsic"):
        (scene / sub).mkdir(parents=True)
    for k in range(n):
        c = np.zeros((968, 1296, 3), np.uint8)
        c[:, :648, 0] = 255  # left half red: survives the resize
        c[..., 2] = 10 * k
        Image.fromarray(c).save(scene / "color" / f"{k}.jpg", quality=95)
        Image.fromarray(np.full((480, 640), 1500 + k, np.uint16)).save(scene / "depth" / f"{k}.png")
        M = np.full((4, 4), -np.inf) if k in bad else pose(k)
        write_matrix(scene / "pose" / f"{k}.txt", M)
    Kc = np.array([[1170.0, 0, 647.5, 0], [0, 1170.0, 483.5, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    Kd = np.array([[577.6, 0, 318.9, 0], [0, 578.7, 242.7, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    write_matrix(scene / "intrinsic" / "intrinsic_color.txt", Kc)
    if depth_intrinsics:
        write_matrix(scene / "intrinsic" / "intrinsic_depth.txt", Kd)
    return scene


def test_scannet_resizes_colour_and_skips_invalid_poses(tmp_path):
    scene = make_scannet(tmp_path)
    assert detect_format(scene) == "scannet"
    src = open_source(scene)
    assert isinstance(src, ScanNetSource)
    assert src.n_invalid_pose == 1 and len(src) == 4
    K = src.intrinsics
    assert (K.width, K.height, K.fx, K.cy) == (640, 480, 577.6, 242.7)
    frames = list(src)
    assert [round(f.stamp * 30) for f in frames] == [0, 1, 3, 4]
    f = frames[2]
    assert f.rgb.shape == (480, 640, 3)
    assert f.rgb[240, 100, 0] > 240 and f.rgb[240, 540, 0] < 15
    np.testing.assert_allclose(f.depth_m[0, 0], 1.503, rtol=1e-6)
    np.testing.assert_allclose(f.T_world_cam, pose(3), atol=1e-8)


def test_scannet_colour_intrinsics_scaled_without_depth_file(tmp_path):
    scene = make_scannet(tmp_path, bad=(), depth_intrinsics=False)
    K = ScanNetSource(scene).intrinsics
    assert K.fx == pytest.approx(1170.0 * 640 / 1296)
    assert K.fy == pytest.approx(1170.0 * 480 / 968)
    assert K.cx == pytest.approx(648.0 * 640 / 1296 - 0.5)


def test_scannet_all_invalid_and_wrong_units(tmp_path):
    scene = make_scannet(tmp_path / "a", n=2, bad=(0, 1))
    with pytest.raises(ValueError, match="every pose is invalid"):
        ScanNetSource(scene)
    scene = make_scannet(tmp_path / "b", n=2, bad=())
    with pytest.raises(ValueError, match=r"depth/0\.png \(frame 0\): median depth 1500\.0 m looks like millimetres"):
        list(ScanNetSource(scene, depth_scale=1.0))


def make_7scenes(root: Path, seqs: int = 2, n: int = 3) -> Path:
    scene = root / "chess"
    for s in range(seqs):
        seq = scene / f"seq-{s + 1:02d}"
        seq.mkdir(parents=True)
        for k in range(n):
            stem = seq / f"frame-{k:06d}"
            c = np.zeros((480, 640, 3), np.uint8)
            c[..., 1] = 40 * s + k
            Image.fromarray(c).save(f"{stem}.color.png")
            d = np.full((480, 640), 2000 + k, np.uint16)
            d[:5] = 65535
            Image.fromarray(d).save(f"{stem}.depth.png")
            write_matrix(Path(f"{stem}.pose.txt"), pose(k + s))
    return scene


def test_sevenscenes_sequences_invalid_depth_and_poses(tmp_path):
    scene = make_7scenes(tmp_path)
    assert detect_format(scene) == "7scenes"
    src = open_source(scene)
    assert isinstance(src, SevenScenesSource) and len(src) == 6
    assert src.intrinsics == SEVENSCENES_INTRINSICS
    frames = list(src)
    assert [int(f.rgb[0, 0, 1]) for f in frames] == [0, 1, 2, 40, 41, 42]
    assert all(frames[i].stamp < frames[i + 1].stamp for i in range(5))
    assert frames[4].depth_m[0, 0] == 0.0  # 65535 = invalid
    np.testing.assert_allclose(frames[4].depth_m[100, 0], 2.001, rtol=1e-6)
    np.testing.assert_allclose(frames[4].T_world_cam, pose(2), atol=1e-7)
    one = SevenScenesSource(scene, sequences=["seq-02"], stride=2)
    assert [int(f.rgb[0, 0, 1]) for f in one] == [40, 42]
    assert detect_format(scene / "seq-01") == "7scenes" and len(open_source(scene / "seq-01")) == 3
    with pytest.raises(ValueError, match="no sequence folder seq-09"):
        SevenScenesSource(scene, sequences=["seq-09"])


def test_sevenscenes_wrong_image_size(tmp_path):
    scene = make_7scenes(tmp_path, seqs=1, n=1)
    Image.fromarray(np.zeros((240, 320, 3), np.uint8)).save(scene / "seq-01" / "frame-000000.color.png")
    with pytest.raises(ValueError, match=r"frame-000000\.color\.png: colour image is 320x240, expected 640x480"):
        list(SevenScenesSource(scene))


def test_select_indices_and_unknown_format(tmp_path):
    assert select_indices(10, 3) == [0, 3, 6, 9]
    assert select_indices(10, 3, 2) == [0, 3]
    with pytest.raises(ValueError, match="stride must be >= 1"):
        select_indices(10, 0)
    with pytest.raises(ValueError, match="cannot tell the format"):
        detect_format(tmp_path)
    with pytest.raises(ValueError, match="unknown format"):
        open_source(tmp_path, format="kitti")
