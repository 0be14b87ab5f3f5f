"""Gravity alignment on a ray-cast room (floor, walls, ceiling, a table top) seen from tilted frames."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from assetmap.geometry.camera import CameraIntrinsics, pixel_rays
from assetmap.geometry.se3 import invert, make_transform
from assetmap.io.gravity import (
    AlignedSource,
    GravityConfig,
    estimate_gravity,
    gravity_from_up,
    rotation_between,
)
from assetmap.types import Frame

K = CameraIntrinsics(80, 60, 60.0, 60.0, 39.5, 29.5)


def camera_pose(x: float, y: float, z: float, yaw: float, pitch_down: float) -> np.ndarray:
    """T_world_cam of an OpenCV camera at (x, y, z) looking along ``yaw``, tilted down."""
    f = np.array([np.cos(yaw) * np.cos(pitch_down), np.sin(yaw) * np.cos(pitch_down), -np.sin(pitch_down)])
    r = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    d = np.cross(f, r)
    return make_transform(np.stack([r, d, f], axis=1), [x, y, z])


def render(T_world_cam: np.ndarray, rng: np.random.Generator, noise: float = 0.004) -> np.ndarray:
    """Depth of a 6 x 6 x 2.5 m room with a 1.2 x 1.2 m table top at z = 0.7 m."""
    rays = pixel_rays(K).reshape(-1, 3)
    d = rays @ T_world_cam[:3, :3].T
    o = T_world_cam[:3, 3]
    best = np.full(d.shape[0], np.inf)
    planes = [(2, 0.0), (2, 2.5), (0, -3.0), (0, 3.0), (1, -3.0), (1, 3.0)]
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, value in planes:
            t = (value - o[axis]) / d[:, axis]
            best = np.where((t > 0) & (t < best), t, best)
        t = (0.7 - o[2]) / d[:, 2]
        hit = o + t[:, None] * d
        on = (t > 0) & (np.abs(hit[:, 0] - 1.5) < 0.6) & (np.abs(hit[:, 1]) < 0.6)
        best = np.where(on & (t < best), t, best)
    z = best * rays[:, 2]  # rays have z = 1 in the camera frame: depth = t
    z = z + rng.normal(0.0, noise, z.shape)
    return np.where(np.isfinite(z), z, 0.0).reshape(K.height, K.width).astype(np.float32)


def room_frames(T_source_world: np.ndarray, height: float, rng: np.random.Generator, n: int = 8) -> list[Frame]:
    frames = []
    for k in range(n):
        yaw = 2 * np.pi * k / n
        T_wc = camera_pose(-0.5 + 0.3 * np.cos(yaw), 0.3 * np.sin(yaw), height, yaw, np.radians(25 + 3 * (k % 3)))
        rgb = np.zeros((K.height, K.width, 3), np.uint8)
        frames.append(Frame(k, float(k), rgb, render(T_wc, rng), K, T_source_world @ T_wc))
    return frames


@pytest.mark.parametrize("height", [1.2, 0.35])
@pytest.mark.parametrize("all_points", [False, True])
def test_tilted_source_is_brought_to_z_up_floor_at_zero(height, all_points):
    rng = np.random.default_rng(3)
    R = Rotation.from_euler("xyz", [95.0, 10.0, 30.0], degrees=True).as_matrix()  # a y-up-ish frame
    T_source_world = make_transform(R, [0.4, -1.0, 2.0])
    # all_points: RANSAC sees the table top and the walls too, and must still pick the floor.
    cfg = GravityConfig(low_fraction=1.0, pixel_stride=2, max_planes=4) if all_points else GravityConfig()
    est = estimate_gravity(room_frames(T_source_world, height, rng), cfg, rng=np.random.default_rng(0))
    assert not est.already_z_up and est.method == "floor"
    assert est.tilt_deg == pytest.approx(np.degrees(np.arccos(R[2, 2])), abs=1.0)
    # The aligned world differs from the true one by a yaw and an xy shift only.
    T = est.T_world_source @ T_source_world
    angle = np.degrees(np.arccos(np.clip(T[2, 2], -1, 1)))
    assert angle < 0.5
    assert abs(T[2, 3]) < 0.01  # floor at z = 0 within 1 cm (not the table at 0.7, not the ceiling)


def test_z_up_source_is_left_exactly_as_it_is():
    rng = np.random.default_rng(4)
    T_source_world = make_transform(Rotation.from_euler("z", 40, degrees=True).as_matrix(), [1.0, 2.0, 0.3])
    est = estimate_gravity(room_frames(T_source_world, 1.2, rng))
    assert est.already_z_up and est.tilt_deg < 1.0
    np.testing.assert_array_equal(est.T_world_source, np.eye(4))
    assert est.floor_height_m == pytest.approx(0.3, abs=0.01)
    # Asked to, it rotates by the tiny residual and puts the floor at 0.
    shifted = estimate_gravity(room_frames(T_source_world, 1.2, rng), GravityConfig(keep_z_up=False))
    assert shifted.T_world_source[2, 3] == pytest.approx(-0.3, abs=0.01)


def test_given_up_vector_and_rotation_between():
    for a, b in [([0, 1, 0], [0, 0, 1]), ([0, 0, -1], [0, 0, 1]), ([1, 2, 3], [-1, 0, 0.5])]:
        R = rotation_between(np.array(a, float), np.array(b, float))
        np.testing.assert_allclose(R @ (np.array(a) / np.linalg.norm(a)), np.array(b) / np.linalg.norm(b), atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    est = gravity_from_up([0.0, -2.0, 0.0], floor_height_m=1.5)
    assert est.method == "given" and est.tilt_deg == pytest.approx(90.0)
    np.testing.assert_allclose(est.T_world_source[:3, :3] @ [0, -1, 0], [0, 0, 1], atol=1e-12)
    # A point on the floor (up . p = 1.5) lands at z = 0.
    p = est.T_world_source @ np.array([0.3, -1.5, 7.0, 1.0])
    assert p[2] == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_array_equal(gravity_from_up([0, 0.01, 1]).T_world_source, np.eye(4))
    with pytest.raises(ValueError, match="non-zero"):
        gravity_from_up([0, 0, 0])


def test_no_floor_is_a_clear_error():
    rng = np.random.default_rng(5)
    frames = room_frames(np.eye(4), 1.2, rng, n=2)
    for f in frames:
        f.depth_m[:] = 0.0
    with pytest.raises(ValueError, match="no floor plane found"):
        estimate_gravity(frames)
    with pytest.raises(ValueError, match="no frames"):
        estimate_gravity([])


class _ListSource:
    def __init__(self, frames):
        self.frames = frames

    @property
    def intrinsics(self):
        return K

    def __len__(self):
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames)


def test_aligned_source_applies_the_transform_to_every_pose():
    rng = np.random.default_rng(6)
    T_sw = make_transform(Rotation.from_euler("x", 90, degrees=True).as_matrix(), [0, 0, 1])
    frames = room_frames(T_sw, 1.0, rng, n=3)
    aligned = AlignedSource(_ListSource(frames), invert(T_sw))
    assert len(aligned) == 3 and aligned.intrinsics == K
    for f, g in zip(frames, aligned, strict=True):
        np.testing.assert_allclose(g.T_world_cam, invert(T_sw) @ f.T_world_cam, atol=1e-12)
        assert g.T_world_cam[2, 3] == pytest.approx(1.0)  # camera height in the true world
        assert g.depth_m is f.depth_m or np.array_equal(g.depth_m, f.depth_m)
    with pytest.raises(ValueError, match="T_world_source"):
        AlignedSource(_ListSource(frames), np.zeros((4, 4)))


def test_recorded_transform_of_aligned_and_converted_sources():
    from assetmap.io.gravity import recorded_T_world_source

    T = make_transform(Rotation.from_euler("x", 30, degrees=True).as_matrix(), [0, 0, -0.5])
    src = _ListSource([])
    np.testing.assert_array_equal(recorded_T_world_source(src), np.eye(4))
    np.testing.assert_allclose(recorded_T_world_source(AlignedSource(src, T)), T)
    src.metadata = {"gravity": {"T_world_source": T.tolist()}}  # as FolderSource exposes it
    np.testing.assert_allclose(recorded_T_world_source(src), T)
