"""How well a placed asset explains the observed points: the paper's density and
distribution scores, in both the paper's and its code's variants.

The scene points inside the asset's convex hull (world frame) are binned into voxels.
With ``C`` the voxels holding points and ``mu, sigma`` the mean and standard deviation
of their point counts:

- distribution: ``1 - sigma / mu`` (paper) or ``1 - min(sigma / mu, 1)`` (code);
  uniform filling scores high, a couch spanning a chair and a table scores low;
- density: ``|C| / total voxels in the hull`` (paper) or
  ``min(points / hull volume / 1000, 1)`` (code); well-registered objects score high,
  one registered into free space scores low.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from assetmap.geometry.se3 import invert, transform_points
from assetmap.geometry.voxels import pack_keys, voxel_keys


@dataclass
class ScoreConfig:
    """Density and distribution scoring."""

    voxel_m: float = 0.05
    """Voxel size for both scores (paper: 0.01 m; its code: 0.10 m)."""
    variant: Literal["paper", "code"] = "code"
    """Which definition of the two scores to use (see the module docstring)."""
    density_weight: float = 0.6
    """Weight of density in the combined score (code: 0.6)."""
    distribution_weight: float = 0.4
    """Weight of distribution in the combined score (code: 0.4)."""
    weight_by_points: bool = True
    """Multiply the weighted score by the number of points explained (code: yes)."""


@dataclass(frozen=True)
class ExplanationScores:
    """Scores of one placed asset against the scene points."""

    n_points: int
    density: float
    distribution: float
    combined: float

    def to_dict(self) -> dict:
        return {"n_points": self.n_points, "density": self.density, "distribution": self.distribution,
                "combined": self.combined}


def points_in_hull(points_world: np.ndarray, hull_equations: np.ndarray, T_world_object: np.ndarray,
                   margin_m: float = 0.0) -> np.ndarray:
    """(N,) bool: points inside a convex hull given as (F, 4) plane equations in the
    object frame (``n . p + d <= 0`` inside, scipy/qhull convention)."""
    local = transform_points(invert(T_world_object), points_world.astype(np.float64))
    return np.all(local @ hull_equations[:, :3].T + hull_equations[:, 3] <= margin_m, axis=1)


def explanation_scores(
    points_world: np.ndarray,
    hull_equations: np.ndarray,
    hull_volume_m3: float,
    T_world_object: np.ndarray,
    config: ScoreConfig,
) -> ExplanationScores:
    """Score a placed asset (hull in its own frame, pose ``T_world_object``) against
    (N, 3) world scene points (voxel-downsampled, as slots keep them)."""
    if len(points_world) == 0 or hull_volume_m3 <= 0:
        return ExplanationScores(0, 0.0, 0.0, 0.0)
    inside = points_in_hull(points_world, hull_equations, T_world_object, margin_m=0.01)
    n_inside = int(np.count_nonzero(inside))
    if n_inside == 0:
        return ExplanationScores(0, 0.0, 0.0, 0.0)
    keys = pack_keys(voxel_keys(points_world[inside], config.voxel_m))
    _, inverse = np.unique(keys, return_inverse=True)
    # Counts of (already voxel-downsampled) surface points per scoring voxel; the
    # observation counts are deliberately not used: how often a surface was seen says
    # where the robot went, not how well the asset fits.
    per_voxel = np.bincount(inverse).astype(np.float64)
    mu, sigma = float(per_voxel.mean()), float(per_voxel.std())
    cv = sigma / mu if mu > 0 else 1.0
    total_voxels = max(1.0, hull_volume_m3 / config.voxel_m**3)
    if config.variant == "paper":
        distribution = 1.0 - cv
        density = min(1.0, len(per_voxel) / total_voxels)
    else:
        distribution = 1.0 - min(cv, 1.0)
        density = min(n_inside / hull_volume_m3 / 1000.0, 1.0)
    combined = config.density_weight * density + config.distribution_weight * distribution
    if config.weight_by_points:
        combined *= n_inside
    return ExplanationScores(n_inside, float(density), float(distribution), float(combined))
