"""Settling on box-built furniture: resting, support, static objects, walls, colliders, plausibility."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest

from assetmap.geometry.boxes import OrientedBox
from assetmap.physics import (
    ColliderCache,
    DecompositionConfig,
    SettleConfig,
    Status,
    plausibility,
    rest_check,
    settle,
    walls_to_structure,
)
from assetmap.physics import collision as collision_mod
from assetmap.physics.scenes import box_asset, grid_scene, make_object, mesh_for_box_assets
from assetmap.physics.solve import motion_metric
from assetmap.types import SceneMap


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("collision")


@pytest.fixture(scope="module")
def cfg(cache_dir):
    return SettleConfig(cache_dir=cache_dir, decomposition=DecompositionConfig.coarse())


@pytest.fixture(scope="module")
def colliders(cfg):
    return ColliderCache(cfg.cache_dir, cfg.decomposition)


@pytest.fixture(scope="module")
def mesh_for():
    return mesh_for_box_assets()


def _tilt_deg(T: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))


def test_chair_sunk_into_floating_table_is_fixed(cfg, colliders, mesh_for):
    # Table top spans x in [-0.6, 0.6]; the chair's back rest (at its -x side) reaches
    # 5 cm into the table top, and the table floats 10 cm above the floor.
    table = make_object(0, "box_table", 0.0, 0.0, 0.10)
    chair = make_object(1, "box_chair", 0.6 + 0.225 - 0.05, 0.0, 0.0)
    scene = SceneMap([table, chair])
    result = settle(scene, mesh_for, cfg, colliders=colliders)

    before, after = result.before, result.after
    assert before.max_penetration_m == pytest.approx(0.05, abs=0.002) and before.n_interpenetrating_pairs == 1
    assert before.floating[0][0] == 0 and before.floating[0][1] == pytest.approx(0.10, abs=0.002)
    assert after.max_penetration_m < 0.002 and after.n_interpenetrating_pairs == 0
    assert after.n_floating == 0 and after.max_support_gap_m < 0.002
    assert result.at_rest and result.rest.to_dict()["max_speed_mps"] < 0.2

    table_after, chair_after = result.scene_map.objects
    assert table_after.T_world_object[2, 3] == pytest.approx(0.0, abs=1e-6)  # dropped onto the floor
    assert result.record(0).translation_m == pytest.approx(0.10, abs=0.01)
    assert 0.02 < result.record(1).translation_m < 0.06 and result.record(1).rotation_deg < 1.0
    assert _tilt_deg(chair_after.T_world_object) < 1e-6
    # The boxes follow the settled poses exactly.
    np.testing.assert_allclose(chair_after.box.center - chair.box.center,
                               chair_after.T_world_object[:3, 3] - chair.T_world_object[:3, 3], atol=1e-9)
    np.testing.assert_allclose(chair_after.box.size, chair.box.size)
    assert table_after.provenance["physics"]["mass_kg"] > 1.0
    assert table_after.provenance["physics"]["support"] == "floor"
    assert scene.objects[0].T_world_object[2, 3] == 0.10  # input untouched


def test_scene_at_rest_is_left_exactly_as_it_is(cfg, colliders, mesh_for):
    scene = SceneMap([
        make_object(0, "box_table", 0.0, 0.0, 0.0, 0.3),
        make_object(1, "box_chair", 1.2, 0.0, 0.0, np.pi),
        make_object(2, "box_cabinet", -1.5, 1.0, 0.0, 1.0),
        make_object(3, "box_monitor", 0.0, 0.1, 0.76, 0.3),
    ])
    result = settle(scene, mesh_for, cfg, colliders=colliders)
    assert result.at_rest and result.mean_displacement_m == 0.0
    for before, after in zip(scene.objects, result.scene_map.objects, strict=True):
        np.testing.assert_array_equal(after.T_world_object, before.T_world_object)
        assert after.box is before.box
    assert [r.support for r in result.records] == ["floor", "floor", "floor", "object 0"]
    assert result.rest.to_dict()["max_displacement_m"] < 0.005


def test_result_json_is_identical_across_runs_and_holds_no_wall_clock_times(cfg, colliders, mesh_for):
    scene = grid_scene(12, np.random.default_rng(5))
    a = settle(scene, mesh_for, cfg, colliders=colliders)
    b = settle(scene, mesh_for, cfg, colliders=ColliderCache(cfg.cache_dir, cfg.decomposition))
    text_a = json.dumps(a.to_dict(), sort_keys=True)
    assert text_a == json.dumps(b.to_dict(), sort_keys=True)
    assert json.dumps(a.scene_map.to_dict(), sort_keys=True) == json.dumps(b.scene_map.to_dict(), sort_keys=True)
    assert json.dumps(a.report(), sort_keys=True) == json.dumps(b.report(), sort_keys=True)
    for key in ("settle_s", "decomposition_s", "solve_s", "rest_check_s", "wall_time_s"):
        assert key not in text_a and key not in json.dumps(a.scene_map.to_dict())
    assert a.timings.settle_s > 0 and set(a.timings.to_dict()) >= {"settle_s", "decomposition_s", "rest_check_s"}
    record = a.to_dict()["objects"][0]
    assert {"status", "reason", "support", "translation_m", "rotation_deg", "before", "after"} <= set(record)


def test_interlocked_monitor_is_lifted_out_of_the_desk(cfg, colliders, mesh_for):
    # The monitor's foot sits below the 4 cm desk top and its neck passes through it:
    # no horizontal push separates them; the support step lifts it onto the top.
    scene = SceneMap([make_object(0, "box_table", 0.0, 0.0, 0.0), make_object(1, "box_monitor", 0.0, 0.0, 0.715)])
    result = settle(scene, mesh_for, cfg, colliders=colliders)
    assert result.before.max_penetration_m > 0.02  # EPA's shallowest way out: sideways, through the neck
    assert result.record(1).support == "object 0"
    monitor = result.scene_map.objects[1].T_world_object
    assert monitor[2, 3] == pytest.approx(0.76, abs=0.002)
    assert np.allclose(monitor[:2, 3], 0.0) and _tilt_deg(monitor) < 1e-6
    assert result.record(0).translation_m == 0.0
    assert result.after.max_penetration_m < 0.002 and result.after.n_floating == 0


def test_rest_check_upright_lock(cfg, colliders, mesh_for):
    # A chair perched with half its footprint over a cabinet's edge: free, it tips over.
    scene = SceneMap([make_object(0, "box_cabinet", 0.0, 0.0, 0.0), make_object(1, "box_chair", 0.35, 0.0, 1.0)])
    kept = rest_check(scene, mesh_for, cfg, duration_s=1.0, colliders=colliders)
    free = rest_check(scene, mesh_for, SettleConfig(cache_dir=cfg.cache_dir, decomposition=cfg.decomposition,
                                                    upright=False), duration_s=1.0, colliders=colliders)
    assert kept.rotation_deg[1] < 1.0
    assert free.rotation_deg[1] > 10.0 and 1 in free.moved and not free.at_rest


def test_static_door_is_held_and_the_cabinet_leaves_it(cfg, colliders, mesh_for):
    door = make_object(0, "box_door", 0.0, 0.0, 0.0)
    cabinet = make_object(1, "box_cabinet", 0.025 + 0.25 - 0.04, 0.0, 0.0)  # 4 cm into the door
    result = settle(SceneMap([door, cabinet]), mesh_for, cfg, colliders=colliders)
    rec = result.record(0)
    assert rec.static and rec.status == Status.HELD and rec.reason == "static category"
    np.testing.assert_array_equal(result.scene_map.objects[0].T_world_object, door.T_world_object)
    assert result.record(1).translation_m == pytest.approx(0.04, abs=0.003)
    assert result.after.max_penetration_m < 0.002


def test_plain_box_structure_pushes_objects_out(cfg, colliders, mesh_for):
    wall = OrientedBox(np.array([-0.1, 0.0, 1.25]), np.array([0.2, 4.0, 2.5]), np.eye(3))  # face at x = 0
    cabinet = make_object(0, "box_cabinet", 0.25 - 0.05, 0.0, 0.0)  # back 5 cm inside the wall
    result = settle(SceneMap([cabinet]), mesh_for, cfg, [wall], colliders=colliders)
    assert result.before.max_structure_penetration_m == pytest.approx(0.05, abs=0.002)
    assert result.after.max_structure_penetration_m < 0.002
    assert result.scene_map.objects[0].T_world_object[0, 3] == pytest.approx(0.25, abs=0.002)


def test_walls_to_structure_orients_filters_and_validates():
    walls = [
        {"normal": [1.0, 0.0, 0.0], "offset": 0.0, "u_range": [-2.0, 2.0], "z_range": [0.0, 2.4], "n_observations": 9},
        # A plane 0.3 m in front of the first, facing the same way (a desk's side).
        {"normal": [1.0, 0.0, 0.0], "offset": 0.3, "u_range": [-1.0, 0.5], "z_range": [0.0, 0.7], "n_observations": 4},
        # The far wall, its normal pointing out of the room; seen once.
        {"normal": [1.0, 0.0, 0.0], "offset": 5.0, "u_range": [-2.0, 2.0], "z_range": [0.0, 2.4], "n_observations": 1},
    ]
    inside = np.array([[1.0, 0.0], [4.0, 1.0], [2.5, -1.0]])
    boxes = walls_to_structure(walls, 0.0, 2.5, inside_xy=inside)
    assert len(boxes) == 2  # the desk's side is in front of the first wall
    near, far = boxes
    np.testing.assert_allclose(near.inward, [1.0, 0.0, 0.0])
    np.testing.assert_allclose(far.inward, [-1.0, 0.0, 0.0])  # flipped: the cameras were at x < 5
    # Each box lies behind its plane, spans the wall's length and the given height.
    np.testing.assert_allclose(near.box.center, [-0.05, 0.0, 1.25])
    np.testing.assert_allclose(near.box.size, [0.1, 4.0, 2.5])
    np.testing.assert_allclose(far.box.center, [5.05, 0.0, 1.25])
    assert len(walls_to_structure(walls, 0.0, 2.5, inside_xy=inside, min_observations=2)) == 1
    assert len(walls_to_structure(walls, 0.0, 2.5, inside_xy=inside, outermost=False)) == 3
    with pytest.raises(ValueError, match="wall 0: normal"):
        walls_to_structure([{"normal": [0, 0, 1], "offset": 0.0, "u_range": [0, 1], "z_range": [0, 1]}], 0.0, 2.5)
    with pytest.raises(ValueError, match="wall 0: expected"):
        walls_to_structure([{"normal": [1, 0, 0]}], 0.0, 2.5)
    with pytest.raises(ValueError, match="inside_xy"):
        walls_to_structure(walls, 0.0, 2.5, inside_xy=np.zeros((3, 3)))


def test_scale_applies_to_collider_and_mass(cfg, colliders, mesh_for):
    small = make_object(0, "box_cabinet", 0.0, 0.0, 0.0)
    tall = make_object(1, "box_cabinet", 2.0, 0.0, 0.0, scale=(1.0, 1.0, 1.5))
    result = settle(SceneMap([small, tall]), mesh_for, cfg, colliders=colliders)
    assert result.record(1).translation_m == 0.0  # the scaled collider also stands on the floor
    assert result.scene_map.objects[1].box.size[2] == pytest.approx(1.5, abs=1e-6)
    m_small = result.scene_map.objects[0].provenance["physics"]["mass_kg"]
    m_tall = result.scene_map.objects[1].provenance["physics"]["mass_kg"]
    assert m_tall == pytest.approx(1.5 * m_small, rel=1e-6)
    assert m_small == pytest.approx(0.5 * 0.8 * 1.0 * cfg.density("storage"), rel=0.02)


def test_motion_metric_follows_the_observed_surfaces():
    # Points on a face whose normal is +x: sliding along y costs little, along x a lot.
    rng = np.random.default_rng(0)
    points = np.column_stack([np.full(200, 0.25), rng.uniform(-0.4, 0.4, 200), rng.uniform(0.0, 1.0, 200)])
    normals = np.tile([1.0, 0.0, 0.0], (200, 1))
    verts = box_asset("box_cabinet").vertices
    bare = motion_metric(10.0, verts, np.eye(4), 2.0)
    seen = motion_metric(10.0, verts, np.eye(4), 2.0, points, normals, points_weight=0.05, n_observed=1000)
    np.testing.assert_allclose(bare[:2, :2], 10.0 * np.eye(2))
    assert seen[0, 0] == pytest.approx(10.0 + 0.05 * 1000, rel=1e-9)  # every point resists x
    assert seen[1, 1] == pytest.approx(10.0, rel=1e-9)  # none resists y
    assert seen[2, 2] > bare[2, 2]  # turning moves the face off its points too
    assert bare[2, 2] == pytest.approx(10.0 * 2.0 * max((0.5**2 + 0.8**2) / 12, 0.25**2), rel=1e-6)


def _l_block():
    """One connected, concave solid: an L-shaped prism (a corner sofa's footprint)."""
    import trimesh
    from shapely.geometry import Polygon

    outline = Polygon([(0, 0), (1.0, 0), (1.0, 0.4), (0.4, 0.4), (0.4, 1.0), (0, 1.0)])
    return trimesh.creation.extrude_polygon(outline, 0.5)


def test_modelled_furniture_decomposes_per_component(colliders, mesh_for):
    parts = colliders.get("box_chair", mesh_for("box_chair"))
    assert parts.method == "components" and parts.n_parts == 6  # seat, 4 legs, back rest
    # Exact: the boxes' volumes (the back rest overlaps the seat by 4 cm x 45 cm x 2.5 cm).
    expected = 0.45 * 0.45 * 0.05 + 4 * 0.04 * 0.04 * 0.425 + 0.04 * 0.45 * 0.45
    assert parts.volume_m3 == pytest.approx(expected, rel=1e-6)


def test_decomposition_cache_is_reused(tmp_path):
    coarse = DecompositionConfig.coarse()
    first = ColliderCache(tmp_path, coarse).get("l_block", _l_block())
    assert not first.cached and first.method == "coacd" and first.n_parts >= 2
    assert first.volume_m3 == pytest.approx(0.64 * 0.5, rel=0.15)
    again = ColliderCache(tmp_path, coarse).get("l_block", _l_block())  # a new process, same disk
    assert again.cached and again.path == first.path and again.seconds == 0.0
    assert again.n_parts == first.n_parts and again.volume_m3 == pytest.approx(first.volume_m3)
    mtime = first.path.stat().st_mtime_ns
    ColliderCache(tmp_path, coarse).get("l_block", _l_block())
    assert first.path.stat().st_mtime_ns == mtime  # not rewritten
    # A different setting or an edited mesh is a different entry.
    hull = ColliderCache(tmp_path, DecompositionConfig(method="hull")).get("l_block", _l_block())
    assert hull.path != first.path and hull.n_parts == 1
    edited = _l_block()
    edited.vertices[:, 0] *= 1.1
    assert ColliderCache(tmp_path, DecompositionConfig(method="hull")).get("l_block", edited).path != hull.path


def test_collider_parts_stay_inside_mesh_bounds(tmp_path):
    import trimesh

    from assetmap.physics.collision import _read_parts

    block = _l_block()
    parts = ColliderCache(tmp_path, DecompositionConfig.coarse()).get("l_block", block)
    hulls = _read_parts(parts.path)
    assert len(hulls) == parts.n_parts
    merged = trimesh.util.concatenate(hulls)
    assert np.all(merged.bounds[0] >= block.bounds[0] - 1e-6) and np.all(merged.bounds[1] <= block.bounds[1] + 1e-6)
    # Tighter than the single hull, which fills the L's notch.
    assert parts.volume_m3 < 0.9 * block.convex_hull.volume


def test_convex_mesh_is_one_part_and_failures_fall_back(monkeypatch, tmp_path, caplog):
    convex = ColliderCache(tmp_path).get("box", box_asset("box_cabinet"))
    assert convex.method == "convex-input" and convex.n_parts == 1
    assert convex.volume_m3 == pytest.approx(0.4, rel=1e-6)

    def broken(*_args, **_kwargs):
        raise RuntimeError("boom")

    monkeypatch.setattr(collision_mod, "_coacd", broken)
    monkeypatch.setattr(collision_mod, "_vhacd", broken)
    with caplog.at_level(logging.WARNING, logger="assetmap.physics.collision"):
        parts = ColliderCache(tmp_path).get("l_block", _l_block())
    assert parts.method == "hull" and parts.n_parts == 1
    assert "coacd decomposition failed" in caplog.text and "vhacd decomposition failed" in caplog.text


def test_plausibility_finds_floating_monitor_and_ignores_resting(cfg, colliders, mesh_for):
    scene = SceneMap([
        make_object(0, "box_table", 0.0, 0.0, 0.0),
        make_object(1, "box_monitor", 0.0, 0.0, 0.76 + 0.05),  # 5 cm above the desk top
        make_object(2, "box_chair", 0.0, 1.0, 0.0),
    ])
    p = plausibility(scene, mesh_for, cfg, colliders=colliders)
    assert [k for k, _ in p.floating] == [1]
    assert p.floating[0][1] == pytest.approx(0.05, abs=0.002)
    assert p.per_object[1].support_gap_m == pytest.approx(0.05, abs=0.002)
    assert p.per_object[0].support_gap_m < 1e-6 and p.n_interpenetrating_pairs == 0
    d = p.to_dict()
    json.dumps(d)
    assert d["n_floating"] == 1 and d["floating"][0]["id"] == 1


def test_bad_inputs_are_clear_errors(cfg, colliders, mesh_for):
    scene = SceneMap([make_object(0, "box_table", 0.0, 0.0, 0.0)])
    scene.objects[0].asset_id = "missing"
    with pytest.raises(ValueError, match="object 0: asset 'missing'"):
        settle(scene, mesh_for, cfg, colliders=colliders)
    ok = SceneMap([make_object(0, "box_table", 0.0, 0.0, 0.0)])
    with pytest.raises(ValueError, match=r"points_world: expected \(N, 3\)"):
        settle(ok, mesh_for, cfg, points_world=np.zeros((4, 2)), colliders=colliders)
    with pytest.raises(ValueError, match=r"object_points\[0\]: expected \(N, 3\)"):
        settle(ok, mesh_for, cfg, object_points={0: np.zeros((4, 2))}, colliders=colliders)
    moved = SceneMap([make_object(0, "box_table", 0.0, 0.0, 0.0), make_object(1, "box_chair", 0.775, 0.0, 0.0)])
    with pytest.raises(ValueError, match=r"free_space for object \d: free_space must return \(256,\) bools"):
        settle(moved, mesh_for, cfg, free_space=lambda p: np.zeros(3, bool), colliders=colliders)
    with pytest.raises(ValueError, match="unknown physics backend"):
        SettleConfig(backend="mujoco")
    with pytest.raises(ValueError, match="max_translation_m"):
        SettleConfig(max_translation_m=-1.0)
    with pytest.raises(ValueError, match="empty"):
        import trimesh

        ColliderCache().get("empty", trimesh.Trimesh())


def test_fifty_object_scene_settles_plausibly_within_the_caps(cfg, colliders, mesh_for):
    scene = grid_scene(50, np.random.default_rng(3))
    result = settle(scene, mesh_for, cfg, colliders=colliders)
    assert result.before.n_floating > 10
    assert result.at_rest and not result.dropped
    assert result.after.max_penetration_m < 0.01 and result.after.max_support_gap_m < 0.01
    assert result.max_translation_m <= 0.15 and result.max_rotation_deg <= 10.0
