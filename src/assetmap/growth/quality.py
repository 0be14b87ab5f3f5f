"""How close a made asset is to the truth: the Chamfer distance between two meshes
(benchmarks and tests; the 3D IoU of boxes is :func:`assetmap.geometry.boxes.iou3d`).

The Chamfer distance here is the symmetric mean: the mean distance from points sampled
uniformly on mesh A to the nearest of those on mesh B, and from B to A, averaged
(metres).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree


def chamfer(a: trimesh.Trimesh, b: trimesh.Trimesh, samples: int = 20000,
            rng: np.random.Generator | None = None) -> tuple[float, float, float]:
    """(symmetric Chamfer, mean A -> B, mean B -> A), metres, from ``samples`` surface
    points on each mesh (both in the same frame)."""
    rng = rng if rng is not None else np.random.default_rng(0)
    if len(a.faces) == 0 or len(b.faces) == 0:
        raise ValueError("chamfer: both meshes need faces")
    pa = trimesh.sample.sample_surface(a, samples, seed=int(rng.integers(2**31)))[0]
    pb = trimesh.sample.sample_surface(b, samples, seed=int(rng.integers(2**31)))[0]
    ab = float(cKDTree(pb).query(pa)[0].mean())
    ba = float(cKDTree(pa).query(pb)[0].mean())
    return (ab + ba) / 2, ab, ba
