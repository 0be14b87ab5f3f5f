"""Convex hulls and bounding-box centres of library assets, computed once per asset."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull


@dataclass(frozen=True)
class _Hull:
    vertices: np.ndarray  # (V, 3) hull vertices, asset frame
    equations: np.ndarray  # (F, 4)
    volume: float
    box_centre: np.ndarray  # (3,) centre of the mesh's bounding box


class HullCache:
    """Per-asset convex hull (plane equations, volume) and bounding-box centre.

    ``library`` needs ``mesh(asset_id) -> trimesh.Trimesh`` (asset frame).
    """

    def __init__(self, library):
        self.library = library
        self._hulls: dict[str, _Hull] = {}

    def _get(self, asset_id: str) -> _Hull:
        if asset_id not in self._hulls:
            v = np.asarray(self.library.mesh(asset_id).vertices, dtype=np.float64)
            hull = ConvexHull(v)
            self._hulls[asset_id] = _Hull(v[hull.vertices], hull.equations, float(hull.volume),
                                          (v.min(0) + v.max(0)) / 2)
        return self._hulls[asset_id]

    def hull(self, asset_id: str, scale: np.ndarray) -> tuple[np.ndarray, float]:
        """(F, 4) hull plane equations (``n . p + d <= 0`` inside) and volume, scaled."""
        h = self._get(asset_id)
        scale = np.asarray(scale, float)
        if np.allclose(scale, 1.0):
            return h.equations, h.volume
        scaled = ConvexHull(h.vertices * scale)
        return scaled.equations, float(scaled.volume)

    def forget(self, asset_id: str) -> None:
        """Drop the asset's hull (its id now names no mesh, or another one)."""
        self._hulls.pop(asset_id, None)

    def box_offset(self, asset_id: str) -> np.ndarray:
        """Centre of the asset's axis-aligned bounding box in its own frame."""
        return self._get(asset_id).box_centre
