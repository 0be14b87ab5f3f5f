"""YOLOE two-pass open-set segmentation with BoT-SORT track ids (the seed paper's perception).

Per frame, as the seed describes:

1. the prompt-free model (``yoloe-11l-seg-pf.pt``, its own built-in vocabulary) names
   what it sees: the putative labels;
2. the promptable model (``yoloe-11l-seg.pt``) is prompted with those labels,
   ``set_classes(names, text embeddings of names)``, and tracked:
   ``track(persist=True, conf=0.8, iou=0.9, imgsz=1024, retina_masks=True)`` with
   BoT-SORT (track_high 0.35, track_low 0.10, new_track 0.25, buffer 90, match 0.75,
   sparse optical flow camera motion, no ReID);
3. every tracked instance becomes a :class:`~assetmap.types.Detection` with its
   full-resolution mask, score, label and BoT-SORT track id, which the slot tracker
   uses to associate it (the 3D overlap decides when an id is new).

Text embeddings: ultralytics' own ``get_text_pe`` needs the ``clip`` package from a git
repository (no package registry serves it), so the backend encodes the prompts itself
with the same TorchScript MobileCLIP text encoder (``mobileclip_blt.ts``) and the same
CLIP tokenizer (open_clip's copy of it), then passes the features through the model's
own ``get_tpe`` head, as ``get_text_pe`` does. Features are cached per label.

Vocabulary changes: ultralytics rebuilds its predictor on every ``set_classes`` (and
with it the tracker); the backend hands the running BoT-SORT trackers to the new
predictor, so track ids persist across frames whose labels differ. Track ids are offset
by the index of the first frame this instance sees, so the ids of a resumed run never
collide with those of the run it resumes.

Labels: with ``canonicalize`` (default), a label the canonicaliser
(:mod:`assetmap.evaluation.labels`: the seed's alias rules, then MiniLM when installed)
maps to one of the project's categories is reported as that category, so a slot's votes
add up over views that named it differently ("church bench", "sofa": chair); others keep
YOLOE's own words.

Weights (never downloaded; see :mod:`assetmap.weights`): the two YOLOE checkpoints and
``mobileclip_blt.ts``, all published with the ultralytics assets releases.
"""

from __future__ import annotations

import logging
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from assetmap.backends import Availability, package_missing
from assetmap.perception.protocol import FrameContext
from assetmap.types import Detection, Frame
from assetmap.weights import WeightsRequest, offline

log = logging.getLogger(__name__)

__all__ = ["BotSortConfig", "YoloeConfig", "YoloeSegmenter"]

PACKAGES = ("torch", "torchvision", "ultralytics", "open_clip")
INSTALL_HINT = "pip install 'assetmap[neural]' (make test-neural builds .venv-neural with it)"
OBTAIN = ("download it on a machine with internet from the ultralytics assets releases on GitHub "
          "(the file ultralytics itself would fetch)")
TRACK_ID_STRIDE = 1_000_000
"""Track ids are ``(first frame index + 1) * TRACK_ID_STRIDE + BoT-SORT id``."""


@dataclass
class BotSortConfig:
    """BoT-SORT, as the seed paper's code configured it (ultralytics tracker fields)."""

    track_high_thresh: float = 0.35
    """First association stage: detections above this score."""
    track_low_thresh: float = 0.10
    """Second association stage: detections above this score."""
    new_track_thresh: float = 0.25
    """An unmatched detection above this score starts a track."""
    track_buffer: int = 90
    """Frames a lost track is kept."""
    match_thresh: float = 0.75
    """Association cost threshold."""
    fuse_score: bool = True
    """Fuse detection scores into the association cost."""
    gmc_method: str = "sparseOptFlow"
    """Camera motion compensation: sparseOptFlow, orb, sift, ecc or none."""
    proximity_thresh: float = 0.5
    """ReID proximity threshold (unused without ReID)."""
    appearance_thresh: float = 0.8
    """ReID appearance threshold (unused without ReID)."""
    with_reid: bool = False
    """Appearance re-identification (the seed: off)."""


@dataclass
class YoloeConfig:
    """YOLOE two-pass segmentation (ultralytics) and its weights files."""

    prompt_free_weights: Path | None = None
    """Prompt-free checkpoint: a path, or a file name looked for in $ASSETMAP_WEIGHTS and
    ~/.cache/assetmap/weights (None: yoloe-11l-seg-pf.pt)."""
    prompted_weights: Path | None = None
    """Promptable checkpoint, found the same way (None: yoloe-11l-seg.pt)."""
    text_encoder_weights: Path | None = None
    """TorchScript text encoder of the prompts, found the same way (None: mobileclip_blt.ts)."""
    conf: float = 0.8
    """Score threshold of the tracked, prompted pass (the seed's)."""
    iou: float = 0.9
    """NMS IoU threshold of the prompted pass (the seed's)."""
    imgsz: int = 1024
    """Inference size, pixels (the seed's)."""
    prompt_free_conf: float = 0.25
    """Score a prompt-free detection needs to make its label a prompt (ultralytics'
    default; the seed does not state it)."""
    max_prompts: int = 40
    """At most this many labels prompt the second pass (the highest-scoring first)."""
    device: str = ""
    """torch device (``cpu``, ``cuda:0``); empty: ultralytics picks (a GPU when there is one)."""
    canonicalize: bool = True
    """Report labels the canonicaliser maps to a project category as that category."""
    label_model: str = "auto"
    """Canonicaliser of the labels: rules, minilm, or auto (minilm when installed)."""
    tracker: BotSortConfig = field(default_factory=BotSortConfig)
    """BoT-SORT parameters."""

    def weights(self) -> tuple[WeightsRequest, WeightsRequest, WeightsRequest]:
        """The three weights files, prompt-free, prompted, text encoder."""
        return (
            WeightsRequest("YOLOE prompt-free weights", "yoloe-11l-seg-pf.pt", self.prompt_free_weights, OBTAIN),
            WeightsRequest("YOLOE promptable weights", "yoloe-11l-seg.pt", self.prompted_weights, OBTAIN),
            WeightsRequest("MobileCLIP text encoder", "mobileclip_blt.ts", self.text_encoder_weights, OBTAIN),
        )


class YoloeSegmenter:
    """The seed's YOLOE two-pass segmenter with BoT-SORT track ids (a frame segmenter).

    Args:
        config: weights, thresholds, tracker.
    """

    name = "yoloe (two-pass, BoT-SORT)"

    def __init__(self, config: YoloeConfig | None = None) -> None:
        self.config = config or YoloeConfig()
        cfg = self.config
        pf_path, prompted_path, text_path = (w.require() for w in cfg.weights())
        offline()
        import torch
        from ultralytics import YOLOE

        from assetmap.evaluation.labels import make_canonicalizer

        self._torch = torch
        self.prompt_free = YOLOE(str(pf_path))
        self.prompted = YOLOE(str(prompted_path))
        if not _is_prompt_free(self.prompt_free):
            raise ValueError(f"{pf_path}: not a prompt-free YOLOE checkpoint (no built-in vocabulary); "
                             f"segmenter.yoloe.prompt_free_weights wants yoloe-*-seg-pf.pt")
        if _is_prompt_free(self.prompted):
            raise ValueError(f"{prompted_path}: a prompt-free checkpoint cannot be prompted; "
                             f"segmenter.yoloe.prompted_weights wants yoloe-*-seg.pt")
        self.text_encoder = torch.jit.load(str(text_path), map_location="cpu").eval()
        self.canonical = make_canonicalizer(cfg.label_model) if cfg.canonicalize else None
        self._workdir = tempfile.TemporaryDirectory(prefix="assetmap-yoloe-")
        self._tracker_yaml = Path(self._workdir.name) / "botsort.yaml"
        self._tracker_yaml.write_text(_tracker_yaml(cfg.tracker))
        self._classes: list[str] = []
        self._text_features: dict[str, np.ndarray] = {}
        self._trackers: list | None = None
        self._id_base: int | None = None
        self.prompted.add_callback("on_predict_start", self._carry_trackers)
        self.vocabulary_changes = 0
        """How often the prompts changed (each rebuilds ultralytics' predictor)."""

    @classmethod
    def availability(cls, config) -> Availability:
        missing = package_missing(*PACKAGES)
        if missing:
            return Availability(False, f"python package {missing!r} is not installed", INSTALL_HINT)
        for request in config.segmenter.yoloe.weights():
            avail = request.availability()
            if not avail:
                return avail
        return Availability(True)

    @classmethod
    def from_config(cls, config, context) -> YoloeSegmenter:
        return cls(config.segmenter.yoloe)

    def config_dict(self) -> dict:
        return asdict(self.config)

    # -- per frame -----------------------------------------------------------------------

    def segment(self, frame: Frame, context: FrameContext | None = None) -> list[Detection]:
        """The frame's tracked instances: full-resolution masks, scores, labels, track ids."""
        cfg = self.config
        if self._id_base is None:
            self._id_base = (int(frame.index) + 1) * TRACK_ID_STRIDE
        bgr = np.ascontiguousarray(frame.rgb[..., ::-1])  # ultralytics reads arrays as BGR
        h, w = bgr.shape[:2]
        names = self._putative_labels(bgr)
        if not names:
            return []
        if names != self._classes:
            self._prompt(names)
        result = self.prompted.track(bgr, persist=True, conf=cfg.conf, iou=cfg.iou, imgsz=cfg.imgsz,
                                     retina_masks=True, tracker=str(self._tracker_yaml), device=cfg.device or None,
                                     verbose=False)[0]
        self._trackers = list(getattr(self.prompted.predictor, "trackers", []) or [])
        if result.masks is None or len(result.boxes) == 0:
            return []
        masks = result.masks.data.cpu().numpy() > 0.5
        if masks.shape[1:] != (h, w):
            raise ValueError(f"frame {frame.index}: YOLOE returned {masks.shape[1:]} masks for a {h}x{w} "
                             f"image (retina_masks should give full resolution)")
        scores = result.boxes.conf.cpu().numpy()
        classes = result.boxes.cls.cpu().numpy().astype(int)
        ids = None if result.boxes.id is None else result.boxes.id.cpu().numpy().astype(np.int64)
        out = []
        for i in range(len(masks)):
            if not masks[i].any():
                continue
            track = None if ids is None else int(self._id_base + ids[i])
            out.append(Detection(mask=masks[i], score=float(np.clip(scores[i], 0.0, 1.0)),
                                 label=self._label(result.names[int(classes[i])]), track_id=track))
        return out

    # -- the two passes ------------------------------------------------------------------

    def _putative_labels(self, bgr: np.ndarray) -> list[str]:
        """The prompt-free pass: its labels above ``prompt_free_conf``, best first, at most
        ``max_prompts``, returned sorted (the prompt set, whatever order they came in)."""
        cfg = self.config
        r = self.prompt_free.predict(bgr, conf=cfg.prompt_free_conf, imgsz=cfg.imgsz,
                                     device=cfg.device or None, verbose=False)[0]
        if len(r.boxes) == 0:
            return []
        best: dict[str, float] = {}
        for c, s in zip(r.boxes.cls.cpu().numpy().astype(int).tolist(), r.boxes.conf.cpu().numpy().tolist(),
                        strict=True):
            name = str(r.names[c])
            best[name] = max(best.get(name, 0.0), float(s))
        ranked = sorted(best, key=lambda n: (-best[n], n))[: cfg.max_prompts]
        return sorted(ranked)

    def _prompt(self, names: list[str]) -> None:
        """``set_classes(names, text prompt embeddings of names)`` on the promptable model."""
        torch = self._torch
        new = [n for n in names if n not in self._text_features]
        if new:
            import open_clip

            with torch.no_grad():
                tokens = open_clip.tokenize(new).int()
                feats = self.text_encoder(tokens).float().cpu().numpy()
            if feats.ndim != 2 or feats.shape[0] != len(new):
                raise ValueError(f"text encoder {self.config.text_encoder_weights or 'mobileclip_blt.ts'}: "
                                 f"expected ({len(new)}, D) features, got {feats.shape}")
            self._text_features.update(zip(new, feats, strict=True))
        head = self.prompted.model.model[-1]
        dtype = next(self.prompted.model.parameters()).dtype
        with torch.no_grad():
            feats = torch.from_numpy(np.stack([self._text_features[n] for n in names]))[None].to(dtype)
            pe = head.get_tpe(feats)
        self.prompted.set_classes(names, pe)
        self._classes = list(names)
        self.vocabulary_changes += 1

    def _carry_trackers(self, predictor) -> None:
        """A predictor rebuilt by ``set_classes`` gets the running BoT-SORT trackers."""
        if self._trackers and not getattr(predictor, "trackers", None):
            predictor.trackers = self._trackers

    def _label(self, raw: str) -> str:
        if self.canonical is None:
            return raw
        category = self.canonical(raw)
        return raw if category == "other" else category


def _is_prompt_free(model) -> bool:
    return hasattr(model.model.model[-1], "lrpc")


def _tracker_yaml(cfg: BotSortConfig) -> str:
    fields = {"tracker_type": "botsort", **asdict(cfg), "model": "auto"}
    return "".join(f"{k}: {v}\n" for k, v in fields.items())
