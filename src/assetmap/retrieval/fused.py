"""The ``fused`` embedder: CLIP image similarity and geometric shape similarity in one vector.

An embedding is two unit blocks, the CLIP one scaled by ``sqrt(w_clip)`` and the
geometric one by ``sqrt(w_geometric)`` (weights normalised to sum to 1), so the inner
product of a query with an index row is

    w_clip * cos_clip + w_geometric * cos_geometric,

a weighted sum of both cosines, searched by the same FAISS inner-product index
(``<library>/index/fused.faiss``).

Fallback to geometry: where there is no image, the CLIP block of the query is zero and
the score is ``w_geometric * cos_geometric``: the geometric embedder's ranking, scores
scaled by ``w_geometric``. That is what ``embed_points`` gives (a part of a slot: the
points are all retrieval has), and what ``embed_slot`` gives for a slot without RGB
crops (the fused-volume segmenter's slots), so ``fused`` works with every segmenter.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from assetmap.backends import Availability
from assetmap.retrieval.clip import ClipEmbedder
from assetmap.retrieval.embedder import GeometricEmbedder
from assetmap.retrieval.views import AssetView
from assetmap.types import Slot

__all__ = ["FusedEmbedder", "FusedEmbedderConfig"]


@dataclass
class FusedEmbedderConfig:
    """Weights of the CLIP and geometric similarities in the fused score."""

    w_clip: float = 0.5
    """Weight of the CLIP image cosine."""
    w_geometric: float = 0.5
    """Weight of the geometric descriptor cosine (retrieval.geometric configures the descriptor)."""

    def __post_init__(self) -> None:
        if self.w_clip < 0 or self.w_geometric < 0 or self.w_clip + self.w_geometric <= 0:
            raise ValueError(f"FusedEmbedderConfig: weights must be >= 0 and not both 0, got "
                             f"w_clip={self.w_clip}, w_geometric={self.w_geometric}")


class FusedEmbedder:
    """CLIP and geometric blocks, weighted so the inner product is a weighted sum of cosines.

    Args:
        clip: the CLIP embedder.
        geometric: the geometric embedder.
        config: the two weights.
    """

    name = "fused"

    def __init__(self, clip: ClipEmbedder, geometric: GeometricEmbedder,
                 config: FusedEmbedderConfig | None = None) -> None:
        self.config = config or FusedEmbedderConfig()
        self.clip = clip
        self.geometric = geometric
        total = self.config.w_clip + self.config.w_geometric
        self._s_clip = float(np.sqrt(self.config.w_clip / total))
        self._s_geo = float(np.sqrt(self.config.w_geometric / total))
        self.dim = int(clip.dim + geometric.dim)

    @classmethod
    def availability(cls, config) -> Availability:
        return ClipEmbedder.availability(config)

    @classmethod
    def from_config(cls, config, context) -> FusedEmbedder:
        r = config.retrieval
        return cls(ClipEmbedder(r.clip), GeometricEmbedder(r.geometric), r.fused)

    def config_dict(self) -> dict:
        return {"fused": asdict(self.config), "clip": self.clip.config_dict(),
                "geometric": self.geometric.config_dict()}

    def _join(self, clip: np.ndarray | None, geo: np.ndarray | None) -> np.ndarray:
        c = np.zeros(self.clip.dim, np.float32) if clip is None else np.asarray(clip, np.float32)
        g = np.zeros(self.geometric.dim, np.float32) if geo is None else np.asarray(geo, np.float32)
        return np.concatenate([self._s_clip * c, self._s_geo * g], axis=-1).astype(np.float32)

    def embed_points(self, points: np.ndarray, colors: np.ndarray | None = None,
                     floor_z: float | None = None) -> np.ndarray:
        """(dim,) the geometric block alone (the CLIP block zero): geometric ranking."""
        return self._join(None, self.geometric.embed_points(points, colors, floor_z))

    def embed_views(self, views: Sequence[AssetView]) -> np.ndarray:
        """(V, dim) both blocks of each rendered view."""
        return self._join(self.clip.embed_views(views), self.geometric.embed_views(views))

    def embed_slot(self, slot: Slot, floor_z: float | None = None) -> np.ndarray:
        """(dim,) both blocks; a slot without RGB crops gets the geometric block alone."""
        clip = self.clip.embed_slot(slot, floor_z) if slot.crops else None
        geo = self.geometric.embed_slot(slot, floor_z)
        return self._join(clip, geo)
