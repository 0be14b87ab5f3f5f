"""Settling with PyBullet: penetrations resolved, floating objects dropped, rest kept."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from assetmap.geometry.boxes import OrientedBox
from assetmap.physics import (
    ColliderCache,
    DecompositionConfig,
    SettleConfig,
    plausibility,
    settle,
    settle_report,
    settle_with_reranking,
)
from assetmap.physics import collision as collision_mod
from assetmap.physics.scenes import box_asset, grid_scene, make_object, mesh_for_box_assets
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

    report = settle_report(scene, settle(scene, mesh_for, cfg, colliders=colliders), mesh_for, cfg,
                           colliders=colliders)
    before, after = report["before"], report["after"]
    assert before["max_penetration_m"] > 0.04
    assert before["n_interpenetrating_pairs"] == 1
    assert before["floating"][0]["id"] == 0 and before["floating"][0]["gap_m"] == pytest.approx(0.10, abs=0.01)

    assert after["max_penetration_m"] < 0.005
    assert after["n_interpenetrating_pairs"] == 0
    assert after["n_floating"] == 0 and after["max_support_gap_m"] < 0.02
    assert report["settle"]["at_rest"]
    assert report["settle"]["max_speed_mps"] < 3.0  # fell 10 cm: ~1.4 m/s, no explosion

    result = settle(scene, mesh_for, cfg, colliders=colliders)
    chair_after = result.scene_map.objects[1]
    assert _tilt_deg(chair_after.T_world_object) < 1.0
    assert 0.03 < result.motion(1).translation_m < 0.2
    assert result.motion(0).translation_m == pytest.approx(0.10, abs=0.03)
    # The box follows the settled pose.
    assert chair_after.box.center == pytest.approx(
        chair.box.center + chair_after.T_world_object[:3, 3] - chair.T_world_object[:3, 3], abs=2e-3)
    assert chair_after.box.size == pytest.approx(chair.box.size, abs=2e-3)
    assert result.scene_map.objects[0].box.center[2] == pytest.approx(0.38, abs=0.01)
    assert result.scene_map.objects[0].provenance["physics"]["mass_kg"] > 1.0
    assert scene.objects[0].T_world_object[2, 3] == 0.10  # input untouched


def test_scene_at_rest_stays_at_rest(cfg, colliders, mesh_for):
    scene = SceneMap([
        make_object(0, "box_table", 0.0, 0.0, 0.0, 0.3),
        make_object(1, "box_chair", 1.2, 0.0, 0.0, np.pi),
        make_object(2, "box_cabinet", -1.5, 1.0, 0.0, 1.0),
        make_object(3, "box_monitor", 0.0, 0.1, 0.76, 0.3),
    ])
    result = settle(scene, mesh_for, cfg, colliders=colliders)
    assert result.at_rest
    for m in result.motions:
        assert m.translation_m < 0.01, m
        assert m.rotation_deg < 1.0, m
    assert result.mean_displacement_m < 0.01
    assert result.simulated_time_s < 1.0  # rest is detected early, not run to the limit


def test_interlocked_monitor_is_lifted_out_of_the_desk(cfg, colliders, mesh_for, caplog):
    # The monitor's foot sits below the 4 cm desk top and its neck passes through it:
    # pushing along the shallowest direction cannot separate them.
    scene = SceneMap([make_object(0, "box_table", 0.0, 0.0, 0.0), make_object(1, "box_monitor", 0.0, 0.0, 0.715)])
    with caplog.at_level(logging.INFO, logger="assetmap.physics.pybullet_backend"):
        result = settle(scene, mesh_for, cfg, colliders=colliders)
    assert "lifted object 1" in caplog.text
    after = plausibility(result.scene_map, mesh_for, cfg, colliders=colliders)
    assert after["max_penetration_m"] < 0.005 and after["n_floating"] == 0
    monitor = result.scene_map.objects[1].T_world_object
    assert monitor[2, 3] == pytest.approx(0.76, abs=0.005)  # standing on the desk top
    assert _tilt_deg(monitor) < 1.0
    assert result.motion(0).translation_m < 0.02


def test_upright_locks_roll_and_pitch(cfg, colliders, mesh_for):
    # A chair perched with half its footprint over a cabinet's edge: free, it tips over.
    scene = SceneMap([make_object(0, "box_cabinet", 0.0, 0.0, 0.0), make_object(1, "box_chair", 0.35, 0.0, 1.0)])
    kept = settle(scene, mesh_for, cfg, colliders=colliders)
    free = settle(scene, mesh_for, SettleConfig(cache_dir=cfg.cache_dir, decomposition=cfg.decomposition,
                                                upright=False), colliders=colliders)
    assert _tilt_deg(kept.scene_map.objects[1].T_world_object) < 1.0
    assert _tilt_deg(free.scene_map.objects[1].T_world_object) > 10.0


def test_static_door_stays_and_pushes_back(cfg, colliders, mesh_for):
    door = make_object(0, "box_door", 0.0, 0.0, 0.02)
    cabinet = make_object(1, "box_cabinet", 0.025 + 0.25 - 0.04, 0.0, 0.0)  # 4 cm into the door
    result = settle(SceneMap([door, cabinet]), mesh_for, cfg, colliders=colliders)
    assert result.motion(0).static and result.motion(0).translation_m == 0.0
    np.testing.assert_array_equal(result.scene_map.objects[0].T_world_object, door.T_world_object)
    assert result.motion(1).translation_m > 0.035
    after = plausibility(result.scene_map, mesh_for, cfg, colliders=colliders)
    assert after["max_penetration_m"] < 0.005


def test_walls_push_objects_out(cfg, colliders, mesh_for):
    wall = OrientedBox(np.array([-0.1, 0.0, 1.25]), np.array([0.2, 4.0, 2.5]), np.eye(3))  # face at x = 0
    cabinet = make_object(0, "box_cabinet", 0.25 - 0.05, 0.0, 0.0)  # back 5 cm inside the wall
    before = plausibility(SceneMap([cabinet]), mesh_for, cfg, [wall], colliders=colliders)
    assert before["max_structure_penetration_m"] == pytest.approx(0.05, abs=0.005)
    result = settle(SceneMap([cabinet]), mesh_for, cfg, [wall], colliders=colliders)
    after = plausibility(result.scene_map, mesh_for, cfg, [wall], colliders=colliders)
    assert after["max_structure_penetration_m"] < 0.005
    assert result.scene_map.objects[0].T_world_object[0, 3] > 0.24


def test_scale_applies_to_collider_and_mass(cfg, colliders, mesh_for):
    small = make_object(0, "box_cabinet", 0.0, 0.0, 0.0)
    tall = make_object(1, "box_cabinet", 2.0, 0.0, 0.0, scale=(1.0, 1.0, 1.5))
    result = settle(SceneMap([small, tall]), mesh_for, cfg, colliders=colliders)
    assert result.motion(1).translation_m < 0.01  # the scaled collider also stands on the floor
    assert result.scene_map.objects[1].box.size[2] == pytest.approx(1.5, abs=0.01)
    m_small = result.scene_map.objects[0].provenance["physics"]["mass_kg"]
    m_tall = result.scene_map.objects[1].provenance["physics"]["mass_kg"]
    assert m_tall == pytest.approx(1.5 * m_small, rel=1e-6)
    assert m_small == pytest.approx(0.5 * 0.8 * 1.0 * cfg.density("storage"), rel=0.02)


def _points_in_box(box: OrientedBox, n: int, rng: np.random.Generator) -> np.ndarray:
    local = rng.uniform(-0.5, 0.5, size=(n, 3)) * box.size
    return box.center + local @ box.R_world_box.T


def test_objects_moving_into_free_space_are_reported(cfg, colliders, mesh_for):
    rng = np.random.default_rng(0)
    # Registered 0.6 m up (e.g. onto the points of a shelf): it falls and leaves its points.
    flier = make_object(0, "box_chair", 0.0, 0.0, 0.6)
    grounded = make_object(1, "box_chair", 2.0, 0.0, 0.0)
    points = {o.object_id: _points_in_box(o.box, 400, rng) for o in (flier, grounded)}
    result = settle(SceneMap([flier, grounded]), mesh_for, cfg, object_points=points, colliders=colliders)
    assert result.moved_to_free_space == [0]
    assert result.motion(0).points_before == 400
    assert result.motion(0).points_after < 200
    assert result.motion(1).points_after == 400
    assert result.scene_map.metadata["settle"]["moved_to_free_space"] == [0]
    # One global cloud gives the same answer.
    glob = settle(SceneMap([flier, grounded]), mesh_for, cfg, points_world=np.vstack(list(points.values())),
                  colliders=colliders)
    assert glob.moved_to_free_space == [0]


def test_settle_with_reranking_replaces_and_settles_again(cfg, colliders, mesh_for):
    rng = np.random.default_rng(1)
    # The best-ranked candidate, a chair, was registered 0.6 m up onto the points of a
    # tall cabinet; the next candidate of the cluster is that cabinet, standing on the floor.
    flier = make_object(0, "box_chair", 0.0, 0.0, 0.6)
    points = _points_in_box(flier.box, 500, rng)
    cabinet_truth = make_object(0, "box_cabinet", 0.0, 0.0, 0.0, scale=(1.0, 1.0, 1.6))
    scene = SceneMap([flier])
    calls = []

    def rerank(settled: SceneMap, ids: list[int]) -> SceneMap:
        calls.append(ids)
        return SceneMap([cabinet_truth if o.object_id in ids else o for o in settled.objects])

    result = settle_with_reranking(scene, mesh_for, rerank, cfg, object_points={0: points}, colliders=colliders)
    assert calls == [[0]]
    assert result.rounds == 2
    assert result.moved_to_free_space == []
    assert result.scene_map.objects[0].asset_id == "box_cabinet"
    assert [h["moved_to_free_space"] for h in result.history] == [[0], []]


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
    assert [f["id"] for f in p["floating"]] == [1]
    assert p["floating"][0]["gap_m"] == pytest.approx(0.05, abs=0.005)
    assert p["n_interpenetrating_pairs"] == 0
    import json

    json.dumps(p)  # JSON-able


def test_bad_inputs_are_clear_errors(cfg, colliders, mesh_for):
    scene = SceneMap([make_object(0, "box_table", 0.0, 0.0, 0.0)])
    scene.objects[0].asset_id = "missing"
    with pytest.raises(ValueError, match="object 0: asset 'missing'"):
        settle(scene, mesh_for, cfg, colliders=colliders)
    ok = SceneMap([make_object(0, "box_table", 0.0, 0.0, 0.0)])
    with pytest.raises(ValueError, match=r"points_world: expected \(N, 3\)"):
        settle(ok, mesh_for, cfg, points_world=np.zeros((4, 2)), colliders=colliders)
    with pytest.raises(ValueError, match="unknown physics backend"):
        SettleConfig(backend="mujoco")
    with pytest.raises(ValueError, match="empty"):
        import trimesh

        ColliderCache().get("empty", trimesh.Trimesh())


def test_fifty_object_scene_settles_plausibly(cfg, colliders, mesh_for):
    scene = grid_scene(50, np.random.default_rng(3))
    result = settle(scene, mesh_for, cfg, colliders=colliders)
    after = plausibility(result.scene_map, mesh_for, cfg, colliders=colliders)
    assert result.at_rest
    assert after["n_floating"] == 0 and after["max_penetration_m"] < 0.005
