"""CLIP image retrieval (open_clip ViT-B/32), the seed paper's embedder.

Index time: each of an asset's rendered views (``AssetView.rgb``, 8 azimuths) is cropped
to the pixels that hit the asset, padded to a square on black and embedded; query time:
the slot's best RGB crops (``Slot.crops``, kept by the slot tracker from the detection
masks' boxes) are embedded the same way and averaged. Embeddings are L2-normalised, so
the FAISS inner-product index (``<library>/index/clip.faiss``) ranks by cosine
similarity. ``embed_points`` returns None: for a part of a slot, retrieval reuses the
whole slot's candidates.

Slots of the fused-volume segmenter (``--segmenter geometric``) carry no crops: this
embedder needs a frame segmenter (``yoloe``, ``oracle``, ``geometric-2d``); ``fused``
falls back to geometry for them.

Weights: an open_clip checkpoint (state dict, ``.safetensors``/``.bin``/``.pt``) of the
configured architecture, found by :mod:`assetmap.weights`, never downloaded. Its sha256
is part of ``config_dict``, so other weights invalidate the cached index.
"""

from __future__ import annotations

import hashlib
import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from assetmap.backends import Availability, package_missing
from assetmap.retrieval.views import AssetView
from assetmap.types import Slot
from assetmap.weights import WeightsRequest, offline

log = logging.getLogger(__name__)

__all__ = ["ClipEmbedder", "ClipEmbedderConfig", "square_crop"]

INSTALL_HINT = "pip install 'assetmap[neural]' (make test-neural builds .venv-neural with it)"
OBTAIN = ("on a machine with internet, save the state dict open_clip loads for ViT-B-32 'openai' "
          "(its open_clip_model.safetensors) under that name")


@dataclass
class ClipEmbedderConfig:
    """CLIP image embeddings (open_clip) for retrieval."""

    model: str = "ViT-B-32"
    """open_clip architecture name (the seed: ViT-B/32)."""
    weights: Path | None = None
    """Checkpoint of that architecture: a path, or a file name looked for in
    $ASSETMAP_WEIGHTS and ~/.cache/assetmap/weights (None: clip-vit-b-32-openai.safetensors)."""
    quick_gelu: bool = True
    """QuickGELU activations: True for OpenAI's weights (trained with it), False for LAION's."""
    device: str = "auto"
    """torch device: auto (a GPU when torch sees one, else cpu), cpu, cuda:0 ..."""
    batch_size: int = 32
    """Images per forward pass."""
    pad_fraction: float = 0.05
    """Margin added around a view's object box before squaring, as a fraction of its longer side."""

    def weights_request(self) -> WeightsRequest:
        return WeightsRequest(f"CLIP {self.model} weights", "clip-vit-b-32-openai.safetensors", self.weights, OBTAIN)


class ClipEmbedder:
    """open_clip image embeddings of slot crops and rendered asset views (unit vectors).

    Args:
        config: architecture, weights, device.
    """

    name = "clip"

    def __init__(self, config: ClipEmbedderConfig | None = None) -> None:
        self.config = config or ClipEmbedderConfig()
        cfg = self.config
        path = cfg.weights_request().require()
        offline()
        import open_clip
        import torch

        self._torch = torch
        device = cfg.device
        if device == "auto":
            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)
        model, _, preprocess = open_clip.create_model_and_transforms(
            cfg.model, pretrained=str(path), force_quick_gelu=cfg.quick_gelu, device=self.device)
        self.model = model.eval()
        self.preprocess = preprocess
        self.dim = int(self.model.visual.output_dim)
        self.weights_path = path
        self.weights_sha256 = _sha256(path)
        log.info("clip: %s from %s (%d dims, %s)", cfg.model, path, self.dim, self.device)

    @classmethod
    def availability(cls, config) -> Availability:
        missing = package_missing("torch", "open_clip")
        if missing:
            return Availability(False, f"python package {missing!r} is not installed", INSTALL_HINT)
        return config.retrieval.clip.weights_request().availability()

    @classmethod
    def from_config(cls, config, context) -> ClipEmbedder:
        return cls(config.retrieval.clip)

    def config_dict(self) -> dict:
        c = asdict(self.config)
        c.pop("device")  # where it runs does not change the embeddings (beyond float noise)
        c.pop("batch_size")
        c["weights"] = self.weights_path.name
        c["weights_sha256"] = self.weights_sha256
        return c

    # -- the Embedder protocol -------------------------------------------------------------

    def embed_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """(N, dim) float32 unit embeddings of (h, w, 3) uint8 RGB images (each squared on black first)."""
        from PIL import Image

        torch = self._torch
        out = np.zeros((len(images), self.dim), np.float32)
        for start in range(0, len(images), self.config.batch_size):
            chunk = images[start : start + self.config.batch_size]
            batch = torch.stack([self.preprocess(Image.fromarray(square_crop(_check_rgb(im)))) for im in chunk])
            with torch.no_grad():
                feats = self.model.encode_image(batch.to(self.device)).float()
                feats = feats / feats.norm(dim=-1, keepdim=True).clamp_min(1e-12)
            out[start : start + len(chunk)] = feats.cpu().numpy()
        return out

    def embed_points(self, points: np.ndarray, colors: np.ndarray | None = None,
                     floor_z: float | None = None) -> None:
        """None: CLIP needs images (retrieval reuses the whole slot's candidates for a part of it)."""
        return None

    def embed_views(self, views: Sequence[AssetView]) -> np.ndarray:
        """(V, dim) embeddings of the views' RGB, each cropped to the pixels that hit the
        asset; a view that saw nothing gets a zero row (the index drops it)."""
        out = np.zeros((len(views), self.dim), np.float32)
        crops, rows = [], []
        for i, v in enumerate(views):
            crop = object_crop(v, self.config.pad_fraction)
            if crop is not None:
                crops.append(crop)
                rows.append(i)
        if crops:
            out[rows] = self.embed_images(crops)
        return out

    def embed_slot(self, slot: Slot, floor_z: float | None = None) -> np.ndarray:
        """(dim,) unit mean of the embeddings of the slot's RGB crops."""
        if not slot.crops:
            raise ValueError(f"slot {slot.slot_id}: no RGB crops to embed; the clip embedder needs a frame "
                             f"segmenter (--segmenter yoloe, oracle or geometric-2d), or use --embedder fused")
        mean = self.embed_images(slot.crops).mean(axis=0)
        return (mean / max(float(np.linalg.norm(mean)), 1e-12)).astype(np.float32)


def object_crop(view: AssetView, pad_fraction: float = 0.05) -> np.ndarray | None:
    """The view's RGB cut to the box of the pixels that hit the asset (plus a margin), or None."""
    hit = np.asarray(view.depth_m) > 0
    if not hit.any():
        return None
    rows, cols = np.flatnonzero(hit.any(1)), np.flatnonzero(hit.any(0))
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    pad = int(round(pad_fraction * max(r1 - r0, c1 - c0)))
    h, w = hit.shape
    return view.rgb[max(r0 - pad, 0) : min(r1 + pad, h), max(c0 - pad, 0) : min(c1 + pad, w)]


def square_crop(image: np.ndarray) -> np.ndarray:
    """(s, s, 3) uint8: ``image`` centred on a black square of its longer side (CLIP's centre
    crop then keeps the whole object, as the rendered views' black background does)."""
    h, w = image.shape[:2]
    s = max(h, w)
    out = np.zeros((s, s, 3), np.uint8)
    top, left = (s - h) // 2, (s - w) // 2
    out[top : top + h, left : left + w] = image
    return out


def _check_rgb(image: np.ndarray) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or min(image.shape[:2]) < 1:
        raise ValueError(f"clip: expected an (h, w, 3) uint8 RGB image, got {image.shape} {image.dtype}")
    return image


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()
