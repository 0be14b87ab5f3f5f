"""TUM RGB-D reader: synthetic sequences in tmp dirs, and the real fr3 cabinet fixture."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.se3 import wrap_angle
from assetmap.io.atomic import read_json
from assetmap.io.gravity import estimate_gravity, frames_for_gravity
from assetmap.io.open import detect_format, open_source
from assetmap.io.tum import TUM_INTRINSICS, TumSource

FIXTURE = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "tum_fr3_cabinet"
needs_fixture = pytest.mark.skipif(
    not FIXTURE.is_dir(), reason=f"real TUM fixture not found at {FIXTURE} (../shared/data/tum_fr3_cabinet)"
)


def make_tum(root: Path, n: int = 6, depth_lag: float = 0.01, raw_depth: int = 10000, name: str = "rgbd_dataset_freiburg2_x") -> Path:
    """A tiny TUM sequence: colour at 1 Hz, depth ``depth_lag`` later, 100 Hz ground truth."""
    seq = root / name
    (seq / "rgb").mkdir(parents=True)
    (seq / "depth").mkdir()
    rgb_lines, depth_lines = ["# color images"], ["# depth maps"]
    for k in range(n):
        t = 10.0 + k
        img = np.zeros((480, 640, 3), np.uint8)
        img[..., 0] = 10 * k
        Image.fromarray(img).save(seq / "rgb" / f"{t:.6f}.png")
        d = np.full((480, 640), raw_depth + 100 * k, np.uint16)
        d[:10] = 0
        Image.fromarray(d).save(seq / "depth" / f"{t + depth_lag:.6f}.png")
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_lines.append(f"{t + depth_lag:.6f} depth/{t + depth_lag:.6f}.png")
    (seq / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (seq / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    gt = ["# timestamp tx ty tz qx qy qz qw"]
    for m in range(int(n * 100) + 50):
        t = 9.8 + m / 100.0
        q = Rotation.from_euler("z", 0.3 * t).as_quat()  # yaw 0.3 rad/s
        gt.append(f"{t:.4f} {0.5 * t:.6f} 1.0 1.5 {q[0]:.8f} {q[1]:.8f} {q[2]:.8f} {q[3]:.8f}")
    (seq / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return seq


def test_association_interpolation_and_scale(tmp_path):
    seq = make_tum(tmp_path)
    assert detect_format(seq) == "tum"
    src = TumSource(seq)
    assert src.intrinsics == TUM_INTRINSICS["fr2"]  # by name: freiburg2
    frames = list(src)
    assert len(frames) == 6
    for k, f in enumerate(frames):
        assert f.rgb[0, 0, 0] == 10 * k
        np.testing.assert_allclose(f.depth_m[100, 100], (10000 + 100 * k) / 5000.0, rtol=1e-6)
        assert f.depth_m[0, 0] == 0.0
        assert f.stamp == pytest.approx(10.0 + k)
        # Slerp + linear at the RGB stamp, which falls on a 100 Hz sample here.
        T = f.T_world_cam
        np.testing.assert_allclose(T[:3, 3], [0.5 * f.stamp, 1.0, 1.5], atol=1e-5)
        assert np.arctan2(T[1, 0], T[0, 0]) == pytest.approx(wrap_angle(0.3 * f.stamp), abs=1e-5)


def test_pose_interpolated_between_samples(tmp_path):
    seq = make_tum(tmp_path, n=3)
    # Keep only every 10th ground-truth row: poses must be interpolated (0.1 s apart).
    lines = (seq / "groundtruth.txt").read_text().splitlines()
    (seq / "groundtruth.txt").write_text("\n".join(lines[:1] + lines[1::10][1::2]) + "\n")
    f = list(TumSource(seq, max_pose_dt=0.2))[1]
    np.testing.assert_allclose(f.T_world_cam[:3, 3], [0.5 * f.stamp, 1.0, 1.5], atol=1e-5)
    yaw = np.arctan2(f.T_world_cam[1, 0], f.T_world_cam[0, 0])
    assert yaw == pytest.approx(wrap_angle(0.3 * f.stamp), abs=1e-4)


def test_stride_max_frames_and_max_dt(tmp_path):
    seq = make_tum(tmp_path, depth_lag=0.03)
    with pytest.raises(ValueError, match=r"no frame has both depth \(within 0.02 s\)"):
        TumSource(seq)
    src = open_source(seq, stride=2, max_frames=2, max_dt=0.05)
    assert len(src) == 2
    assert [int(f.rgb[0, 0, 0]) for f in src] == [0, 20]


def test_bad_inputs_name_the_file(tmp_path):
    seq = make_tum(tmp_path, raw_depth=60000)  # 12 m at /5000 is fine...
    with pytest.raises(ValueError, match="looks like millimetres"):
        list(TumSource(seq, depth_scale=1.0))  # ...but 60000 "m" is not
    (seq / "groundtruth.txt").unlink()
    with pytest.raises(ValueError, match=r"groundtruth\.txt: not found"):
        TumSource(seq)
    seq2 = make_tum(tmp_path / "b", n=2)
    next((seq2 / "depth").glob("*.png")).write_bytes(b"not a png")
    with pytest.raises(ValueError, match=r"depth/.*\.png: not a PNG file"):
        list(TumSource(seq2))
    seq3 = make_tum(tmp_path / "c", n=2)
    (seq3 / "rgb.txt").write_text("abc rgb/x.png\n")
    with pytest.raises(ValueError, match=r"rgb\.txt:1: bad timestamp"):
        TumSource(seq3)


@needs_fixture
def test_real_fixture_loads():
    src = open_source(FIXTURE)
    assert isinstance(src, TumSource) and len(src) == 58
    K = src.intrinsics
    assert (K.width, K.height, K.fx, K.fy) == (640, 480, 535.4, 539.2)
    n_valid, lo, hi = [], [], []
    for f in src:
        valid = f.depth_m > 0
        n_valid.append(int(valid.sum()))
        lo.append(float(f.depth_m[valid].min()))
        hi.append(float(f.depth_m[valid].max()))
        assert 0.5 < f.T_world_cam[2, 3] < 2.0  # a hand-held camera above the floor
    assert min(n_valid) > 0.7 * 640 * 480
    assert 0.5 < min(lo) and max(hi) < 10.0


@needs_fixture
def test_real_fixture_is_z_up_and_alignment_is_identity():
    src = TumSource(FIXTURE)
    est = estimate_gravity(frames_for_gravity(src, 12))
    assert est.tilt_deg < 1.0  # the motion-capture frame is z-up
    assert est.already_z_up
    np.testing.assert_array_equal(est.T_world_source, np.eye(4))  # left as it is: 0 deg, 0 cm
    gt = OrientedBox.from_dict(read_json(FIXTURE / "gt_box.json")["objects"][0]["bbox"])
    assert abs(est.floor_height_m) < 0.03  # floor at z ~ 0 in the mocap frame
    bottom = gt.center[2] - gt.size[2] / 2
    assert abs(bottom - est.floor_height_m) < 0.03  # the cabinet stands on the floor we found
