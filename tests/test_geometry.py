from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from assetmap.geometry import (
    CameraIntrinsics,
    OrientedBox,
    check_transform,
    compose,
    invert,
    iou3d,
    make_transform,
    project_points,
    transform_points,
    unproject_depth,
    voxel_downsample,
)
from assetmap.geometry.boxes import _polyhedral_intersection_volume, intersection_volume
from assetmap.geometry.se3 import from_quat_wxyz, quat_wxyz, wrap_angle


def random_transform(rng: np.random.Generator) -> np.ndarray:
    return make_transform(Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(), rng.normal(size=3))


def unit_cube(center=(0, 0, 0), R=None) -> OrientedBox:
    return OrientedBox(np.asarray(center, float), np.ones(3), np.eye(3) if R is None else R)


# --- rigid transforms ---------------------------------------------------------------

def test_invert_and_compose_round_trip():
    rng = np.random.default_rng(0)
    T_a_b, T_b_c = random_transform(rng), random_transform(rng)
    np.testing.assert_allclose(compose(T_a_b, invert(T_a_b)), np.eye(4), atol=1e-12)
    p_c = rng.normal(size=(10, 3))
    np.testing.assert_allclose(
        transform_points(compose(T_a_b, T_b_c), p_c), transform_points(T_a_b, transform_points(T_b_c, p_c)), atol=1e-12
    )


def test_quaternion_round_trip():
    R = Rotation.from_euler("zyx", [0.3, -0.2, 1.1]).as_matrix()
    q = quat_wxyz(R)
    assert q[0] >= 0 and np.isclose(np.linalg.norm(q), 1.0)
    np.testing.assert_allclose(from_quat_wxyz(q), R, atol=1e-12)
    assert np.isclose(wrap_angle(3 * np.pi), -np.pi)


@pytest.mark.parametrize(
    "T, message",
    [
        (np.eye(3), "shape"),
        (np.full((4, 4), np.nan), "non-finite"),
        (np.diag([1.0, 1.0, -1.0, 1.0]), "rotation"),
        (np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 1, 1.0]]), "bottom row"),
    ],
)
def test_check_transform_rejects_bad_poses(T, message):
    with pytest.raises(ValueError, match=message):
        check_transform(T, "pose")


# --- camera -------------------------------------------------------------------------

def test_unproject_project_round_trip():
    K = CameraIntrinsics(64, 48, 50.0, 52.0, 31.5, 23.5)
    rng = np.random.default_rng(1)
    depth = rng.uniform(0.5, 4.0, size=K.shape).astype(np.float32)
    depth[5, 7] = 0.0  # invalid pixels are dropped
    depth[6, 8] = np.nan
    pts = unproject_depth(depth, K)
    assert pts.shape == (K.width * K.height - 2, 3)
    uv, inside = project_points(pts, K)
    assert inside.all()
    v, u = np.mgrid[0 : K.height, 0 : K.width]
    keep = np.isfinite(depth) & (depth > 0)
    np.testing.assert_allclose(uv[:, 0], u[keep], atol=1e-3)
    np.testing.assert_allclose(uv[:, 1], v[keep], atol=1e-3)
    np.testing.assert_allclose(pts[:, 2], depth[keep], rtol=1e-6)


def test_unproject_to_world_uses_pose():
    K = CameraIntrinsics(4, 4, 2.0, 2.0, 1.5, 1.5)
    depth = np.full(K.shape, 2.0, np.float32)
    T_world_cam = make_transform(t=[1.0, 2.0, 3.0])
    pts_w = unproject_depth(depth, K, T_world_cam=T_world_cam)
    np.testing.assert_allclose(pts_w - [1, 2, 3], unproject_depth(depth, K), atol=1e-6)


def test_intrinsics_validation():
    with pytest.raises(ValueError, match="focal"):
        CameraIntrinsics(640, 480, 0.0, 600.0, 320, 240)
    with pytest.raises(ValueError, match="size"):
        CameraIntrinsics(0, 480, 600.0, 600.0, 320, 240)
    with pytest.raises(ValueError, match="does not match"):
        unproject_depth(np.ones((10, 10)), CameraIntrinsics.realsense_d435())


def test_voxel_downsample_averages_per_voxel():
    pts = np.array([[0.01, 0.01, 0.01], [0.03, 0.03, 0.03], [0.11, 0.0, 0.0]], np.float32)
    colors = np.array([[0, 0, 0], [100, 100, 100], [255, 0, 0]], np.uint8)
    out, out_c = voxel_downsample(pts, 0.1, colors)
    np.testing.assert_allclose(out, [[0.02, 0.02, 0.02], [0.11, 0.0, 0.0]], atol=1e-6)
    np.testing.assert_array_equal(out_c, [[50, 50, 50], [255, 0, 0]])


# --- oriented boxes -----------------------------------------------------------------

def test_iou_hand_computed_cases():
    a = unit_cube()
    assert iou3d(a, a) == pytest.approx(1.0)
    assert iou3d(a, unit_cube((0.5, 0, 0))) == pytest.approx(1 / 3)  # 0.5 / 1.5
    assert iou3d(a, unit_cube((0, 0, 0.25))) == pytest.approx(0.6)  # 0.75 / 1.25
    assert iou3d(a, unit_cube((0.5, 0.5, 0))) == pytest.approx(0.25 / 1.75)
    assert iou3d(a, unit_cube((2, 0, 0))) == 0.0
    small = OrientedBox(np.zeros(3), [0.5, 0.5, 0.5], np.eye(3))
    assert iou3d(a, small) == pytest.approx(0.125)


def test_iou_of_rotated_squares_is_an_octagon():
    # A unit square and itself turned by 45 degrees overlap in a regular octagon of
    # area 2 (sqrt 2 - 1), so IoU = 1 / sqrt 2.
    octagon = 2 * (np.sqrt(2) - 1)
    expected = octagon / (2 - octagon)
    assert expected == pytest.approx(1 / np.sqrt(2))
    yawed = OrientedBox.from_yaw(np.zeros(3), np.ones(3), np.pi / 4)
    assert iou3d(unit_cube(), yawed) == pytest.approx(expected, abs=1e-9)
    # The same about x exercises the general (polyhedral) path.
    rolled = unit_cube(R=Rotation.from_euler("x", 45, degrees=True).as_matrix())
    assert not rolled.is_upright
    assert iou3d(unit_cube(), rolled) == pytest.approx(expected, abs=1e-7)


def test_upright_and_polyhedral_paths_agree():
    rng = np.random.default_rng(3)
    for _ in range(50):
        a = OrientedBox.from_yaw(rng.uniform(-0.5, 0.5, 3), rng.uniform(0.2, 1.5, 3), rng.uniform(-np.pi, np.pi))
        b = OrientedBox.from_yaw(rng.uniform(-0.5, 0.5, 3), rng.uniform(0.2, 1.5, 3), rng.uniform(-np.pi, np.pi))
        assert intersection_volume(a, b) == pytest.approx(_polyhedral_intersection_volume(a, b), abs=1e-7)


def test_box_containment_and_padding():
    box = OrientedBox.from_yaw([1.0, 0.0, 0.5], [2.0, 0.1, 1.0], np.pi / 2)  # long along world y
    inside = box.contains(np.array([[1.0, 0.9, 0.5], [1.0, 0.0, 0.99], [1.5, 0.0, 0.5], [1.0, 0.0, 1.2]]))
    assert inside.tolist() == [True, True, False, False]
    padded = box.padded(0.5)
    np.testing.assert_allclose(padded.size, [2.5, 0.6, 1.0])
    assert box.yaw == pytest.approx(np.pi / 2)
    np.testing.assert_allclose(OrientedBox.from_dict(box.to_dict()).corners(), box.corners(), atol=1e-12)


def test_box_from_points_is_tight():
    rng = np.random.default_rng(4)
    local = rng.uniform(-1, 1, (500, 3)) * [0.3, 0.2, 0.5]
    yaw = 0.7
    R = Rotation.from_euler("z", yaw).as_matrix()
    box = OrientedBox.from_points(local @ R.T + [2, 3, 0.5], yaw=yaw)
    assert box.contains(local @ R.T + [2, 3, 0.5]).all()
    np.testing.assert_allclose(box.size, [0.6, 0.4, 1.0], atol=0.02)


def test_box_validation():
    with pytest.raises(ValueError, match="non-negative"):
        OrientedBox(np.zeros(3), [-1, 1, 1], np.eye(3))
    with pytest.raises(ValueError, match="orthonormal"):
        OrientedBox(np.zeros(3), [1, 1, 1], np.ones((3, 3)))
