"""Retrieval: rendered views, the geometric embedder, the cached FAISS index, the retriever."""

from __future__ import annotations

import numpy as np
import pytest

from assetmap.backends import BackendUnavailable, package_missing
from assetmap.geometry.se3 import yaw_transform
from assetmap.retrieval import (
    AssetIndex,
    GeometricEmbedder,
    Retriever,
    ViewConfig,
    make_embedder,
    render_asset_views,
)
from assetmap.retrieval.toy import ToyLibrary, observe, toy_mesh
from assetmap.types import Slot


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    return ToyLibrary.random(tmp_path_factory.mktemp("lib"), n_per_family=3, seed=1)


@pytest.fixture(scope="module")
def retriever(library):
    return Retriever.for_library(library)


def test_views_are_partial_low_vantage_clouds_in_the_asset_frame():
    mesh = toy_mesh("cabinet", {"w": 0.8, "d": 0.45, "h": 1.0})
    views = render_asset_views(mesh, ViewConfig())
    assert len(views) == 8
    for v in views:
        assert len(v.points) > 500
        assert v.T_asset_cam[2, 3] == pytest.approx(0.35)
        # Hits lie on the mesh's bounding box and only on the side facing the camera.
        assert np.all(v.points.min(axis=0) > mesh.bounds[0] - 1e-3)
        assert np.all(v.points.max(axis=0) < mesh.bounds[1] + 1e-3)
        cam_dir = v.T_asset_cam[:2, 3] / np.linalg.norm(v.T_asset_cam[:2, 3])
        assert np.mean(v.normals[:, :2] @ cam_dir > -1e-3) > 0.99
        assert v.rgb.shape == (120, 160, 3) and v.rgb.any()
    paper = render_asset_views(mesh, ViewConfig(elevation_deg=25.0))
    assert all(v.T_asset_cam[2, 3] > 0.9 for v in paper)  # above the object, looking down


def test_geometric_embedding_is_unit_yaw_invariant_and_discriminative(rng):
    emb = GeometricEmbedder()
    chair = toy_mesh("chair", {})
    table = toy_mesh("table", {})
    p, c, _ = observe(chair, yaw_transform(0.0, [0, 0, 0]), rng, azimuth_rad=0.4, noise_m=0.0)
    v = emb.embed_points(p, c, floor_z=0.0)
    assert v.shape == (emb.dim,) and v.dtype == np.float32
    assert np.linalg.norm(v) == pytest.approx(1.0, abs=1e-5)
    # The same observation rotated about z and moved: same descriptor (up to voxel effects).
    T = yaw_transform(1.1, [2.0, -1.0, 0.0])
    v_rot = emb.embed_points(p @ T[:3, :3].T.astype(np.float32) + T[:3, 3].astype(np.float32), c, floor_z=0.0)
    pt, ct, _ = observe(table, np.eye(4), rng, azimuth_rad=0.4, noise_m=0.0)
    v_table = emb.embed_points(pt, ct, floor_z=0.0)
    assert float(v @ v_rot) > 0.95
    assert float(v @ v_table) < float(v @ v_rot) - 0.2


def test_partial_views_retrieve_their_asset(library, retriever):
    rng = np.random.default_rng(7)
    top1 = top5 = 0
    assets = list(library)
    for a in assets:
        T = yaw_transform(rng.uniform(-np.pi, np.pi), [rng.uniform(-3, 3), rng.uniform(-3, 3), 0.0])
        p, c, views = observe(library.mesh(a.asset_id), T, rng, n_views=2)
        ids = [m.asset_id for m in retriever.query(Slot(0, p, c, views=views), k=5)]
        top1 += ids[0] == a.asset_id
        top5 += a.asset_id in ids
    # Measured on this toy library (27 assets, seeds 1 and 7): top-1 0.96, top-5 1.00.
    assert top1 / len(assets) >= 0.8
    assert top5 / len(assets) >= 0.9


def test_category_filter_and_match_order(library, retriever, rng):
    a = library["chair_01"]
    p, c, views = observe(library.mesh(a.asset_id), np.eye(4), rng)
    slot = Slot(3, p, c, views=views)
    for cat in ("table", "door", "storage"):
        matches = retriever.query(slot, k=4, category=cat)
        assert len(matches) == min(4, sum(x.category == cat for x in library))
        assert {library[m.asset_id].category for m in matches} == {cat}
        assert [m.rank for m in matches] == list(range(len(matches)))
        assert all(x.score >= y.score for x, y in zip(matches, matches[1:], strict=False))
    assert retriever.query(slot, k=3, category="no such category") == []
    unfiltered = retriever.query(slot, k=50)
    assert len({m.asset_id for m in unfiltered}) == len(library)


def test_index_cache_is_reused_and_rebuilt_when_the_catalog_changes(tmp_path):
    lib = ToyLibrary(tmp_path, [("t0", "table", {}), ("c0", "chair", {})])
    emb = make_embedder("geometric")
    built = AssetIndex.load_or_build(lib, emb)
    faiss_path, json_path = AssetIndex.paths(tmp_path, "geometric")
    assert faiss_path.is_file() and json_path.is_file()
    stamp = faiss_path.stat().st_mtime_ns
    loaded = AssetIndex.load_or_build(lib, emb)
    assert faiss_path.stat().st_mtime_ns == stamp  # reused, not rewritten
    np.testing.assert_allclose(loaded.vectors, built.vectors, atol=1e-6)
    assert loaded.asset_ids == built.asset_ids
    # A changed mesh with the same ids changes the catalog hash: rebuilt.
    lib2 = ToyLibrary(tmp_path, [("t0", "table", {"w": 1.6}), ("c0", "chair", {})])
    rebuilt = AssetIndex.load_or_build(lib2, emb)
    assert faiss_path.stat().st_mtime_ns != stamp
    assert not np.allclose(rebuilt.vectors, built.vectors)
    # An added asset: rebuilt with it.
    lib3 = ToyLibrary(tmp_path, [("t0", "table", {"w": 1.6}), ("c0", "chair", {}), ("s0", "stool", {})])
    assert AssetIndex.load_or_build(lib3, emb).asset_ids == ["c0", "s0", "t0"]


def test_bad_input_gives_clear_errors(tmp_path, retriever):
    emb = GeometricEmbedder()
    with pytest.raises(ValueError, match="at least 3 points"):
        emb.embed_points(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        emb.embed_points(np.array([[0, 0, 0], [1, np.nan, 0], [0, 1, 1.0]]))
    with pytest.raises(ValueError, match="slot 5"):
        retriever.query(Slot(5, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)))
    with pytest.raises(ValueError, match="empty"):
        AssetIndex.load_or_build(ToyLibrary(tmp_path, []), emb)
    # clip is a registered backend; without its package (or weights) it is refused, naming what is missing.
    if package_missing("torch", "open_clip") is not None:
        with pytest.raises(BackendUnavailable, match=r"'clip' cannot load: python package '(torch|open_clip)'"):
            make_embedder("clip")
    else:
        with pytest.raises(BackendUnavailable, match=r"'clip' cannot load: CLIP ViT-B-32 weights not found"):
            make_embedder("clip", _config_with_clip_weights(tmp_path / "absent.safetensors"))
    with pytest.raises(ValueError, match="unknown embedder backend 'clap'"):
        make_embedder("clap")


def _config_with_clip_weights(path):
    from assetmap.config import MapperConfig

    cfg = MapperConfig()
    cfg.retrieval.clip.weights = path
    return cfg


def test_index_cli_builds_then_reuses_and_reports(tmp_path):
    from assetmap.assets.library import AssetLibrary
    from assetmap.cli import main

    lib = AssetLibrary.create(tmp_path / "lib")
    lib.add_mesh("chair_x", toy_mesh("chair", {}), "chair", "chair", {}, source="test", save=False)
    lib.add_mesh("table_x", toy_mesh("table", {}), "table", "table", {}, source="test", save=False)
    lib.save()
    assert main(["index", "build", str(lib.root)]) == 0
    faiss_path, json_path = AssetIndex.paths(lib.root, "geometric")
    stamp = faiss_path.stat().st_mtime_ns
    assert main(["index", "build", str(lib.root)]) == 0
    assert faiss_path.stat().st_mtime_ns == stamp  # fresh: reused
    assert main(["index", "info", str(lib.root)]) == 0
    assert main(["index", "build", str(tmp_path / "missing")]) == 2  # clear error, not a traceback


@pytest.mark.slow
def test_robot_views_retrieve_their_asset_across_the_procedural_library(library_dir):
    from assetmap.assets.library import AssetLibrary

    lib = AssetLibrary.load(library_dir)
    retriever = Retriever.for_library(lib)
    rng = np.random.default_rng(0)
    top1 = top5 = 0
    for a in lib:
        T = yaw_transform(rng.uniform(-np.pi, np.pi), [rng.uniform(-3, 3), rng.uniform(-3, 3), 0.0])
        p, c, views = observe(lib.mesh(a.asset_id), T, rng, n_views=2)
        ids = [m.asset_id for m in retriever.query(Slot(0, p, c, views=views), k=5)]
        top1 += ids[0] == a.asset_id
        top5 += a.asset_id in ids
    # benchmarks/retrieval.py runs the same protocol: top-1 0.95, top-5 1.00 (66 assets).
    assert top1 / len(lib) >= 0.85
    assert top5 / len(lib) >= 0.95
