"""The YOLOE two-pass backend end to end on small, randomly initialised models.

Needs the [neural] extra; skipped without it. No real weights exist here, so the test
builds them offline through ultralytics' own code and writes them where the backend
loads them by path:

- the promptable checkpoint: ``YOLOE("yoloe-11n-seg.yaml")`` (ultralytics' YOLOE-11
  architecture at the smallest scale, random weights), saved with ``YOLOE.save``;
- the prompt-free checkpoint: the same architecture re-parameterised by ultralytics'
  ``set_vocab`` into a prompt-free model over a small vocabulary (what the real
  ``-pf.pt`` is, over its 4585 names);
- the text encoder: a small random TorchScript module with MobileCLIP's interface
  (CLIP tokens in, (N, 512) unit features out), saved as ``mobileclip_blt.ts``.

The contrastive heads' biases are raised before saving so a random model fires at all.
Exercised: loading all three files by path, both passes, ``set_classes`` with text
embeddings through the model's own ``get_tpe``, BoT-SORT with the seed's parameters,
full-resolution masks, track ids, trackers carried over a vocabulary change, label
canonicalisation, and the mapper's frame perception with ``--segmenter yoloe``. Not
exercised: detection quality (random weights) and the real MobileCLIP encoder.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from assetmap.backends import package_missing

MISSING = package_missing("torch", "torchvision", "ultralytics", "open_clip")
pytestmark = [
    pytest.mark.neural,
    pytest.mark.skipif(MISSING is not None, reason=f"needs the [neural] extra ({MISSING} not installed; make test-neural)"),
]

VOCABULARY = ["bookcase", "chair", "door", "potted plant", "sofa", "table"]


def _raise_biases(model, value: float) -> None:
    for module in model.modules():
        if type(module).__name__ == "BNContrastiveHead":
            module.bias.data.fill_(value)


def _build_weights(folder: Path) -> dict[str, Path]:
    import os

    os.environ.setdefault("YOLO_CONFIG_DIR", str(folder / "ultralytics-settings"))
    import open_clip
    import torch
    from torch import nn
    from ultralytics import YOLOE

    class TinyTextEncoder(nn.Module):
        """MobileCLIP's interface: (N, 77) CLIP tokens -> (N, 512) unit features."""

        def __init__(self) -> None:
            super().__init__()
            self.embed = nn.Embedding(49408, 32)
            self.proj = nn.Linear(32, 512)

        def forward(self, tokens: torch.Tensor) -> torch.Tensor:
            return nn.functional.normalize(self.proj(self.embed(tokens).mean(1)), dim=-1)

    torch.manual_seed(0)
    paths = {"text": folder / "mobileclip_blt.ts", "prompted": folder / "yoloe-11n-seg.pt",
             "prompt_free": folder / "yoloe-11n-seg-pf.pt"}
    encoder = torch.jit.script(TinyTextEncoder().eval())
    encoder.save(str(paths["text"]))

    def features(names):
        with torch.no_grad():
            return encoder(open_clip.tokenize(names).int())[None]

    prompted = YOLOE("yoloe-11n-seg.yaml")
    prompted.model.eval()
    _raise_biases(prompted.model, 2.0)
    head = prompted.model.model[-1]
    with torch.no_grad():
        prompted.set_classes(VOCABULARY, head.get_tpe(features(VOCABULARY)))
    prompted.save(str(paths["prompted"]))

    free = YOLOE("yoloe-11n-seg.yaml")
    free.model.eval()
    _raise_biases(free.model, 2.0)
    head = free.model.model[-1]
    with torch.no_grad():  # ultralytics' get_vocab, with the text features of the encoder above
        free.model.set_classes(VOCABULARY, head.get_tpe(features(VOCABULARY)))
        head.fuse(free.model.pe)
    free.set_vocab(nn.ModuleList(c[-1] for c in head.cv3), VOCABULARY)
    free.save(str(paths["prompt_free"]))
    return paths


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> dict[str, Path]:
    return _build_weights(tmp_path_factory.mktemp("yoloe_weights"))


def _config(weights, **overrides):
    from assetmap.perception.yoloe import YoloeConfig

    cfg = YoloeConfig(prompt_free_weights=weights["prompt_free"], prompted_weights=weights["prompted"],
                      text_encoder_weights=weights["text"], imgsz=320, conf=0.5, device="cpu")
    for k, v in overrides.items():
        setattr(cfg, k, v)
    return cfg


@pytest.fixture(scope="module")
def frames(synth_sequence):
    from assetmap.io.folder import FolderSource

    return list(FolderSource(synth_sequence("small_office", seed=1, frames=24), max_frames=4))


def test_two_passes_give_full_resolution_tracked_masks(weights, frames):
    from assetmap.evaluation.labels import LabelCanonicalizer
    from assetmap.perception.yoloe import TRACK_ID_STRIDE, YoloeSegmenter

    seg = YoloeSegmenter(_config(weights, label_model="rules"))
    assert seg.prompt_free.names == dict(enumerate(VOCABULARY))
    frame = frames[0]
    dets = seg.segment(frame)
    assert dets, "the raised biases make the random model fire"
    h, w = frame.depth_m.shape
    canonical = {LabelCanonicalizer()(n) for n in VOCABULARY} - {"other"} | {"potted plant"}
    for d in dets:
        assert d.mask.shape == (h, w) and d.mask.dtype == bool and d.mask.any()
        assert 0.5 <= d.score <= 1.0  # the prompted pass's conf
        assert d.label in canonical  # "sofa" -> chair, "bookcase" -> storage; a plant keeps its name
        assert d.track_id is not None and d.track_id > (frame.index + 1) * TRACK_ID_STRIDE
    # The prompts are the prompt-free pass's labels; they set the promptable model's classes.
    assert set(seg._classes) <= set(VOCABULARY) and list(seg.prompted.names.values()) == seg._classes
    # BoT-SORT persists: the same image again keeps the ids.
    tracker = seg.prompted.predictor.trackers[0]
    again = seg.segment(frame)
    assert seg.prompted.predictor.trackers[0] is tracker and tracker.frame_id == 2
    assert len({d.track_id for d in again} & {d.track_id for d in dets}) >= len(dets) // 2


def test_trackers_survive_a_change_of_prompts(weights, frames):
    from assetmap.perception.yoloe import YoloeSegmenter

    seg = YoloeSegmenter(_config(weights, label_model="rules", canonicalize=False))
    first = seg.segment(frames[0])
    tracker = seg.prompted.predictor.trackers[0]
    changes = seg.vocabulary_changes
    seg._prompt(["door"])  # another vocabulary: ultralytics drops its predictor
    assert seg.prompted.predictor is None
    second = seg.segment(frames[0])  # prompted back with the prompt-free labels: a new predictor
    assert seg.vocabulary_changes == changes + 2
    assert seg.prompted.predictor.trackers[0] is tracker and tracker.frame_id == 2
    assert {d.track_id for d in second} & {d.track_id for d in first}
    assert {d.label for d in second} <= set(VOCABULARY)


def test_wrong_or_missing_checkpoints_are_clear_errors(weights, tmp_path):
    from assetmap.perception.yoloe import YoloeSegmenter
    from assetmap.weights import WeightsMissing

    swapped = _config(weights, prompt_free_weights=weights["prompted"])
    with pytest.raises(ValueError, match="not a prompt-free YOLOE checkpoint"):
        YoloeSegmenter(swapped)
    absent = _config(weights, prompted_weights=tmp_path / "yoloe-11l-seg.pt")
    with pytest.raises(WeightsMissing, match=r"YOLOE promptable weights not found .*yoloe-11l-seg\.pt"):
        YoloeSegmenter(absent)


def test_mapper_maps_with_segmenter_yoloe(weights, library, frames):
    """The frame perception receives YOLOE's detections; the mapper has no YOLOE code."""
    from assetmap import backends
    from assetmap.config import MapperConfig
    from assetmap.mapper import Mapper

    cfg = MapperConfig(settle=None)
    cfg.segmenter.backend = "yoloe"
    cfg.segmenter.yoloe = _config(weights, label_model="rules")
    assert backends.availability("segmenter", "yoloe", cfg)
    mapper = Mapper(cfg, library, backends.BuildContext(library=library))
    reports = [mapper.add(f) for f in frames]
    assert sum(r.detections for r in reports) > 0
    tracked = [s for s in mapper.perception.tracker.slots.values() if s.track_ids]
    assert tracked and all(min(s.track_ids) > 1_000_000 for s in tracked)
    assert mapper.finish().metadata["backends"]["segmenter"].startswith("yoloe")
    root = Path(__file__).resolve().parents[1] / "src" / "assetmap"
    for path in [root / "mapper.py", root / "pipeline.py", *sorted((root / "stages").glob("*.py"))]:
        text = path.read_text()
        assert not any(name in text for name in ("YoloeSegmenter", "perception.yoloe", "ultralytics")), path
