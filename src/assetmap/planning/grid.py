"""The planner's occupancy grid: observed free floor, walls, objects, dilated by the robot.

Built from a run's floor grid (``floor_grid.npz``: observed floor, free space and
obstacles), the room's structure (wall segments, ``map.json["structure"]``) and the
map's object footprints. A cell is

- **free** when the floor grid observed floor or free space there and nothing blocks it;
- **blocked** when a wall, an object footprint or an observed obstacle covers it;
- **traversable** when it is free and its clearance (distance from the cell centre to
  the nearest blocked cell, or unobserved cell with ``unknown_is_obstacle``) is at least
  the robot radius: the robot's centre may stand there.

The 8-connected graph of traversable cells (diagonal steps only between two
traversable side cells, so no step cuts a corner) is what A*, the distances of the
tour and reachability use.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import ndimage

log = logging.getLogger(__name__)

#: Half a cell diagonal, in cells: how much nearer than a cell's centre its square can be.
HALF_DIAGONAL = 0.5 * math.sqrt(2.0)


@dataclass
class OccupancyConfig:
    """How the planner's grid is made from the floor grid, walls and objects."""

    robot_radius_m: float = 0.3
    """Robot radius: clearance the robot's centre keeps from obstacles, metres."""
    unknown_is_obstacle: bool = True
    """Cells never observed keep the robot at robot_radius_m too (they may hold anything)."""
    min_occupied_frames: int = 2
    """Floor-grid obstacle evidence needs this many frames."""
    occupied_ratio: float = 0.1
    """... and this share of the frames that observed the cell."""
    close_cells: int = 1
    """Unobserved gaps of up to this many cells inside observed free space count as free."""
    object_max_bottom_m: float = 0.8
    """Objects whose box starts lower than floor + this block the robot (robot height), metres."""
    crop_margin_m: float = 1.0
    """Margin kept around the observed cells when the floor grid is cropped, metres."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.robot_radius_m) and self.robot_radius_m >= 0):
            raise ValueError(f"OccupancyConfig: robot_radius_m must be >= 0, got {self.robot_radius_m}")


@dataclass
class OccupancyGrid:
    """Cells of the floor for planning; arrays indexed ``[ix, iy]`` (x first).

    Cell ``[i, j]`` covers world ``[x0 + i c, x0 + (i + 1) c) x [y0 + j c, y0 + (j + 1) c)``
    with ``(x0, y0) = origin_xy`` and ``c = cell_m``.

    Attributes:
        origin_xy: (2,) world xy of the lower-left corner of cell [0, 0], metres.
        cell_m: cell side, metres.
        free: (nx, ny) bool observed free floor not covered by anything.
        blocked: (nx, ny) bool covered by a wall, an object or an observed obstacle.
        clearance_m: (nx, ny) float32 distance from the cell centre to the nearest
            blocked (or, with ``unknown_is_obstacle``, unobserved) cell, metres.
        robot_radius_m: the radius the grid was made for.
        object_id: (nx, ny) int32 id of the object whose footprint covers the cell, -1.
        wall_id: (nx, ny) int32 id of the structure wall covering the cell, -1.
        observed_obstacle: (nx, ny) bool obstacle seen by the floor grid.
        floor_z: world floor height, metres.
    """

    origin_xy: np.ndarray
    cell_m: float
    free: np.ndarray
    blocked: np.ndarray
    clearance_m: np.ndarray
    robot_radius_m: float
    object_id: np.ndarray
    wall_id: np.ndarray
    observed_obstacle: np.ndarray
    floor_z: float = 0.0
    _graph: Any = field(default=None, repr=False)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.free.shape)  # type: ignore[return-value]

    @property
    def traversable(self) -> np.ndarray:
        """(nx, ny) bool: the robot's centre may stand here."""
        return self.free & (self.clearance_m >= self.robot_radius_m - 1e-6)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        nx, ny = self.shape
        x0, y0 = (float(v) for v in self.origin_xy)
        return x0, y0, x0 + nx * self.cell_m, y0 + ny * self.cell_m

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) world xy -> (N, 2) int64 cells and an (N,) bool of those inside the grid
        (non-finite points are outside)."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        finite = np.all(np.isfinite(xy), axis=1)
        safe = np.where(finite[:, None], xy, 0.0)
        ij = np.floor((safe - self.origin_xy) / self.cell_m).astype(np.int64)
        nx, ny = self.shape
        inside = finite & (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        return ij, inside

    def xy_of(self, ij: np.ndarray) -> np.ndarray:
        """(N, 2) cells -> (N, 2) world xy of their centres."""
        ij = np.atleast_2d(np.asarray(ij))
        return self.origin_xy + (ij + 0.5) * self.cell_m

    def graph(self) -> CellGraph:
        """The 8-connected graph of traversable cells (built once)."""
        if self._graph is None:
            self._graph = CellGraph(self.traversable, self.cell_m)
        return self._graph


class CellGraph:
    """Traversable cells as nodes of a sparse graph (scipy csr), edge weights in metres.

    Args:
        traversable: (nx, ny) bool.
        cell_m: cell side, metres.
    """

    def __init__(self, traversable: np.ndarray, cell_m: float) -> None:
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        self.traversable = traversable
        self.shape = traversable.shape
        nx, ny = self.shape
        self.cells = np.flatnonzero(traversable.ravel())  # node -> linear cell
        self.node_of = np.full(nx * ny, -1, dtype=np.int64)
        self.node_of[self.cells] = np.arange(len(self.cells))
        node = self.node_of.reshape(nx, ny)
        rows, cols, w = [], [], []
        t = traversable
        for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
            xa, xb = slice(0, nx - dx), slice(dx, nx)
            ya, yb = (slice(0, ny - dy), slice(dy, ny)) if dy >= 0 else (slice(-dy, ny), slice(0, ny + dy))
            ok = t[xa, ya] & t[xb, yb]
            if dx and dy:  # no corner cutting: both side cells must be traversable too
                ok &= t[xb, ya] & t[xa, yb]
            rows.append(node[xa, ya][ok])
            cols.append(node[xb, yb][ok])
            w.append(np.full(int(ok.sum()), cell_m * math.hypot(dx, dy)))
        r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        n = len(self.cells)
        self.csr = coo_matrix((np.r_[ww, ww], (np.r_[r, c], np.r_[c, r])), shape=(n, n)).tocsr()
        self.n_components, self.component = connected_components(self.csr, directed=False)

    def node(self, ij: np.ndarray) -> np.ndarray:
        """(N, 2) cells -> (N,) node ids (-1 where not traversable)."""
        ij = np.atleast_2d(ij)
        return self.node_of[ij[:, 0] * self.shape[1] + ij[:, 1]]

    def cell(self, nodes: np.ndarray) -> np.ndarray:
        """(N,) node ids -> (N, 2) cells."""
        lin = self.cells[np.asarray(nodes, dtype=np.int64)]
        return np.stack(np.unravel_index(lin, self.shape), axis=1)

    def distances(self, sources: np.ndarray) -> np.ndarray:
        """(K, n_nodes) shortest-path lengths (metres) from K source nodes (Dijkstra)."""
        from scipy.sparse.csgraph import dijkstra

        return dijkstra(self.csr, directed=False, indices=np.asarray(sources, dtype=np.int64))


def _rasterise_segment(shape: tuple[int, int], origin: np.ndarray, cell: float, a: np.ndarray, b: np.ndarray,
                       half_width: float) -> tuple[np.ndarray, np.ndarray]:
    """Cells whose square comes within ``half_width`` of segment ab: (ix, iy) arrays."""
    pad = half_width + cell
    lo = np.floor((np.minimum(a, b) - pad - origin) / cell).astype(int)
    hi = np.floor((np.maximum(a, b) + pad - origin) / cell).astype(int)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, np.array(shape) - 1)
    if np.any(hi < lo):
        return np.zeros(0, int), np.zeros(0, int)
    ii, jj = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
    p = origin + (np.stack([ii, jj], axis=-1) + 0.5) * cell
    ab = b - a
    f = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    d = np.linalg.norm(p - (a + f[..., None] * ab), axis=-1)
    sel = d <= half_width + HALF_DIAGONAL * cell
    return ii[sel], jj[sel]


def _rasterise_box(shape: tuple[int, int], origin: np.ndarray, cell: float, box: Any) -> tuple[np.ndarray, np.ndarray]:
    """Cells whose square may touch an oriented box's footprint: (ix, iy) arrays."""
    corners = np.asarray(box.corners())[:4, :2]
    lo = np.maximum(np.floor((corners.min(0) - cell - origin) / cell).astype(int), 0)
    hi = np.minimum(np.floor((corners.max(0) + cell - origin) / cell).astype(int), np.array(shape) - 1)
    if np.any(hi < lo):
        return np.zeros(0, int), np.zeros(0, int)
    ii, jj = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1), indexing="ij")
    p = origin + (np.stack([ii, jj], axis=-1) + 0.5) * cell
    R = np.asarray(box.R_world_box)[:2, :2]
    local = (p - np.asarray(box.center)[:2]) @ R
    half = np.asarray(box.size)[:2] / 2 + HALF_DIAGONAL * cell
    sel = (np.abs(local[..., 0]) <= half[0]) & (np.abs(local[..., 1]) <= half[1])
    return ii[sel], jj[sel]


def build_occupancy(
    floor_grid: Any,
    objects: list[Any],
    structure: dict[str, Any] | None,
    config: OccupancyConfig | None = None,
) -> OccupancyGrid:
    """The planner's grid from a floor grid, the map's objects and the room's structure.

    Args:
        floor_grid: a :class:`assetmap.fusion.floor_grid.FloorGrid`.
        objects: the map's :class:`assetmap.types.MapObject` list.
        structure: ``map.json["structure"]`` (walls used), or None.
        config: robot radius and thresholds.
    """
    cfg = config or OccupancyConfig()
    c = floor_grid.cell_m
    if floor_grid.shape[0] == 0:
        raise ValueError("build_occupancy: the floor grid is empty (no frame integrated)")
    seen_free = floor_grid.observed_free(cfg.min_occupied_frames, cfg.occupied_ratio)
    occupied = floor_grid.occupied(cfg.min_occupied_frames, cfg.occupied_ratio)
    observed = seen_free | occupied
    if not observed.any():
        raise ValueError("build_occupancy: the floor grid observed no floor")
    # Crop to what was observed (the floor grid reaches max_range beyond every camera).
    ii, jj = np.nonzero(observed)
    m = int(math.ceil((cfg.crop_margin_m + cfg.robot_radius_m) / c))
    nx0, ny0 = floor_grid.shape
    i0, i1 = max(int(ii.min()) - m, 0), min(int(ii.max()) + m + 1, nx0)
    j0, j1 = max(int(jj.min()) - m, 0), min(int(jj.max()) + m + 1, ny0)
    seen_free, occupied = seen_free[i0:i1, j0:j1], occupied[i0:i1, j0:j1]
    origin = np.asarray(floor_grid.origin_xy, dtype=np.float64) + np.array([i0, j0]) * c
    shape = seen_free.shape
    floor_z = float(floor_grid.floor_z if floor_grid.floor_z is not None else (structure or {}).get("floor_z", 0.0))

    object_id = np.full(shape, -1, dtype=np.int32)
    for obj in objects:
        bottom = float(obj.box.center[2] - obj.box.size[2] / 2) - floor_z
        if bottom > cfg.object_max_bottom_m:
            continue
        a, b = _rasterise_box(shape, origin, c, obj.box)
        object_id[a, b] = int(obj.object_id)
    wall_id = np.full(shape, -1, dtype=np.int32)
    for w in (structure or {}).get("walls", []):
        a, b = _rasterise_segment(shape, origin, c, np.asarray(w["start"], float), np.asarray(w["end"], float),
                                  float(w.get("thickness_m", 0.1)) / 2)
        wall_id[a, b] = int(w["id"])
    blocked = occupied | (object_id >= 0) | (wall_id >= 0)
    free = seen_free & ~blocked
    if cfg.close_cells > 0:
        closed = ndimage.binary_closing(free, structure=np.ones((3, 3), bool), iterations=cfg.close_cells)
        free = (free | closed) & ~blocked
    obstacle = blocked | (~free if cfg.unknown_is_obstacle else np.zeros_like(blocked))
    if obstacle.any():
        dist = ndimage.distance_transform_edt(~obstacle) * c
        clearance = np.maximum(dist - HALF_DIAGONAL * c, 0.0).astype(np.float32)
    else:
        clearance = np.full(shape, np.inf, dtype=np.float32)
    grid = OccupancyGrid(origin_xy=origin, cell_m=c, free=free, blocked=blocked, clearance_m=clearance,
                         robot_radius_m=cfg.robot_radius_m, object_id=object_id, wall_id=wall_id,
                         observed_obstacle=occupied, floor_z=floor_z)
    log.info("occupancy grid %dx%d at %.2f m: %.1f m^2 free, %.1f m^2 traversable (robot radius %.2f m)",
             shape[0], shape[1], c, free.sum() * c * c, grid.traversable.sum() * c * c, cfg.robot_radius_m)
    return grid
