"""Trajectories: low vantage, smooth, clear of obstacles, and they see every object."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely import distance as shp_distance
from shapely import points

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.synth.render import SceneRenderer
from assetmap.synth.scenes import EVAL_CATEGORIES, make_scene
from assetmap.synth.trajectory import TrajectoryConfig, camera_pose, plan_trajectory


@pytest.fixture(scope="module")
def office():
    scene = make_scene("small_office", 2)
    return scene, plan_trajectory(scene, seed=2)


def test_camera_pose_axes():
    T = camera_pose(1.0, 2.0, 0.4, math.pi / 2, math.radians(8))
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    z = T[:3, 2]  # optical axis: towards +y, tilted up
    assert z[1] > 0.9 and z[2] == pytest.approx(math.sin(math.radians(8)))
    assert T[2, 1] < 0  # image down is world down-ish


def test_low_vantage_and_pitch(office):
    _, traj = office
    z = traj.positions[:, 2]
    assert z.min() > 0.29 and z.max() < 0.46
    pitch = np.degrees(np.arcsin(traj.T_world_cam[:, 2, 2]))
    assert pitch.min() > 3.5 and pitch.max() < 11.5


def test_smooth_and_constant_speed(office):
    _, traj = office
    dt = np.diff(traj.stamps)
    v = np.linalg.norm(np.diff(traj.positions[:, :2], axis=0), axis=1) / dt
    assert v.max() < 0.5 * 1.15
    yaw = np.unwrap(np.arctan2(traj.T_world_cam[:, 1, 2], traj.T_world_cam[:, 0, 2]))
    assert np.abs(np.diff(yaw) / dt).max() < math.radians(60)


def test_keeps_clear_of_walls_and_objects(office):
    scene, traj = office
    p = points(traj.positions[:, :2])
    assert all(scene.floorplan.contains(q) for q in p)
    walls = scene.floorplan.exterior
    assert shp_distance(walls, p).min() > 0.3
    for fp in scene.obstacle_footprints():
        assert shp_distance(fp, p).min() > 0.3


def test_frame_count_defaults_and_override(office):
    scene, traj = office
    assert 100 <= len(traj) <= 150
    assert len(plan_trajectory(scene, TrajectoryConfig(frames=17), seed=2)) == 17
    fast = plan_trajectory(scene, TrajectoryConfig(fps=2.0), seed=2)
    assert fast.fps == 2.0 and np.allclose(np.diff(fast.stamps), 0.5)


def test_deterministic(office):
    scene, traj = office
    again = plan_trajectory(scene, seed=2)
    assert np.array_equal(again.T_world_cam, traj.T_world_cam)
    other = plan_trajectory(scene, seed=3)
    assert not np.array_equal(other.T_world_cam[:10], traj.T_world_cam[:10])


def _coverage(kind: str, seed: int) -> dict[int, int]:
    scene = make_scene(kind, seed)
    traj = plan_trajectory(scene, seed=seed)
    renderer = SceneRenderer(scene.render_meshes(), CameraIntrinsics.realsense_d435().scaled(0.25))
    best: dict[int, int] = {}
    for T in traj.T_world_cam:
        ids, counts = np.unique(renderer.render(T).instance, return_counts=True)
        for k, c in zip(ids.tolist(), counts.tolist(), strict=True):
            best[k] = max(best.get(k, 0), c)
    # >= 20 px at quarter resolution: >= 320 px at 640x480.
    return {o.id: best.get(o.id, 0) for o in scene.objects if o.category in EVAL_CATEGORIES and best.get(o.id, 0) < 20}


def test_every_object_seen_small_office():
    assert _coverage("small_office", 5) == {}


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["hallway", "lounge"])
def test_every_object_seen_large_scenes(kind):
    assert _coverage(kind, 5) == {}
