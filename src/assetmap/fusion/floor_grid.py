"""A 2D grid of the floor: where the robot saw floor, free space and obstacles.

Every frame's valid depth points are sorted by height above the floor:

- points within ``floor_margin_m`` of the floor mark their cell as **observed floor**;
- points between ``obstacle_min_m`` and ``robot_height_m`` above the floor mark their
  cell as **occupied** (what a robot of that height would hit);
- the rays from the camera down to every point lower than the camera, projected onto
  the floor, mark the cells they cross as **observed free**, along the part of the ray
  that runs below ``robot_height_m`` and up to ``max_range_m`` (far depth is noisy); a
  ray rising over a box or a table says nothing about the floor under it and clears
  nothing; a ray that ends on an obstacle stops one cell short of it.

Counts are kept per cell as the number of frames that saw each kind of evidence, so
thresholds can be chosen when the grid is read (``occupied(min_frames, ratio)``). The
grid grows as the robot moves. ``integrate`` is vectorised numpy: rays are
deduplicated by the cells they start and end in, then sampled at one-cell steps.

Saved as ``floor_grid.npz`` (``docs/formats.md``). ``build_floor_grid`` makes one
from a sequence folder directly (tests, and runs made before the mapper wrote it).
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from assetmap.geometry.se3 import check_transform

log = logging.getLogger(__name__)

FLOOR_GRID_SCHEMA = "assetmap.floor_grid/1"

__all__ = [
    "FLOOR_GRID_SCHEMA",
    "FloorGrid",
    "FloorGridConfig",
    "build_floor_grid",
    "estimate_floor_z",
]


@dataclass
class FloorGridConfig:
    """How depth points become floor, free space and obstacles."""

    cell_m: float = 0.05
    """Cell side, metres."""
    floor_margin_m: float = 0.05
    """Points within this height of the floor are floor, metres."""
    obstacle_min_m: float = 0.08
    """Points higher than floor + this (and lower than robot_height_m) are obstacles, metres."""
    robot_height_m: float = 0.8
    """Height of the robot: space above it does not block, rays above it do not clear, metres."""
    max_range_m: float = 5.0
    """Horizontal range beyond which points are ignored and rays are cut, metres."""
    camera_free_radius_m: float = 0.2
    """Cells this close to a camera mounted below robot_height_m are free (the robot stood there), metres."""
    min_points_per_frame: int = 2
    """A cell needs this many floor / obstacle points in one frame to count that frame (flying pixels)."""
    grow_margin_m: float = 2.0
    """When points fall outside the grid, it grows by this much beyond them, metres."""

    def __post_init__(self) -> None:
        if not self.cell_m > 0:
            raise ValueError(f"FloorGridConfig: cell_m must be positive, got {self.cell_m}")
        if not 0 <= self.floor_margin_m < self.obstacle_min_m < self.robot_height_m:
            raise ValueError("FloorGridConfig: need 0 <= floor_margin_m < obstacle_min_m < robot_height_m, got "
                             f"{self.floor_margin_m}, {self.obstacle_min_m}, {self.robot_height_m}")
        if not self.max_range_m > 0:
            raise ValueError(f"FloorGridConfig: max_range_m must be positive, got {self.max_range_m}")


@dataclass
class FloorGrid:
    """Per-cell evidence of floor, free space and obstacles (world xy, metres).

    Cell ``[i, j]`` covers world ``x in [origin_xy[0] + i * cell_m, ... + cell_m)`` and
    likewise in y (arrays are indexed x first). Counts are numbers of frames.

    Attributes:
        config: how points were classified.
        origin_xy: (2,) world xy of the lower-left corner of cell ``[0, 0]``, metres.
        floor_frames: (nx, ny) uint32 frames that saw floor points in the cell.
        free_frames: (nx, ny) uint32 frames whose rays crossed the cell below robot height.
        occupied_frames: (nx, ny) uint32 frames that saw obstacle points in the cell.
        floor_z: the floor height last integrated with (world z, metres), or None.
        camera_positions: (F, 3) float32 world positions of the integrated cameras.
    """

    config: FloorGridConfig = field(default_factory=FloorGridConfig)
    origin_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    floor_frames: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.uint32))
    free_frames: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.uint32))
    occupied_frames: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.uint32))
    floor_z: float | None = None
    camera_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))

    # --- geometry ---------------------------------------------------------------

    @property
    def cell_m(self) -> float:
        return float(self.config.cell_m)

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.floor_frames.shape)  # type: ignore[return-value]

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the grid, world metres."""
        nx, ny = self.shape
        x0, y0 = self.origin_xy
        return float(x0), float(y0), float(x0 + nx * self.cell_m), float(y0 + ny * self.cell_m)

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """(nx,) x and (ny,) y of the cell centres, world metres."""
        nx, ny = self.shape
        c = self.cell_m
        return self.origin_xy[0] + (np.arange(nx) + 0.5) * c, self.origin_xy[1] + (np.arange(ny) + 0.5) * c

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) world xy -> (N, 2) int64 cell indices and an (N,) bool of those inside the grid."""
        xy = np.atleast_2d(np.asarray(xy, dtype=np.float64))
        ij = np.floor((xy - self.origin_xy) / self.cell_m).astype(np.int64)
        nx, ny = self.shape
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        return ij, inside

    # --- reading ----------------------------------------------------------------

    def observed_floor(self, min_frames: int = 1) -> np.ndarray:
        """(nx, ny) bool: cells where floor points landed in at least ``min_frames`` frames."""
        return self.floor_frames >= max(1, int(min_frames))

    def occupied(self, min_frames: int = 2, ratio: float = 0.1) -> np.ndarray:
        """(nx, ny) bool: obstacle evidence in at least ``min_frames`` frames and in at least
        ``ratio`` of the frames that said anything about the cell."""
        occ = self.occupied_frames.astype(np.int64)
        seen = occ + self.floor_frames + self.free_frames
        return (occ >= max(1, int(min_frames))) & (occ >= ratio * seen)

    def observed_free(self, min_frames: int = 2, ratio: float = 0.1) -> np.ndarray:
        """(nx, ny) bool: observed floor or crossed by rays, and not occupied."""
        return ((self.floor_frames > 0) | (self.free_frames > 0)) & ~self.occupied(min_frames, ratio)

    @property
    def n_frames(self) -> int:
        return len(self.camera_positions)

    # --- integration ------------------------------------------------------------

    def integrate(self, points_world: np.ndarray, T_world_cam: np.ndarray, floor_z: float) -> None:
        """Add one frame's evidence.

        Args:
            points_world: (N, 3) float world points of the frame's valid depth pixels, metres.
            T_world_cam: (4, 4) camera-to-world pose of the frame.
            floor_z: world height of the floor, metres.
        """
        T = check_transform(T_world_cam, "FloorGrid.integrate: T_world_cam")
        pts = np.asarray(points_world, dtype=np.float32)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"FloorGrid.integrate: points_world must be (N, 3), got {pts.shape}")
        if not math.isfinite(float(floor_z)):
            raise ValueError(f"FloorGrid.integrate: floor_z must be finite, got {floor_z}")
        cfg = self.config
        c = self.cell_m
        px, py, pz = np.ascontiguousarray(pts.T)
        ok = np.isfinite(px) & np.isfinite(py) & np.isfinite(pz)
        if not ok.all():
            px, py, pz = px[ok], py[ok], pz[ok]
        cam = T[:3, 3]
        self.floor_z = float(floor_z)
        self.camera_positions = np.vstack([self.camera_positions, cam[None].astype(np.float32)])
        cx, cy = np.float32(cam[0]), np.float32(cam[1])
        h_cam = np.float32(cam[2] - floor_z)
        # Everything this frame can touch lies within max_range_m of the camera.
        r = cfg.max_range_m + c
        box = np.array([[cam[0] - r, cam[1] - r], [cam[0] + r, cam[1] + r]])
        self._ensure_cells(np.floor(box / c).astype(np.int64))
        nx, ny = self.shape
        ox, oy = np.round(self.origin_xy / c).astype(np.int64)

        def linear(x: np.ndarray, y: np.ndarray) -> np.ndarray:
            return (np.floor(x / c).astype(np.int64) - ox) * ny + (np.floor(y / c).astype(np.int64) - oy)

        rx, ry = px - cx, py - cy
        d = np.sqrt(rx * rx + ry * ry)
        z = pz - np.float32(floor_z)
        within = d <= cfg.max_range_m
        is_floor = within & (np.abs(z) <= cfg.floor_margin_m)
        is_occ = within & (z > cfg.obstacle_min_m) & (z < cfg.robot_height_m)

        # Rays clear the floor only while they descend towards it (a ray rising over a box
        # or a table says nothing about the floor under it): the part t in [t0, t1] of each
        # ray camera + t (point - camera) to a lower point that runs below robot height.
        dz = z - h_cam
        desc = (dz < -1e-6) & (h_cam > 0)
        inv = 1.0 / np.where(desc, dz, np.float32(-1.0))
        in_band = bool(0.0 <= h_cam <= cfg.robot_height_m)
        t0 = np.clip((np.float32(cfg.robot_height_m) - h_cam) * inv, 0.0, 1.0)  # 0 for a camera below robot height
        t1 = np.minimum(np.float32(1.0), -h_cam * inv)  # a point below the floor: stop at the floor
        t1 = np.where(desc, t1, 0.0)
        dsafe = np.maximum(d, np.float32(1e-6))
        t1 = np.minimum(t1, np.float32(cfg.max_range_m) / dsafe)
        # A ray that reaches an obstacle point does not clear the obstacle's own cell.
        t1 = np.where(is_occ & (t1 >= 1.0), 1.0 - np.float32(c) / dsafe, t1)
        ray = (t1 - t0) * d > 0.5 * c
        t0, t1, rx, ry = t0[ray], t1[ray], rx[ray], ry[ray]
        ex, ey = cx + t1 * rx, cy + t1 * ry
        has_start = bool(np.any(t0 > 0))

        n_cells = nx * ny
        free = np.zeros(n_cells, dtype=bool)
        if len(ex):
            # Rays: one per (end cell[, start cell]), sampled at one-cell steps.
            key = linear(ex, ey)
            if has_start:
                sx, sy = cx + t0 * rx, cy + t0 * ry
                key = key * n_cells + linear(sx, sy)
            _, first = np.unique(key, return_index=True)
            ex, ey = ex[first].astype(np.float64), ey[first].astype(np.float64)
            if has_start:
                sx, sy = sx[first].astype(np.float64), sy[first].astype(np.float64)
            else:
                sx, sy = np.full(len(ex), float(cx)), np.full(len(ex), float(cy))
            n = np.ceil(np.hypot(ex - sx, ey - sy) / c).astype(np.int64) + 1
            ray_id = np.repeat(np.arange(len(n)), n)
            t = (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n)) / np.maximum(n[ray_id] - 1, 1)
            free[linear(sx[ray_id] + t * (ex - sx)[ray_id], sy[ray_id] + t * (ey - sy)[ray_id])] = True
        if cfg.camera_free_radius_m > 0 and in_band:
            rr = cfg.camera_free_radius_m
            span = np.arange(-rr, rr + 1e-9, c * 0.5)
            gx, gy = np.meshgrid(span, span, indexing="ij")
            keep = np.hypot(gx, gy) <= rr
            free[linear(gx[keep] + float(cx), gy[keep] + float(cy))] = True
        m = max(1, int(cfg.min_points_per_frame))
        floor_hits = np.bincount(linear(px[is_floor], py[is_floor]), minlength=n_cells) >= m
        occ_hits = np.bincount(linear(px[is_occ], py[is_occ]), minlength=n_cells) >= m
        self.floor_frames += floor_hits.reshape(nx, ny)
        self.free_frames += free.reshape(nx, ny)
        self.occupied_frames += occ_hits.reshape(nx, ny)

    def integrate_frame(self, frame, floor_z: float, pixel_stride: int = 2) -> None:
        """Integrate a :class:`assetmap.types.Frame` (its valid depth, every ``pixel_stride``-th pixel)."""
        from assetmap.geometry.camera import unproject_depth

        pts = unproject_depth(frame.depth_m, frame.intrinsics, T_world_cam=frame.T_world_cam, stride=pixel_stride)
        self.integrate(pts, frame.T_world_cam, floor_z)

    def _ensure_cells(self, ij: np.ndarray) -> None:
        """Grow the arrays so that every (N, 2) global integer cell falls inside."""
        if len(ij) == 0:
            return
        c = self.cell_m
        lo, hi = ij.min(axis=0), ij.max(axis=0)
        nx, ny = self.shape
        o = np.round(self.origin_xy / c).astype(np.int64)
        if nx and ny and np.all(lo >= o) and np.all(hi < o + (nx, ny)):
            return
        pad = int(math.ceil(self.config.grow_margin_m / c))
        if nx and ny:
            new_lo = np.minimum(o, lo - pad)
            new_hi = np.maximum(o + (nx, ny) - 1, hi + pad)
        else:
            new_lo, new_hi = lo - pad, hi + pad
        shape = tuple((new_hi - new_lo + 1).tolist())
        off = o - new_lo
        for name in ("floor_frames", "free_frames", "occupied_frames"):
            grown = np.zeros(shape, dtype=np.uint32)
            if nx and ny:
                grown[off[0]:off[0] + nx, off[1]:off[1] + ny] = getattr(self, name)
            setattr(self, name, grown)
        self.origin_xy = new_lo.astype(np.float64) * c

    # --- files ------------------------------------------------------------------

    def state(self) -> dict[str, np.ndarray]:
        """The grid as named arrays (what ``floor_grid.npz`` holds; for checkpoints too)."""
        return {
            "schema": np.array(FLOOR_GRID_SCHEMA),
            "config_json": np.array(json.dumps(asdict(self.config))),
            "cell_m": np.float64(self.cell_m),
            "origin_xy": np.asarray(self.origin_xy, dtype=np.float64),
            "floor_z": np.float64(np.nan if self.floor_z is None else self.floor_z),
            "floor_frames": self.floor_frames,
            "free_frames": self.free_frames,
            "occupied_frames": self.occupied_frames,
            "camera_positions": np.asarray(self.camera_positions, dtype=np.float32),
        }

    @classmethod
    def from_state(cls, data: dict[str, np.ndarray], source: str = "floor grid") -> FloorGrid:
        """The grid from :meth:`state`'s arrays; a ValueError naming ``source`` when they are malformed."""
        schema = str(data.get("schema", ""))
        if schema != FLOOR_GRID_SCHEMA:
            raise ValueError(f"{source}: expected schema {FLOOR_GRID_SCHEMA!r}, got {schema!r}")
        try:
            cfg = FloorGridConfig(**json.loads(str(data["config_json"])))
            arrays = [np.asarray(data[k], dtype=np.uint32) for k in ("floor_frames", "free_frames", "occupied_frames")]
            origin = np.asarray(data["origin_xy"], dtype=np.float64).reshape(2)
            floor_z = float(data["floor_z"])
            cams = np.asarray(data["camera_positions"], dtype=np.float32).reshape(-1, 3)
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{source}: malformed floor grid ({e})") from None
        if arrays[0].ndim != 2 or any(a.shape != arrays[0].shape for a in arrays):
            raise ValueError(f"{source}: floor grid arrays must share one 2D shape, got {[a.shape for a in arrays]}")
        if abs(float(data["cell_m"]) - cfg.cell_m) > 1e-9 or not np.all(np.isfinite(origin)):
            raise ValueError(f"{source}: inconsistent cell_m / origin_xy")
        return cls(cfg, origin, *arrays, None if math.isnan(floor_z) else floor_z, cams)

    def save(self, path: str | Path) -> Path:
        """Write ``floor_grid.npz`` atomically (``docs/formats.md``)."""
        from assetmap.io.atomic import write_npz

        return write_npz(path, self.state())

    @classmethod
    def load(cls, path: str | Path) -> FloorGrid:
        """Read a ``floor_grid.npz``; a clear ValueError when it is missing or malformed."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"{path}: floor grid not found")
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (OSError, ValueError) as e:
            raise ValueError(f"{path}: not a readable NPZ file ({e})") from None
        return cls.from_state(data, str(path))


def estimate_floor_z(points_world: np.ndarray, camera_z: float, bin_m: float = 0.02) -> float | None:
    """The floor height from one frame's (N, 3) world points: the densest height bin
    below the camera (a low camera sees mostly floor), refined by the median; None when
    fewer than 200 points lie below the camera."""
    z = np.asarray(points_world, dtype=np.float64)[:, 2]
    z = z[np.isfinite(z) & (z < camera_z - 0.1)]
    if len(z) < 200:
        return None
    edges = np.arange(z.min(), z.max() + 2 * bin_m, bin_m)
    hist, edges = np.histogram(z, bins=edges)
    k = int(np.argmax(hist))
    near = z[(z >= edges[k] - bin_m) & (z < edges[k + 1] + bin_m)]
    return float(np.median(near))


def build_floor_grid(
    sequence: str | Path,
    floor_z: float | None = None,
    config: FloorGridConfig | None = None,
    *,
    stride: int = 1,
    pixel_stride: int = 2,
    poses: str = "recorded",
    max_frames: int | None = None,
) -> FloorGrid:
    """A floor grid integrated from a sequence folder's frames.

    Args:
        sequence: the sequence folder (``docs/format-sequence.md``).
        floor_z: world floor height, metres (e.g. ``map.json``'s ``metadata.floor_z``);
            None estimates it as the median of the first frames' estimates.
        config: classification and grid options.
        stride: every ``stride``-th frame.
        pixel_stride: every ``pixel_stride``-th depth pixel in both directions.
        poses: ``"recorded"`` or ``"ground_truth"`` (synthetic sequences), as the run used.
        max_frames: stop after this many frames.
    """
    from assetmap.geometry.camera import unproject_depth
    from assetmap.io.folder import FolderSource

    source = FolderSource(sequence, stride=stride, max_frames=max_frames, poses=poses)
    grid = FloorGrid(config or FloorGridConfig())
    pending: list = []
    estimates: list[float] = []
    for frame in source:
        pts = unproject_depth(frame.depth_m, frame.intrinsics, T_world_cam=frame.T_world_cam, stride=pixel_stride)
        if floor_z is None:
            # Hold the first frames until the floor height is known from them.
            est = estimate_floor_z(pts, float(frame.T_world_cam[2, 3]))
            if est is not None:
                estimates.append(est)
            pending.append((pts, frame.T_world_cam))
            if len(estimates) < 5 and len(pending) < 20:
                continue
            if not estimates:
                raise ValueError(f"{sequence}: cannot estimate the floor height from the first {len(pending)} frames")
            floor_z = float(np.median(estimates))
            log.info("%s: floor at z = %.3f m (from %d frames)", sequence, floor_z, len(estimates))
            for p, T in pending:
                grid.integrate(p, T, floor_z)
            pending = []
            continue
        grid.integrate(pts, frame.T_world_cam, floor_z)
    if pending:
        if not estimates:
            raise ValueError(f"{sequence}: cannot estimate the floor height (no frame sees floor)")
        floor_z = float(np.median(estimates))
        for p, T in pending:
            grid.integrate(p, T, floor_z)
    if grid.n_frames == 0:
        raise ValueError(f"{sequence}: no frames to build a floor grid from")
    return grid
