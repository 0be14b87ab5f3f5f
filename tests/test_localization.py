"""Pose refinement against the fused map: tracking recovers a known drift, degenerate
views keep their odometry, bad input (jumps, empty depth, turns in place) is counted
and never moves the map beyond the gate, the pose graph closes a loop, and the
trajectory formats and errors are TUM's."""

from __future__ import annotations

import numpy as np
import pytest

from assetmap.fusion.floor_grid import FloorGridConfig
from assetmap.fusion.volume import VolumeConfig
from assetmap.geometry.camera import CameraIntrinsics
from assetmap.geometry.se3 import invert, rot_z
from assetmap.localization.config import LocalizationConfig
from assetmap.localization.landmarks import WallLandmarks
from assetmap.localization.manhattan import (
    ManhattanConfig,
    measure_axes,
    observe_yaw,
    turned,
    vertical_normals,
)
from assetmap.localization.posegraph import PoseGraph, information
from assetmap.localization.trajectory import read_tum, trajectory_errors, write_tum
from assetmap.stages.fusion import FusionStage
from assetmap.stages.localization import LocalizationStage
from assetmap.types import Frame

K = CameraIntrinsics.realsense_d435()


@pytest.fixture(autouse=True, scope="module")
def _quiet_open3d():
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)


def look(position, yaw_deg: float, pitch_deg: float = 5.0) -> np.ndarray:
    """``T_world_cam`` of a level camera at ``position`` looking along ``yaw`` (world z up)."""
    yaw, pitch = np.radians(yaw_deg), np.radians(pitch_deg)
    z = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = position
    return T


def drifted(T_gt: np.ndarray, yaw_deg_per_step: float, xy_per_step=(0.0, 0.0)) -> np.ndarray:
    """Odometry with a constant yaw and position error per step, entering at the robot."""
    out = [T_gt[0]]
    D = np.eye(4)
    for k in range(1, len(T_gt)):
        p = (D @ T_gt[k])[:3, 3]
        E = np.eye(4)
        E[:3, :3] = rot_z(np.radians(yaw_deg_per_step))
        E[:3, 3] = p - E[:3, :3] @ p + np.r_[xy_per_step, 0.0]
        D = E @ D
        out.append(D @ T_gt[k])
    return np.array(out)


@pytest.fixture(scope="module")
def office():
    """The synthetic small office (seed 0) and an ideal depth renderer of it."""
    from assetmap.synth.render import SceneRenderer
    from assetmap.synth.scenes import make_scene

    scene = make_scene("small_office", 0)
    return scene, SceneRenderer(scene.render_meshes(), K)


def render(office, T_gt: np.ndarray, T_odom: np.ndarray, stamps=None) -> list[Frame]:
    _, renderer = office
    frames = []
    for i, (G, T_o) in enumerate(zip(T_gt, T_odom, strict=True)):
        out = renderer.render(G)
        depth = np.where(out.depth_m < 6.0, out.depth_m, 0).astype(np.float32)
        frames.append(Frame(i, float(i if stamps is None else stamps[i]), out.rgb, depth, K, T_o, f"render {i}"))
    return frames


def run(frames: list[Frame], config: LocalizationConfig | None = None) -> LocalizationStage:
    config = config or LocalizationConfig(enabled=True)
    config.enabled = True
    fusion = FusionStage(VolumeConfig(), FloorGridConfig())
    stage = LocalizationStage(config, fusion, 4.0)
    for f in frames:
        fusion.integrate(stage.refine(f), 4.0, None)
    return stage


def walk(n: int = 14) -> np.ndarray:
    """A walk through the office: forward, a turn, forward, looking around."""
    poses = []
    for k in range(n):
        s = k / (n - 1)
        x, y = 0.9 + 2.4 * s, 1.2 + 2.2 * s
        poses.append(look([x, y, 0.4], 20 + 110 * s + 25 * np.sin(3 * np.pi * s)))
    return np.array(poses)


def test_refinement_recovers_a_known_drift(office):
    T_gt = walk()
    T_odom = drifted(T_gt, yaw_deg_per_step=1.0, xy_per_step=(0.01, -0.01))
    # An odometry five times worse than the default prior's (1 degree and 1.4 cm per
    # 0.25 m step): its prior says so.
    config = LocalizationConfig(enabled=True)
    config.prior.yaw_deg_per_m, config.prior.xy_per_m = 4.0, 0.056
    stage = run(render(office, T_gt, T_odom), config)
    _, _, T_o, T_r = stage.trajectory()
    e_odom = np.linalg.norm(T_o[:, :2, 3] - T_gt[:, :2, 3], axis=1)
    e_ref = np.linalg.norm(T_r[:, :2, 3] - T_gt[:, :2, 3], axis=1)
    yaw = lambda T: np.degrees(np.arctan2(T[:, 1, 2], T[:, 0, 2]))  # noqa: E731
    yaw_err = np.abs((yaw(T_r) - yaw(T_gt) + 180) % 360 - 180)
    odom_yaw_err = np.abs((yaw(T_o) - yaw(T_gt) + 180) % 360 - 180)
    assert e_odom[-1] > 0.12 and odom_yaw_err[-1] > 12  # the drift is real: 13 degrees of yaw by the end
    assert e_ref.max() < 0.4 * e_odom.max() and e_ref[-1] < 0.3 * e_odom[-1], e_ref.round(3)
    assert yaw_err.max() < 0.25 * odom_yaw_err.max(), yaw_err.round(2)
    assert stage.summary()["refined"] >= len(T_gt) - 3


def test_a_blank_wall_keeps_the_odometry_along_it():
    """A camera before a flat wall: its distance and yaw are corrected, its slide along
    the wall is degenerate and keeps the odometry."""
    T_wall = [look([0.0, y, 0.4], 0.0, 0.0) for y in (0.0, 0.1, 0.2, 0.3)]

    def wall_depth(T):
        # The wall x = 2 seen by a camera at T: depth along the optical axis.
        v, u = np.mgrid[0:K.height, 0:K.width]
        rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, float)], -1) @ T[:3, :3].T
        t = (2.0 - T[0, 3]) / rays[..., 0]
        return np.where((t > 0) & (t < 5), t, 0).astype(np.float32)

    rgb = np.full((K.height, K.width, 3), 128, np.uint8)
    frames = [Frame(i, float(i), rgb, wall_depth(T), K, T) for i, T in enumerate(T_wall[:3])]
    # The last frame's odometry is off 8 cm along the wall and 4 cm towards it.
    T_odom = T_wall[3].copy()
    T_odom[:3, 3] += [0.04, 0.08, 0.0]
    frames.append(Frame(3, 3.0, rgb, wall_depth(T_wall[3]), K, T_odom))
    config = LocalizationConfig()
    config.prior.xy_m = 0.05  # an odometry this uncertain lets the wall correct 4 cm
    stage = run(frames, config)
    T = stage.trajectory()[3][-1]
    assert abs(T[0, 3] - T_wall[3][0, 3]) < 0.005  # the distance to the wall is corrected
    assert abs(T[1, 3] - T_odom[1, 3]) < 1e-6  # the slide along it is not touched
    assert stage.summary()["refined"] == 3


def test_a_view_of_the_floor_alone_is_degenerate_and_falls_back():
    """Planar refinement (x, y, yaw) from a floor: nothing constrained, odometry kept."""
    T0 = look([0.0, 0.0, 0.5], 0.0, -60.0)
    v, u = np.mgrid[0:K.height, 0:K.width]

    def floor_depth(T):
        rays = np.stack([(u - K.cx) / K.fx, (v - K.cy) / K.fy, np.ones_like(u, float)], -1)
        d = rays @ T[:3, :3].T
        t = -T[2, 3] / np.where(d[..., 2] < -1e-6, d[..., 2], np.nan)
        return np.nan_to_num(np.where(t > 0, t, 0), nan=0.0).astype(np.float32)

    rgb = np.full((K.height, K.width, 3), 90, np.uint8)
    poses = [T0.copy() for _ in range(4)]
    for k, T in enumerate(poses):
        T[0, 3] = 0.05 * k
    odom = [T.copy() for T in poses]
    odom[3][:2, 3] += [0.05, -0.05]
    frames = [Frame(k, float(k), rgb, floor_depth(poses[k]), K, odom[k]) for k in range(4)]
    stage = run(frames)
    assert stage.unrefined.get("degenerate") == [1, 2, 3]
    np.testing.assert_allclose(stage.trajectory()[3][-1], odom[3], atol=1e-9)


def test_an_odometry_jump_is_counted_and_not_mapped(office):
    """The odometry teleports 1.2 m mid-walk and stays offset: the jump's translation is
    dropped, the map agrees, and no refined step is larger than the walk's."""
    T_gt = walk(12)
    T_odom = T_gt.copy()
    T_odom[6:, 0, 3] += 1.2
    stage = run(render(office, T_gt, T_odom, stamps=np.arange(12) * 0.5))  # walking at 0.6 m/s
    _, _, _, T_r = stage.trajectory()
    steps = np.linalg.norm(np.diff(T_r[:, :3, 3], axis=0), axis=1)
    true_steps = np.linalg.norm(np.diff(T_gt[:, :3, 3], axis=0), axis=1)
    assert np.all(steps < true_steps + 0.1), steps.round(3)
    assert np.linalg.norm(T_r[-1, :3, 3] - T_gt[-1, :3, 3]) < 0.1
    jumps = stage.unrefined.get("odometry jump", [])
    assert 6 in jumps or 6 not in sum(stage.unrefined.values(), [])  # healed, or counted as a jump


def test_frames_with_almost_no_depth_are_counted(office):
    T_gt = walk(8)
    frames = render(office, T_gt, drifted(T_gt, 0.5))
    for k in (3, 4):
        d = frames[k].depth_m.copy()
        keep = np.zeros_like(d, bool)
        keep[200:300, 300:400] = True  # 3 % of the pixels (past the frame gate's 2 %), in one patch
        frames[k] = Frame(k, float(k), frames[k].rgb, np.where(keep, d, 0), K, frames[k].T_world_cam)
    stage = run(frames)
    assert stage.unrefined.get("too little depth") == [3, 4]
    _, _, T_o, T_r = stage.trajectory()
    # The starved frames moved by the odometry increment from the last refined pose.
    for k in (3, 4):
        inc_odom = invert(T_o[k - 1]) @ T_o[k]
        np.testing.assert_allclose(invert(T_r[k - 1]) @ T_r[k], inc_odom, atol=1e-9)


def test_a_turn_in_place_keeps_position_and_fixes_yaw(office):
    T_gt = np.array([look([2.0, 2.4, 0.4], yaw) for yaw in range(0, 200, 20)])
    T_odom = drifted(T_gt, yaw_deg_per_step=0.4)  # 2 % of each 20-degree turn ...
    config = LocalizationConfig(enabled=True)
    config.prior.yaw_per_rad = 0.02  # ... the prior's 1 sigma
    stage = run(render(office, T_gt, T_odom), config)
    _, _, T_o, T_r = stage.trajectory()
    yaw = lambda T: np.degrees(np.arctan2(T[:, 1, 2], T[:, 0, 2]))  # noqa: E731
    err_odom = np.abs((yaw(T_o) - yaw(T_gt) + 180) % 360 - 180)
    err_ref = np.abs((yaw(T_r) - yaw(T_gt) + 180) % 360 - 180)
    assert err_odom[-1] > 3.0
    assert err_ref.max() < 0.6, err_ref.round(2)
    assert np.linalg.norm(T_r[:, :2, 3] - T_gt[:, :2, 3], axis=1).max() < 0.03


def test_corrections_stay_within_the_gate(office):
    """The odometry slips 0.6 m sideways (beyond what tracking can recover, slow enough
    for the speed check at 1 s per frame): no frame is moved further from its prediction
    than the gate allows, and the map is no worse off than the odometry."""
    T_gt = walk(10)
    T_odom = T_gt.copy()
    T_odom[5:, 1, 3] += 0.6
    stage = run(render(office, T_gt, T_odom, stamps=np.arange(10) * 1.0))
    gate = stage.config.gate
    _, _, T_o, T_r = stage.trajectory()
    for k in range(1, 10):
        pred = T_r[k - 1] @ invert(T_o[k - 1]) @ T_o[k]
        assert np.linalg.norm(T_r[k, :3, 3] - pred[:3, 3]) <= gate.max_correction_m + 1e-9
        angle = np.degrees(np.arccos(np.clip((np.trace(pred[:3, :3].T @ T_r[k, :3, :3]) - 1) / 2, -1, 1)))
        assert angle <= gate.max_correction_deg + 1e-6
    err = np.linalg.norm(T_r[:, :2, 3] - T_gt[:, :2, 3], axis=1)
    assert err[:5].max() < 0.03 and err[5:].max() < 0.6 + 0.05, err.round(3)


def test_wall_landmarks_snap_to_the_building_axes_and_grow():
    lm = WallLandmarks()
    a = np.radians(1.5)  # a wall fitted 1.5 degrees off, on a drifting map
    n = [np.cos(a), np.sin(a), 0.0]
    lm.update([{"normal": n, "offset": 2.0, "segments": [[0.0, 2.0]], "z_range": [0.0, 2.4]}], 10)
    assert len(lm.walls) == 1 and lm.axis_rad == pytest.approx(a % (np.pi / 2))
    # A perpendicular wall snaps to the axes; the first wall seen further along grows.
    b = a + np.pi / 2 + np.radians(2.0)
    lm.update([{"normal": [np.cos(b), np.sin(b), 0.0], "offset": 1.0, "segments": [[-1.0, 1.0]],
                "z_range": [0.0, 2.4]},
               {"normal": n, "offset": 2.02, "segments": [[1.5, 5.0]], "z_range": [0.0, 2.4]}], 20)
    assert len(lm.walls) == 2
    assert np.degrees(np.arctan2(lm.walls[1].normal[1], lm.walls[1].normal[0])) == pytest.approx(
        np.degrees(a) + 90, abs=1e-6)
    assert lm.walls[0].extent[1] == pytest.approx(5.0, abs=0.2)
    assert lm.walls[0].offset == pytest.approx(2.0, abs=1e-6)  # the landmark does not drift


# --- the building's axes as a compass ------------------------------------------------


def test_a_frames_walls_give_the_axes_and_its_yaw_error(office):
    """On the office's walls (along x and y): the axes to a tenth of a degree, and a
    prediction turned by a few degrees is seen turned by as much."""
    cfg = ManhattanConfig()
    for T in walk()[::4]:
        frame = render(office, [T], [T])[0]
        axis, sigma = measure_axes(vertical_normals(frame, T, cfg), cfg)
        assert abs((np.degrees(axis) + 45) % 90 - 45) < 0.1 and sigma < np.radians(0.3)
        for turn in (-3.0, 1.0, 4.0):
            obs = observe_yaw(vertical_normals(frame, turned(T, np.radians(turn)), cfg), 0.0, cfg)
            assert np.degrees(obs.offset_rad) == pytest.approx(turn, abs=0.1)


def test_surfaces_off_the_axes_give_no_axes_and_no_yaw():
    cfg = ManhattanConfig()
    rng = np.random.default_rng(3)
    theta = rng.uniform(-np.pi, np.pi, 2000)  # a room of furniture at every angle
    assert measure_axes(np.stack([np.cos(theta), np.sin(theta)], 1), cfg) is None
    # One tall cabinet standing 5 degrees off, 200 normals: too few to be a wall.
    a = np.radians(5.0) + rng.normal(0, 0.01, 200)
    assert observe_yaw(np.stack([np.cos(a), np.sin(a)], 1), 0.0, cfg) is None


def test_the_compass_holds_the_yaw_of_a_drifting_walk(office):
    """1 degree of yaw drift per step: with the axes taken from the first frame and every
    frame's walls observed against them, the yaw error stays under half of what map
    alignment alone leaves."""
    T_gt = walk()
    frames = render(office, T_gt, drifted(T_gt, yaw_deg_per_step=1.0, xy_per_step=(0.01, -0.01)))
    yaw = lambda T: np.degrees(np.arctan2(T[:, 1, 2], T[:, 0, 2]))  # noqa: E731
    errors = {}
    for on in (True, False):
        config = LocalizationConfig(enabled=True)
        config.manhattan.enabled = on
        config.prior.yaw_deg_per_m, config.prior.xy_per_m = 4.0, 0.056
        stage = run(frames, config)
        T_r = stage.trajectory()[3]
        errors[on] = np.abs((yaw(T_r) - yaw(T_gt) + 180) % 360 - 180)
        if on:
            assert stage.compass["axes_frame"] == 0
            assert stage.compass["observed"] >= len(T_gt) - 3
    assert errors[True].max() < 0.5 and errors[True].max() < 0.6 * errors[False].max(), (errors[True].round(2),
                                                                                         errors[False].round(2))


def test_without_walls_in_the_first_frames_the_first_frame_that_sees_them_sets_the_axes(office):
    """Three views of the floor, turning 90 degrees each (past the axes' yaw budget), then
    the walk: the walk's first frame measures the axes alone and the rest observe their yaw."""
    floor = np.array([look([2.0, 2.4, 0.4], yaw, -60.0) for yaw in (0.0, 90.0, 180.0)])
    T_gt = np.concatenate([floor, walk()])
    frames = render(office, T_gt, T_gt)
    config = LocalizationConfig(enabled=True)
    stage = run(frames, config)
    assert stage.compass["axes_frame"] == 3 and stage.summary()["compass"]["axes_frames"] == 1
    assert abs((np.degrees(stage.landmarks.axis_rad) + 45) % 90 - 45) < 0.3
    assert stage.compass["observed"] >= len(walk()) - 3


# --- pose graph and loop closure -----------------------------------------------------


def test_the_pose_graph_closes_a_loop():
    """A square loop of 16 keyframes whose sequential edges carry a yaw bias: one loop
    edge from the last keyframe to the first pulls the end back."""
    T_gt = [look([2 * np.cos(t), 2 * np.sin(t), 0.4], np.degrees(t) + 90) for t in np.linspace(0, 2 * np.pi, 17)[:-1]]
    T_gt.append(look([2.0, 0.05, 0.4], 90.0))  # back at the start
    T_est = drifted(np.array(T_gt), yaw_deg_per_step=1.0)
    g = PoseGraph()
    seq_info = information(np.full(3, 0.01), np.full(3, np.radians(0.5)))
    for k, T in enumerate(T_est):
        g.add_node(k, T, seq_info if k else None)
    g.add_loop(len(T_gt) - 1, 0, invert(T_gt[0]) @ T_gt[-1], information(np.full(3, 0.005), np.full(3, np.radians(0.2))))
    before = np.linalg.norm(T_est[-1][:3, 3] - T_gt[-1][:3, 3])
    poses, kept = g.optimize(max_correspondence_m=0.6)
    after = np.linalg.norm(poses[-1][:3, 3] - T_gt[-1][:3, 3])
    assert kept == [True]
    assert before > 0.3 and after < 0.2 * before
    errs = [np.linalg.norm(P[:3, 3] - G[:3, 3]) for P, G in zip(poses, T_gt, strict=True)]
    assert max(errs) < 0.5 * before
    restored = PoseGraph.from_arrays(g.state_arrays())
    assert len(restored) == len(g) and len(restored.loops) == 1


def test_a_revisit_is_detected_and_verified(office):
    from assetmap.fusion.volume import WorldVolume
    from assetmap.localization import loops

    T_a = look([1.2, 1.5, 0.4], 40.0)
    T_b = look([1.3, 1.45, 0.4], 45.0)
    error = np.eye(4)
    error[:3, :3] = rot_z(np.radians(2.0))
    error[:2, 3] = (0.12, -0.08)
    frames = render(office, np.array([T_a, T_b]), np.array([T_a, error @ T_b]))
    vol = WorldVolume(VolumeConfig(keyframe_translation_m=0.01))
    for f in frames:
        vol.integrate(f, 4.0)
    assert len(vol.keyframes) == 2
    cfg = LocalizationConfig().loops
    travel = np.array([0.0, 10.0])
    assert loops.candidates(vol.keyframes, 1, travel, cfg) == [0]
    m = loops.verify(vol.keyframes, 0, 1, 10.0, cfg, planar=True)
    assert m is not None
    T_b_fixed = vol.keyframes[0].T_world_cam @ m.T_old_new
    assert np.linalg.norm(T_b_fixed[:3, 3] - T_b[:3, 3]) < 0.02
    assert m.correction_m == pytest.approx(np.linalg.norm(error[:2, 3] + (error[:3, :3] @ T_b[:3, 3] - T_b[:3, 3])[:2]),
                                           abs=0.03)
    # Too far back along the path for the travel limit, the same pair is no candidate.
    assert loops.candidates(vol.keyframes, 1, np.array([0.0, 1.0]), cfg) == []


# --- trajectories ----------------------------------------------------------------------


def test_tum_trajectories_round_trip_and_their_errors(tmp_path):
    rng = np.random.default_rng(3)
    T = np.array([look(rng.normal(size=3), rng.uniform(-180, 180), rng.uniform(-20, 20)) for _ in range(20)])
    stamps = np.arange(20) * 0.5
    path = write_tum(tmp_path / "traj.txt", stamps, T, header="test")
    s2, T2 = read_tum(path)
    np.testing.assert_allclose(s2, stamps)
    np.testing.assert_allclose(T2, T, atol=1e-6)
    # A rigidly moved copy has no ATE and no RPE.
    M = look([1.0, -2.0, 0.3], 33.0)
    moved = np.array([M @ P for P in T])
    e = trajectory_errors(moved, T)
    assert e.ate_rmse_m < 1e-9 and e.rpe_trans_rmse_m < 1e-9 and e.final_error_m > 1.0
    # One pose 10 cm off: RPE sees it twice (into and out of it).
    bad = T.copy()
    bad[10, 0, 3] += 0.1
    e = trajectory_errors(bad, T)
    assert e.rpe_trans_rmse_m == pytest.approx(np.sqrt(2 * 0.01 / 19), rel=1e-6)
    assert 0.0 < e.ate_rmse_m < 0.1
    (tmp_path / "broken.txt").write_text("1.0 2 3 4 0 0 0\n")
    with pytest.raises(ValueError, match="broken.txt:1"):
        read_tum(tmp_path / "broken.txt")


def test_a_loop_closure_moves_the_trajectory_and_refuses_the_map(office):
    """A loop around the office with a yaw bias in the odometry, loop closure on: the
    revisit of the start is detected, the pose graph moves the keyframes, the map is
    re-fused from them, and every change is listed."""
    t = np.linspace(0, 2 * np.pi, 25)
    T_gt = np.array([look([2.2 + 0.9 * np.cos(a), 2.5 + 0.9 * np.sin(a), 0.4], np.degrees(a) + 150) for a in t])
    T_odom = drifted(T_gt, yaw_deg_per_step=0.6)
    config = LocalizationConfig()
    config.loops.enabled = True
    config.loops.min_travel_m = 3.0
    config.loops.refuse_min_m = 0.0  # re-fuse on any move, to exercise it
    config.tracking.walls = False
    stage = run(render(office, T_gt, T_odom), config)
    assert stage.graph.loops and stage.corrections, stage.summary()
    c = stage.corrections[0]
    assert c["refused"] and c["max_move_m"] >= 0.0 and c["loops"]
    vol = stage.fusion.volume
    # The keyframes carry the optimised poses, and the re-fused TSDF has a surface again.
    np.testing.assert_allclose(np.array([k.T_world_cam for k in vol.keyframes]), np.array(stage.graph.T_world_cam))
    vol.update_surface()
    assert len(vol.surface) > 1000
    _, _, T_o, T_r = stage.trajectory()
    assert np.linalg.norm(T_r[-1, :2, 3] - T_gt[-1, :2, 3]) < np.linalg.norm(T_o[-1, :2, 3] - T_gt[-1, :2, 3])
