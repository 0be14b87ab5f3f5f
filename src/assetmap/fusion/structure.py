"""The building in the fused map: the floor height and the wall planes, fitted on the
TSDF's surface voxels, as planes that span metres.

Walls are vertical planes found by two-point RANSAC among vertical surface voxels not
yet explained by a known wall, then refined on all their inliers every update. A plane
is a wall where its inliers form segments at least ``wall_min_width_m`` wide, reaching
``wall_min_top_m`` above the floor, with almost nothing observed behind them (a
bookcase's front is a wide vertical plane too, but the wall behind it shows above it).
Each wall keeps its segments along the plane: the gaps between them are openings.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from assetmap.fusion.volume import SurfaceVoxels
from assetmap.geometry.voxels import voxel_downsample

log = logging.getLogger(__name__)


@dataclass
class FusedStructureConfig:
    """How floor and walls are found in the fused map."""

    floor_margin_m: float = 0.03
    """Surface less than this above the floor is floor."""
    max_object_height_m: float = 2.3
    """Surface higher than this above the floor is structure (ceiling, lamps, beams)."""
    wall_band_m: float = 0.04
    """Surface within this distance of a wall plane, inside one of its segments, is wall."""
    wall_min_width_m: float = 1.2
    """A wall segment is at least this wide along the plane."""
    wall_min_top_m: float = 1.5
    """... its inliers reach at least this high above the floor ..."""
    wall_max_behind: float = 0.15
    """... and at most this fraction of the surface in front of it lies behind it (seen
    from the cameras), within the segment."""
    wall_gap_m: float = 0.5
    """Inlier gaps wider than this split a wall into segments (doorways, windows)."""
    ransac_voxel_m: float = 0.05
    """Voxel size of the vertical points the wall RANSAC sees."""
    ransac_iterations: int = 400
    """Two-point samples per plane."""
    ransac_distance_m: float = 0.03
    """Inlier distance of the RANSAC."""
    max_new_walls: int = 4
    """New planes tried per update."""
    merge_angle_deg: float = 6.0
    """Two walls within this angle ..."""
    merge_offset_m: float = 0.08
    """... and this offset of each other are one wall."""
    axis_tolerance_deg: float = 5.0
    """Walls within this of the building's axes (modulo 90 deg) are kept at any width ..."""
    off_axis_min_width_m: float = 3.0
    """... others only when at least this wide (seen)."""
    recess_m: float = 0.3
    """A plane facing the same way as a stronger wall, closer to it than this over the same
    stretch, is part of it (a recessed door leaf or window, a casing), not a wall."""


@dataclass
class Wall:
    """A vertical plane ``normal . p = offset`` (normal horizontal, towards the observed
    side) with the segments of it that were seen (``u`` along ``tangent``).

    Attributes:
        normal: (3,) unit normal, z = 0.
        offset: plane offset, metres.
        segments: seen intervals of u, metres, sorted.
        z_range: lowest and highest inlier height, metres.
        n_inliers: inlier surface voxels (at the RANSAC voxel size).
    """

    normal: np.ndarray
    offset: float
    segments: list[tuple[float, float]] = field(default_factory=list)
    z_range: tuple[float, float] = (0.0, 0.0)
    n_inliers: int = 0

    @property
    def tangent(self) -> np.ndarray:
        return np.array([-self.normal[1], self.normal[0], 0.0])

    @property
    def u_range(self) -> tuple[float, float]:
        return (self.segments[0][0], self.segments[-1][1]) if self.segments else (0.0, 0.0)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """(N,) signed distance of (N, 3) points, positive on the observed side."""
        return points @ self.normal - self.offset

    def in_segments(self, u: np.ndarray, margin: float = 0.0) -> np.ndarray:
        inside = np.zeros(len(u), bool)
        for a, b in self.segments:
            inside |= (u >= a - margin) & (u <= b + margin)
        return inside

    def to_dict(self) -> dict:
        """The map file's wall entry (``metadata.walls``)."""
        return {"normal": self.normal.tolist(), "offset": self.offset, "u_range": list(self.u_range),
                "segments": [list(s) for s in self.segments], "z_range": list(self.z_range),
                "n_inliers": self.n_inliers}

    @classmethod
    def from_dict(cls, d: dict) -> Wall:
        return cls(np.asarray(d["normal"], float), float(d["offset"]), [tuple(s) for s in d["segments"]],
                   tuple(d["z_range"]), int(d.get("n_inliers", 0)))


@dataclass
class FusedStructure:
    """Floor and walls of the fused map; :meth:`update` refits them on the surface."""

    config: FusedStructureConfig = field(default_factory=FusedStructureConfig)
    floor_z: float | None = None
    walls: list[Wall] = field(default_factory=list)
    floor_tilt: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """(2,) slope of the floor plane, dz/dx and dz/dy (a gravity estimate a degree off
    puts a floor 3 cm higher 2 m away); the floor is ``z = floor_z + tilt . (xy - centre)``."""
    floor_centre: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def update(self, surface: SurfaceVoxels, cameras_world: np.ndarray, seed: int = 0) -> None:
        """Refit floor and walls on the whole surface; ``cameras_world`` (K, 3) are the
        keyframe positions (which side of a plane was observed)."""
        if len(surface) == 0:
            return
        self._update_floor(surface)
        if self.floor_z is None:
            return
        cfg = self.config
        vertical = (np.abs(surface.normals[:, 2]) < 0.3) & (surface.points[:, 2] > self.floor_z + cfg.floor_margin_m) \
            & (surface.points[:, 2] < self.floor_z + cfg.max_object_height_m + 0.3)
        pts, _ = voxel_downsample(surface.points[vertical], cfg.ransac_voxel_m)
        pts = pts.astype(np.float64)
        # Everything in front of a wall (for the behind test), coarsely.
        context, _ = voxel_downsample(surface.points[surface.points[:, 2] > self.floor_z + cfg.floor_margin_m], 0.1)
        context = context.astype(np.float64)
        walls = [w for w in (self._refit(w, pts, context, cameras_world) for w in self.walls) if w is not None]
        rng = np.random.default_rng(seed)
        free = _unexplained(pts, walls, cfg.ransac_distance_m * 2)
        for _ in range(cfg.max_new_walls):
            if np.count_nonzero(free) < 60:
                break
            fit = _vertical_plane_ransac(pts[free], cfg.ransac_distance_m, rng, cfg.ransac_iterations)
            if fit is None:
                break
            normal, offset = fit
            candidate = self._refit(Wall(normal, offset), pts, context, cameras_world)
            idx = np.flatnonzero(free)
            free[idx[np.abs(pts[idx] @ normal - offset) < cfg.ransac_distance_m * 2]] = False
            if candidate is not None:
                walls.append(candidate)
        self.walls = _on_axes(_merge(walls, cfg), cfg)

    def _update_floor(self, surface: SurfaceVoxels) -> None:
        up = surface.normals[:, 2] > 0.9
        if np.count_nonzero(up) < 200:
            return
        z = surface.points[up, 2]
        hist, edges = np.histogram(z, bins=np.arange(z.min(), z.max() + 0.02, 0.01))
        # The floor is the lowest horizontal layer holding a good share of the up-facing surface.
        big = np.flatnonzero(hist >= max(100, 0.05 * len(z)))
        if len(big) == 0:
            return
        lo = edges[big[0]]
        pts = surface.points[up][(z > lo - 0.04) & (z < lo + 0.06)].astype(np.float64)
        centre = pts[:, :2].mean(0)
        tilt = np.zeros(2)
        height = float(np.median(pts[:, 2]))
        for _ in range(2):  # a robust plane z = h + tilt . (xy - centre)
            resid = pts[:, 2] - height - (pts[:, :2] - centre) @ tilt
            near = np.abs(resid) < 0.03
            if np.count_nonzero(near) < 100:
                break
            A = np.c_[np.ones(np.count_nonzero(near)), pts[near, :2] - centre]
            sol, *_ = np.linalg.lstsq(A, pts[near, 2], rcond=None)
            height, tilt = float(sol[0]), sol[1:]
        if np.hypot(*tilt) > np.tan(np.radians(5)):
            tilt = np.zeros(2)  # not a floor plane: keep it level
        self.floor_z, self.floor_tilt, self.floor_centre = height, tilt, centre

    def signature(self) -> tuple:
        """What segmentation depends on, coarsely: the floor (2 cm) and the wall planes
        (about 2 degrees, 3 cm). A wall growing along its own plane keeps it (the new
        stretch lies where new surface was fused)."""
        floor = None if self.floor_z is None else (round(self.floor_z / 0.02), *np.round(self.floor_tilt / 0.003).tolist())
        planes = sorted((round(float(np.arctan2(w.normal[1], w.normal[0])) / 0.035), round(w.offset / 0.03))
                        for w in self.walls)
        return floor, tuple(planes)

    def height(self, points: np.ndarray) -> np.ndarray:
        """(N,) height of (N, 3) world points above the (tilted) floor plane."""
        floor = self.floor_z if self.floor_z is not None else 0.0
        return points[:, 2] - floor - (points[:, :2] - self.floor_centre) @ self.floor_tilt

    def _refit(self, wall: Wall, pts: np.ndarray, context: np.ndarray, cameras: np.ndarray) -> Wall | None:
        """The wall refitted on its inliers, with its segments; None if it is no wall."""
        cfg = self.config
        dist = pts @ wall.normal - wall.offset
        close = np.abs(dist) < cfg.ransac_distance_m
        if np.count_nonzero(close) < 40:
            return None
        xy = pts[close, :2]
        c = xy.mean(0)
        _, _, vt = np.linalg.svd(xy - c, full_matrices=False)
        n2 = vt[1] if vt[1] @ wall.normal[:2] >= 0 else -vt[1]
        normal = np.array([n2[0], n2[1], 0.0])
        offset = float(n2 @ c)
        inl = pts[np.abs(pts @ normal - offset) < cfg.ransac_distance_m]
        if len(inl) < 40:
            return None
        if len(cameras):
            side = np.sign(np.median(cameras @ normal - offset))
            if side < 0:  # the normal points to the observed side
                normal, offset = -normal, -offset
        tangent = np.array([-normal[1], normal[0], 0.0])
        u = np.sort(inl @ tangent)
        breaks = np.flatnonzero(np.diff(u) > cfg.wall_gap_m)
        starts = np.r_[0, breaks + 1]
        ends = np.r_[breaks, len(u) - 1]
        floor = self.floor_z
        ctx_u = context @ tangent
        ctx_d = context @ normal - offset
        segments = []
        for s, e in zip(starts, ends, strict=True):
            a, b = float(u[s]), float(u[e])
            if b - a < cfg.wall_min_width_m:
                continue
            seg = inl[(inl @ tangent >= a) & (inl @ tangent <= b)]
            if seg[:, 2].max() < floor + cfg.wall_min_top_m:
                continue
            within = (ctx_u >= a) & (ctx_u <= b)
            front = np.count_nonzero(within & (ctx_d > 0.1))
            behind = np.count_nonzero(within & (ctx_d < -0.1) & (ctx_d > -1.5))
            if behind > cfg.wall_max_behind * max(front, 1):
                continue
            segments.append((a, b))
        if not segments:
            return None
        in_seg = Wall(normal, offset, segments).in_segments(inl @ tangent)
        z = inl[in_seg, 2]
        return Wall(normal, offset, segments, (float(z.min()), float(z.max())), int(np.count_nonzero(in_seg)))

    def mask(self, points: np.ndarray, normals: np.ndarray | None = None) -> np.ndarray:
        """(N,) bool: which (N, 3) world points are floor, ceiling-level or wall; with
        (N, 3) normals, up-facing surface a little higher than the margin is floor too
        (real floors are not flat to the centimetre)."""
        cfg = self.config
        h = self.height(points)
        mask = (h < cfg.floor_margin_m) | (h > cfg.max_object_height_m)
        if normals is not None:
            mask |= (h < 2 * cfg.floor_margin_m) & (normals[:, 2] > 0.95)
        for w in self.walls:
            near = np.abs(w.distance(points)) < cfg.wall_band_m
            if near.any():
                mask[near] |= w.in_segments(points[near] @ w.tangent, margin=0.05)
        return mask

    def to_dict(self) -> dict:
        return {"floor_z": self.floor_z, "floor_tilt": self.floor_tilt.tolist(),
                "floor_centre": self.floor_centre.tolist(), "walls": [w.to_dict() for w in self.walls]}

    def load_dict(self, d: dict) -> None:
        self.floor_z = d.get("floor_z")
        self.floor_tilt = np.asarray(d.get("floor_tilt", [0.0, 0.0]), float)
        self.floor_centre = np.asarray(d.get("floor_centre", [0.0, 0.0]), float)
        self.walls = [Wall.from_dict(w) for w in d.get("walls", [])]


def _unexplained(pts: np.ndarray, walls: list[Wall], band: float) -> np.ndarray:
    free = np.ones(len(pts), bool)
    for w in walls:
        near = np.abs(w.distance(pts)) < band
        free[near] &= ~w.in_segments(pts[near] @ w.tangent, margin=0.3)
    return free


def _vertical_plane_ransac(points: np.ndarray, distance_m: float, rng: np.random.Generator,
                           iterations: int) -> tuple[np.ndarray, float] | None:
    """The vertical plane through most of (N, 3) points (two-point samples: a vertical
    plane is fixed by two points); deterministic given ``rng``."""
    xy = points[:, :2]
    n = len(xy)
    i, j = rng.integers(0, n, size=(2, iterations))
    # Hypotheses are scored on a fixed subsample (the counts only rank them).
    score_xy = xy if n <= 4000 else xy[rng.choice(n, 4000, replace=False)]
    d = xy[j] - xy[i]
    length = np.linalg.norm(d, axis=1)
    ok = length > 0.3
    if not ok.any():
        return None
    normals = np.stack([-d[ok, 1], d[ok, 0]], axis=1) / length[ok, None]
    offsets = np.einsum("ij,ij->i", normals, xy[i[ok]])
    counts = (np.abs(score_xy @ normals.T - offsets) < distance_m).sum(0)
    best = int(np.argmax(counts))
    if counts[best] * n / len(score_xy) < 40:
        return None
    return np.array([normals[best, 0], normals[best, 1], 0.0]), float(offsets[best])


def _merge(walls: list[Wall], cfg: FusedStructureConfig) -> list[Wall]:
    """Merge walls that are the same plane (union of their segments); drop planes that
    face the same way a few centimetres off a stronger wall over the same stretch (door
    leaves and windows recessed in it, casings and sills standing out of it)."""
    out: list[Wall] = []
    cos_max = np.cos(np.radians(cfg.merge_angle_deg))
    for w in sorted(walls, key=lambda w: -w.n_inliers):
        for o in out:
            if o.normal @ w.normal <= cos_max:
                continue
            if abs(o.offset - w.offset) < cfg.merge_offset_m:
                segs = sorted(o.segments + [(a, b) for a, b in w.segments])
                merged = [segs[0]]
                for a, b in segs[1:]:
                    if a <= merged[-1][1] + cfg.wall_gap_m:
                        merged[-1] = (merged[-1][0], max(merged[-1][1], b))
                    else:
                        merged.append((a, b))
                o.segments = merged
                o.z_range = (min(o.z_range[0], w.z_range[0]), max(o.z_range[1], w.z_range[1]))
                o.n_inliers += w.n_inliers
                break
            if _max_gap(o, w) < cfg.recess_m and _overlap(o, w) > 0.3:
                log.debug("plane %.2f m off a wall dropped (a recess or a relief of it)", w.offset - o.offset)
                break
        else:
            out.append(w)
    return out


def _on_axes(walls: list[Wall], cfg: FusedStructureConfig) -> list[Wall]:
    """Drop short planes off the building's axes: rooms are mostly rectilinear, and a
    short plane at an odd angle is furniture and door leaves lined up by chance. The axes
    are those of the walls weighted by their inliers (directions folded modulo 90 deg)."""
    if len(walls) < 2:
        return walls
    angles = np.array([np.arctan2(w.normal[1], w.normal[0]) for w in walls])
    weights = np.array([w.n_inliers for w in walls], float)
    folded = 4.0 * angles  # 90-degree symmetry
    axis = np.arctan2(weights @ np.sin(folded), weights @ np.cos(folded)) / 4.0
    off = np.degrees(np.abs((angles - axis + np.pi / 4) % (np.pi / 2) - np.pi / 4))
    keep = []
    for w, o in zip(walls, off, strict=True):
        width = sum(b - a for a, b in w.segments)
        if o <= cfg.axis_tolerance_deg or width >= cfg.off_axis_min_width_m:
            keep.append(w)
        else:
            log.debug("plane %.0f deg off the room axes and %.1f m wide dropped", o, width)
    return keep


def _max_gap(a: Wall, b: Wall) -> float:
    """Largest distance from ``a``'s plane of the ends of ``b``'s seen segments, metres."""
    ends = [b.offset * b.normal + u * b.tangent for seg in b.segments for u in seg]
    return max(abs(float(a.distance(p[None])[0])) for p in ends)


def _overlap(a: Wall, b: Wall) -> float:
    """Share of ``b``'s seen width that lies along ``a``'s seen extent."""
    lo, hi = a.u_range
    width = sum(e - s for s, e in b.segments)
    inside = sum(max(0.0, min(e, hi) - max(s, lo)) for s, e in b.segments)
    return inside / width if width > 0 else 0.0
