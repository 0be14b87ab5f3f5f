"""Ordering waypoints: the shortest open tour from the robot's start on path distances.

``order_tour`` takes an (n + 1, n + 1) matrix of path lengths whose row/column 0 is
the start and returns the visiting order of the n waypoints (the robot does not come
back). Up to ``exact_max`` waypoints it is exact (Held-Karp dynamic programming over
subsets); beyond, nearest-neighbour and greedy-insertion starts improved by 2-opt and
or-opt moves until no move shortens the tour (deterministic).
"""

from __future__ import annotations

import numpy as np

__all__ = ["order_tour", "tour_length"]


def tour_length(D: np.ndarray, order: list[int] | np.ndarray) -> float:
    """Length of the open tour start (index 0) -> order[0] -> ... on matrix ``D``."""
    seq = np.r_[0, np.asarray(order, dtype=np.int64) + 1]
    return float(D[seq[:-1], seq[1:]].sum())


def _check(D: np.ndarray) -> np.ndarray:
    D = np.asarray(D, dtype=np.float64)
    if D.ndim != 2 or D.shape[0] != D.shape[1] or D.shape[0] < 1:
        raise ValueError(f"order_tour: expected a square (n + 1, n + 1) distance matrix, got {D.shape}")
    if not np.all(np.isfinite(D)):
        raise ValueError("order_tour: the distance matrix has non-finite entries (unreachable waypoints)")
    return D


def _held_karp(D: np.ndarray) -> list[int]:
    """Exact shortest open path from node 0 through nodes 1..n (returned 0-based over waypoints)."""
    n = D.shape[0] - 1
    W = D[1:, 1:]
    full = 1 << n
    dp = np.full((full, n), np.inf)
    parent = np.full((full, n), -1, dtype=np.int64)
    for j in range(n):
        dp[1 << j, j] = D[0, j + 1]
    bits = np.array([1 << j for j in range(n)], dtype=np.int64)
    for mask in range(1, full):
        row = dp[mask]
        if not np.isfinite(row).any():
            continue
        # Extend every end j in mask to every k not in mask.
        outside = (mask & bits) == 0
        if not outside.any():
            continue
        cand = row[:, None] + W  # (j, k)
        ks = np.flatnonzero(outside)
        best_j = np.argmin(cand[:, ks], axis=0)
        best = cand[best_j, ks]
        for k, j, v in zip(ks.tolist(), best_j.tolist(), best.tolist(), strict=True):
            m2 = mask | (1 << k)
            if v < dp[m2, k]:
                dp[m2, k] = v
                parent[m2, k] = j
    mask = full - 1
    j = int(np.argmin(dp[mask]))
    order = []
    while j >= 0:
        order.append(j)
        j, mask = int(parent[mask, j]), mask & ~(1 << j)
    return order[::-1]


def _nearest_neighbour(D: np.ndarray) -> list[int]:
    n = D.shape[0] - 1
    left = set(range(1, n + 1))
    cur, out = 0, []
    while left:
        nxt = min(left, key=lambda k: (D[cur, k], k))
        out.append(nxt)
        left.discard(nxt)
        cur = nxt
    return out


def _greedy_insertion(D: np.ndarray) -> list[int]:
    """Insert waypoints, farthest from the start first, where they lengthen the path least."""
    n = D.shape[0] - 1
    order = sorted(range(1, n + 1), key=lambda k: (-D[0, k], k))
    tour = [0]
    for k in order:
        best, best_pos = np.inf, len(tour)
        for pos in range(1, len(tour) + 1):
            a = tour[pos - 1]
            b = tour[pos] if pos < len(tour) else None
            delta = D[a, k] + (D[k, b] - D[a, b] if b is not None else 0.0)
            if delta < best - 1e-12:
                best, best_pos = delta, pos
        tour.insert(best_pos, k)
    return tour[1:]


def _length(D: np.ndarray, seq: np.ndarray) -> float:
    return float(D[seq[:-1], seq[1:]].sum())


def _improve(D: np.ndarray, tour: list[int]) -> np.ndarray:
    """2-opt and or-opt moves on an open tour with node 0 fixed first, until none helps."""
    seq = np.asarray([0, *tour], dtype=np.int64)
    n = len(seq)
    improved = True
    while improved:
        improved = False
        # 2-opt: reverse seq[i..j] (1 <= i < j <= n - 1); with j the last node there is no edge after.
        i_idx, j_idx = np.triu_indices(n, k=1)
        keep = i_idx >= 1
        i_idx, j_idx = i_idx[keep], j_idx[keep]
        if len(i_idx):
            a, b = seq[i_idx - 1], seq[i_idx]
            c = seq[j_idx]
            last = j_idx == n - 1
            d = seq[np.minimum(j_idx + 1, n - 1)]
            delta = D[a, c] - D[a, b] + np.where(last, 0.0, D[b, d] - D[c, d])
            k = int(np.argmin(delta))
            if delta[k] < -1e-9:
                i, j = int(i_idx[k]), int(j_idx[k])
                seq[i:j + 1] = seq[i:j + 1][::-1].copy()
                improved = True
                continue
        # or-opt: move a run of 1 to 3 nodes elsewhere, either way round (best move).
        best = (-1e-9, None)
        for run in (1, 2, 3):
            for i in range(1, n - run + 1):
                seg = seq[i:i + run]
                prev, first, last = seq[i - 1], seg[0], seg[-1]
                has_next = i + run < n
                nxt = seq[i + run] if has_next else -1
                removal = -D[prev, first] + ((D[prev, nxt] - D[last, nxt]) if has_next else 0.0)
                rest = np.r_[seq[:i], seq[i + run:]]
                u = rest
                v = np.r_[rest[1:], -1]
                open_end = v < 0
                vv = np.where(open_end, 0, v)
                for flip in (False, True):
                    f, l_ = (last, first) if flip else (first, last)
                    ins = D[u, f] + np.where(open_end, 0.0, D[l_, vv] - D[u, vv])
                    ins[i - 1] = np.inf  # the place it came from
                    k = int(np.argmin(ins))
                    delta = removal + ins[k]
                    if delta < best[0]:
                        best = (delta, (i, run, k, flip))
        if best[1] is not None:
            i, run, k, flip = best[1]
            seg = seq[i:i + run][::-1] if flip else seq[i:i + run]
            rest = np.r_[seq[:i], seq[i + run:]]
            seq = np.r_[rest[:k + 1], seg, rest[k + 1:]]
            improved = True
    return seq[1:] - 1


def order_tour(D: np.ndarray, exact_max: int = 10) -> list[int]:
    """The visiting order (0-based over the waypoints) of the shortest open tour from the start.

    Args:
        D: (n + 1, n + 1) path lengths, metres; index 0 is the start, 1..n the waypoints.
        exact_max: up to this many waypoints the order is optimal (Held-Karp); beyond,
            2-opt / or-opt from two constructive starts.
    """
    D = _check(D)
    n = D.shape[0] - 1
    if n == 0:
        return []
    if n == 1:
        return [0]
    if n <= exact_max:
        return _held_karp(D)
    best, best_len = None, np.inf
    for start in (_nearest_neighbour(D), _greedy_insertion(D)):
        order = _improve(D, start)
        L = tour_length(D, order)
        if L < best_len - 1e-9:
            best, best_len = order, L
    return [int(k) for k in best]
