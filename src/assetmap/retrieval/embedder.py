"""Embedders: map a partial observation of an object to a unit vector for retrieval.

An :class:`Embedder` embeds the rendered views of library assets (at index time) and a
slot's observation (at query time) into the same space, where a higher inner product
means a more similar object. The embedded default, :class:`GeometricEmbedder`, needs no
model weights: it describes the shape of a partial point cloud with yaw-invariant
histograms, plus a little colour. Image embedders implement the same protocol; every
embedder is a backend of :mod:`assetmap.backends` (``availability`` / ``from_config``).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

from assetmap.backends import Availability
from assetmap.geometry.voxels import pack_keys, voxel_keys
from assetmap.retrieval.views import AssetView
from assetmap.types import Slot

if TYPE_CHECKING:
    from assetmap.config import MapperConfig

__all__ = ["Embedder", "GeometricEmbedder", "GeometricEmbedderConfig", "available_embedders", "make_embedder"]


@runtime_checkable
class Embedder(Protocol):
    """What the index and the retriever need from an embedder."""

    name: str
    """Short name, used in the index file name (``<library>/index/<name>.faiss``)."""
    dim: int
    """Length of every embedding."""

    def config_dict(self) -> dict:
        """Everything that changes the embeddings (a changed config invalidates the index)."""
        ...

    def embed_points(self, points: np.ndarray, colors: np.ndarray | None = None,
                     floor_z: float | None = None) -> np.ndarray | None:
        """(dim,) float32 unit embedding of (N, 3) points (z up, metres) and (N, 3) uint8
        colours, or None for an embedder that needs images (retrieval then reuses the
        whole slot's candidates for a part of it)."""
        ...

    def embed_views(self, views: Sequence[AssetView]) -> np.ndarray:
        """(V, dim) float32 unit embeddings of an asset's rendered views (asset frame, floor z = 0)."""
        ...

    def embed_slot(self, slot: Slot, floor_z: float | None = None) -> np.ndarray:
        """(dim,) float32 unit embedding of a slot's observation (its points, colours,
        crops and views: each embedder uses what it understands)."""
        ...


def config_hash(embedder: Embedder) -> str:
    """Short stable hash of an embedder's name and configuration."""
    blob = json.dumps({"name": embedder.name, "config": embedder.config_dict()}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


@dataclass
class GeometricEmbedderConfig:
    """The geometric descriptor: blocks, their resolution and their weights."""

    voxel_m: float = 0.02
    """Points are voxel-downsampled to this size first so density does not matter, metres."""
    max_height_m: float = 2.4
    """Top of the height histograms, metres above the floor."""
    height_bins: int = 24
    """Bins of the height profile (histogram of z)."""
    extent_max_m: float = 2.6
    """Largest extent the extent encoding resolves, metres."""
    extent_sigma_m: float = 0.08
    """Width of the Gaussian bumps that encode each extent (sets how fast similarity falls), metres."""
    grid_height_bins: int = 8
    """Height bins of the height x radius occupancy grid."""
    grid_radius_bins: int = 6
    """Radius bins of the height x radius occupancy grid."""
    max_radius_m: float = 1.2
    """Outer radius of the occupancy grid, metres from the footprint centre."""
    d2_bins: int = 16
    """Bins of the histogram of pairwise point distances (D2 shape distribution)."""
    d2_pairs: int = 3000
    """Random point pairs drawn for the D2 histogram (fixed seed: deterministic)."""
    color_bins: int = 8
    """Hue bins of the colour histogram (plus 3 grey-level bins for unsaturated colours)."""
    w_height: float = 1.0
    """Weight of the height profile."""
    w_extent: float = 1.5
    """Weight of the extents (height, sorted footprint sides)."""
    w_grid: float = 1.0
    """Weight of the height x radius occupancy grid."""
    w_d2: float = 0.5
    """Weight of the D2 distance histogram."""
    w_pca: float = 0.3
    """Weight of the PCA eigenvalue ratios."""
    w_color: float = 0.75
    """Weight of the colour histogram (hue is fairly robust to shading; tuned on the procedural library)."""
    seed: int = 0
    """Seed of the D2 pair sampler."""


class GeometricEmbedder:
    """Yaw-invariant geometric descriptor of a partial view (no model weights).

    Blocks (each L2-normalised, scaled by the square root of its weight share, so the
    inner product of two embeddings is the weighted mean of the blocks' cosines):

    - height profile: soft histogram of z above the floor;
    - extents: height and the two footprint sides along the footprint's principal axes
      (sorted, so yaw-invariant), each encoded as Gaussian bumps over fixed centres so
      the inner product falls smoothly with the size difference;
    - height x radius occupancy: where the points lie by height and horizontal
      distance from the footprint centre;
    - D2: histogram of distances between random point pairs;
    - PCA: the two eigenvalue ratios of the 3D covariance, Gaussian-encoded;
    - colour: hue histogram weighted by saturation, plus grey levels.
    """

    name = "geometric"

    def __init__(self, config: GeometricEmbedderConfig | None = None):
        self.config = config or GeometricEmbedderConfig()
        c = self.config
        self._extent_centres = np.arange(0.0, c.extent_max_m + 1e-9, c.extent_sigma_m)
        self._ratio_centres = np.linspace(0.0, 1.0, 11)
        self._blocks = [
            ("height", c.height_bins, c.w_height),
            ("extent", 3 * len(self._extent_centres), c.w_extent),
            ("grid", c.grid_height_bins * c.grid_radius_bins, c.w_grid),
            ("d2", c.d2_bins, c.w_d2),
            ("pca", 2 * len(self._ratio_centres), c.w_pca),
            ("color", c.color_bins + 3, c.w_color),
        ]
        total = sum(w for _, _, w in self._blocks)
        if total <= 0:
            raise ValueError("GeometricEmbedder: the block weights must not all be zero")
        self._scales = [np.sqrt(w / total) for _, _, w in self._blocks]
        self.dim = int(sum(n for _, n, _ in self._blocks))

    @classmethod
    def availability(cls, config) -> Availability:
        return Availability(True)

    @classmethod
    def from_config(cls, config, context) -> GeometricEmbedder:
        return cls(config.retrieval.geometric)

    def config_dict(self) -> dict:
        return asdict(self.config)

    # -- public API -------------------------------------------------------------------

    def embed_points(self, points: np.ndarray, colors: np.ndarray | None = None,
                     floor_z: float | None = None) -> np.ndarray:
        """(dim,) float32 unit descriptor of (N, 3) points, z up, metres.

        ``floor_z`` is the floor height in the points' frame; None uses the lowest point
        (robust 0.5th percentile), as the floor is removed from slots. Points are reduced
        to one per ``voxel_m`` voxel first, so the descriptor does not depend on density.
        """
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"embed_points: points must be (N, 3), got {points.shape}")
        if len(points) < 3:
            raise ValueError(f"embed_points: need at least 3 points, got {len(points)}")
        if not np.all(np.isfinite(points)):
            raise ValueError("embed_points: points contain non-finite values")
        if colors is not None:
            colors = np.asarray(colors)
            if colors.shape != points.shape:
                raise ValueError(f"embed_points: colors {colors.shape} do not match points {points.shape}")
        c = self.config
        # One point per occupied voxel (the first): as density-independent as centroids, cheaper.
        _, first = np.unique(pack_keys(voxel_keys(points, c.voxel_m)), return_index=True)
        pts = points[first]
        cols = None if colors is None else colors[first]
        z0 = float(np.percentile(pts[:, 2], 0.5)) if floor_z is None else float(floor_z)
        z = pts[:, 2] - z0
        uv, sides = self._footprint_axes(pts)
        blocks = [
            _soft_hist(z, 0.0, c.max_height_m, c.height_bins),
            self._extent_block(z, sides),
            self._grid_block(uv, z),
            self._d2_block(pts),
            self._pca_block(pts),
            _color_hist(cols, c.color_bins) if cols is not None else np.zeros(c.color_bins + 3),
        ]
        out = np.concatenate([_unit(b) * s for b, s in zip(blocks, self._scales, strict=True)])
        return _unit(out).astype(np.float32)

    def embed_views(self, views: Sequence[AssetView]) -> np.ndarray:
        """(V, dim) descriptors of rendered views; a view with < 3 points gets a zero row."""
        out = np.zeros((len(views), self.dim), np.float32)
        for i, v in enumerate(views):
            if len(v.points) >= 3:
                out[i] = self.embed_points(v.points, v.colors, floor_z=0.0)
        return out

    def embed_slot(self, slot: Slot, floor_z: float | None = None) -> np.ndarray:
        """(dim,) descriptor of a slot's points and colours (world frame)."""
        return self.embed_points(slot.points_world, slot.colors if len(slot.colors) else None, floor_z)

    # -- blocks -----------------------------------------------------------------------

    def _rbf(self, value: float, centres: np.ndarray, sigma: float) -> np.ndarray:
        return np.exp(-0.5 * ((centres - value) / sigma) ** 2)

    def _footprint_axes(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Footprint coordinates along the principal axes and the footprint centre (xy)."""
        xy = pts[:, :2]
        mean = xy.mean(axis=0)
        cov = np.cov((xy - mean).T) if len(xy) > 2 else np.eye(2)
        _, vecs = np.linalg.eigh(cov)
        uv = (xy - mean) @ vecs
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        centre_uv = (lo + hi) / 2
        return uv - centre_uv, hi - lo

    def _extent_block(self, z: np.ndarray, sides: np.ndarray) -> np.ndarray:
        c = self.config
        height = float(np.percentile(z, 99.5))
        long_side, short_side = float(max(sides)), float(min(sides))
        return np.concatenate([self._rbf(v, self._extent_centres, c.extent_sigma_m)
                               for v in (height, long_side, short_side)])

    def _grid_block(self, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
        c = self.config
        r = np.linalg.norm(uv, axis=1)
        hi = np.clip((z / c.max_height_m * c.grid_height_bins).astype(int), 0, c.grid_height_bins - 1)
        ri = np.clip((r / c.max_radius_m * c.grid_radius_bins).astype(int), 0, c.grid_radius_bins - 1)
        grid = np.bincount(hi * c.grid_radius_bins + ri, minlength=c.grid_height_bins * c.grid_radius_bins)
        return grid / max(len(uv), 1)

    def _d2_block(self, pts: np.ndarray) -> np.ndarray:
        c = self.config
        rng = np.random.default_rng(c.seed)
        n = len(pts)
        i = rng.integers(0, n, c.d2_pairs)
        j = rng.integers(0, n, c.d2_pairs)
        d = np.linalg.norm(pts[i] - pts[j], axis=1)
        return _soft_hist(d, 0.0, c.extent_max_m, c.d2_bins)

    def _pca_block(self, pts: np.ndarray) -> np.ndarray:
        ev = np.sort(np.linalg.eigvalsh(np.cov((pts - pts.mean(axis=0)).T)))[::-1]
        ev = np.maximum(ev, 1e-12)
        r1, r2 = ev[1] / ev[0], ev[2] / ev[0]
        return np.concatenate([self._rbf(r, self._ratio_centres, 0.08) for r in (r1, r2)])


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-12 else np.zeros_like(v, dtype=np.float64)


def _soft_hist(values: np.ndarray, lo: float, hi: float, bins: int) -> np.ndarray:
    """Histogram with linear interpolation between neighbouring bin centres (no edge jitter)."""
    x = np.clip((np.asarray(values) - lo) / (hi - lo) * bins - 0.5, 0.0, bins - 1.0)
    i0 = np.floor(x).astype(int)
    f = x - i0
    i1 = np.minimum(i0 + 1, bins - 1)
    h = np.bincount(i0, weights=1.0 - f, minlength=bins) + np.bincount(i1, weights=f, minlength=bins)
    return h / max(len(x), 1)


def _color_hist(colors: np.ndarray, hue_bins: int) -> np.ndarray:
    """Hue histogram weighted by saturation, then 3 grey-level bins weighted by 1 - saturation."""
    rgb = np.asarray(colors, dtype=np.float64) / 255.0
    mx, mn = rgb.max(axis=1), rgb.min(axis=1)
    delta = mx - mn
    sat = np.where(mx > 1e-6, delta / np.maximum(mx, 1e-6), 0.0)
    r, g, b = rgb.T
    safe = np.maximum(delta, 1e-9)
    hue = np.where(mx == r, ((g - b) / safe) % 6, np.where(mx == g, (b - r) / safe + 2, (r - g) / safe + 4)) / 6.0
    hb = np.clip((hue * hue_bins).astype(int), 0, hue_bins - 1)
    hh = np.bincount(hb, weights=sat, minlength=hue_bins)
    gb = np.clip((mx * 3).astype(int), 0, 2)
    gh = np.bincount(gb, weights=1.0 - sat, minlength=3)
    return np.concatenate([hh, gh]) / max(len(rgb), 1)


def available_embedders() -> list[str]:
    """Names of the registered embedders that can load here."""
    from assetmap import backends
    from assetmap.config import MapperConfig

    cfg = MapperConfig()
    return [n for n in backends.names("embedder") if backends.availability("embedder", n, cfg)]


def make_embedder(name: str = "geometric", config: MapperConfig | None = None) -> Embedder:
    """Build a registered embedder by name (or ``auto``), configured from ``config``
    (default: the default ``MapperConfig``); see :mod:`assetmap.backends`."""
    from assetmap import backends
    from assetmap.config import MapperConfig

    return backends.build("embedder", name, config or MapperConfig())
