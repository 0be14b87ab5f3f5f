"""Voxel grids over point clouds: downsampling and occupancy keys."""

from __future__ import annotations

import numpy as np


def voxel_keys(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """(N, 3) int64 integer voxel coordinates of (N, 3) points."""
    if voxel_m <= 0:
        raise ValueError(f"voxel size must be positive, got {voxel_m}")
    return np.floor(np.asarray(points, dtype=np.float64) / voxel_m).astype(np.int64)


def pack_keys(keys: np.ndarray) -> np.ndarray:
    """Pack (N, 3) voxel coordinates (each within +-2^20) into (N,) int64 hashes."""
    k = keys.astype(np.int64) + (1 << 20)
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


def unpack_keys(packed: np.ndarray) -> np.ndarray:
    """(N,) packed keys -> (N, 3) int64 voxel coordinates (the inverse of ``pack_keys``)."""
    packed = np.asarray(packed, np.int64)
    mask = (1 << 21) - 1
    return np.stack([(packed >> 42) & mask, (packed >> 21) & mask, packed & mask], 1) - (1 << 20)


def voxel_downsample(
    points: np.ndarray, voxel_m: float, colors: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Replace the points in each occupied voxel by their centroid.

    Args:
        points: (N, 3) points, metres.
        voxel_m: voxel edge length, metres.
        colors: optional (N, C) per-point attributes averaged the same way.

    Returns:
        (M, 3) float32 centroids in order of first occurrence, and (M, C) attributes
        of the input dtype (or None).
    """
    points = np.asarray(points)
    if len(points) == 0:
        empty_c = None if colors is None else np.zeros((0, colors.shape[1]), dtype=colors.dtype)
        return np.zeros((0, 3), np.float32), empty_c
    packed = pack_keys(voxel_keys(points, voxel_m))
    _, first, inverse, counts = np.unique(packed, return_index=True, return_inverse=True, return_counts=True)
    order = np.argsort(first)  # keep the order in which voxels were first seen
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    inverse = rank[inverse.reshape(-1)]
    counts = counts[order]
    n = len(order)
    out = np.stack([np.bincount(inverse, weights=points[:, i], minlength=n) for i in range(3)], 1)
    out = (out / counts[:, None]).astype(np.float32)
    out_c = None
    if colors is not None:
        mean_c = np.stack(
            [np.bincount(inverse, weights=colors[:, i], minlength=n) for i in range(colors.shape[1])], 1
        ) / counts[:, None]
        out_c = mean_c.round().astype(colors.dtype) if np.issubdtype(colors.dtype, np.integer) else mean_c.astype(colors.dtype)
    return out, out_c
