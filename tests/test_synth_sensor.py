"""Sensor model: each effect does what its model says, and the clean preset does nothing."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.geometry.se3 import yaw_of
from assetmap.synth.render import RenderMesh, SceneRenderer
from assetmap.synth.sensor import SensorConfig, SensorModel, depth_sigma, odometry_poses
from assetmap.synth.trajectory import camera_pose

K = CameraIntrinsics.realsense_d435().scaled(0.5)
CAM = camera_pose(0, 0, 0, 0.0, 0.0)


def _box(extents, center, glass=False, color=(180, 180, 180)) -> RenderMesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    n = len(m.faces)
    return RenderMesh(m.vertices, m.faces, np.tile(color, (n, 1)), np.full(n, glass))


def _wall_render(z: float):
    return SceneRenderer([_box([0.02, 40, 40], [z + 0.01, 0, 0])], K).render(CAM)


ONLY = {name: False for name in ("depth_noise", "range_limits", "holes", "stereo_shadow", "flying_pixels", "glass",
                                 "rgb_noise", "motion_blur", "odometry_noise")}


def test_clean_sensor_is_identity():
    r = _wall_render(2.0)
    s = SensorModel(SensorConfig.clean())
    rng = np.random.default_rng(0)
    assert np.array_equal(s.depth(r, rng), r.depth_m)
    assert np.array_equal(s.rgb(r, rng, np.array([5.0, 0.0])), r.rgb)


@pytest.mark.parametrize("z", [1.0, 2.5, 4.0])
def test_depth_noise_std_follows_the_model(z):
    cfg = SensorConfig(**{**ONLY, "depth_noise": True})
    r = _wall_render(z)
    d = SensorModel(cfg).depth(r, np.random.default_rng(1))
    err = d - r.depth_m
    expected = float(depth_sigma(z, cfg))
    assert abs(err.mean()) < 3 * expected / np.sqrt(err.size)
    assert err.std() == pytest.approx(expected, rel=0.03)


def test_noise_grows_with_range_squared():
    cfg = SensorConfig()
    s1, s4 = depth_sigma(1.0, cfg), depth_sigma(4.0, cfg)
    assert (s4 - cfg.depth_sigma0_m) == pytest.approx(16 * (s1 - cfg.depth_sigma0_m))


def test_range_limits():
    cfg = SensorConfig(**{**ONLY, "range_limits": True})
    assert (SensorModel(cfg).depth(_wall_render(7.0), np.random.default_rng(0)) == 0).all()
    assert (SensorModel(cfg).depth(_wall_render(3.0), np.random.default_rng(0)) > 0).all()
    assert (SensorModel(cfg).depth(_wall_render(0.1), np.random.default_rng(0)) == 0).all()


def test_holes_dropout_fraction():
    cfg = SensorConfig(**{**ONLY, "holes": True}, dropout_prob=0.02, blobs_per_frame=0.0)
    d = SensorModel(cfg).depth(_wall_render(2.0), np.random.default_rng(2))
    assert (d == 0).mean() == pytest.approx(0.02, abs=0.004)
    cfg = SensorConfig(**{**ONLY, "holes": True}, dropout_prob=0.0, blobs_per_frame=6.0)
    d = SensorModel(cfg).depth(_wall_render(2.0), np.random.default_rng(2))
    assert 0 < (d == 0).mean() < 0.2


def test_flying_pixels_at_depth_edges():
    near = _box([0.02, 0.6, 4], [1.0, 0, 0])
    far = _box([0.02, 40, 40], [3.0, 0, 0])
    r = SceneRenderer([near, far], K).render(CAM)
    between = lambda d: (d > 1.05) & (d < 2.95)  # noqa: E731
    assert not between(r.depth_m).any()
    cfg = SensorConfig(**{**ONLY, "flying_pixels": True}, flying_prob=1.0)
    d = SensorModel(cfg).depth(r, np.random.default_rng(0))
    fly = between(d)
    assert fly.sum() > 50
    # Only next to the edge: every flying pixel has a neighbour of the other surface.
    ys, xs = np.nonzero(fly)
    jumps = np.abs(r.depth_m[ys, np.clip(xs + 1, 0, K.width - 1)] - r.depth_m[ys, np.clip(xs - 1, 0, K.width - 1)])
    assert (jumps > 1.0).all()


def test_stereo_shadow_band_left_of_foreground():
    near = _box([0.02, 0.6, 4], [1.0, 0, 0])  # spans image columns ~ [u0, u1]
    far = _box([0.02, 40, 40], [3.0, 0, 0])
    r = SceneRenderer([near, far], K).render(CAM)
    cfg = SensorConfig(**{**ONLY, "stereo_shadow": True})
    d = SensorModel(cfg, fx=K.fx).depth(r, np.random.default_rng(0))
    row = K.height // 2
    near_cols = np.flatnonzero(np.abs(r.depth_m[row] - 1.0) < 0.01)
    hidden = np.flatnonzero(d[row] == 0)
    # Band width = disparity difference = f B (1/z_near - 1/z_far).
    width = K.fx * cfg.baseline_m * (1 / 1.0 - 1 / 3.0)
    assert len(hidden) == pytest.approx(width, abs=1.5)
    assert hidden.max() < near_cols.min() and hidden.min() >= near_cols.min() - width - 2
    assert (d[row, near_cols] > 0).all()


def test_glass_has_no_depth_except_patches_behind():
    pane = _box([0.01, 40, 40], [1.0, 0, 0], glass=True)
    wall = _box([0.02, 40, 40], [3.01, 0, 0])
    r = SceneRenderer([pane, wall], K).render(CAM)
    cfg = SensorConfig(**{**ONLY, "glass": True}, glass_behind_prob=0.2)
    d = SensorModel(cfg).depth(r, np.random.default_rng(3))
    valid = d > 0
    assert valid.mean() == pytest.approx(0.2, abs=0.02)
    assert np.allclose(d[valid], 3.0, atol=1e-3)  # the wrong depth is the wall behind


def test_rgb_noise_and_blur():
    r = _wall_render(2.0)
    cfg = SensorConfig(**{**ONLY, "rgb_noise": True}, vignetting=0.0)
    img = SensorModel(cfg).rgb(r, np.random.default_rng(0)).astype(float)
    level = r.rgb.astype(float)
    expected = np.sqrt(cfg.rgb_read_sigma**2 + cfg.rgb_shot_gain * level.mean())
    assert (img - level).std() == pytest.approx(expected, rel=0.1)
    # Blur averages a stripe pattern along the motion.
    stripes = r.rgb.copy()
    stripes[:, ::2] = 0
    r.rgb = stripes
    cfg = SensorConfig(**{**ONLY, "motion_blur": True})
    out = SensorModel(cfg).rgb(r, np.random.default_rng(0), np.array([8.0, 0.0])).astype(float)
    assert out[:, 20:-20].std() < 0.3 * stripes[:, 20:-20].astype(float).std()
    out = SensorModel(cfg).rgb(r, np.random.default_rng(0), np.array([0.0, 8.0])).astype(float)
    assert np.array_equal(out, stripes.astype(float))  # vertical motion keeps vertical stripes


def _straight_path(n=200):
    return np.array([camera_pose(0.05 * i, 0.0, 0.4, 0.0, np.radians(7)) for i in range(n)])


def test_odometry_drift():
    T = _straight_path()
    clean = odometry_poses(T, SensorConfig.clean(), np.random.default_rng(0))
    assert np.array_equal(clean, T)
    cfg = SensorConfig()
    a = odometry_poses(T, cfg, np.random.default_rng(0))
    b = odometry_poses(T, cfg, np.random.default_rng(0))
    assert np.array_equal(a, b)
    assert np.allclose(a[0], T[0])
    # Height, roll and pitch are kept (gravity-aligned odometry).
    assert np.allclose(a[:, 2, 3], T[:, 2, 3])
    assert np.allclose(a[:, 2, :3], T[:, 2, :3], atol=1e-9)
    # Drift grows with distance and stays at the percent level.
    err = np.linalg.norm(a[:, :2, 3] - T[:, :2, 3], axis=1)
    assert err[-1] > 0 and err[:20].mean() < err[-20:].mean()
    assert err[-1] < 0.1 * 0.05 * len(T)
    yaw_err = [abs(yaw_of(a[i][:3, :3] @ T[i][:3, :3].T)) for i in range(len(T))]
    assert max(yaw_err) < np.radians(10)


def test_odometry_rejects_bad_poses():
    with pytest.raises(ValueError, match="expected"):
        odometry_poses(np.eye(4), SensorConfig(), np.random.default_rng(0))
