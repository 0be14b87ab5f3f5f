"""Registration: known poses recovered, candidates re-ranked, mixed slots explained, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from assetmap.geometry.se3 import yaw_of, yaw_transform
from assetmap.registration import (
    AssetModel,
    ExplainConfig,
    ModelCache,
    RegistrationConfig,
    explain,
    is_accepted,
    prepare_slot,
    rank_candidates,
    refine_scale,
    register,
    registration_score,
)
from assetmap.retrieval import Retriever
from assetmap.retrieval.toy import ToyLibrary, observe, toy_mesh
from assetmap.stages.retrieval import RetrievalStage
from assetmap.types import AssetMatch, Slot

# family, params, rotational symmetry order (0 = continuous)
CASES = [
    ("chair", {"w": 0.48, "d": 0.5, "back_h": 0.5}, 1, 0.7),
    ("chair", {"w": 0.42, "d": 0.44, "back_h": 0.35}, 1, -2.4),
    ("stool", {"r": 0.18, "h": 0.7}, 0, 1.9),
    ("table", {"w": 1.4, "d": 0.8, "h": 0.74}, 2, -1.0),
    ("round_table", {"r": 0.45}, 0, 2.8),
    ("monitor", {"w": 0.6}, 1, 0.2),
]


def _yaw_error_deg(yaw_est: float, yaw_true: float, order: int) -> float:
    if order == 0:
        return 0.0
    period = 2 * np.pi / order
    d = (yaw_est - yaw_true + period / 2) % period - period / 2
    return abs(float(np.degrees(d)))


@pytest.mark.parametrize(("family", "params", "order", "yaw"), CASES)
def test_register_recovers_a_known_pose(family, params, order, yaw):
    rng = np.random.default_rng(11)
    mesh = toy_mesh(family, params)
    t = np.array([1.7, -0.8, 0.0])
    T_world_asset = yaw_transform(yaw, t)
    points, _, views = observe(mesh, T_world_asset, rng, n_views=2, noise_m=0.0)
    reg = register(points, mesh, RegistrationConfig(), rng, views=views, asset_id=family)
    assert is_accepted(reg)
    assert _yaw_error_deg(yaw_of(reg.T_world_asset), yaw, order) < 3.0
    assert np.linalg.norm(reg.T_world_asset[:2, 3] - t[:2]) < 0.03
    assert reg.T_world_asset[2, 3] == pytest.approx(0.0)  # standing on the floor
    assert reg.fitness > 0.9 and reg.rmse < 0.02 and reg.coverage > 0.6
    np.testing.assert_allclose(reg.scale, 1.0, atol=0.02)  # the exact asset keeps its size


def test_scale_search_finds_a_larger_variant():
    mesh = toy_mesh("cabinet", {"w": 0.8, "d": 0.45, "h": 1.0})
    big = mesh.copy().apply_scale(1.2)
    T = yaw_transform(0.5, [0.5, 0.5, 0.0])
    cfg = RegistrationConfig(scales=(0.9, 1.1, 1.2))
    found = []
    for seed in range(3):
        rng = np.random.default_rng(seed)
        points, _, views = observe(big, T, rng, n_views=3, spread_rad=1.2, noise_m=0.0)
        reg = register(points, mesh, cfg, rng, views=views)
        plain = register(points, mesh, RegistrationConfig(), rng, views=views)
        found.append(reg.scale[0])
        assert reg.fitness > 0.95 and registration_score(reg, cfg) > registration_score(plain, cfg)
        assert np.linalg.norm(reg.T_world_asset[:2, 3] - T[:2, 3]) < 0.03
    np.testing.assert_allclose(found, 1.2)


def test_rank_candidates_prefers_the_asset_that_explains_the_points(tmp_path):
    lib = ToyLibrary(tmp_path, [("chair_s", "chair", {"seat_h": 0.42, "back_h": 0.3}),
                                ("chair_t", "chair", {"seat_h": 0.48, "back_h": 0.6}),
                                ("stool", "stool", {"h": 0.7})])
    rng = np.random.default_rng(4)
    points, colors, views = observe(lib.mesh("chair_t"), yaw_transform(1.0, [2.0, 1.0, 0.0]), rng, n_views=2)
    slot = Slot(9, points, colors, views=views)
    # The embedding order is deliberately wrong: registration must fix it.
    matches = [AssetMatch("stool", 0.9, 0), AssetMatch("chair_s", 0.8, 1), AssetMatch("chair_t", 0.7, 2)]
    ranked = rank_candidates(slot, matches, lib, RegistrationConfig(), rng)
    assert ranked[0].asset_id == "chair_t"
    scores = [registration_score(r) for r in ranked]
    assert scores == sorted(scores, reverse=True)


@pytest.mark.parametrize(("family", "params", "stretch"), [
    ("table", {"w": 1.2, "d": 0.7, "h": 0.74}, (1.25, 1.0, 1.0)),
    ("cabinet", {"w": 0.8, "d": 0.45, "h": 1.0}, (1.0, 1.2, 0.85)),
])
def test_register_fits_the_size_of_an_object_that_is_not_the_asset(family, params, stretch):
    """The object is the asset stretched along its own axes: the fitted scale follows."""
    rng = np.random.default_rng(3)
    mesh = toy_mesh(family, params)
    seen = mesh.copy()
    seen.apply_scale(stretch)
    T = yaw_transform(0.6, [2.0, 1.0, 0.0])
    points, _, views = observe(seen, T, rng, n_views=3, azimuth_rad=0.6, spread_rad=1.8, noise_m=0.003)
    cfg = RegistrationConfig()
    slot = prepare_slot(points, cfg, views, rng)
    plain = register(slot, mesh, cfg, rng, asset_id=family)
    reg = refine_scale(slot, mesh, plain, cfg)
    assert is_accepted(reg)
    np.testing.assert_allclose(reg.scale, stretch, atol=0.06)
    assert np.linalg.norm(reg.T_world_asset[:2, 3] - T[:2, 3]) < 0.05
    assert registration_score(reg) > registration_score(plain)


def test_rank_candidates_judges_the_best_at_their_fitted_scale(tmp_path):
    """A square table 30 % wider than the library's: unscaled, the asset explains too few
    of its points to be accepted; the best candidates get their scale fitted first."""
    lib = ToyLibrary(tmp_path, [("table_a", "table", {"w": 0.9, "d": 0.9, "h": 0.74}),
                                ("cabinet_a", "cabinet", {"w": 0.8, "d": 0.45, "h": 1.0})])
    seen = lib.mesh("table_a").copy()
    seen.apply_scale((1.3, 1.3, 1.0))
    rng = np.random.default_rng(0)
    points, colors, views = observe(seen, yaw_transform(0.4, [1.0, 2.0, 0.0]), rng, n_views=3,
                                    azimuth_rad=0.3, spread_rad=1.6, noise_m=0.003)
    slot = Slot(1, points, colors, views=views)
    matches = [AssetMatch("table_a", 0.9, 0), AssetMatch("cabinet_a", 0.8, 1)]
    unscaled = RegistrationConfig(min_fitness=0.5, scale_candidates=0)
    assert rank_candidates(slot, matches, lib, unscaled, np.random.default_rng(0)) == []
    cfg = RegistrationConfig(min_fitness=0.5)
    ranked = rank_candidates(slot, matches, lib, cfg, np.random.default_rng(0))
    assert [r.asset_id for r in ranked] == ["table_a"]
    np.testing.assert_allclose(ranked[0].scale, (1.3, 1.3, 1.0), atol=0.05)
    assert ranked[0].fitness > 0.9


class _SeenThrough:
    """Evidence that free space contradicts one asset."""

    def __init__(self, asset_id: str):
        self.asset_id = asset_id

    def penalty(self, reg):
        return 0.0 if reg.asset_id == self.asset_id else 1.0

    def free(self, points_world):
        return np.zeros(len(points_world), bool)


def test_rank_candidates_never_returns_a_placement_free_space_contradicts(tmp_path):
    lib = ToyLibrary(tmp_path, [("table_a", "table", {"w": 1.2, "d": 0.7, "h": 0.74}),
                                ("table_b", "table", {"w": 1.3, "d": 0.75, "h": 0.72})])
    rng = np.random.default_rng(1)
    points, colors, views = observe(lib.mesh("table_a"), yaw_transform(0.2, [0.0, 1.0, 0.0]), rng, n_views=3)
    slot = Slot(1, points, colors, views=views)
    matches = [AssetMatch("table_a", 0.9, 0), AssetMatch("table_b", 0.8, 1)]
    cfg = RegistrationConfig(min_fitness=0.1)
    assert rank_candidates(slot, matches, lib, cfg, np.random.default_rng(0))[0].asset_id == "table_a"
    ranked = rank_candidates(slot, matches, lib, cfg, np.random.default_rng(0), evidence=_SeenThrough("table_a"))
    assert [r.asset_id for r in ranked] == ["table_b"]


def test_explain_table_with_tucked_chair_returns_two(tmp_path):
    lib = ToyLibrary(tmp_path, [("table_a", "table", {"w": 1.4, "d": 0.8, "h": 0.74}), ("chair_a", "chair", {}),
                                ("cabinet_a", "cabinet", {}), ("stool_a", "stool", {})])
    retriever = Retriever.for_library(lib)
    T_table = yaw_transform(0.3, [0.0, 0.0, 0.0])
    T_chair = T_table @ yaw_transform(np.pi, [0.45, 0.0, 0.0])  # tucked under the table's +x side
    scene = trimesh.util.concatenate([lib.mesh("table_a").copy().apply_transform(T_table),
                                      lib.mesh("chair_a").copy().apply_transform(T_chair)])
    rng = np.random.default_rng(0)
    points, colors, views = observe(scene, np.eye(4), rng, n_views=3, azimuth_rad=0.3, spread_rad=1.2)
    slot = Slot(1, points, colors, views=views)
    retrieval = RetrievalStage(retriever, ExplainConfig())
    source, _ = retrieval.candidates_for(slot, None, 0.0)
    regs = explain(slot, ModelCache(lib, RegistrationConfig()), source, RegistrationConfig(), rng=rng)
    assert len(regs) == 2
    assert {r.asset_id for r in regs} == {"table_a", "chair_a"}
    chair = next(r for r in regs if r.asset_id == "chair_a")
    table = next(r for r in regs if r.asset_id == "table_a")
    assert np.linalg.norm(chair.T_world_asset[:2, 3] - T_chair[:2, 3]) < 0.05
    assert np.linalg.norm(table.T_world_asset[:2, 3] - T_table[:2, 3]) < 0.05


@pytest.mark.parametrize(("family", "params", "order"), [
    ("chair", {}, 1), ("table", {"w": 1.4, "d": 0.8}, 2), ("table", {"w": 0.8, "d": 0.8}, 4),
    ("round_table", {}, 0),
])
def test_yaw_symmetry_order(family, params, order):
    model = AssetModel.from_mesh(toy_mesh(family, params), RegistrationConfig())
    assert model.yaw_symmetry() == order


def test_bad_input_gives_clear_errors(tmp_path):
    mesh = toy_mesh("chair", {})
    with pytest.raises(ValueError, match="no points"):
        register(np.zeros((0, 3)), mesh)
    with pytest.raises(ValueError, match="too few points"):
        register(np.random.default_rng(0).normal(size=(5, 3)) * 0.01, mesh)
    with pytest.raises(ValueError, match="non-finite"):
        prepare_slot(np.full((50, 3), np.nan))
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        prepare_slot(np.zeros((50, 2)))
    with pytest.raises(ValueError, match="sample points"):
        AssetModel.from_points(np.zeros((3, 3)), RegistrationConfig())
    with pytest.raises(ValueError, match="must be positive"):
        RegistrationConfig(voxel_m=0.0)
    lib = ToyLibrary(tmp_path, [])
    with pytest.raises(ValueError, match="empty"):
        Retriever.for_library(lib)
    slot = Slot(2, np.zeros((3, 3), np.float32), np.zeros((3, 3), np.uint8))
    with pytest.raises(ValueError, match="too few points"):
        explain(slot, ModelCache(lib, RegistrationConfig()), lambda idx: [])


@pytest.mark.slow
def test_registration_across_the_procedural_library(library_dir):
    from assetmap.assets.library import AssetLibrary
    from assetmap.registration import ModelCache

    lib = AssetLibrary.load(library_dir)
    cfg = RegistrationConfig()
    cache = ModelCache(lib, cfg)
    rng = np.random.default_rng(0)
    correct = []
    for a in lib:
        yaw = rng.uniform(-np.pi, np.pi)
        t = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 0.0])
        points, _, views = observe(lib.mesh(a.asset_id), yaw_transform(yaw, t), rng, n_views=2)
        model = cache.get(a.asset_id)
        reg = register(points, model, cfg, np.random.default_rng(0), views=views)
        correct.append(np.linalg.norm(reg.T_world_asset[:2, 3] - t[:2]) < 0.03
                       and _yaw_error_deg(yaw_of(reg.T_world_asset), yaw, model.yaw_symmetry()) < 3.0)
    # benchmarks/registration.py (same protocol, 3 seeds): 0.93 of poses within 3 cm / 3 deg.
    assert np.mean(correct) >= 0.85


def test_assets_that_stand_on_furniture_are_never_stood_on_the_floor(tmp_path):
    """Registration stands assets on the floor: a monitor placed so is wrong by
    construction, so the fitting stage never tries one (unless the height is solved for)."""
    from types import SimpleNamespace

    from assetmap.config import MapperConfig
    from assetmap.reconcile.hulls import HullCache
    from assetmap.stages.fitting import FittingStage

    lib = ToyLibrary(tmp_path, [("monitor_a", "monitor", {"w": 0.6}), ("stool_a", "stool", {})])
    rng = np.random.default_rng(2)
    points, colors, views = observe(lib.mesh("monitor_a"), yaw_transform(0.3, [0.5, 0.5, 0.0]), rng, n_views=3)

    def fitted(label=None, fit_z=False):
        cfg = MapperConfig()
        cfg.registration.fit_z = fit_z
        slot = Slot(1, points, colors, views=views, label_votes={label: 1.0} if label else {})
        state = SimpleNamespace(slot_id=1, frames=[0, 1, 2], n_points=len(points), version=1, to_slot=lambda: slot)
        stage = FittingStage(cfg, lib, RetrievalStage(Retriever.for_library(lib), cfg.explain), HullCache(lib))
        stage.fit({1: state}, 0.0, force=True)
        return [c.asset.category for c in stage.candidates()]

    assert "monitor" not in fitted()
    assert fitted(label="monitor") == []
    assert "monitor" in fitted(fit_z=True)


@pytest.mark.parametrize("fit_z", [False, True])
def test_the_batched_coarse_icp_follows_every_start_as_the_single_start_icp_would(fit_z):
    """All starts of a candidate run at once (one set of array operations per iteration);
    each must take the steps, stop where and score what the one-start ICP does."""
    import importlib

    reg_mod = importlib.import_module("assetmap.registration.register")
    rng = np.random.default_rng(5)
    config = RegistrationConfig()
    mesh = toy_mesh("chair", {"w": 0.48, "d": 0.5, "back_h": 0.5})
    points, _, views = observe(mesh, yaw_transform(0.9, [0.4, -0.3, 0.0]), rng, n_views=3, noise_m=0.004)
    slot = prepare_slot(points, config, views, rng)
    model = AssetModel.from_mesh(mesh, config, "chair", rng)
    starts = reg_mod._yaw_starts(slot, model, 1.0, config)
    yaws, ts = np.array([y for y, _ in starts]), np.array([t for _, t in starts])
    schedule = reg_mod._schedule([0.25, 0.12, 0.06], 15)
    for P, distances in ((slot.coarse, schedule[:5]), (slot.coarse, schedule[10:]), (slot.points, [0.03] * 8)):
        one = [reg_mod._icp(P, model, y, t, 1.0, distances, fit_z, slot, config) for y, t in zip(yaws, ts, strict=True)]
        by, bt = reg_mod._icp_batch(P, model, yaws, ts, 1.0, distances, fit_z, slot, config)
        np.testing.assert_allclose(by, [y for y, _ in one], atol=1e-9)
        np.testing.assert_allclose(bt, [t for _, t in one], atol=1e-9)
        assert np.ptp(by) > 0.1  # the starts did not all collapse to one pose: each was followed
    scores = reg_mod._quick_scores(slot, model, by, bt, 1.0, config, slot.points)
    assert scores.max() > 0.5 and scores.min() < scores.max()


def test_a_known_pose_joins_the_fine_starts_as_it_is_and_the_fit_keeps_it():
    """A cube looks the same every quarter turn: only the known pose (the mesh was made
    from these points, there) says which turn it is. It joins the fine stage's starts
    untouched by the coarse pass, scored like the others, and the fine stage started from
    it alone ends on it."""
    from assetmap.registration.register import (
        CoarseFit,
        _as_model,
        register_coarse,
        register_finish,
    )

    rng = np.random.default_rng(4)
    mesh = trimesh.creation.box(extents=[0.5, 0.5, 0.5])
    mesh.apply_translation([0.0, 0.0, 0.25])
    yaw = np.radians(37.0)
    T = yaw_transform(yaw + np.pi / 2, np.array([1.2, 0.4, 0.0]))  # a quarter turn on: the same cube
    points, _, views = observe(mesh, yaw_transform(yaw, np.array([1.2, 0.4, 0.0])), rng, n_views=2, noise_m=0.0)
    config = RegistrationConfig()
    cloud = prepare_slot(points, config, views, rng)
    model = _as_model(mesh, config, rng, "cube")
    plain = register_coarse(cloud, model, config)
    hinted = register_coarse(cloud, model, config, hint=(yaw_of(T), T[:3, 3]))
    assert len(hinted.states) == len(plain.states) + 1
    scale, hint_yaw, hint_t = hinted.states[0]
    assert scale == 1.0 and hint_yaw == pytest.approx(yaw_of(T)) and np.allclose(hint_t, T[:3, 3])
    assert hinted.score >= plain.score - 1e-9
    reg = register_finish(cloud, model, CoarseFit(hinted.score, hinted.states[:1]), config, "cube")
    assert is_accepted(reg) and reg.fitness > 0.95
    assert abs(np.degrees((yaw_of(reg.T_world_asset) - yaw_of(T) + np.pi) % (2 * np.pi) - np.pi)) < 2.0
    assert np.linalg.norm(reg.T_world_asset[:2, 3] - T[:2, 3]) < 0.02
