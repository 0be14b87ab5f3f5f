"""A collider for an asset made from observation: boxes covering its carved solid.

Settling needs convex parts; CoACD takes minutes on a reconstructed surface (one
non-convex piece) where it takes milliseconds on modelled furniture (convex boards). The
carved voxel solid gives them directly: on a coarse grid, boxes grown greedily from the
deepest remaining cell while their faces stay inside the solid, until the solid is
covered (what is left over, at most a few per cent, becomes one hull).
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy import ndimage


def box_parts(solid: np.ndarray, origin: np.ndarray, voxel: float, max_parts: int = 16, cell_m: float = 0.04,
              min_fill: float = 0.9, leftover: float = 0.03) -> list[trimesh.Trimesh]:
    """Convex parts (boxes, in the grid's frame) covering the (X, Y, Z) bool ``solid``
    whose voxel 0 is centred at ``origin`` (voxel size ``voxel``, metres).

    Boxes live on cells of about ``cell_m``; a box grows while the cells of its next
    face are solid (``min_fill`` of them); at most ``max_parts`` parts, the cells left
    (when more than ``leftover`` of the solid) joined in one last hull.
    """
    if not solid.any():
        return []
    f = max(1, int(round(cell_m / voxel)))
    pad = [(0, (-n) % f) for n in solid.shape]
    blocks = np.pad(solid, pad).reshape(solid.shape[0] // f + (pad[0][1] > 0), f,
                                        solid.shape[1] // f + (pad[1][1] > 0), f,
                                        solid.shape[2] // f + (pad[2][1] > 0), f)
    coarse = blocks.mean(axis=(1, 3, 5)) >= 0.5
    if not coarse.any():
        coarse = blocks.any(axis=(1, 3, 5))
    remaining = coarse.copy()
    total = int(coarse.sum())
    boxes: list[tuple[np.ndarray, np.ndarray]] = []
    while remaining.sum() > leftover * total and len(boxes) < max_parts - 1:
        depth = ndimage.distance_transform_cdt(np.pad(remaining, 1), metric="chessboard")[1:-1, 1:-1, 1:-1]
        seed = np.array(np.unravel_index(int(np.argmax(depth)), depth.shape))
        lo, hi = seed.copy(), seed + 1
        grown = True
        while grown:
            grown = False
            for axis in range(3):
                for side in (0, 1):
                    nlo, nhi = lo.copy(), hi.copy()
                    if side == 0:
                        nlo[axis] -= 1
                    else:
                        nhi[axis] += 1
                    if nlo[axis] < 0 or nhi[axis] > coarse.shape[axis]:
                        continue
                    slab_lo, slab_hi = nlo.copy(), nhi.copy()
                    if side == 0:
                        slab_hi[axis] = nlo[axis] + 1
                    else:
                        slab_lo[axis] = nhi[axis] - 1
                    slab = coarse[slab_lo[0]:slab_hi[0], slab_lo[1]:slab_hi[1], slab_lo[2]:slab_hi[2]]
                    if slab.mean() >= min_fill:
                        lo, hi, grown = nlo, nhi, True
        remaining[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = False
        boxes.append((lo, hi))
    cell = voxel * f
    corner0 = np.asarray(origin, np.float64) - voxel / 2
    parts = []
    for lo, hi in boxes:
        a, b = corner0 + lo * cell, corner0 + hi * cell
        parts.append(trimesh.creation.box(extents=b - a, transform=_translation((a + b) / 2)))
    if remaining.sum() > leftover * total:
        ijk = np.argwhere(remaining)
        corners = np.concatenate([corner0 + (ijk + np.array(d)) * cell for d in np.ndindex(2, 2, 2)])
        try:
            parts.append(trimesh.convex.convex_hull(corners))
        except Exception:  # qhull on a flat leftover: the boxes cover the object
            pass
    # Boxes end on cell edges: keep them inside the grid's box.
    hi_all = corner0 + np.array(solid.shape) * voxel
    return [_clip(p, corner0, hi_all) for p in parts]


def _translation(t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


def _clip(part: trimesh.Trimesh, lo: np.ndarray, hi: np.ndarray) -> trimesh.Trimesh:
    v = np.clip(np.asarray(part.vertices), lo, hi)
    return trimesh.convex.convex_hull(v)
