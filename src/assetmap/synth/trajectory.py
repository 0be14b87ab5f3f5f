"""Low-vantage, teleoperation-like camera paths through a scene (a Go2 quadruped's view).

The path visits a viewpoint in front of every object: viewpoints are chosen on a
free-space grid (floor plan minus object footprints, inflated by the robot radius),
ordered by a greedy geodesic tour, connected by grid shortest paths that prefer the
middle of free space, smoothed, and driven at constant speed with the yaw following
the path. At each viewpoint the robot stops and turns to look at the objects there
with a short left-right sweep, so objects are seen from several sides. The camera
rides at 0.30-0.45 m, pitched up a few degrees, with a small gait bob and sway.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from shapely import contains_xy

from assetmap.geometry.se3 import wrap_angle
from assetmap.synth.scenes import Scene
from assetmap.synth.splits import UNSEEN

log = logging.getLogger(__name__)

# Default number of frames of a scene's trajectory (when no frame rate is given).
TARGET_FRAMES = {"small_office": 130, "hallway": 380, "lounge": 340,
                 "unseen_office": 150, "unseen_lounge": 320, "unseen_suite": 300}
# Viewpoint distances in the unseen scenes: objects are also looked at from afar.
UNSEEN_VIEW_DISTANCE_M = (1.2, 4.5)


@dataclass
class TrajectoryConfig:
    """The robot's path and camera mount."""

    fps: float | None = None
    """Frame rate, Hz; None picks the rate giving the scene's default frame count (130 small office, 380 hallway, 340 lounge; 150, 320, 300 for the unseen office, lounge, suite)."""
    frames: int | None = None
    """Exact number of frames (overrides fps)."""
    speed_mps: float = 0.5
    """Walking speed, metres per second."""
    turn_rate_dps: float = 30.0
    """Turning speed while looking around, degrees per second."""
    sweep_deg: float = 35.0
    """Half-width of the look-around sweep (at about half the viewpoints), degrees."""
    camera_height_m: tuple[float, float] = (0.30, 0.45)
    """Range the camera height is drawn from, metres."""
    pitch_up_deg: tuple[float, float] = (5.0, 10.0)
    """Range the camera's upward pitch is drawn from, degrees."""
    robot_radius_m: float = 0.40
    """Clearance kept from walls and object footprints, metres."""
    view_distance_m: tuple[float, float] | None = None
    """Distances at which viewpoints are sought in front of an object, metres (None: 1.1-2.4 m, aiming at the
    middle; in the unseen scenes 1.2-4.5 m, each object's aim drawn at random in the range)."""
    patrol_inset_m: float = 1.0
    """Distance from the walls of the patrol ring the path also follows, metres."""
    patrol_spacing_m: float = 3.0
    """Spacing of the patrol waypoints on that ring, metres."""
    grid_m: float = 0.1
    """Free-space grid resolution, metres."""
    gait: bool = True
    """Small height bob and roll/pitch sway of a walking quadruped."""


@dataclass
class Trajectory:
    """Camera poses over time.

    Attributes:
        T_world_cam: (N, 4, 4) camera-to-world poses (OpenCV axes).
        stamps: (N,) seconds.
        fps: frame rate, Hz.
        path_xy: (M, 2) the smoothed path driven (for previews), metres.
    """

    T_world_cam: np.ndarray
    stamps: np.ndarray
    fps: float
    path_xy: np.ndarray

    def __len__(self) -> int:
        return len(self.stamps)

    @property
    def positions(self) -> np.ndarray:
        return self.T_world_cam[:, :3, 3]


def camera_pose(x: float, y: float, z: float, yaw: float, pitch_up: float, roll: float = 0.0) -> np.ndarray:
    """(4, 4) ``T_world_cam`` of a camera at (x, y, z) looking along ``yaw``, tilted up by ``pitch_up``."""
    fwd = np.array([math.cos(yaw) * math.cos(pitch_up), math.sin(yaw) * math.cos(pitch_up), math.sin(pitch_up)])
    right0 = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down0 = np.cross(fwd, right0)
    # Roll about the optical axis.
    right = math.cos(roll) * right0 + math.sin(roll) * down0
    down = np.cross(fwd, right)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, fwd, (x, y, z)
    return T


class _Grid:
    """Free-space grid of the scene for a robot of some radius."""

    def __init__(self, scene: Scene, config: TrajectoryConfig) -> None:
        res = config.grid_m
        minx, miny, maxx, maxy = scene.floorplan.bounds
        self.res, self.origin = res, np.array([minx, miny])
        nx, ny = int(math.ceil((maxx - minx) / res)) + 1, int(math.ceil((maxy - miny) / res)) + 1
        xs = minx + (np.arange(nx) + 0.5) * res
        ys = miny + (np.arange(ny) + 0.5) * res
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        inside = contains_xy(scene.floorplan, gx, gy)
        blocked = ~inside
        for fp in scene.obstacle_footprints():
            blocked |= contains_xy(fp, gx, gy)
        # Distance (metres) from each cell to the nearest wall or object.
        # (Centre-to-centre distances overestimate by up to half a cell diagonal.)
        self.clearance = np.maximum(ndimage.distance_transform_edt(~blocked) * res - 0.71 * res, 0.0)
        self.free = self.clearance >= config.robot_radius_m
        self.shape = (nx, ny)
        self.xs, self.ys = xs, ys
        self._graph()

    def _graph(self) -> None:
        nx, ny = self.shape
        idx = np.arange(nx * ny).reshape(nx, ny)
        rows, cols, w = [], [], []
        # Cost prefers cells far from obstacles (paths down the middle of free space).
        cost = 1.0 + 0.6 / np.maximum(self.clearance, 0.05)
        for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1)):
            ja, jb = (slice(0, ny - dy), slice(dy, ny)) if dy >= 0 else (slice(-dy, ny), slice(0, ny + dy))
            a = idx[0:nx - dx, ja]
            b = idx[dx:nx, jb]
            fa, fb = self.free.ravel()[a.ravel()], self.free.ravel()[b.ravel()]
            ok = fa & fb
            step = math.hypot(dx, dy) * self.res
            c = step * 0.5 * (cost.ravel()[a.ravel()] + cost.ravel()[b.ravel()])
            rows.append(a.ravel()[ok])
            cols.append(b.ravel()[ok])
            w.append(c[ok])
        r, c, ww = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        self.graph = coo_matrix((np.r_[ww, ww], (np.r_[r, c], np.r_[c, r])), shape=(nx * ny, nx * ny)).tocsr()

    def cell_xy(self, cell: int) -> np.ndarray:
        i, j = np.unravel_index(cell, self.shape)
        return np.array([self.xs[i], self.ys[j]])

    def clearance_at(self, xy: np.ndarray) -> np.ndarray:
        """(N,) clearance of points (bilinear on the grid), metres."""
        fx = (xy[:, 0] - self.origin[0]) / self.res - 0.5
        fy = (xy[:, 1] - self.origin[1]) / self.res - 0.5
        return ndimage.map_coordinates(self.clearance, [fx, fy], order=1, mode="nearest")


class _Visibility:
    """Fraction of an object's surface points a camera at some xy sees (ray casts)."""

    def __init__(self, scene: Scene, height_m: float, rng: np.random.Generator, n_points: int = 16) -> None:
        import open3d as o3d

        self._o3d = o3d
        self.height = height_m
        self.rs = o3d.t.geometry.RaycastingScene()
        self.geom_to_id: dict[int, int] = {}
        for part in scene.structure:
            if part.name in ("walls", "rooms_behind_doors"):
                self.rs.add_triangles(o3d.core.Tensor(np.asarray(part.mesh.vertices, np.float32)),
                                      o3d.core.Tensor(np.asarray(part.mesh.faces, np.uint32)))
        self.points: dict[int, np.ndarray] = {}
        for o in scene.objects:
            m = o.render_mesh()
            gid = self.rs.add_triangles(o3d.core.Tensor(m.vertices), o3d.core.Tensor(m.faces.astype(np.uint32)))
            self.geom_to_id[gid] = o.id
            pick = rng.choice(len(m.vertices), size=min(n_points, len(m.vertices)), replace=False)
            self.points[o.id] = m.vertices[pick]
        self.id_of = np.full(max(self.geom_to_id, default=0) + 2, -1, dtype=np.int64)
        for g, i in self.geom_to_id.items():
            self.id_of[g] = i

    def __call__(self, obj, xy: np.ndarray) -> np.ndarray:
        """(M,) visible fraction of ``obj``'s sample points from each of the (M, 2) positions."""
        if len(xy) == 0:
            return np.zeros(0)
        pts = self.points[obj.id]
        eye = np.c_[xy, np.full(len(xy), self.height)].astype(np.float32)
        d = (pts[None, :, :] - eye[:, None, :]).reshape(-1, 3)
        o = np.repeat(eye, len(pts), axis=0)
        # Aim a little short of the vertex so that the ray does not graze past it.
        hit = self.rs.cast_rays(self._o3d.core.Tensor(np.c_[o, d * 0.999].astype(np.float32)))
        gid = hit["geometry_ids"].numpy().astype(np.int64)
        gid = np.where(gid < len(self.id_of), gid, len(self.id_of) - 1)
        seen = (self.id_of[gid] == obj.id) | ~np.isfinite(hit["t_hit"].numpy()) | (hit["t_hit"].numpy() >= 1.0)
        return seen.reshape(len(xy), len(pts)).mean(axis=1)


def _viewpoints(scene: Scene, grid: _Grid, config: TrajectoryConfig, rng: np.random.Generator) -> list[tuple[int, np.ndarray | None]]:
    """(cell, look-at xy) for the objects, one viewpoint serving nearby objects it sees too."""
    free_cells = np.flatnonzero(grid.free.ravel())
    free_xy = np.stack([grid.xs[np.unravel_index(free_cells, grid.shape)[0]],
                        grid.ys[np.unravel_index(free_cells, grid.shape)[1]]], axis=1)
    # The largest connected free region is where the robot can walk.
    labels, _ = ndimage.label(grid.free)
    main = np.bincount(labels.ravel()[free_cells]).argmax()
    keep = labels.ravel()[free_cells] == main
    free_cells, free_xy = free_cells[keep], free_xy[keep]
    order = sorted(scene.objects, key=lambda o: (o.category == "clutter", o.id))
    visibility = _Visibility(scene, float(np.mean(config.camera_height_m)), rng)
    views: list[tuple[int, np.ndarray, list[int]]] = []
    lo, hi = config.view_distance_m or (UNSEEN_VIEW_DISTANCE_M if scene.name in UNSEEN else (1.1, 2.4))
    for o in order:
        c = o.box.center[:2]
        if any(o.id in ids for _, _, ids in views):
            continue
        d = np.linalg.norm(free_xy - c, axis=1)
        front = o.box.R_world_box[:2, 0]
        cosang = ((free_xy - c) @ front) / np.maximum(d, 1e-6)
        aim = float(rng.uniform(lo, hi)) if scene.name in UNSEEN else 0.5 * (lo + hi)
        target = aim + 0.25 * max(o.box.size[:2].max() - 1.0, 0.0)
        score = np.abs(d - target) - 0.6 * cosang + rng.uniform(0, 0.05, len(d))
        score[(d < lo * 0.8) | (d > hi + 1.5)] = np.inf
        if not np.isfinite(score).any():
            score = d.copy()
        # Among the best candidates, prefer the one that sees most of the object.
        cand = np.argsort(score)[:24]
        cand = cand[np.isfinite(score[cand])]
        vis = visibility(o, free_xy[cand])
        k = int(cand[np.argmin(score[cand] - 1.5 * vis)])
        cell, xy = int(free_cells[k]), free_xy[k]
        # Every not-yet-covered object within reach of this viewpoint is covered by it.
        covered = [p.id for p in order if np.linalg.norm(p.box.center[:2] - xy) < hi + 0.3 and
                   not any(p.id in ids for _, _, ids in views) and
                   np.linalg.norm(p.box.center[:2] - c) < 0.9 and
                   (p.id == o.id or visibility(p, xy[None])[0] >= 0.4)]
        views.append((cell, c, covered or [o.id]))
    out: list[tuple[int, np.ndarray | None]] = [(cell, look) for cell, look, _ in views]
    # Patrol points along a ring inside the walls, so the robot walks the whole space.
    ring = scene.floorplan.buffer(-config.patrol_inset_m, join_style="mitre")
    for g in getattr(ring, "geoms", [ring]):
        if g.is_empty or g.geom_type != "Polygon":
            continue
        line = g.exterior
        for d in np.arange(0.0, line.length, config.patrol_spacing_m):
            p = np.asarray(line.interpolate(d).coords[0])
            k = int(np.argmin(np.linalg.norm(free_xy - p, axis=1)))
            if np.linalg.norm(free_xy[k] - p) < 1.0:
                out.append((int(free_cells[k]), None))
    return out


def plan_trajectory(scene: Scene, config: TrajectoryConfig | None = None, seed: int = 0) -> Trajectory:
    """A camera trajectory through ``scene`` that looks at every object (deterministic in ``seed``)."""
    config = config or TrajectoryConfig()
    rng = np.random.default_rng([int(seed), 77])
    grid = _Grid(scene, config)
    views = _viewpoints(scene, grid, config, rng)
    if not views:
        raise ValueError(f"scene {scene.name}: no free space to walk")
    cells = [c for c, _ in views]
    dist, pred = dijkstra(grid.graph, indices=cells, return_predecessors=True)
    # Start at the viewpoint farthest along the scene's longest axis (a natural entry).
    minx, miny, maxx, maxy = scene.floorplan.bounds
    axis = 0 if maxx - minx >= maxy - miny else 1
    start = int(np.argmin([grid.cell_xy(c)[axis] for c in cells]))
    tour, left = [start], set(range(len(cells))) - {start}
    while left:
        cur = tour[-1]
        nxt = min(left, key=lambda j: dist[cur, cells[j]])
        if not np.isfinite(dist[cur, cells[nxt]]):
            log.warning("scene %s: %d viewpoints unreachable, skipped", scene.name, len(left))
            break
        tour.append(nxt)
        left.discard(nxt)
    # Stitch grid shortest paths; remember where each viewpoint lies on the path.
    path: list[np.ndarray] = [grid.cell_xy(cells[tour[0]])]
    stops = [0]
    for a, b in zip(tour[:-1], tour[1:], strict=True):
        seg = []
        node = cells[b]
        while node != cells[a] and node >= 0:
            seg.append(grid.cell_xy(node))
            node = pred[a, node]
        path.extend(seg[::-1])
        stops.append(len(path) - 1)
    raw = np.asarray(path)
    smooth = _smooth_path(raw, grid, config)
    return _drive(smooth, stops, [views[i][1] for i in tour], config, rng, scene.name)


def _smooth_path(raw: np.ndarray, grid: _Grid, config: TrajectoryConfig) -> np.ndarray:
    """Gaussian-smoothed path; points that would lose clearance stay closer to the raw path."""
    if len(raw) < 3:
        return raw.copy()
    sigma = 0.35 / config.grid_m
    sm = ndimage.gaussian_filter1d(raw, sigma, axis=0, mode="nearest")
    for _ in range(6):
        bad = grid.clearance_at(sm) < config.robot_radius_m * 0.9
        if not bad.any():
            break
        grow = ndimage.binary_dilation(bad, iterations=int(sigma))
        sm[grow] = 0.5 * (sm[grow] + raw[grow])
    return sm


def _drive(path: np.ndarray, stops: list[int], looks: list[np.ndarray | None], config: TrajectoryConfig,
           rng: np.random.Generator, name: str) -> Trajectory:
    """Time-parameterise the path: constant speed, yaw along the path, look-around at stops."""
    dt = 0.05
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    heading = np.unwrap(np.arctan2(*np.gradient(path, axis=0)[:, ::-1].T))
    heading = ndimage.gaussian_filter1d(heading, 3.0, mode="nearest")
    turn = math.radians(config.turn_rate_dps)
    t_list, xy_list, yaw_list = [], [], []
    t = 0.0
    stop_set = {k: look for k, look in zip(stops, looks, strict=True) if look is not None}
    yaw_cur = float(heading[0])
    for k in range(len(path)):
        if k in stop_set:
            look = stop_set[k]
            bearing = math.atan2(look[1] - path[k, 1], look[0] - path[k, 0])
            b = yaw_cur + float(wrap_angle(bearing - yaw_cur))
            sweep = math.radians(config.sweep_deg) * rng.uniform(0.7, 1.0) * float(rng.random() < 0.5)
            side = 1.0 if rng.random() < 0.5 else -1.0
            nxt = float(heading[min(k + 1, len(path) - 1)])
            for goal in (b, b + side * sweep, b - side * sweep, b, nxt):
                y_to = yaw_cur + float(wrap_angle(goal - yaw_cur))
                n = max(1, int(math.ceil(abs(y_to - yaw_cur) / turn / dt)))
                for a in np.linspace(yaw_cur, y_to, n + 1)[1:]:
                    t += dt
                    t_list.append(t)
                    xy_list.append(path[k])
                    yaw_list.append(a)
                yaw_cur = y_to
        if k + 1 < len(path):
            steps = max(1, int(round(seg[k] / (config.speed_mps * dt))))
            y_next = yaw_cur + float(wrap_angle(heading[k + 1] - yaw_cur))
            for f in np.linspace(0, 1, steps + 1)[1:]:
                t += seg[k] / config.speed_mps / steps
                t_list.append(t)
                xy_list.append(path[k] + f * (path[k + 1] - path[k]))
                yaw_list.append(yaw_cur + f * (y_next - yaw_cur))
            yaw_cur = y_next
    times = np.r_[0.0, np.asarray(t_list)]
    xy = np.vstack([path[:1], np.asarray(xy_list)]) if xy_list else path[:1]
    yaw = np.r_[float(heading[0]), np.asarray(yaw_list)] if yaw_list else np.array([float(heading[0])])
    yaw = np.unwrap(yaw)
    # Rate-limit the yaw (corners of the grid path), then smooth it.
    max_step = turn * 1.2
    for i in range(1, len(yaw)):
        step = max_step * max(times[i] - times[i - 1], 1e-9)
        yaw[i] = yaw[i - 1] + np.clip(yaw[i] - yaw[i - 1], -step, step)
    yaw = ndimage.gaussian_filter1d(yaw, 0.25 / dt, mode="nearest")
    duration = float(times[-1])
    if config.frames is not None:
        n = max(1, int(config.frames))
        fps = (n - 1) / duration if n > 1 and duration > 0 else 1.0
    else:
        fps = config.fps or (TARGET_FRAMES.get(name, 200) - 1) / max(duration, 1e-6)
        n = int(math.floor(duration * fps)) + 1
    stamps = np.arange(n) / fps
    fx = np.interp(stamps, times, xy[:, 0])
    fy = np.interp(stamps, times, xy[:, 1])
    fyaw = np.interp(stamps, times, yaw)
    h = rng.uniform(*config.camera_height_m)
    pitch = math.radians(rng.uniform(*config.pitch_up_deg))
    poses = np.empty((n, 4, 4))
    phase = rng.uniform(0, 2 * math.pi, 3)
    for i, ts in enumerate(stamps):
        z, p, r = h, pitch, 0.0
        if config.gait:
            z += 0.008 * math.sin(2 * math.pi * 2.2 * ts + phase[0])
            p += math.radians(0.8) * math.sin(2 * math.pi * 1.1 * ts + phase[1])
            r = math.radians(0.8) * math.sin(2 * math.pi * 1.1 * ts + phase[2])
        poses[i] = camera_pose(fx[i], fy[i], z, fyaw[i], p, r)
    log.info("trajectory %s: %.1f m, %.0f s, %d frames at %.2f Hz", name, float(seg.sum()), duration, n, fps)
    return Trajectory(T_world_cam=poses, stamps=stamps, fps=float(fps), path_xy=path)
