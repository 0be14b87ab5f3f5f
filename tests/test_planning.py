"""Planning on a known room: occupancy, A*, ordering, coverage, validation, whole plans and the CLI.

The room: 6 x 4 m, a partition wall at x = 3 from y = 0 to y = 2.8 (a 1.2 m passage
above it), a table at (1.5, 2.0), the robot's last camera position at (1, 1).
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest
from scipy import ndimage

from assetmap.export.structure import build_structure
from assetmap.fusion.floor_grid import FloorGrid, FloorGridConfig
from assetmap.geometry.boxes import OrientedBox
from assetmap.planning.coverage import CameraModel, object_viewpoint, plan_coverage, task_targets
from assetmap.planning.fake_llm import FakeLLMServer, FakeReply
from assetmap.planning.grid import OccupancyConfig, build_occupancy
from assetmap.planning.llm import LLMConfig, make_llm_client
from assetmap.planning.paths import (
    astar,
    invalid_segments,
    polyline_length,
    segment_cells,
    smooth_path,
)
from assetmap.planning.plan import PlanConfig, RunInputs, make_plan, task_fixes_order, write_plan
from assetmap.planning.replies import RawWaypoint
from assetmap.planning.tour import order_tour, tour_length
from assetmap.planning.validate import reachable_mask, validate_waypoints, why_invalid
from assetmap.types import MapObject, SceneMap

C = 0.05


def _plane(p0, p1, n_obs=20) -> dict:
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    n = np.array([-d[1], d[0]])
    t = np.array([-n[1], n[0]])
    return {"normal": [n[0], n[1], 0.0], "offset": float(n @ p0), "u_range": sorted([float(p0 @ t), float(p1 @ t)]),
            "z_range": [0.04, 2.5], "n_observations": n_obs}


def _object(oid, center, size, category, label, yaw=0.0) -> MapObject:
    T = np.eye(4)
    T[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    T[:3, 3] = [center[0], center[1], 0.0]
    return MapObject(oid, f"a{oid}", category, label, T, np.ones(3),
                     OrientedBox.from_yaw([center[0], center[1], size[2] / 2], size, yaw))


WALLS = [_plane([0, 0], [0, 4]), _plane([6, 0], [6, 4]), _plane([0, 0], [6, 0]), _plane([0, 4], [6, 4]),
         _plane([3, 0], [3, 2.8])]
TABLE = _object(1, [1.5, 2.0], [1.0, 0.6, 0.75], "table", "round table")
CHAIR = _object(2, [4.5, 3.0], [0.5, 0.5, 0.9], "chair", "couch")


def room_floor_grid() -> FloorGrid:
    origin = np.array([-0.5, -0.5])
    nx, ny = 140, 100
    X, Y = np.meshgrid(origin[0] + (np.arange(nx) + 0.5) * C, origin[1] + (np.arange(ny) + 0.5) * C, indexing="ij")
    inside = (X > 0.05) & (X < 5.95) & (Y > 0.05) & (Y < 3.95)
    wall = inside & (np.abs(X - 3.0) < 0.05) & (Y < 2.8)
    edge = ~inside & (X > -0.1) & (X < 6.1) & (Y > -0.1) & (Y < 4.1)
    for o in (TABLE, CHAIR):
        local = np.abs(np.stack([X - o.box.center[0], Y - o.box.center[1]], -1))
        half = np.asarray(o.box.size[:2]) / 2
        wall |= (local[..., 0] <= half[0]) & (local[..., 1] <= half[1]) & (
            (local[..., 0] > half[0] - 0.06) | (local[..., 1] > half[1] - 0.06))
    floor = np.where(inside & ~wall, 8, 0).astype(np.uint32)
    occ = np.where(wall | edge, 8, 0).astype(np.uint32)
    return FloorGrid(FloorGridConfig(cell_m=C), origin, floor, floor.copy(), occ, 0.0,
                     np.array([[0.5, 0.5, 0.4], [1.0, 1.0, 0.4]], np.float32))


@pytest.fixture(scope="module")
def run() -> RunInputs:
    fg = room_floor_grid()
    objects = [TABLE, CHAIR]
    structure = build_structure(0.0, WALLS, fg, objects)
    from pathlib import Path

    return RunInputs(run_dir=Path("room"), objects=objects, floor_z=0.0, structure=structure,
                     structure_source="test", floor_grid=fg, floor_grid_source="test", usda_path=Path("none.usda"))


@pytest.fixture(scope="module")
def grid(run):
    return build_occupancy(run.floor_grid, run.objects, run.structure, OccupancyConfig(robot_radius_m=0.3))


def _cell(grid, x, y):
    ij, inside = grid.cell_of(np.array([[x, y]]))
    assert inside[0]
    return tuple(int(v) for v in ij[0])


# --------------------------------------------------------------------------- occupancy grid


def test_occupancy_marks_walls_objects_and_keeps_the_robot_clear(grid):
    assert grid.object_id[_cell(grid, 1.5, 2.0)] == 1 and grid.object_id[_cell(grid, 4.5, 3.0)] == 2
    assert grid.wall_id[_cell(grid, 3.0, 1.0)] >= 0 and grid.wall_id[_cell(grid, 3.0, 3.4)] < 0
    trav = grid.traversable
    assert trav[_cell(grid, 1.0, 1.0)] and trav[_cell(grid, 3.0, 3.4)]  # the passage
    assert grid.free[_cell(grid, 3.2, 1.0)] and not trav[_cell(grid, 3.2, 1.0)]  # free, but too close to the wall
    # Every traversable cell is at least the robot radius from every blocked or unknown cell's square.
    obstacle = grid.blocked | ~grid.free
    ii, jj = np.nonzero(trav)
    pick = np.random.default_rng(0).choice(len(ii), 400, replace=False)
    oi, oj = np.nonzero(obstacle)
    for k in pick:
        dx = np.maximum(np.abs(oi - ii[k]) - 0.5, 0.0)
        dy = np.maximum(np.abs(oj - jj[k]) - 0.5, 0.0)
        assert np.hypot(dx, dy).min() * C >= 0.3 - 1e-6


def test_bigger_robot_has_less_room(run):
    small = build_occupancy(run.floor_grid, run.objects, run.structure, OccupancyConfig(robot_radius_m=0.2))
    big = build_occupancy(run.floor_grid, run.objects, run.structure, OccupancyConfig(robot_radius_m=0.65))
    assert big.traversable.sum() < small.traversable.sum()
    assert not big.traversable[_cell(big, 3.0, 3.4)]  # the 1.2 m passage is closed to a 1.3 m robot
    with pytest.raises(ValueError, match="robot_radius_m"):
        OccupancyConfig(robot_radius_m=-1)


# --------------------------------------------------------------------------- A* and segments


def test_astar_matches_dijkstra_and_uses_the_passage(grid):
    g = grid.graph()
    trav = grid.traversable
    rng = np.random.default_rng(1)
    cells = np.argwhere(trav)
    for _ in range(12):
        a, b = cells[rng.integers(len(cells), size=2)]
        path = astar(trav, tuple(a), tuple(b))
        d = g.distances(g.node(a[None]))[0, g.node(b[None])[0]]
        assert path is not None and path[0] == tuple(a) and path[-1] == tuple(b)
        steps = np.diff(np.asarray(path), axis=0)
        assert np.abs(steps).max() == 1
        assert polyline_length(np.asarray(path) * C) == pytest.approx(d, abs=1e-9)
    left, right = _cell(grid, 1.0, 1.0), _cell(grid, 5.0, 1.0)
    path = grid.xy_of(np.asarray(astar(trav, left, right)))
    crossing = path[np.argmin(np.abs(path[:, 0] - 3.0))]
    assert crossing[1] > 2.8 + 0.3 - 1e-9


def test_astar_never_cuts_a_corner():
    trav = np.ones((3, 3), bool)
    trav[1, 0] = trav[0, 1] = False  # the diagonal (0, 0) -> (1, 1) squeezes between two blocked cells
    assert astar(trav, (0, 0), (1, 1)) is None
    trav[0, 1] = True
    assert astar(trav, (0, 0), (1, 1)) == [(0, 0), (0, 1), (1, 1)]
    assert astar(trav, (0, 0), (5, 5)) is None  # outside the grid


def test_segment_cells_is_a_supercover(grid):
    x0, y0 = grid.origin_xy
    # A diagonal through cell corners touches the four cells around each corner.
    cells = {tuple(c) for c in segment_cells(grid, (x0 + 0.5 * C, y0 + 0.5 * C), (x0 + 2.5 * C, y0 + 2.5 * C))}
    assert {(0, 0), (1, 1), (2, 2), (0, 1), (1, 0), (1, 2), (2, 1)} <= cells
    # Float noise at a corner crossing (origin and cell not exact in binary) adds only the
    # cells around that corner.
    from assetmap.planning.grid import OccupancyGrid

    odd = OccupancyGrid(np.array([4.0, -5.15]), 0.05, grid.free, grid.blocked, grid.clearance_m, 0.3,
                        grid.object_id, grid.wall_id, grid.observed_obstacle)
    for i, j in [(426, 103), (17, 41), (3, 88)]:
        a, b = odd.xy_of(np.array([[i, j], [i + 1, j + 1]]))
        got = segment_cells(odd, a, b)
        assert got[:, 0].min() >= i and got[:, 0].max() <= i + 1 and got[:, 1].min() >= j and got[:, 1].max() <= j + 1
    # Every cell a densely sampled segment passes through is in the set.
    rng = np.random.default_rng(2)
    for _ in range(20):
        a, b = rng.uniform([0, 0], [5, 3.5], size=(2, 2))
        s = {tuple(c) for c in segment_cells(grid, a, b)}
        t = np.linspace(0, 1, 4000)[:, None]
        dense = {tuple(c) for c in np.floor((a + t * (b - a) - grid.origin_xy) / C).astype(int)}
        assert dense <= s


def test_invalid_segments_and_smoothing(grid):
    assert invalid_segments(grid, np.array([[1.0, 1.0], [5.0, 1.0]])) == [0]  # through the partition
    assert invalid_segments(grid, np.array([[0.52, 1.02], [0.52, 3.57], [3.88, 3.57]])) == []
    trav = grid.traversable
    raw = grid.xy_of(np.asarray(astar(trav, _cell(grid, 0.6, 0.6), _cell(grid, 5.4, 0.6))))
    sm = smooth_path(grid, raw)
    assert len(sm) < len(raw) / 5 and invalid_segments(grid, sm) == []
    assert polyline_length(sm) <= polyline_length(raw) + 1e-9
    assert np.allclose(sm[0], raw[0]) and np.allclose(sm[-1], raw[-1])


# --------------------------------------------------------------------------- tours


def test_exact_tour_is_optimal_and_two_opt_is_close():
    rng = np.random.default_rng(3)
    for n in (3, 5, 7):
        P = rng.uniform(0, 10, (n + 1, 2))
        D = np.linalg.norm(P[:, None] - P[None], axis=2)
        best = min(tour_length(D, p) for p in itertools.permutations(range(n)))
        assert tour_length(D, order_tour(D)) == pytest.approx(best)
    gaps = []
    for _ in range(5):
        P = rng.uniform(0, 10, (12, 2))
        D = np.linalg.norm(P[:, None] - P[None], axis=2)
        exact = tour_length(D, order_tour(D, exact_max=12))
        heuristic = order_tour(D, exact_max=4)
        assert sorted(heuristic) == list(range(11))
        gaps.append(tour_length(D, heuristic) / exact - 1)
    assert max(gaps) < 0.05
    with pytest.raises(ValueError, match="non-finite"):
        order_tour(np.array([[0, np.inf], [np.inf, 0]]))


def test_task_order_words():
    assert task_fixes_order("go to the door, then the table")
    assert task_fixes_order("visit these in order")
    assert not task_fixes_order("visit every chair")


# --------------------------------------------------------------------------- validation


def test_validation_repairs_and_rejects_with_reasons(grid):
    reach, _ = reachable_mask(grid, np.array([1.0, 1.0]))
    labels = {1: "round table", 2: "couch"}
    raw = [RawWaypoint(0, 4.5, 1.0, 0.3, "good"), RawWaypoint(1, 1.5, 2.0, None, "in the table"),
           RawWaypoint(2, 3.0, 1.0, None, "in the wall"), RawWaypoint(3, float("nan"), 1.0, 0.0, "nan"),
           RawWaypoint(4, 20.0, 20.0, 0.0, "far"), RawWaypoint(5, 4.5, 1.0, 0.3, "again"),
           RawWaypoint(6, None, 1.0, None, problem="x 'abc' is not a number")]
    kept, rejected = validate_waypoints(raw, grid, reach, 1.0, labels)
    assert [w.note for w in kept][0] == "good" and kept[0].source == "llm" and (kept[0].x, kept[0].y) == (4.5, 1.0)
    table, wall = kept[1], kept[2]
    assert table.source == "llm_snapped" and "inside object 1 (round table)" in table.note
    assert wall.source == "llm_snapped" and "inside wall" in wall.note
    for w in kept:
        assert why_invalid(grid, reach, (w.x, w.y)) is None
    assert np.hypot(table.x - 1.5, table.y - 2.0) <= 1.0 and np.hypot(wall.x - 3.0, wall.y - 1.0) <= 1.0
    # A snapped waypoint without a heading faces what was asked for.
    assert math.cos(table.yaw - math.atan2(2.0 - table.y, 1.5 - table.x)) > 0.99
    reasons = [r.reason for r in rejected]
    assert len(rejected) == 4
    assert "not finite" in reasons[0] and "outside the map" in reasons[1]
    assert "duplicate" in reasons[2] and "not a number" in reasons[3]


def test_unreachable_and_too_close(grid):
    reach, _ = reachable_mask(grid, np.array([1.0, 1.0]))
    assert "from an obstacle" in why_invalid(grid, reach, (3.2, 1.0))
    fake_reach = reach.copy()
    fake_reach[:, :] = False
    assert why_invalid(grid, fake_reach, (1.0, 1.0)) == "not reachable from the start"
    with pytest.raises(ValueError, match="nearest traversable"):
        reachable_mask(grid, np.array([30.0, 30.0]))


# --------------------------------------------------------------------------- LLM-free tours


def test_camera_model_geometry():
    cam = CameraModel(height_m=0.4, pitch_up_deg=7.5, hfov_deg=55, vfov_deg=42.6, range_m=4.0, fov_margin=1.0)
    d_min = cam.min_floor_distance_m
    assert 1.4 < d_min < 1.8
    f = np.array([d_min + 0.05, d_min - 0.05, 3.9, 4.1, -2.0, 2.0, 2.0])
    lft = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 2.0 * math.tan(math.radians(26)), 2.0 * math.tan(math.radians(29))])
    assert cam.sees(f, lft).tolist() == [True, False, True, False, False, True, False]


def test_coverage_sees_the_floor_on_both_sides_of_the_partition(grid):
    reach, _ = reachable_mask(grid, np.array([1.0, 1.0]))
    cov = plan_coverage(grid, reach)
    assert cov.coverable_m2 > 0.9 * cov.floor_m2
    assert cov.covered_m2 >= 0.95 * cov.coverable_m2
    xs = np.array([v.x for v in cov.viewpoints])
    assert (xs < 3).any() and (xs > 3).any()
    for v in cov.viewpoints:
        assert why_invalid(grid, reach, (v.x, v.y)) is None
    assert sum(v.gain_m2 for v in cov.viewpoints) == pytest.approx(cov.covered_m2, rel=1e-6)


def test_object_goals(grid, run):
    reach, _ = reachable_mask(grid, np.array([1.0, 1.0]))
    picked, words = task_targets("please visit every table", run.objects)
    assert [o.object_id for o in picked] == [1] and words == ["table"]
    picked, words = task_targets("look at the couches", run.objects)
    assert [o.object_id for o in picked] == [2] and words == ["couch"]
    picked, _ = task_targets("visit every chair and table", run.objects)
    assert [o.object_id for o in picked] == [1, 2]
    assert task_targets("explore the room", run.objects) == ([], [])
    vp = object_viewpoint(grid, reach, TABLE)
    assert vp is not None and why_invalid(grid, reach, (vp.x, vp.y)) is None
    assert math.cos(vp.yaw - math.atan2(2.0 - vp.y, 1.5 - vp.x)) > 0.999
    assert np.hypot(vp.x - 1.5, vp.y - 2.0) < 2.8


# --------------------------------------------------------------------------- whole plans


def canned_reply(order=(0, 1, 2, 3, 4)) -> str:
    pts = [(5.3, 0.7, "far corner"), (0.7, 3.3, "top left"), (5.3, 3.3, "top right"), (0.7, 0.7, "bottom left"),
           (2.2, 0.7, "by the partition")]
    wps = [{"x": pts[k][0], "y": pts[k][1], "yaw": 0.0, "note": pts[k][2]} for k in order]
    wps += [{"x": 1.5, "y": 2.0, "yaw": 0.0, "note": "inside the table"},
            {"x": 3.0, "y": 1.0, "yaw": 0.0, "note": "inside the wall"},
            {"x": float("nan"), "y": 1.0, "yaw": 0.0, "note": "nan"}]
    return json.dumps({"waypoints": wps, "order_matters": False})  # NaN written as NaN, as some models do


def _client(url):
    return make_llm_client(LLMConfig(backend="openai", model="fake-gpt", base_url=url, retry_backoff_s=0.0))


def test_llm_plan_checked_reordered_and_written(run, tmp_path, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    with FakeLLMServer("openai", [canned_reply()]) as srv:
        result = make_plan(run, "inspect the four corners", _client(srv.url))
    assert result.mode == "llm" and not result.order_kept
    assert len(result.waypoints) == 7 and len(result.rejected) == 1
    assert "not finite" in result.rejected[0].reason
    assert result.invalid_waypoints == 0 and result.invalid_segments == 0
    assert invalid_segments(result.grid, result.path_xy) == []
    assert result.planned_length_m < result.given_order_length_m
    # The path starts at the start and passes through every waypoint in order.
    assert np.allclose(result.path_xy[0], result.start_xy)
    for w, k in zip(result.waypoints, result.waypoint_path_index, strict=True):
        assert np.allclose(result.path_xy[k], [w.x, w.y])
    assert result.length_m == pytest.approx(polyline_length(result.path_xy))
    user = srv.requests[0]["body"]["messages"][1]["content"]
    assert "inspect the four corners" in user and '"round table"' in user and "radius_m" in user

    before = set(tmp_path.iterdir())
    out = tmp_path / "plan"
    files = write_plan(result, out, PlanConfig(), run)
    assert set(tmp_path.iterdir()) - before == {out}  # nothing written outside the output folder
    assert all(p.parent == out for p in files.values())
    wj = json.loads((out / "waypoints.json").read_text())
    assert set(wj) == {"frame", "waypoints", "rejected"} and len(wj["waypoints"]) == 7
    assert set(wj["waypoints"][0]) == {"x", "y", "yaw", "source", "note"}
    assert wj["rejected"][0]["x"] is None and "not finite" in wj["rejected"][0]["reason"]
    pj = json.loads((out / "path.json").read_text())
    assert pj["length_m"] == pytest.approx(polyline_length(np.array(pj["points"])), abs=1e-2)
    import yaml

    poses = yaml.safe_load((out / "waypoints_nav2.yaml").read_text())
    assert len(poses) == 7 and all(p["header"]["frame_id"] == "map" for p in poses)
    for p, w in zip(poses, wj["waypoints"], strict=True):
        q = p["pose"]["orientation"]
        assert q["x"] == 0 and q["y"] == 0 and q["z"] ** 2 + q["w"] ** 2 == pytest.approx(1.0, abs=1e-5)
        assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(math.remainder(w["yaw"], 2 * math.pi), abs=1e-3)
        assert (p["pose"]["position"]["x"], p["pose"]["position"]["y"]) == pytest.approx((w["x"], w["y"]), abs=1e-3)
    assert (out / "plan.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ex = json.loads((out / "llm_exchange.json").read_text())
    assert ex["model"] == "fake-gpt" and "sk-test" not in json.dumps(ex)


def test_order_is_kept_when_the_task_says_so(run, monkeypatch):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    with FakeLLMServer("openai", [canned_reply()]) as srv:
        result = make_plan(run, "first the far corner, then the top left, then the rest", _client(srv.url))
    assert result.order_kept
    assert [w.note for w in result.waypoints][:2] == ["far corner", "top left"]
    assert result.planned_length_m == pytest.approx(result.given_order_length_m)


@pytest.mark.parametrize("reply, match", [
    (FakeReply(text="I cannot help with robots."), "did not reply with JSON"),
    (FakeReply(text=""), "empty reply"),
    (FakeReply(status=500), "gave up"),
    (FakeReply(text=json.dumps({"waypoints": [{"x": 50, "y": 50, "yaw": 0, "note": "far"}], "order_matters": False})),
     "no valid waypoint"),
])
def test_bad_replies_are_clear_errors(run, monkeypatch, reply, match):
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    with FakeLLMServer("openai", [reply]) as srv:
        with pytest.raises(ValueError, match=match):
            make_plan(run, "go somewhere", make_llm_client(LLMConfig(
                backend="openai", model="fake-gpt", base_url=srv.url, retry_backoff_s=0.0, max_retries=1)))


def test_llm_free_coverage_and_object_goal_plans(run):
    cov = make_plan(run, "cover the whole floor")
    assert cov.mode == "coverage" and len(cov.waypoints) >= 2
    assert cov.details["covered_m2"] >= 0.95 * cov.details["coverable_m2"]
    assert cov.invalid_waypoints == 0 and cov.invalid_segments == 0
    goal = make_plan(run, "visit every chair")
    assert goal.mode == "object_goal" and len(goal.waypoints) == 1 and goal.waypoints[0].source == "object_goal"
    assert goal.invalid_segments == 0
    with pytest.raises(ValueError, match="has none"):
        make_plan(run, "visit every monitor")


# --------------------------------------------------------------------------- CLI


def _write_run(tmp_path, with_grid=True):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    SceneMap(objects=[TABLE, CHAIR], metadata={"floor_z": 0.0, "walls": WALLS, "source": "seq_somewhere"}).save(
        run_dir / "map.json")
    if with_grid:
        room_floor_grid().save(run_dir / "floor_grid.npz")
    return run_dir


def test_plan_and_ask_commands(tmp_path, monkeypatch, capsys):
    from assetmap.cli import main

    run_dir = _write_run(tmp_path)
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    monkeypatch.setenv("GEMINI_API_KEY", "g-test")
    with FakeLLMServer("openai", [canned_reply()]) as srv:
        rc = main(["plan", str(run_dir), "--task", "inspect the corners", "--llm", "openai", "--base-url", srv.url,
                   "--out", str(tmp_path / "p"), "--robot-radius", "0.25"])
    assert rc == 0
    for name in ("waypoints.json", "path.json", "waypoints_nav2.yaml", "plan.png", "plan_report.json"):
        assert (tmp_path / "p" / name).is_file()
    report = json.loads((tmp_path / "p" / "plan_report.json").read_text())
    assert report["grid"]["robot_radius_m"] == 0.25 and report["invalid_segments"] == 0
    assert report["inputs"]["structure"].startswith("computed")

    rc = main(["plan", str(run_dir), "--task", "visit the table", "--out", str(tmp_path / "q"), "--start", "5", "1"])
    assert rc == 0 and json.loads((tmp_path / "q" / "plan_report.json").read_text())["start"] == [5.0, 1.0]

    with FakeLLMServer("gemini", ["There are two pieces of furniture: a round table and a couch."]) as srv:
        rc = main(["ask", str(run_dir), "how much furniture is there?", "--llm", "gemini", "--base-url", srv.url])
    assert rc == 0 and "round table and a couch" in " ".join(capsys.readouterr().err.split())
    asked = srv.requests[0]["body"]["contents"][0]["parts"][0]["text"]
    assert "how much furniture" in asked and "couch" in asked


def test_plan_without_a_floor_grid_says_how_to_make_one(tmp_path, capsys):
    from assetmap.cli import main

    run_dir = _write_run(tmp_path, with_grid=False)
    assert main(["plan", str(run_dir), "--task", "cover", "--out", str(tmp_path / "p")]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "--sequence" in err and "seq_somewhere" in err


def test_plan_with_a_missing_key_fails_before_anything(tmp_path, monkeypatch, capsys):
    from assetmap.cli import main

    monkeypatch.delenv("GEMINI_API_KEY", raising=False)
    run_dir = _write_run(tmp_path)
    assert main(["plan", str(run_dir), "--task", "x", "--llm", "gemini", "--out", str(tmp_path / "p")]) == 2
    assert "GEMINI_API_KEY" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()


def test_grid_fixture_is_consistent(grid):
    # The room's free floor is one connected component for the robot.
    labels, n = ndimage.label(grid.traversable, structure=np.ones((3, 3)))
    assert n == 1
