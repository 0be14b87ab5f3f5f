"""Plans on the three built-in synthetic scenes, driven through the synthetic world.

The floor grid is integrated from ideal rendered depth along each scene's own
trajectory, the objects are the ground-truth boxes and the walls the floor plan's
edges (the mapper's part is measured by benchmarks/planning.py); the plans must see
the free floor, never collide and never leave the traversable cells.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.slow


def _scene_run(name: str):
    from assetmap.export.structure import build_structure
    from assetmap.fusion.floor_grid import FloorGrid
    from assetmap.geometry.camera import CameraIntrinsics, unproject_depth
    from assetmap.planning.plan import RunInputs
    from assetmap.synth.render import SceneRenderer
    from assetmap.synth.scenes import make_scene
    from assetmap.synth.trajectory import plan_trajectory
    from assetmap.types import MapObject

    scene = make_scene(name, 0)
    traj = plan_trajectory(scene, seed=0)
    K = CameraIntrinsics.realsense_d435().scaled(0.5)
    renderer = SceneRenderer(scene.render_meshes(), K)
    grid = FloorGrid()
    for T in traj.T_world_cam[::4]:
        r = renderer.render(T)
        grid.integrate(unproject_depth(np.where(r.glass, 0.0, r.depth_m), K, T_world_cam=T), T, 0.0)
    objects = [MapObject(o.id, o.asset_id or o.family, o.category, o.label, o.T_world_object, np.ones(3), o.box)
               for o in scene.objects]
    coords = np.asarray(scene.floorplan.exterior.coords)
    walls = []
    for p0, p1 in zip(coords[:-1], coords[1:], strict=True):
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        n = np.array([-d[1], d[0]])
        t = np.array([-n[1], n[0]])
        walls.append({"normal": [n[0], n[1], 0.0], "offset": float(n @ p0),
                      "u_range": sorted([float(p0 @ t), float(p1 @ t)]), "z_range": [0.0, 2.7], "n_observations": 30})
    structure = build_structure(0.0, walls, grid, objects)
    run = RunInputs(Path(name), objects, 0.0, structure, "ground truth", grid, "rendered", Path("none.usda"))
    return scene, run


@pytest.mark.parametrize("name", ["small_office", "hallway", "lounge"])
def test_plans_on_the_built_in_scenes(name, monkeypatch):
    from assetmap.planning.fake_llm import FakeLLMServer
    from assetmap.planning.llm import LLMConfig, make_llm_client
    from assetmap.planning.plan import make_plan
    from assetmap.planning.simulate import SimulationConfig, simulate_coverage

    scene, run = _scene_run(name)
    sim = SimulationConfig(step_m=0.4, turn_step_deg=30.0, image_scale=0.25)

    cov = make_plan(run, "cover the floor")
    assert cov.mode == "coverage" and cov.invalid_waypoints == 0 and cov.invalid_segments == 0
    rep = simulate_coverage(scene, cov.path_xy, cov.waypoint_path_index, [w.yaw for w in cov.waypoints], config=sim)
    assert rep.observed_fraction >= 0.85, rep.to_dict()
    assert rep.collisions == 0 and rep.min_clearance_m > 0.25

    goal = make_plan(run, "visit every chair")
    chairs = [o for o in run.objects if o.category == "chair"]
    assert len(goal.waypoints) + len(goal.rejected) == len(chairs)
    assert len(goal.waypoints) >= 0.8 * len(chairs) and goal.invalid_segments == 0
    rep = simulate_coverage(scene, goal.path_xy, goal.waypoint_path_index, [w.yaw for w in goal.waypoints], config=sim)
    assert rep.collisions == 0

    # An LLM's lattice over the whole floor plan: points in furniture and walls are repaired or dropped.
    minx, miny, maxx, maxy = scene.floorplan.bounds
    lattice = [{"x": float(x), "y": float(y), "yaw": 0.0, "note": "lattice"}
               for y in np.arange(miny + 1.0, maxy, 2.0) for x in np.arange(minx + 1.0, maxx, 2.0)]
    monkeypatch.setenv("OPENAI_API_KEY", "sk-test")
    with FakeLLMServer("openai", [json.dumps({"waypoints": lattice, "order_matters": False})]) as srv:
        client = make_llm_client(LLMConfig(backend="openai", model="canned", base_url=srv.url))
        llm = make_plan(run, "cover the floor", client)
    assert llm.invalid_waypoints == 0 and llm.invalid_segments == 0
    assert len(llm.waypoints) + len(llm.rejected) == len(lattice)
    assert llm.planned_length_m <= llm.given_order_length_m + 1e-6
