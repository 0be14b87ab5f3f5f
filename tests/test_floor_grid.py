"""FloorGrid: floor, free space and obstacles from rendered depth of known geometry."""

from __future__ import annotations

import time

import numpy as np
import pytest
import trimesh

from assetmap.fusion.floor_grid import (
    FloorGrid,
    FloorGridConfig,
    build_floor_grid,
    estimate_floor_z,
)
from assetmap.geometry.camera import CameraIntrinsics, unproject_depth
from assetmap.synth.render import RenderMesh, SceneRenderer
from assetmap.synth.trajectory import camera_pose

K = CameraIntrinsics.realsense_d435()


def _box(extents, center) -> RenderMesh:
    m = trimesh.creation.box(extents=extents)
    m.apply_translation(center)
    n = len(m.faces)
    return RenderMesh(m.vertices, m.faces, np.tile((150, 150, 150), (n, 1)), np.zeros(n, bool))


@pytest.fixture(scope="module")
def scene():
    """Floor at z = 0, a 0.4 m box 2 m ahead, a wall 4.5 m ahead; camera at 0.4 m looking along +x."""
    floor = _box([20, 20, 0.02], [0, 0, -0.01])
    box = _box([0.4, 0.4, 0.4], [2.0, 0.0, 0.2])
    wall = _box([0.1, 8, 2.5], [4.55, 0, 1.25])
    renderer = SceneRenderer([floor, box, wall], K)
    poses = [camera_pose(0.0, 0.0, 0.4, 0.0, np.radians(-10)), camera_pose(0.0, 0.05, 0.4, 0.0, np.radians(-10))]
    frames = []
    for T in poses:
        depth = renderer.render(T).depth_m
        frames.append((unproject_depth(depth, K, T_world_cam=T, stride=2), T))
    return frames


def _cell(grid, x, y):
    ij, inside = grid.cell_of(np.array([[x, y]]))
    assert inside[0]
    return int(ij[0, 0]), int(ij[0, 1])


def test_floor_free_and_obstacles_where_the_geometry_is(scene):
    grid = FloorGrid()
    for pts, T in scene:
        grid.integrate(pts, T, floor_z=0.0)
    occ, free, floor = grid.occupied(), grid.observed_free(), grid.observed_floor()
    # The box's front face (x = 1.8) and the wall's face (x = 4.5) are obstacles.
    assert occ[_cell(grid, 1.82, 0.0)] and occ[_cell(grid, 1.82, 0.15)]
    assert occ[_cell(grid, 4.51, 0.0)] and occ[_cell(grid, 4.51, 1.0)]
    # Floor between the camera and the box is observed floor and free.
    for x in (1.2, 1.5):
        assert floor[_cell(grid, x, 0.0)] and free[_cell(grid, x, 0.0)]
    # Behind the box (its shadow) nothing is observed; beside it the floor is.
    for x in (2.5, 3.0):
        c = _cell(grid, x, 0.0)
        assert not free[c] and not occ[c]
        assert free[_cell(grid, x, 1.0)]
    # Nothing beyond the wall.
    assert not free[_cell(grid, 5.0, 0.0)] and not occ[_cell(grid, 5.0, 0.0)]
    # No obstacle on open floor.
    ii, jj = np.nonzero(occ)
    xy = grid.origin_xy + (np.stack([ii, jj], 1) + 0.5) * grid.cell_m
    near_box = (np.abs(xy[:, 0] - 2.0) < 0.3) & (np.abs(xy[:, 1]) < 0.3)
    near_wall = np.abs(xy[:, 0] - 4.5) < 0.12
    assert np.all(near_box | near_wall)
    # Near the robot, below the camera's view, the disk it stands on is free.
    assert free[_cell(grid, 0.0, 0.0)]


def test_free_rays_descend_below_robot_height():
    cfg = FloorGridConfig(robot_height_m=0.8, camera_free_radius_m=0.0)
    # A hand-held camera at 1.6 m seeing the floor 4 m away: the ray runs below robot
    # height from half way on, so only the far half of the floor under it is cleared.
    grid = FloorGrid(cfg)
    grid.integrate(np.array([[4.0, 0.0, 0.0]], np.float32), camera_pose(0, 0, 1.6, 0.0, 0.0), 0.0)
    free = grid.free_frames > 0
    assert not free[_cell(grid, 1.0, 0.0)] and free[_cell(grid, 2.5, 0.0)] and free[_cell(grid, 3.9, 0.0)]
    # A low camera seeing a shelf top above it: a rising ray clears nothing under it.
    grid = FloorGrid(cfg)
    grid.integrate(np.array([[4.0, 0.0, 0.6], [4.01, 0.0, 0.6]], np.float32), camera_pose(0, 0, 0.4, 0.0, 0.0), 0.0)
    assert grid.free_frames.sum() == 0 and grid.occupied_frames.sum() == 1


def test_grid_grows_and_keeps_its_counts(scene):
    grid = FloorGrid()
    pts, T = scene[0]
    grid.integrate(pts, T, 0.0)
    before = grid.floor_frames[_cell(grid, 1.5, 0.0)]
    shape = grid.shape
    far = T.copy()
    far[:3, 3] += [20.0, -15.0, 0.0]
    grid.integrate(pts + np.array([20.0, -15.0, 0.0], np.float32), far, 0.0)
    assert grid.shape[0] > shape[0] and grid.shape[1] > shape[1]
    assert grid.floor_frames[_cell(grid, 1.5, 0.0)] == before
    assert grid.floor_frames[_cell(grid, 21.5, -15.0)] == before
    assert grid.n_frames == 2


def test_save_load_round_trip_and_bad_files(tmp_path, scene):
    grid = FloorGrid()
    for pts, T in scene:
        grid.integrate(pts, T, 0.0)
    path = grid.save(tmp_path / "floor_grid.npz")
    back = FloorGrid.load(path)
    assert back.shape == grid.shape and np.allclose(back.origin_xy, grid.origin_xy)
    for name in ("floor_frames", "free_frames", "occupied_frames"):
        assert np.array_equal(getattr(back, name), getattr(grid, name))
    assert back.floor_z == 0.0 and back.config == grid.config and back.n_frames == 2
    with pytest.raises(ValueError, match="not found"):
        FloorGrid.load(tmp_path / "missing.npz")
    (tmp_path / "bad.npz").write_bytes(b"not an npz")
    with pytest.raises(ValueError, match="bad.npz"):
        FloorGrid.load(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", schema=np.array("something/1"))
    with pytest.raises(ValueError, match="expected schema"):
        FloorGrid.load(tmp_path / "other.npz")


def test_bad_input_is_a_clear_error():
    grid = FloorGrid()
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        grid.integrate(np.zeros((10, 2)), np.eye(4), 0.0)
    with pytest.raises(ValueError, match="floor_z"):
        grid.integrate(np.zeros((10, 3)), np.eye(4), float("nan"))
    with pytest.raises(ValueError, match="T_world_cam"):
        grid.integrate(np.zeros((10, 3)), np.full((4, 4), np.nan), 0.0)
    pts = np.array([[1.0, 0.0, 0.0], [np.nan, 0.0, 0.0]] * 5, np.float32)
    grid.integrate(pts, camera_pose(0, 0, 0.4, 0.0, 0.0), 0.0)  # NaN points are skipped
    assert grid.floor_frames.sum() == 1
    with pytest.raises(ValueError, match="obstacle_min_m"):
        FloorGridConfig(floor_margin_m=0.1, obstacle_min_m=0.05)


def test_integration_costs_a_few_milliseconds(scene):
    pts, T = scene[0]
    assert 15_000 < len(pts) < 80_000
    pts = pts[np.random.default_rng(0).choice(len(pts), 20_000, replace=False)]
    grid = FloorGrid()
    grid.integrate(pts, T, 0.0)
    t = time.perf_counter()
    for _ in range(10):
        grid.integrate(pts, T, 0.0)
    per_frame = (time.perf_counter() - t) / 10
    assert per_frame < 0.05  # a few ms on an idle core; generous for shared CI cores


def test_floor_height_estimate(scene):
    pts, T = scene[0]
    assert abs(estimate_floor_z(pts + np.array([0, 0, 0.37], np.float32), 0.77) - 0.37) < 0.01
    assert estimate_floor_z(pts[:50], 0.4) is None


def test_built_from_a_sequence(synth_sequence):
    from shapely import contains_xy

    from assetmap.synth.scenes import make_scene

    seq = synth_sequence("small_office", 0, frames=24, clean=True)
    grid = build_floor_grid(seq, floor_z=None, poses="ground_truth", stride=2)
    assert grid.n_frames == 12 and abs(grid.floor_z) < 0.01
    scene = make_scene("small_office", 0)
    free = grid.observed_free()
    ii, jj = np.nonzero(free)
    xy = grid.origin_xy + (np.stack([ii, jj], 1) + 0.5) * grid.cell_m
    inside = contains_xy(scene.floorplan.buffer(0.1), xy[:, 0], xy[:, 1])
    assert free.sum() * grid.cell_m ** 2 > 4.0
    assert inside.mean() > 0.98  # free space stays inside the room
    # Obstacles are the furniture and the walls, nothing else.
    ii, jj = np.nonzero(grid.occupied())
    occ_xy = grid.origin_xy + (np.stack([ii, jj], 1) + 0.5) * grid.cell_m
    explained = ~contains_xy(scene.floorplan.buffer(-0.15), occ_xy[:, 0], occ_xy[:, 1])
    hit_objects = 0
    for o in scene.objects:
        in_fp = contains_xy(o.footprint.buffer(0.1), occ_xy[:, 0], occ_xy[:, 1])
        explained |= in_fp
        hit_objects += int(in_fp.sum() >= 5)
    assert len(occ_xy) > 100 and explained.mean() > 0.95
    assert hit_objects >= 2
