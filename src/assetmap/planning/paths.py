"""Paths on the occupancy grid: A*, the cells a segment crosses, smoothing, checks.

- ``astar``: 8-connected A* with the octile heuristic on the traversable cells, the
  same moves and costs as :class:`assetmap.planning.grid.CellGraph` (no corner
  cutting), so its lengths equal the graph's Dijkstra distances.
- ``segment_cells``: every cell a straight segment passes through (a supercover: at an
  exact corner crossing both side cells count).
- ``smooth_path``: string pulling: from each kept point, the farthest later point
  reachable in a straight line through traversable cells only.
- ``invalid_segments``: which segments of a polyline leave the traversable cells.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from assetmap.planning.grid import OccupancyGrid

_SQRT2 = math.sqrt(2.0)
_MOVES = ((1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
          (1, 1, _SQRT2), (1, -1, _SQRT2), (-1, 1, _SQRT2), (-1, -1, _SQRT2))


def astar(traversable: np.ndarray, start: tuple[int, int], goal: tuple[int, int], cell_m: float = 1.0) -> list[tuple[int, int]] | None:
    """Shortest 8-connected path between two traversable cells, or None.

    Args:
        traversable: (nx, ny) bool.
        start, goal: cells (ix, iy).
        cell_m: cell side (the path length is returned by :func:`polyline_length`).

    Returns:
        The cells from ``start`` to ``goal`` inclusive; None when either is not
        traversable or they are not connected.
    """
    nx, ny = traversable.shape
    sx, sy = int(start[0]), int(start[1])
    gx, gy = int(goal[0]), int(goal[1])
    for x, y in ((sx, sy), (gx, gy)):
        if not (0 <= x < nx and 0 <= y < ny) or not traversable[x, y]:
            return None
    if (sx, sy) == (gx, gy):
        return [(sx, sy)]
    free = traversable.ravel().tobytes()  # fast scalar reads
    s, g = sx * ny + sy, gx * ny + gy
    g_cost = {s: 0.0}
    parent = {s: -1}
    closed = set()

    def h(x: int, y: int) -> float:
        dx, dy = abs(x - gx), abs(y - gy)
        return (dx + dy) + (_SQRT2 - 2.0) * min(dx, dy)

    heap = [(h(sx, sy), 0.0, s)]
    while heap:
        _, gc, cur = heapq.heappop(heap)
        if cur in closed:
            continue
        if cur == g:
            break
        closed.add(cur)
        x, y = divmod(cur, ny)
        for dx, dy, w in _MOVES:
            x2, y2 = x + dx, y + dy
            if x2 < 0 or x2 >= nx or y2 < 0 or y2 >= ny:
                continue
            nb = x2 * ny + y2
            if not free[nb] or nb in closed:
                continue
            if dx and dy and not (free[x2 * ny + y] and free[x * ny + y2]):
                continue  # no corner cutting
            ng = gc + w
            if ng < g_cost.get(nb, math.inf) - 1e-12:
                g_cost[nb] = ng
                parent[nb] = cur
                heapq.heappush(heap, (ng + h(x2, y2), ng, nb))
    if g not in parent:
        return None
    out = []
    node = g
    while node != -1:
        out.append(divmod(node, ny))
        node = parent[node]
    return out[::-1]


def polyline_length(points: np.ndarray) -> float:
    """Length of an (N, 2) polyline, metres."""
    p = np.asarray(points, dtype=np.float64)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def segment_cells(grid: OccupancyGrid, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(K, 2) cells the segment from world ``a`` to ``b`` passes through or touches
    (a supercover; a cell may repeat). Cells outside the grid are returned too
    (callers treat them as not traversable)."""
    c = grid.cell_m
    pa = (np.asarray(a, dtype=np.float64) - grid.origin_xy) / c
    pb = (np.asarray(b, dtype=np.float64) - grid.origin_xy) / c
    d = pb - pa
    ts = [np.array([0.0, 1.0])]
    for k in range(2):
        if abs(d[k]) > 1e-12:
            lo, hi = sorted((pa[k], pb[k]))
            lines = np.arange(math.ceil(lo), math.floor(hi) + 1, dtype=np.float64)
            ts.append((lines - pa[k]) / d[k])
    t = np.unique(np.clip(np.concatenate(ts), 0.0, 1.0))
    mids = pa + ((t[:-1] + t[1:]) / 2)[:, None] * d if len(t) > 1 else pa[None]
    cells = [np.floor(mids).astype(np.int64), np.floor(np.stack([pa, pb])).astype(np.int64)]
    # A segment running along a cell edge touches the cells on both sides of it.
    for k in range(2):
        edge = np.abs(mids[:, k] - np.round(mids[:, k])) < 1e-9
        if edge.any():
            line = np.round(mids[edge, k]).astype(np.int64)
            for side in (line - 1, line):
                q = np.floor(mids[edge]).astype(np.int64)
                q[:, k] = side
                cells.append(q)
    # A crossing through a cell corner touches all four cells around it (an end point on a
    # corner counts only in the cell that holds it, as the waypoint checks count it).
    p = pa + t[:, None] * d
    corner = np.all(np.abs(p - np.round(p)) < 1e-9, axis=1) & (t > 0) & (t < 1)
    if corner.any():
        q = np.round(p[corner]).astype(np.int64)
        cells.extend([q - 1, q, np.c_[q[:, 0] - 1, q[:, 1]], np.c_[q[:, 0], q[:, 1] - 1]])
    return np.vstack(cells)


def segment_clear(grid: OccupancyGrid, a: np.ndarray, b: np.ndarray, traversable: np.ndarray | None = None) -> bool:
    """Whether every cell the segment ab passes through is traversable."""
    trav = grid.traversable if traversable is None else traversable
    ij = segment_cells(grid, a, b)
    nx, ny = trav.shape
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
    return bool(inside.all() and trav[ij[:, 0], ij[:, 1]].all())


def invalid_segments(grid: OccupancyGrid, points: np.ndarray) -> list[int]:
    """Indices k of the segments points[k] -> points[k + 1] that leave the traversable cells."""
    trav = grid.traversable
    p = np.asarray(points, dtype=np.float64)
    return [k for k in range(len(p) - 1) if not segment_clear(grid, p[k], p[k + 1], trav)]


def smooth_path(grid: OccupancyGrid, points: np.ndarray) -> np.ndarray:
    """String-pull an (N, 2) polyline: keep a point only where a straight shortcut fails.

    Every output segment passes through traversable cells only (the input's must too);
    the first and last points are kept.
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) <= 2:
        return p.copy()
    trav = grid.traversable
    out = [p[0]]
    i = 0
    n = len(p)
    while i < n - 1:
        j = i + 1
        # Grow the shortcut in doubling steps, then back off to the last clear one.
        step = 1
        best = j
        while True:
            cand = min(best + step, n - 1)
            if cand == best or not segment_clear(grid, p[i], p[cand], trav):
                break
            best = cand
            step *= 2
        while best + 1 < n and segment_clear(grid, p[i], p[best + 1], trav):
            best += 1
        out.append(p[best])
        i = best
    return np.asarray(out)


def cells_path_xy(grid: OccupancyGrid, cells: list[tuple[int, int]]) -> np.ndarray:
    """(N, 2) world centres of a cell path."""
    return grid.xy_of(np.asarray(cells, dtype=np.int64))
