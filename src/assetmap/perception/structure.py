"""Support and structure in the world frame: the floor height and the wall planes.

A robot at knee height sees mostly floor and walls. The geometric segmenter removes
them before looking for objects, and the tracker removes them from masked points of
any segmenter. The model is kept in the world frame and grows as the robot moves, so
a wall seen wide once is still recognised when a later frame sees only a strip of it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)


@dataclass
class StructureConfig:
    """How floor and walls are recognised."""

    floor_z: float | None = None
    """Floor height in the world frame (m); None estimates it from up-facing low points."""
    floor_margin_m: float = 0.03
    """Points lower than floor + this are floor."""
    max_object_height_m: float = 2.3
    """Points higher than floor + this are structure (ceiling, lamps, beams)."""
    wall_min_width_m: float = 1.6
    """A vertical plane at least this wide (horizontally) is a wall."""
    wall_min_top_m: float = 1.0
    """... and whose inliers reach at least this high above the floor."""
    wall_distance_m: float = 0.03
    """Points within this distance of a wall plane (and inside its extent) are wall."""
    wall_extent_margin_m: float = 0.3
    """Horizontal margin around a wall's seen extent within which points count as wall."""
    wall_merge_angle_deg: float = 8.0
    """A new plane within this angle ..."""
    wall_merge_offset_m: float = 0.15
    """... and this offset of a known wall (and overlapping it) is that wall seen again."""
    wall_fit_range_m: float = 6.0
    """Only points closer than this to the camera are used to find walls (less noise)."""
    ransac_planes: int = 3
    """Vertical planes tried per frame."""
    ransac_voxel_m: float = 0.05
    """Voxel size of the points the wall RANSAC sees."""


def _vertical_plane_ransac(
    points: np.ndarray, distance_m: float, rng: np.random.Generator, iterations: int = 256,
    min_inliers: int = 30,
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Best vertical plane through (N, 3) points: two-point RANSAC (a vertical plane is
    fixed by two points), then a least-squares refit of the inliers' 2D line.

    Returns the unit horizontal normal, the offset (``normal . p = offset``) and the
    inlier mask, or None when no plane has ``min_inliers`` inliers. Deterministic
    given ``rng``.
    """
    xy = points[:, :2].astype(np.float64)
    n = len(xy)
    i, j = rng.integers(0, n, size=(2, iterations))
    d = xy[j] - xy[i]
    length = np.linalg.norm(d, axis=1)
    ok = length > 0.2  # far-apart pairs define the plane well
    if not ok.any():
        return None
    normals = np.stack([-d[ok, 1], d[ok, 0]], axis=1) / length[ok, None]
    offsets = np.einsum("ij,ij->i", normals, xy[i[ok]])
    counts = (np.abs(xy @ normals.T - offsets) < distance_m).sum(0)
    best = int(np.argmax(counts))
    if counts[best] < min_inliers:
        return None
    normal2, off2 = normals[best], offsets[best]
    # Refit twice on the tighter inliers (the principal direction of their footprint),
    # so the plane settles on the dominant surface rather than between a wall and a
    # door leaf recessed a few centimetres behind it.
    for _ in range(2):
        close = np.abs(xy @ normal2 - off2) < distance_m / 2
        if np.count_nonzero(close) < min_inliers:
            break
        c = xy[close].mean(0)
        _, _, vt = np.linalg.svd(xy[close] - c, full_matrices=False)
        normal2 = vt[1]
        off2 = float(normal2 @ c)
    inliers = np.abs(xy @ normal2 - off2) < distance_m
    c = xy[inliers].mean(0) if inliers.any() else xy.mean(0)
    normal = np.array([normal2[0], normal2[1], 0.0])
    return normal, float(normal2 @ c), inliers


@dataclass
class WallPlane:
    """A vertical plane ``normal . p = offset`` with its seen horizontal and vertical extent."""

    normal: np.ndarray
    offset: float
    u_range: tuple[float, float]
    z_range: tuple[float, float]
    n_observations: int = 1

    @property
    def tangent(self) -> np.ndarray:
        return np.array([-self.normal[1], self.normal[0], 0.0])

    def to_dict(self) -> dict:
        return {
            "normal": self.normal.tolist(), "offset": self.offset,
            "u_range": list(self.u_range), "z_range": list(self.z_range),
            "n_observations": self.n_observations,
        }

    @classmethod
    def from_dict(cls, d: dict) -> WallPlane:
        return cls(np.asarray(d["normal"], float), float(d["offset"]), tuple(d["u_range"]),
                   tuple(d["z_range"]), int(d.get("n_observations", 1)))


@dataclass
class StructureModel:
    """Floor height and wall planes accumulated over frames (world frame)."""

    config: StructureConfig = field(default_factory=StructureConfig)
    floor_z: float | None = None
    walls: list[WallPlane] = field(default_factory=list)
    _floor_samples: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.floor_z is None:
            self.floor_z = self.config.floor_z

    # --- updating ---------------------------------------------------------------

    def update_floor(self, points_world: np.ndarray, normals_world: np.ndarray, camera_z: float) -> None:
        """Refine the floor height from up-facing points below the camera."""
        if self.config.floor_z is not None:
            return
        up = (np.abs(normals_world[:, 2]) > 0.95) & (points_world[:, 2] < camera_z - 0.1)
        if np.count_nonzero(up) < 200:
            return
        z = points_world[up, 2]
        # The floor is the lowest large horizontal surface: a low percentile of up-facing z.
        lowest = np.percentile(z, 2)
        near = z[z < lowest + 0.05]
        if len(near) < 100:
            return
        self._floor_samples.append(float(np.median(near)))
        self._floor_samples = self._floor_samples[-50:]
        self.floor_z = float(np.median(self._floor_samples))

    def update_walls(self, points_world: np.ndarray, normals_world: np.ndarray,
                     camera_world: np.ndarray | None = None, seed: int = 0) -> list[WallPlane]:
        """Find wide vertical planes among vertical-normal points and merge them into the model.

        Returns this frame's wall planes as fitted in this frame: with odometry drift a
        wall seen now sits a little off its world-model estimate, so the frame's own
        fit removes it more cleanly. ``seed`` seeds the RANSAC (give the frame
        index: a resumed run then finds the same planes as an uninterrupted one).
        """
        from assetmap.geometry.voxels import voxel_downsample

        floor = self.floor_z if self.floor_z is not None else float(np.min(points_world[:, 2], initial=0.0))
        vertical = (np.abs(normals_world[:, 2]) < 0.2) & (points_world[:, 2] > floor + self.config.floor_margin_m)
        if camera_world is not None:
            near = np.linalg.norm(points_world - camera_world, axis=1) < self.config.wall_fit_range_m
            vertical &= near
        pts, _ = voxel_downsample(points_world[vertical], self.config.ransac_voxel_m)
        frame_walls: list[WallPlane] = []
        if len(pts) < 50:
            return frame_walls
        rng = np.random.default_rng(int(seed))
        for _ in range(self.config.ransac_planes):
            if len(pts) < 50:
                break
            fit = _vertical_plane_ransac(pts, self.config.wall_distance_m, rng)
            if fit is None:
                break
            normal, offset, inliers = fit
            plane_pts = pts[inliers]
            pts = pts[~inliers]
            wall = self._add_wall_candidate(normal, offset, plane_pts, floor)
            if wall is not None:
                frame_walls.append(wall)
        return frame_walls

    def _add_wall_candidate(self, normal: np.ndarray, offset: float, plane_pts: np.ndarray,
                            floor: float) -> WallPlane | None:
        """Merge a plane into the model if it is a wall; return it (frame fit) or None."""
        cfg = self.config
        tangent = np.array([-normal[1], normal[0], 0.0])
        u = plane_pts @ tangent
        u_lo, u_hi = np.percentile(u, [2, 98])
        z_lo, z_hi = np.percentile(plane_pts[:, 2], [2, 98])
        # Inliers must be contiguous along the plane: a row of aligned cabinet fronts with
        # gaps is not a wall. Require the 10 cm histogram to be mostly filled.
        bins = np.arange(u_lo, u_hi + 0.1, 0.1)
        if len(bins) > 2:
            hist, _ = np.histogram(u, bins=bins)
            filled = np.count_nonzero(hist) / len(hist)
        else:
            filled = 1.0
        for wall in self.walls:
            same_dir = float(wall.normal @ normal)
            if abs(same_dir) < np.cos(np.radians(cfg.wall_merge_angle_deg)):
                continue
            sign = 1.0 if same_dir > 0 else -1.0
            if abs(wall.offset - sign * offset) > cfg.wall_merge_offset_m:
                continue
            wu = (u_lo, u_hi) if sign > 0 else (-u_hi, -u_lo)
            if wu[0] > wall.u_range[1] + 0.5 or wu[1] < wall.u_range[0] - 0.5:
                continue
            # Same wall seen again: refine the plane (weighted by observations) and grow
            # its extent.
            w = min(wall.n_observations, 20)
            n_new = wall.normal * w + sign * normal
            n_new /= np.linalg.norm(n_new)
            wall.offset = float((wall.offset * w + sign * offset) / (w + 1))
            wall.normal = n_new
            wall.u_range = (min(wall.u_range[0], wu[0]), max(wall.u_range[1], wu[1]))
            wall.z_range = (min(wall.z_range[0], z_lo), max(wall.z_range[1], z_hi))
            wall.n_observations += 1
            u_range = wall.u_range if sign > 0 else (-wall.u_range[1], -wall.u_range[0])
            return WallPlane(normal, offset, u_range, wall.z_range)
        if u_hi - u_lo >= cfg.wall_min_width_m and z_hi - floor >= cfg.wall_min_top_m and filled > 0.7:
            wall = WallPlane(normal, offset, (float(u_lo), float(u_hi)), (float(z_lo), float(z_hi)))
            self.walls.append(wall)
            log.debug("new wall: normal %s offset %.2f width %.2f", normal.round(2), offset, u_hi - u_lo)
            return WallPlane(normal, offset, wall.u_range, wall.z_range)
        return None

    # --- querying ---------------------------------------------------------------

    def structure_mask(self, points_world: np.ndarray, frame_walls: list[WallPlane] = ()) -> np.ndarray:
        """(N,) bool: which points are floor, ceiling-level or wall (known walls and
        this frame's own wall fits)."""
        cfg = self.config
        z = points_world[:, 2]
        floor = self.floor_z if self.floor_z is not None else 0.0
        mask = (z < floor + cfg.floor_margin_m) | (z > floor + cfg.max_object_height_m)
        for wall in [*self.walls, *frame_walls]:
            dist = np.abs(points_world @ wall.normal - wall.offset)
            u = points_world @ wall.tangent
            mask |= (dist < cfg.wall_distance_m) & (u > wall.u_range[0] - cfg.wall_extent_margin_m) & (
                u < wall.u_range[1] + cfg.wall_extent_margin_m
            )
        return mask

    def to_dict(self) -> dict:
        """JSON-able state (a checkpoint part)."""
        return {"floor_z": self.floor_z, "walls": [w.to_dict() for w in self.walls],
                "floor_samples": list(self._floor_samples)}

    def load_dict(self, d: dict) -> None:
        self.floor_z = d.get("floor_z")
        self.walls = [WallPlane.from_dict(w) for w in d.get("walls", [])]
        self._floor_samples = list(d.get("floor_samples", []))


@dataclass(frozen=True)
class FrameStructure:
    """The structure as one frame sees it: the run's model plus the frame's own wall fits
    (with odometry drift a wall seen now sits a little off its model estimate)."""

    model: StructureModel
    frame_walls: list[WallPlane]

    @property
    def floor_z(self) -> float | None:
        return self.model.floor_z

    def mask(self, points_world: np.ndarray) -> np.ndarray:
        """(N,) bool: which of (N, 3) world points are floor, ceiling-level or wall."""
        return self.model.structure_mask(points_world, self.frame_walls)
