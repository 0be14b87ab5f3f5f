"""Settling scenarios on procedural library assets: each asserts the motions and the final plausibility."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from shapely.geometry import box as rectangle

from assetmap.geometry.se3 import yaw_transform
from assetmap.physics import (
    ColliderCache,
    DecompositionConfig,
    SettleConfig,
    Status,
    build_bodies,
    make_physics,
    object_box,
    rest_check,
    settle,
    settle_with_reranking,
    walls_to_structure,
)
from assetmap.types import MapObject, SceneMap

CAP_M, CAP_DEG = 0.15, 10.0


@pytest.fixture(scope="module")
def cfg(tmp_path_factory):
    return SettleConfig(cache_dir=tmp_path_factory.mktemp("collision"), decomposition=DecompositionConfig.coarse())


@pytest.fixture(scope="module")
def colliders(cfg):
    return ColliderCache(cfg.cache_dir, cfg.decomposition)


@pytest.fixture(scope="module")
def place(library):
    def make(object_id: int, asset_id: str, x: float, y: float, z: float = 0.0, yaw: float = 0.0,
             confidence: float = 0.9) -> MapObject:
        asset = library[asset_id]
        T = yaw_transform(yaw, [x, y, z])
        return MapObject(object_id, asset_id, asset.category, asset.label, T, np.ones(3),
                         object_box(library.mesh(asset_id), T, np.ones(3)), confidence=confidence)

    return make


def _half_x(library, asset_id: str) -> float:
    return float(library.mesh(asset_id).bounds[1, 0])


def _assert_plausible(result, max_gap_m: float = 0.01) -> None:
    """The targets: no pair deeper than 1 cm, nothing floating above 1 cm, every kept
    object within the caps, the scene at rest."""
    after = result.after
    assert after.max_penetration_m < 0.01
    assert after.max_floor_penetration_m < 0.01
    assert after.max_support_gap_m < max_gap_m
    assert result.max_translation_m <= CAP_M + 1e-9 and result.max_rotation_deg <= CAP_DEG + 1e-6
    assert result.at_rest, result.rest.to_dict()


def test_chairs_tucked_under_a_table_slide_out_only_as_far_as_needed(library, place, cfg, colliders):
    # A meeting table (0.97 m deep) with four chairs pushed in from both long sides until
    # their backs cut 3 cm into the table top's edge.
    depth = 0.03
    table = place(0, "meeting_table_00", 0.0, 0.0)
    reach = _half_x(library, "meeting_table_00") + _half_x(library, "stacking_chair_00")
    tuck = 2 * _half_x(library, "stacking_chair_00") - 0.04 + depth  # back rest ~4 cm thick
    chairs = [place(i + 1, "stacking_chair_00", sx * (reach - tuck), y, 0.0, np.pi if sx > 0 else 0.0)
              for i, (sx, y) in enumerate([(1, 0.5), (1, -0.5), (-1, 0.5), (-1, -0.5)])]
    result = settle(SceneMap([table, *chairs]), library.mesh, cfg, colliders=colliders)

    assert result.before.n_interpenetrating_pairs == 4 and result.before.max_penetration_m > 0.025
    _assert_plausible(result)
    assert result.after.n_interpenetrating_pairs == 0
    assert result.record(0).translation_m < 0.005  # the heavy table hardly moves
    for chair in chairs:
        rec = result.record(chair.object_id)
        assert rec.status == Status.SETTLED and rec.support == "floor"
        assert 0.5 * depth < rec.translation_m < 2.5 * depth and rec.rotation_deg < 3.0
        moved = result.scene_map.objects[chair.object_id].T_world_object[:3, 3] - chair.T_world_object[:3, 3]
        assert np.sign(moved[0]) == np.sign(chair.T_world_object[0, 3])  # outwards, away from the table
        assert abs(result.scene_map.objects[chair.object_id].T_world_object[0, 3]) < reach  # still tucked in


def test_chair_pressed_into_a_wall_comes_back_into_the_room(library, place, cfg, colliders):
    # The wall x = 0 with the room at +x; the office chair's back is 8 cm into it, deeper
    # than half the 10 cm wall: the shortest way out would be through it.
    walls = walls_to_structure([{"normal": [-1.0, 0.0, 0.0], "offset": 0.0, "u_range": [-2, 2], "z_range": [0, 2.4]}],
                               floor_z=0.0, height=2.5, inside_xy=np.array([[2.0, 0.0], [1.0, 1.0]]))
    assert walls[0].inward[0] == pytest.approx(1.0)  # the given normal pointed out; the cameras say +x
    half = _half_x(library, "office_chair_00")
    chair = place(0, "office_chair_00", half - 0.08, 0.0)
    result = settle(SceneMap([chair]), library.mesh, cfg, walls, colliders=colliders)

    assert result.before.max_structure_penetration_m > 0.05
    assert result.after.max_structure_penetration_m < 0.005
    _assert_plausible(result)
    T = result.scene_map.objects[0].T_world_object
    assert T[0, 3] == pytest.approx(half, abs=0.005)  # its back against the wall's face
    assert result.record(0).translation_m == pytest.approx(0.08, abs=0.006)
    assert abs(T[1, 3]) < 1e-6 and result.record(0).rotation_deg < 0.5


def test_overlapping_duplicates_lose_the_weaker_copy_instead_of_being_pushed_apart(library, place, cfg,
                                                                                    colliders):
    strong = place(0, "office_chair_00", 1.0, 1.0, confidence=0.95)
    weak = place(1, "office_chair_00", 1.03, 1.02, yaw=0.05, confidence=0.6)
    result = settle(SceneMap([strong, weak]), library.mesh, cfg, colliders=colliders)

    assert result.before.max_penetration_m > 0.05  # the deepest pair of convex parts
    assert result.record(1).status == Status.DROPPED and "duplicate of object 0" in result.record(1).reason
    assert [o.object_id for o in result.scene_map.objects] == [0]
    assert result.record(0).translation_m == 0.0 and result.record(0).status == Status.SETTLED
    np.testing.assert_array_equal(result.scene_map.objects[0].T_world_object, strong.T_world_object)
    assert result.after.n_interpenetrating_pairs == 0
    _assert_plausible(result)


def test_monitors_rest_on_their_desk_and_ride_along_when_it_moves(library, place, cfg, colliders):
    # The desk's back is 4 cm into the wall x = 0; one monitor is sunk 2 cm into the desk
    # top, the other floats 3 cm above it.
    walls = walls_to_structure([{"normal": [1.0, 0.0, 0.0], "offset": 0.0, "u_range": [-2, 2], "z_range": [0, 2.4]}],
                               floor_z=0.0, height=2.5)
    top = float(library.mesh("desk_00").bounds[1, 2])
    desk = place(0, "desk_00", _half_x(library, "desk_00") - 0.04, 0.0)
    sunk = place(1, "monitor_00", 0.1, 0.34, top - 0.02)
    floating = place(2, "monitor_00", 0.1, -0.34, top + 0.03)
    result = settle(SceneMap([desk, sunk, floating]), library.mesh, cfg, walls, colliders=colliders)

    assert result.before.max_penetration_m > 0.015 and result.before.floating[0][0] == 2
    _assert_plausible(result)
    assert result.after.n_interpenetrating_pairs == 0 and result.after.n_floating == 0
    desk_motion = result.scene_map.objects[0].T_world_object[:3, 3] - desk.T_world_object[:3, 3]
    assert desk_motion[0] == pytest.approx(0.04, abs=0.006)
    for monitor, dz in ((sunk, 0.02), (floating, -0.03)):
        rec = result.record(monitor.object_id)
        assert rec.support == "object 0"
        T = result.scene_map.objects[monitor.object_id].T_world_object
        assert T[2, 3] == pytest.approx(top, abs=0.005)  # its foot on the desk top
        motion = T[:3, 3] - monitor.T_world_object[:3, 3]
        assert motion[0] == pytest.approx(desk_motion[0], abs=0.005)  # carried with the desk
        assert motion[2] == pytest.approx(dz, abs=0.005)
        assert result.after.per_object[monitor.object_id].support_gap_m < 0.005


def test_heavy_cabinet_fitted_5_cm_into_the_floor_is_raised_onto_it(library, place, cfg, colliders):
    cabinet = place(0, "cabinet_00", 0.5, 0.5, -0.05, 0.3)
    result = settle(SceneMap([cabinet]), library.mesh, cfg, colliders=colliders)

    assert result.before.max_floor_penetration_m == pytest.approx(0.05, abs=0.002)
    rec = result.record(0)
    assert rec.support == "floor" and rec.translation_m == pytest.approx(0.05, abs=0.001)
    assert rec.rotation_deg < 1e-6
    assert result.after.max_floor_penetration_m < 0.001
    _assert_plausible(result)


def _chair_in_cabinet(library, place, depth: float, yaw: float = 0.0, z: float = 0.0) -> SceneMap:
    """A cabinet at the origin and a chair ``depth`` into its +x side (yaw 0: back first)."""
    x = _half_x(library, "cabinet_00") + _half_x(library, "stacking_chair_00") - depth
    return SceneMap([place(0, "cabinet_00", 0.0, 0.0), place(1, "stacking_chair_00", x, 0.0, z, yaw)])


def test_an_object_that_needs_more_than_the_cap_is_not_moved_but_re_ranked_or_dropped(library, place, cfg,
                                                                                         colliders):
    scene = _chair_in_cabinet(library, place, 0.30)
    dropped = settle(scene, library.mesh, cfg, colliders=colliders)
    assert dropped.before.max_penetration_m > 0.2
    rec = dropped.record(1)
    assert rec.status == Status.DROPPED and "0.15 m" in rec.reason and "object 0" in rec.reason
    assert [o.object_id for o in dropped.scene_map.objects] == [0]
    assert dropped.record(0).translation_m < 1e-3  # the cabinet was not shoved aside
    _assert_plausible(dropped)

    # With re-ranking the cluster's next candidate (another chair, standing 2 cm into
    # the cabinet) takes the object's place and is settled.
    replacement = place(1, "stacking_chair_01", _half_x(library, "cabinet_00") + _half_x(library, "stacking_chair_01")
                        - 0.02, 0.0)
    calls = []

    def rerank(settled: SceneMap, ids: list[int]) -> SceneMap:
        calls.append(ids)
        np.testing.assert_array_equal(settled.objects[1].T_world_object, scene.objects[1].T_world_object)
        return SceneMap([replacement if o.object_id in ids else o for o in scene.objects])

    reranked = settle_with_reranking(scene, library.mesh, rerank, cfg, colliders=colliders)
    assert calls == [[1]] and reranked.rounds == 2
    rec = reranked.record(1)
    assert rec.status == Status.SETTLED and rec.asset_id == "stacking_chair_01"
    assert rec.reranked_from == ["stacking_chair_00"] and "0.15 m" in rec.rerank_reasons[0]
    assert 0.01 < rec.translation_m < 0.05
    assert reranked.history[0].unresolved.keys() == {1} and reranked.history[0].reranked == [1]
    _assert_plausible(reranked)

    # A rerank without a better candidate: the object is dropped.
    nothing = settle_with_reranking(scene, library.mesh, lambda settled, ids: None, cfg, colliders=colliders)
    assert nothing.record(1).status == Status.DROPPED and nothing.rounds == 1


def test_an_exploding_configuration_is_detected_and_never_written(library, place, cfg, colliders):
    scene = _chair_in_cabinet(library, place, 0.30)
    physics = make_physics(cfg)
    bodies, _ = build_bodies(scene, library.mesh, cfg, colliders)
    raw = physics.simulate(bodies, (), 1.0)  # forward simulation as it is: it explodes
    assert max(raw.max_speed_mps.values()) > 2.0

    result = settle(scene, library.mesh, cfg, colliders=colliders, physics=physics)
    assert result.rest is not None and not result.rest.exploded
    assert result.rest.to_dict()["max_speed_mps"] < cfg.explosion_speed_mps
    assert result.record(1).status == Status.DROPPED
    _assert_plausible(result)


class _ExplodesWhenMoved:
    """PyBullet, except that object ``key`` shows 4 m/s in any simulation where it is
    not at its pre-settling pose (an explosion the optimisation could not foresee)."""

    def __init__(self, inner, key: int, T_before: np.ndarray):
        self.inner, self.key, self.T_before, self.name = inner, key, T_before, inner.name

    def queries(self, bodies, structure=()):
        return self.inner.queries(bodies, structure)

    def simulate(self, bodies, structure=(), duration_s=1.0):
        out = self.inner.simulate(bodies, structure, duration_s)
        if any(b.key == self.key and not np.allclose(b.T_world_object, self.T_before) for b in bodies):
            out.max_speed_mps[self.key] = 4.0
        return out


def test_objects_that_explode_in_the_rest_check_keep_their_pre_settling_pose(library, place, cfg, colliders):
    scene = _chair_in_cabinet(library, place, 0.03, np.pi)
    physics = _ExplodesWhenMoved(make_physics(cfg), 1, scene.objects[1].T_world_object)
    result = settle(scene, library.mesh, cfg, colliders=colliders, physics=physics)

    rec = result.record(1)
    assert rec.status == Status.HELD and "exploded" in rec.reason and "4.0 m/s" in rec.reason
    np.testing.assert_array_equal(result.scene_map.objects[1].T_world_object, scene.objects[1].T_world_object)
    assert result.record(0).translation_m > 0.005  # the cabinet made room instead
    assert result.rest.exploded == [] and result.after.max_penetration_m < 0.005
    _assert_plausible(result)


def test_moves_into_observed_free_space_or_out_of_the_room_are_refused(library, place, cfg, colliders):
    # The chair is 6 cm into the cabinet and 2 cm above the floor; its cheapest way out is
    # on towards +x, where the cameras saw nothing (free space) or the room ends.
    scene = _chair_in_cabinet(library, place, 0.06, np.pi, z=0.02)
    face = float(scene.objects[1].box.corners()[:, 0].max())
    free = settle(scene, library.mesh, cfg, colliders=colliders)
    assert free.record(1).translation_m > 0.03 and free.record(0).translation_m < 0.02

    def free_space(points: np.ndarray) -> np.ndarray:
        return points[:, 0] > face + 0.005

    for kwargs, words in (({"free_space": free_space}, "observed free space"),
                          ({"room": rectangle(-3.0, -3.0, face, 3.0)}, "outside the observed room")):
        result = settle(scene, library.mesh, cfg, colliders=colliders, **kwargs)
        rec = result.record(1)
        assert rec.status == Status.HELD and words in rec.reason
        # Held where it was, but on the floor: resting on its support is not optional.
        T, T0 = result.scene_map.objects[1].T_world_object, scene.objects[1].T_world_object
        np.testing.assert_array_equal(T[:3, :3], T0[:3, :3])
        np.testing.assert_array_equal(T[:2, 3], T0[:2, 3])
        assert T[2, 3] == pytest.approx(0.0, abs=1e-9) and rec.translation_m == pytest.approx(0.02, abs=1e-9)
        motion = result.scene_map.objects[0].T_world_object[:3, 3] - scene.objects[0].T_world_object[:3, 3]
        assert motion[0] < -0.03  # the cabinet moved away from the chair instead
        assert result.after.max_penetration_m < 0.005
        _assert_plausible(result)


def test_observed_points_hold_the_better_seen_object(library, place, cfg, colliders):
    # Two chairs overlap by 4 cm; the first is densely observed, the second barely.
    a = place(0, "stacking_chair_00", 0.0, 0.0)
    b = place(1, "stacking_chair_00", 2 * _half_x(library, "stacking_chair_00") - 0.04, 0.0)
    surface, _ = trimesh.sample.sample_surface(library.mesh("stacking_chair_00"), 3000, seed=1)
    points = {0: surface + a.T_world_object[:3, 3], 1: surface[:100] + b.T_world_object[:3, 3]}
    seen = settle(SceneMap([a, b]), library.mesh, cfg, colliders=colliders, object_points=points)
    unseen = settle(SceneMap([a, b]), library.mesh, cfg, colliders=colliders)

    assert seen.record(0).translation_m < 1e-4 and seen.record(1).translation_m > 0.012
    assert seen.record(0).points_fit_before == pytest.approx(1.0) and seen.record(0).points_fit_after == 1.0
    # Without points the two equal chairs share the correction.
    assert unseen.record(0).translation_m == pytest.approx(unseen.record(1).translation_m, rel=0.2)
    for r in (seen, unseen):
        assert r.after.max_penetration_m < 0.005
        _assert_plausible(r)


def test_of_two_objects_fitted_to_one_slot_the_one_its_points_lie_on_is_kept(library, place, cfg, colliders):
    # A sofa and a monitor explain one slot (they share its points, which are the sofa's
    # surface); the monitor stands deep inside the seat, beyond the cap. The monitor has
    # the higher confidence, but the points lie on the sofa.
    sofa = place(0, "sofa_01", 0.0, 0.0, confidence=0.6)
    monitor = place(1, "monitor_01", 0.1, 0.2, confidence=1.0)
    surface, _ = trimesh.sample.sample_surface(library.mesh("sofa_01"), 1500, seed=2)
    points = {0: surface, 1: surface}
    result = settle(SceneMap([sofa, monitor]), library.mesh, cfg, colliders=colliders, object_points=points)

    assert result.before.max_penetration_m > 0.1
    # Exact distances: every point on the 2.3 m sofa counts as explained (3,000 surface
    # samples on it lie about 4 cm apart, which left most of them "unexplained").
    assert result.record(0).points_fit_before == pytest.approx(1.0)
    assert result.record(1).points_fit_before < 0.3
    assert result.record(1).status == Status.DROPPED and "object 0" in result.record(1).reason
    assert [o.object_id for o in result.scene_map.objects] == [0]
    _assert_plausible(result)


def test_written_usd_is_at_rest_when_simulated_from_usd_alone(library, place, cfg, colliders, tmp_path):
    pytest.importorskip("pxr")
    from assetmap.export.usd import load_map_usd, write_map_usd

    top = float(library.mesh("desk_00").bounds[1, 2])
    scene = SceneMap([
        place(0, "desk_00", 0.0, 0.0, 0.02),
        place(1, "monitor_00", 0.05, 0.2, top - 0.015),
        place(2, "office_chair_00", 0.55, 0.0, 0.0, np.pi),
        place(3, "cabinet_00", -1.2, 0.8, -0.03, 0.4),
        place(4, "door_00", 2.0, -1.0, 0.0, np.pi / 2),
    ])
    result = settle(scene, library.mesh, cfg, colliders=colliders)
    _assert_plausible(result)
    write_map_usd(result.scene_map, tmp_path / "map.usda", library, mesh_for=library.mesh)
    loaded, mesh_for = load_map_usd(tmp_path / "map.usda")
    # 2 s of PyBullet from the USD alone, roll and pitch free as in Isaac Sim.
    check = rest_check(loaded, mesh_for, SettleConfig(cache_dir=cfg.cache_dir, decomposition=cfg.decomposition,
                                                      upright=False), duration_s=2.0)
    assert check.simulated_s == pytest.approx(2.0, abs=0.01)
    assert max(check.displacement_m.values()) < 0.01, check.to_dict()
    assert max(check.rotation_deg.values()) < 1.0 and check.at_rest
