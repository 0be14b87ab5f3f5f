"""The clip and fused embedders end to end on a randomly initialised open_clip ViT-B/32.

Needs the [neural] extra; skipped without it. The architecture is open_clip's ViT-B-32
built with ``pretrained=None`` (random weights); its state dict is saved as a
safetensors file and loaded back by path through the backend (open_clip's own
checkpoint loading, strict). Exercised: shapes, unit norms, crops and rendered views to
embeddings, the FAISS index built and queried (an identical image is found with cosine
1), the cache keyed on the weights' hash, the fused score as a weighted sum of cosines
and its geometric fallback. Not exercised: retrieval quality (random weights).
"""

from __future__ import annotations

import numpy as np
import pytest

from assetmap.backends import package_missing

MISSING = package_missing("torch", "open_clip")
pytestmark = [
    pytest.mark.neural,
    pytest.mark.skipif(MISSING is not None, reason=f"needs the [neural] extra ({MISSING} not installed; make test-neural)"),
]


def _save_random_clip(path, seed: int) -> None:
    import open_clip
    import torch
    from safetensors.torch import save_file

    torch.manual_seed(seed)
    model = open_clip.create_model("ViT-B-32", pretrained=None, force_quick_gelu=True)
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(path))


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    path = tmp_path_factory.mktemp("clip") / "clip-vit-b-32-random.safetensors"
    _save_random_clip(path, seed=0)
    return path


@pytest.fixture(scope="module")
def config(weights):
    from assetmap.config import MapperConfig

    cfg = MapperConfig()
    cfg.retrieval.clip.weights = weights
    cfg.retrieval.clip.device = "cpu"
    return cfg


@pytest.fixture(scope="module")
def clip(config):
    from assetmap.retrieval.embedder import make_embedder

    return make_embedder("clip", config)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    from assetmap.retrieval.toy import ToyLibrary

    return ToyLibrary.random(tmp_path_factory.mktemp("toy"), n_per_family=1, seed=3,
                             families=["chair", "table", "cabinet"])


def _views(toy, asset_id):
    from assetmap.retrieval.views import ViewConfig, render_asset_views

    return render_asset_views(toy.mesh(asset_id), ViewConfig())


def test_views_and_crops_to_unit_embeddings(clip, toy):
    from assetmap.retrieval.clip import object_crop
    from assetmap.types import Slot

    assert clip.name == "clip" and clip.dim == 512
    assert clip.embed_points(np.zeros((10, 3))) is None
    views = _views(toy, "chair_00")
    emb = clip.embed_views(views)
    assert emb.shape == (8, 512) and emb.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    # A view that saw nothing is a zero row (the index drops it).
    blank = views[0].__class__(**{**views[0].__dict__, "depth_m": np.zeros_like(views[0].depth_m)})
    assert not clip.embed_views([blank]).any()
    crops = [object_crop(v) for v in views[:3]]
    slot = Slot(7, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), crops=crops)
    q = clip.embed_slot(slot)
    assert q.shape == (512,) and abs(np.linalg.norm(q) - 1) < 1e-5
    mean = emb[:3].mean(0)
    np.testing.assert_allclose(q, mean / np.linalg.norm(mean), atol=1e-4)  # the unit mean of its crops
    with pytest.raises(ValueError, match="slot 8: no RGB crops"):
        clip.embed_slot(Slot(8, np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8)))
    with pytest.raises(ValueError, match="uint8 RGB"):
        clip.embed_images([np.zeros((4, 4), np.uint8)])


def test_index_is_built_queried_and_keyed_on_the_weights(clip, config, toy, tmp_path):
    from assetmap.retrieval.clip import ClipEmbedder, object_crop
    from assetmap.retrieval.embedder import config_hash
    from assetmap.retrieval.index import AssetIndex, Retriever
    from assetmap.types import Slot

    index = AssetIndex.build(toy, clip)
    assert index.dim == 512 and len(index.asset_ids) == 3
    retriever = Retriever(index, clip)
    for asset_id in ("chair_00", "table_00", "cabinet_00"):
        crop = object_crop(_views(toy, asset_id)[2])
        slot = Slot(1, np.zeros((3, 3), np.float32), np.zeros((3, 3), np.uint8), crops=[crop])
        best = retriever.query(slot, k=3)[0]
        assert best.asset_id == asset_id and best.score > 0.999  # its own view: cosine 1
    index.save(toy.root)
    assert AssetIndex.stale_reason(toy, clip) is None
    # Other weights (same architecture): another config hash, so the cached index is stale.
    other_path = tmp_path / "other.safetensors"
    _save_random_clip(other_path, seed=1)
    other = ClipEmbedder(config.retrieval.clip.__class__(weights=other_path, device="cpu"))
    assert config_hash(other) != config_hash(clip)
    assert AssetIndex.stale_reason(toy, other) is not None


def test_fused_score_is_a_weighted_sum_of_cosines(clip, config, toy):
    from assetmap.retrieval.embedder import GeometricEmbedder
    from assetmap.retrieval.fused import FusedEmbedder, FusedEmbedderConfig
    from assetmap.retrieval.index import AssetIndex
    from assetmap.types import Slot

    geo = GeometricEmbedder()
    fused = FusedEmbedder(clip, geo, FusedEmbedderConfig(w_clip=0.7, w_geometric=0.3))
    assert fused.dim == 512 + geo.dim
    a, b = _views(toy, "chair_00"), _views(toy, "table_00")
    fa, fb = fused.embed_views(a), fused.embed_views(b)
    ca, cb, ga, gb = clip.embed_views(a), clip.embed_views(b), geo.embed_views(a), geo.embed_views(b)
    expected = 0.7 * np.sum(ca * cb, 1) + 0.3 * np.sum(ga * gb, 1)
    np.testing.assert_allclose(np.sum(fa * fb, 1), expected, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(fa, axis=1), 1.0, atol=1e-5)
    # Points alone (a part of a slot, or a slot without crops): the geometric block only.
    pts, cols = a[1].points, a[1].colors
    q = fused.embed_points(pts, cols, floor_z=0.0)
    assert not q[:512].any()
    np.testing.assert_allclose(q @ fb.T, 0.3 * (geo.embed_points(pts, cols, floor_z=0.0) @ gb.T), atol=1e-5)
    no_crops = Slot(2, pts, cols)
    np.testing.assert_allclose(fused.embed_slot(no_crops, 0.0), q, atol=1e-6)
    index = AssetIndex.build(toy, fused)
    assert index.dim == fused.dim
    assert index.search(q, k=1)[0].asset_id == "chair_00"  # the geometry of its own view
    # Through the registry, configured by MapperConfig.retrieval.fused.
    from assetmap import backends

    built = backends.build("embedder", "fused", config)
    assert built.name == "fused" and built.dim == fused.dim


def test_mapper_retrieves_slot_crops_with_clip(clip, config, toy, synth_sequence):
    """``--segmenter oracle --embedder clip``: the frame segmenter's slots carry crops, the
    retrieval stage embeds them with CLIP; the mapper has no CLIP code."""
    from dataclasses import replace
    from pathlib import Path

    from assetmap import backends
    from assetmap.io.folder import FolderSource
    from assetmap.mapper import Mapper
    from assetmap.retrieval.index import AssetIndex, Retriever

    seq = synth_sequence("small_office", seed=1, frames=24)
    cfg = replace(config, settle=None, fit_every_n_frames=2)
    cfg.segmenter = replace(cfg.segmenter, backend="oracle")
    retriever = Retriever(AssetIndex.build(toy, clip), clip)
    calls = []
    embed_slot = clip.embed_slot

    def counting(slot, floor_z=None):
        calls.append(len(slot.crops))
        return embed_slot(slot, floor_z)

    clip.embed_slot = counting
    try:
        mapper = Mapper(cfg, toy, backends.BuildContext(library=toy, sequence_dir=seq), retriever=retriever)
        for frame in FolderSource(seq, max_frames=6):
            mapper.add(frame)
        mapper.finish()
    finally:
        del clip.embed_slot
    assert calls and all(n >= 1 for n in calls)
    root = Path(__file__).resolve().parents[1] / "src" / "assetmap"
    for path in [root / "mapper.py", root / "pipeline.py", *sorted((root / "stages").glob("*.py"))]:
        text = path.read_text()
        assert not any(name in text for name in ("ClipEmbedder", "retrieval.clip", "open_clip")), path
