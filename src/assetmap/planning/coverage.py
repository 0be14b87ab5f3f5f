"""LLM-free tours: coverage of the free floor, and object goals ("visit every chair").

**Coverage.** Candidate viewpoints (positions on a lattice of the reachable traversable
cells, times ``n_yaws`` headings) each see a set of floor cells, given the robot's
camera (height, pitch, field of view, range: :class:`CameraModel`): a cell is seen
when its centre projects into the image, lies within range and no occluding cell
(wall, object, observed obstacle) lies on the straight line to it. Visibility is
computed on a coarser grid (``coverage_cell_m``) with one precomputed template for
all viewpoints: a sparse matrix of the cells each line of sight crosses, so checking
every line of sight of every candidate is one sparse product. A greedy set cover then
picks the viewpoint that sees the most not-yet-seen floor until the gain is small.

**Object goals.** For each object of the requested categories, the reachable cell at a
comfortable viewing distance, preferably in front of it, with a clear line of sight,
facing it.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass

import numpy as np

from assetmap.planning.grid import OccupancyGrid

log = logging.getLogger(__name__)


@dataclass
class CameraModel:
    """The robot's camera, for what a viewpoint sees of the floor."""

    height_m: float = 0.40
    """Camera height above the floor, metres (a Go2's is 0.30-0.45)."""
    pitch_up_deg: float = 7.5
    """Upward pitch of the optical axis, degrees."""
    hfov_deg: float = 55.0
    """Horizontal field of view, degrees (a D435's colour-aligned depth at fx 615, 640 px: 55)."""
    vfov_deg: float = 42.6
    """Vertical field of view, degrees."""
    range_m: float = 4.0
    """Farthest floor distance that counts as seen, metres (depth noise grows with range squared)."""
    fov_margin: float = 0.9
    """Share of the field of view that counts (image borders are noisy)."""

    @property
    def min_floor_distance_m(self) -> float:
        """Nearest floor distance straight ahead inside the image, metres."""
        below = math.radians(self.vfov_deg / 2 * self.fov_margin - self.pitch_up_deg)
        return math.inf if below <= 0 else self.height_m / math.tan(below)

    def sees(self, forward_m: np.ndarray, left_m: np.ndarray) -> np.ndarray:
        """(N,) bool: floor points at (forward, left) offsets from the camera (heading frame) are in view."""
        p = math.radians(self.pitch_up_deg)
        f, lft, h = np.asarray(forward_m, float), np.asarray(left_m, float), self.height_m
        # Camera axes in (forward, left, up): optical axis (cos p, 0, sin p), right (0, -1, 0), down = fwd x right.
        z = f * math.cos(p) - h * math.sin(p)
        x = -lft
        y = f * math.sin(p) + h * math.cos(p)
        zs = np.where(z > 1e-6, z, 1.0)
        th = math.tan(math.radians(self.hfov_deg / 2)) * self.fov_margin
        tv = math.tan(math.radians(self.vfov_deg / 2)) * self.fov_margin
        return (z > 1e-6) & (np.abs(x / zs) <= th) & (np.abs(y / zs) <= tv) & (np.hypot(f, lft) <= self.range_m)


@dataclass
class CoverageConfig:
    """How coverage viewpoints are chosen."""

    coverage_cell_m: float = 0.10
    """Cell side of the visibility computation, metres."""
    candidate_spacing_m: float = 0.40
    """Spacing of the candidate viewpoint positions, metres."""
    n_yaws: int = 12
    """Headings tried at each candidate position."""
    min_gain_m2: float = 0.25
    """Stop when the best viewpoint adds less newly seen floor than this, square metres."""
    goal_fraction: float = 0.99
    """Stop when this share of the floor any candidate can see is seen."""
    max_waypoints: int = 200
    """At most this many viewpoints."""


@dataclass
class Viewpoint:
    """A chosen viewpoint: world xy (metres), yaw (radians) and the floor it adds (m^2)."""

    x: float
    y: float
    yaw: float
    gain_m2: float
    note: str = ""


@dataclass
class CoveragePlan:
    """Greedy coverage viewpoints and what they see on the coverage grid.

    Attributes:
        viewpoints: in the order chosen (not the visiting order).
        floor_m2: free floor to cover (coverage grid), square metres.
        coverable_m2: the part any candidate sees.
        covered_m2: the part the chosen viewpoints see.
        n_candidates: candidate (position, heading) pairs considered.
    """

    viewpoints: list[Viewpoint]
    floor_m2: float
    coverable_m2: float
    covered_m2: float
    n_candidates: int


def _coarse(grid: OccupancyGrid, factor: int) -> tuple[np.ndarray, np.ndarray]:
    """Coverage-grid target floor (majority free) and occluders (any blocked fine cell)."""
    nx, ny = grid.shape
    px, py = (-nx) % factor, (-ny) % factor
    free = np.pad(grid.free, ((0, px), (0, py)))
    blocked = np.pad(grid.blocked, ((0, px), (0, py)))
    sx, sy = free.shape[0] // factor, free.shape[1] // factor
    f = free.reshape(sx, factor, sy, factor).mean(axis=(1, 3)) >= 0.5
    b = blocked.reshape(sx, factor, sy, factor).any(axis=(1, 3))
    return f & ~b, b


def _los_template(radius_cells: int) -> tuple[np.ndarray, object]:
    """Offsets within a radius and the sparse (M, M) matrix of the offsets each line of sight crosses."""
    from scipy.sparse import csr_matrix

    r = radius_cells
    ii, jj = np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij")
    keep = ii ** 2 + jj ** 2 <= r * r
    off = np.stack([ii[keep], jj[keep]], axis=1)
    index = np.full((2 * r + 1, 2 * r + 1), -1, dtype=np.int64)
    index[off[:, 0] + r, off[:, 1] + r] = np.arange(len(off))
    # Three samples per cell along every line of sight, strictly between its two ends.
    n = 3 * r + 2
    t = np.linspace(0.0, 1.0, n)[1:-1]
    cells = np.floor(off[:, None, :] * t[None, :, None] + 0.5).astype(np.int64)  # (M, n - 2, 2)
    idx = index[cells[..., 0] + r, cells[..., 1] + r]
    m = np.broadcast_to(np.arange(len(off))[:, None], idx.shape)
    centre = index[r, r]
    idx = np.where((idx == m) | (idx == centre), -1, idx)
    idx = np.sort(idx, axis=1)
    first = np.ones_like(idx, dtype=bool)
    first[:, 1:] = idx[:, 1:] != idx[:, :-1]
    keep = first & (idx >= 0)
    rows, cols = m[keep], idx[keep]
    L = csr_matrix((np.ones(len(rows), np.float32), (rows, cols)), shape=(len(off), len(off)))
    return off, L


def _candidates(grid: OccupancyGrid, reachable: np.ndarray, spacing_m: float) -> np.ndarray:
    """(C, 2) fine cells on a lattice of the reachable cells (at least one per lattice block)."""
    s = max(1, int(round(spacing_m / grid.cell_m)))
    nx, ny = grid.shape
    ii, jj = np.nonzero(reachable)
    if len(ii) == 0:
        return np.zeros((0, 2), np.int64)
    # In each s x s block, the reachable cell with the most clearance (centred in free space).
    block = (ii // s) * ((ny + s - 1) // s) + jj // s
    score = grid.clearance_m[ii, jj]
    order = np.lexsort((-score, block))
    first = order[np.r_[True, block[order][1:] != block[order][:-1]]]
    return np.stack([ii[first], jj[first]], axis=1)


def plan_coverage(grid: OccupancyGrid, reachable: np.ndarray, camera: CameraModel | None = None,
                  config: CoverageConfig | None = None) -> CoveragePlan:
    """Greedy viewpoints that see the free floor of ``grid`` from its ``reachable`` cells.

    Args:
        grid: the planner's occupancy grid.
        reachable: (nx, ny) bool cells the robot can reach (traversable, connected to the start).
        camera: the robot's camera.
        config: candidate density and stopping rules.
    """
    from scipy.sparse import csr_matrix

    camera = camera or CameraModel()
    cfg = config or CoverageConfig()
    factor = max(1, int(round(cfg.coverage_cell_m / grid.cell_m)))
    cc = grid.cell_m * factor
    target, occ = _coarse(grid, factor)
    nxc, nyc = target.shape
    area = cc * cc
    floor_m2 = float(target.sum() * area)
    cand = _candidates(grid, reachable, cfg.candidate_spacing_m)
    if len(cand) == 0 or not target.any():
        return CoveragePlan([], floor_m2, 0.0, 0.0, 0)
    r = int(math.ceil(camera.range_m / cc))
    off, L = _los_template(r)
    yaws = np.arange(cfg.n_yaws) * (2 * math.pi / cfg.n_yaws)
    rel = off * cc
    in_view = np.stack([camera.sees(rel[:, 0] * math.cos(y) + rel[:, 1] * math.sin(y),
                                    -rel[:, 0] * math.sin(y) + rel[:, 1] * math.cos(y)) for y in yaws])
    target_id = np.full(nxc * nyc, -1, dtype=np.int64)
    tflat = np.flatnonzero(target.ravel())
    target_id[tflat] = np.arange(len(tflat))
    cand_c = cand // factor
    rows, cols = [], []
    chunk = 64
    for k0 in range(0, len(cand_c), chunk):
        cc_ = cand_c[k0:k0 + chunk]
        A = cc_[:, None, :] + off[None]  # (C, M, 2)
        inside = (A[..., 0] >= 0) & (A[..., 0] < nxc) & (A[..., 1] >= 0) & (A[..., 1] < nyc)
        lin = np.where(inside, A[..., 0] * nyc + A[..., 1], 0)
        blocked = np.where(inside, occ.ravel()[lin], True)  # outside the grid: nothing to see, stop there
        tid = np.where(inside, target_id[lin], -1)
        los = (L @ blocked.T.astype(np.float32)).T < 0.5  # (C, M): no occluder strictly between
        c_idx, m_idx = np.nonzero(los & (tid >= 0))
        t_idx = tid[c_idx, m_idx]
        for y in range(len(yaws)):
            sel = in_view[y][m_idx]
            rows.append((k0 + c_idx[sel]) * len(yaws) + y)
            cols.append(t_idx[sel])
    r_all, c_all = np.concatenate(rows), np.concatenate(cols)
    n_sets = len(cand_c) * len(yaws)
    S = csr_matrix((np.ones(len(r_all), np.float32), (r_all, c_all)), shape=(n_sets, len(tflat)))
    S.sum_duplicates()
    S.data[:] = 1.0
    coverable = np.asarray(S.sum(axis=0)).ravel() > 0
    coverable_m2 = float(coverable.sum() * area)
    uncovered = coverable.astype(np.float32)
    chosen: list[Viewpoint] = []
    covered = 0.0
    while len(chosen) < cfg.max_waypoints:
        gains = S @ uncovered
        k = int(np.argmax(gains))
        gain = float(gains[k]) * area
        if gain < cfg.min_gain_m2 or covered >= cfg.goal_fraction * coverable_m2:
            break
        seen = S.indices[S.indptr[k]:S.indptr[k + 1]]
        uncovered[seen] = 0.0
        covered += gain
        ci, y = divmod(k, len(yaws))
        xy = grid.xy_of(cand[ci])[0]
        chosen.append(Viewpoint(float(xy[0]), float(xy[1]), float(math.remainder(yaws[y], 2 * math.pi)), gain,
                                note=f"coverage: sees {gain:.1f} m^2 of new floor"))
    log.info("coverage: %d viewpoints see %.1f of %.1f m^2 coverable (%.1f m^2 free floor), %d candidates",
             len(chosen), covered, coverable_m2, floor_m2, n_sets)
    return CoveragePlan(chosen, floor_m2, coverable_m2, covered, n_sets)


# --------------------------------------------------------------------------- object goals

_CATEGORY_WORDS = {
    "chair": "chair", "chairs": "chair", "seat": "chair", "seats": "chair", "table": "table", "tables": "table",
    "door": "door", "doors": "door", "doorway": "door", "doorways": "door", "storage": "storage",
    "monitor": "monitor", "monitors": "monitor",
}


def task_targets(task: str, objects: list) -> tuple[list, list[str]]:
    """The objects a task names ("visit every chair", "go to the couches") and the words that matched.

    Category words (chair, table, door, storage, monitor and plurals) select by category;
    other furniture words of the label aliases (couch, desk, cabinet ...) select objects
    whose label contains them.
    """
    from assetmap.evaluation.labels import ALIASES, normalize_label

    text = normalize_label(task)
    words = set(re.findall(r"[a-z]+", text))
    cats = {_CATEGORY_WORDS[w] for w in words if w in _CATEGORY_WORDS}
    labels = set()
    for alias, canon in ALIASES.items():
        if canon in ("other", "clutter") or alias in _CATEGORY_WORDS:
            continue
        if re.search(rf"\b{re.escape(alias)}(e?s)?\b", text):
            labels.add(alias)
    picked = []
    for o in objects:
        lab = normalize_label(o.label)
        if o.category in cats or any(re.search(rf"\b{re.escape(a)}\b", lab) for a in labels):
            picked.append(o)
    return sorted(picked, key=lambda o: o.object_id), sorted(cats | labels)


def object_viewpoint(grid: OccupancyGrid, reachable: np.ndarray, obj, camera: CameraModel | None = None,
                     distance_m: tuple[float, float] = (0.5, 2.5)) -> Viewpoint | None:
    """A reachable viewpoint facing ``obj`` with a clear line of sight, or None.

    The distance is measured from the object's footprint edge; the best candidate is
    near ``0.9 m`` from the edge (the whole object in view for a low camera), in front
    of the object (its box's +x) when possible.
    """
    from assetmap.planning.paths import segment_cells

    camera = camera or CameraModel()
    box = obj.box
    c = np.asarray(box.center, float)[:2]
    R = np.asarray(box.R_world_box)[:2, :2]
    half = np.asarray(box.size, float)[:2] / 2
    ii, jj = np.nonzero(reachable)
    if len(ii) == 0:
        return None
    xy = grid.xy_of(np.stack([ii, jj], axis=1))
    local = (xy - c) @ R
    outside = np.maximum(np.abs(local) - half, 0.0)
    edge_d = np.hypot(outside[:, 0], outside[:, 1])
    sel = (edge_d >= distance_m[0]) & (edge_d <= distance_m[1])
    if not sel.any():
        return None
    xy, local, edge_d = xy[sel], local[sel], edge_d[sel]
    front = local[:, 0] / np.maximum(np.hypot(local[:, 0], local[:, 1]), 1e-9)
    score = np.abs(edge_d - 0.9) - 0.4 * front
    occluder = grid.blocked & (grid.object_id != int(obj.object_id))
    nx, ny = grid.shape
    for k in np.argsort(score, kind="stable")[:64]:
        cells = segment_cells(grid, xy[k], c)
        inside = (cells[:, 0] >= 0) & (cells[:, 0] < nx) & (cells[:, 1] >= 0) & (cells[:, 1] < ny)
        cells = cells[inside]
        # Cells hugging the object (the wall a door sits in, the floor around a chair) do not hide it.
        near = np.abs((grid.xy_of(cells) - c) @ R) <= half + 0.2
        cells = cells[~(near[:, 0] & near[:, 1])]
        if occluder[cells[:, 0], cells[:, 1]].any():
            continue
        yaw = math.atan2(c[1] - xy[k, 1], c[0] - xy[k, 0])
        return Viewpoint(float(xy[k, 0]), float(xy[k, 1]), yaw, 0.0,
                         note=f"object goal: {obj.label} (object {obj.object_id}, {obj.category})")
    return None
