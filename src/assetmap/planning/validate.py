"""Checking and repairing waypoints against the occupancy grid.

A waypoint is valid when its coordinates are finite, it lies inside the grid, on
observed free floor, not inside a wall or an object, at least the robot radius from
every obstacle, and in the part of the grid the robot can reach from its start. One
that fails is moved to the nearest valid cell centre within ``snap_radius_m`` (its
note says how far and why), or rejected with the reason. Exact repeats (same cell,
same heading) are rejected as duplicates.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from assetmap.planning.grid import OccupancyGrid
from assetmap.planning.replies import RawWaypoint


@dataclass
class Waypoint:
    """A checked waypoint: world xy (metres), yaw (radians, None = face the way you arrive).

    ``source``: ``llm``, ``llm_snapped`` (moved to the nearest valid cell), ``coverage``,
    ``object_goal`` or ``given``; ``note``: the reason for it, and any repair.
    """

    x: float
    y: float
    yaw: float | None
    source: str
    note: str = ""


@dataclass
class Rejected:
    """A waypoint that was dropped: where it was asked for (None when not a number) and why."""

    x: float | None
    y: float | None
    reason: str


def reachable_mask(grid: OccupancyGrid, start_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(nx, ny) bool cells reachable from the start, and the start's cell.

    The start is moved to the nearest traversable cell within 1.5 m (the robot may
    have stopped near a wall); a start with no traversable cell near it is an error.
    """
    trav = grid.traversable
    if not trav.any():
        raise ValueError("the occupancy grid has no traversable cell (robot radius too large, or no free floor)")
    ij, inside = grid.cell_of(np.asarray(start_xy, float)[None])
    start = np.clip(ij[0], 0, np.array(grid.shape) - 1)
    if not (inside[0] and trav[start[0], start[1]]):
        dist, idx = ndimage.distance_transform_edt(~trav, return_indices=True)
        near = idx[:, start[0], start[1]]
        extra = float(np.linalg.norm(grid.xy_of(near[None])[0] - np.asarray(start_xy, float)))
        if extra > 1.5:
            raise ValueError(f"start ({start_xy[0]:.2f}, {start_xy[1]:.2f}) is {extra:.2f} m from the nearest "
                             "traversable cell (more than 1.5 m): give --start inside the mapped free space")
        start = near
    g = grid.graph()
    node = int(g.node(start[None])[0])
    comp = g.component == g.component[node]
    cells = g.cell(np.flatnonzero(comp))
    mask = np.zeros(grid.shape, dtype=bool)
    mask[cells[:, 0], cells[:, 1]] = True
    return mask, start


def why_invalid(grid: OccupancyGrid, reachable: np.ndarray, xy: tuple[float | None, float | None],
                labels: dict[int, str] | None = None) -> str | None:
    """Why a point cannot be a waypoint, or None when it can."""
    x, y = xy
    if x is None or y is None:
        return "no x/y number"
    if not (math.isfinite(x) and math.isfinite(y)):
        return f"coordinates are not finite ({x}, {y})"
    ij, inside = grid.cell_of(np.array([[x, y]]))
    if not inside[0]:
        lo = grid.bounds
        return f"outside the map (x {lo[0]:.1f}..{lo[2]:.1f}, y {lo[1]:.1f}..{lo[3]:.1f} m)"
    i, j = int(ij[0, 0]), int(ij[0, 1])
    if grid.wall_id[i, j] >= 0:
        return f"inside wall {int(grid.wall_id[i, j])}"
    if grid.object_id[i, j] >= 0:
        oid = int(grid.object_id[i, j])
        name = (labels or {}).get(oid)
        return f"inside object {oid}" + (f" ({name})" if name else "")
    if grid.observed_obstacle[i, j]:
        return "on an observed obstacle"
    if not grid.free[i, j]:
        return "outside the observed free space"
    if grid.clearance_m[i, j] < grid.robot_radius_m - 1e-6:
        return f"{float(grid.clearance_m[i, j]):.2f} m from an obstacle (robot radius {grid.robot_radius_m:.2f} m)"
    if not reachable[i, j]:
        return "not reachable from the start"
    return None


class Snapper:
    """Nearest valid cell of any cell (one distance transform per grid)."""

    def __init__(self, grid: OccupancyGrid, reachable: np.ndarray) -> None:
        self.grid = grid
        if reachable.any():
            self._dist, self._idx = ndimage.distance_transform_edt(~reachable, return_indices=True)
        else:
            self._dist, self._idx = None, None

    def nearest(self, xy: np.ndarray) -> tuple[np.ndarray, float] | None:
        """The nearest valid cell centre (world xy) and its distance from ``xy``, or None."""
        if self._idx is None:
            return None
        ij, _ = self.grid.cell_of(np.asarray(xy, float)[None])
        ij = np.clip(ij[0], 0, np.array(self.grid.shape) - 1)
        near = self._idx[:, ij[0], ij[1]]
        centre = self.grid.xy_of(near[None])[0]
        return centre, float(np.linalg.norm(centre - np.asarray(xy, float)))


def validate_waypoints(raw: list[RawWaypoint], grid: OccupancyGrid, reachable: np.ndarray,
                       snap_radius_m: float = 1.0, labels: dict[int, str] | None = None,
                       source: str = "llm") -> tuple[list[Waypoint], list[Rejected]]:
    """Check, repair or reject each raw waypoint (in the given order).

    Args:
        raw: the waypoints as read from the reply.
        grid: the occupancy grid.
        reachable: (nx, ny) bool cells reachable from the start (:func:`reachable_mask`).
        snap_radius_m: farthest a failing waypoint is moved, metres.
        labels: object id -> label, for the reasons.
        source: the ``source`` of waypoints kept as they are.
    """
    snapper = Snapper(grid, reachable)
    kept: list[Waypoint] = []
    rejected: list[Rejected] = []
    seen: dict[tuple[int, int], list[tuple[int, float | None]]] = {}
    for w in raw:
        if w.problem:
            rejected.append(Rejected(w.x, w.y, f"waypoint {w.index}: {w.problem}"))
            continue
        reason = why_invalid(grid, reachable, (w.x, w.y), labels)
        yaw = float(math.remainder(w.yaw, 2 * math.pi)) if w.yaw is not None and math.isfinite(w.yaw) else None
        note = w.note
        if reason is None:
            wp = Waypoint(float(w.x), float(w.y), yaw, source, note)
        elif w.x is None or w.y is None or not (math.isfinite(w.x) and math.isfinite(w.y)):
            rejected.append(Rejected(w.x, w.y, f"waypoint {w.index}: {reason}"))
            continue
        else:
            near = snapper.nearest(np.array([w.x, w.y]))
            if near is None or near[1] > snap_radius_m:
                extra = "" if near is None else f"; nearest valid cell {near[1]:.2f} m away (> {snap_radius_m:.2f} m)"
                rejected.append(Rejected(w.x, w.y, f"waypoint {w.index}: {reason}{extra}"))
                continue
            xy, d = near
            if yaw is None and d > 1e-6:
                yaw = math.atan2(w.y - xy[1], w.x - xy[0])  # face what was asked for
            tag = f"snapped {d:.2f} m: {reason}"
            wp = Waypoint(float(xy[0]), float(xy[1]), yaw, f"{source}_snapped", f"{note} [{tag}]" if note else f"[{tag}]")
        ij, _ = grid.cell_of(np.array([[wp.x, wp.y]]))
        key = (int(ij[0, 0]), int(ij[0, 1]))
        dup = next((k for k, other_yaw in seen.get(key, [])
                    if (other_yaw is None and wp.yaw is None) or (other_yaw is not None and wp.yaw is not None
                                                                   and abs(math.remainder(other_yaw - wp.yaw, 2 * math.pi)) < math.radians(10))), None)
        if dup is not None:
            rejected.append(Rejected(w.x, w.y, f"waypoint {w.index}: duplicate of kept waypoint {dup}"))
            continue
        seen.setdefault(key, []).append((len(kept), wp.yaw))
        kept.append(wp)
    return kept, rejected
