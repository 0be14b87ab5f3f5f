"""Coverage simulation in the synthetic worlds: drive the robot along a plan and render what it sees.

The robot follows the path at its camera height and pitch; along each straight piece
it looks where it drives, at a corner it turns in place, at a waypoint it turns to the
waypoint's heading and then to the next piece. Every ``step_m`` of travel and every
``turn_step_deg`` of turning the synthetic renderer (:class:`assetmap.synth.render.SceneRenderer`)
draws a depth image; its floor pixels within the camera's range mark the floor cells
seen (glass shows no depth, as on a real depth camera).

Reported against the scene's ground truth: the share of the free floor (floor plan
minus every object footprint) observed, the path length, backtracking (the share of
the path, sampled every 5 cm, that re-enters a ``revisit_cell_m`` cell it had left
before), and collisions (path samples closer than the robot radius to ground-truth
object geometry below robot height, or outside the floor plan; ``box_collisions``
counts them against the objects' whole box footprints instead, a stricter measure).
"""

from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass

import numpy as np

from assetmap.planning.coverage import CameraModel

log = logging.getLogger(__name__)


@dataclass
class SimulationConfig:
    """How the synthetic robot drives and what counts as seen."""

    step_m: float = 0.25
    """Render a view every this much travel, metres."""
    turn_step_deg: float = 20.0
    """... and every this much turning in place, degrees."""
    image_scale: float = 0.5
    """Render at this fraction of 640x480 (same field of view)."""
    eval_cell_m: float = 0.05
    """Cell side of the floor the coverage is measured on, metres."""
    floor_tolerance_m: float = 0.03
    """Depth points this close to the floor are floor, metres."""
    revisit_cell_m: float = 0.5
    """Cell side for backtracking, metres."""
    robot_radius_m: float = 0.3
    """Radius of the robot for collisions, metres."""
    robot_height_m: float = 0.8
    """Height of the robot: only object geometry below it can be hit, metres."""
    collision_tolerance_m: float = 0.02
    """A path sample closer than robot_radius_m - this to an obstacle collides, metres."""


@dataclass
class SimulationReport:
    """What the simulated robot saw and did (see the module docstring)."""

    observed_fraction: float
    observed_m2: float
    free_m2: float
    path_length_m: float
    backtracking_share: float
    collisions: int
    collision_length_m: float
    min_clearance_m: float
    box_collisions: int
    frames: int

    def to_dict(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(self).items()}


def robot_poses(path_xy: np.ndarray, waypoint_index: list[int], waypoint_yaw: list[float],
                step_m: float, turn_step_deg: float) -> np.ndarray:
    """(K, 3) x, y, yaw of the views rendered along a path (see the module docstring)."""
    p = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    turn = math.radians(turn_step_deg)
    at_wp = dict(zip(waypoint_index, waypoint_yaw, strict=True))
    seg = np.diff(p, axis=0)
    length = np.linalg.norm(seg, axis=1)
    heading = np.arctan2(seg[:, 1], seg[:, 0])
    out: list[tuple[float, float, float]] = []
    yaw = float(heading[0]) if len(heading) and length[0] > 0 else float(at_wp.get(0, 0.0))

    def turn_to(x: float, y: float, goal: float) -> float:
        nonlocal yaw
        d = math.remainder(goal - yaw, 2 * math.pi)
        n = int(math.ceil(abs(d) / turn))
        for k in range(1, n + 1):
            out.append((x, y, yaw + d * k / n))
        yaw = yaw + d
        return yaw

    out.append((float(p[0, 0]), float(p[0, 1]), yaw))
    for k in range(len(p)):
        x, y = float(p[k, 0]), float(p[k, 1])
        if k in at_wp and at_wp[k] is not None:
            turn_to(x, y, float(at_wp[k]))
        if k == len(p) - 1 or length[k] < 1e-9:
            continue
        turn_to(x, y, float(heading[k]))
        n = max(1, int(math.ceil(length[k] / step_m)))
        for j in range(1, n + 1):
            q = p[k] + seg[k] * (j / n)
            out.append((float(q[0]), float(q[1]), yaw))
    return np.asarray(out)


def backtracking_share(path_xy: np.ndarray, cell_m: float = 0.5, sample_m: float = 0.05) -> float:
    """Share of a path's length that re-enters a cell it had left before."""
    p = np.asarray(path_xy, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return 0.0
    samples = _resample(p, sample_m)
    cells = [tuple(c) for c in np.floor(samples / cell_m).astype(np.int64)]
    visited: set[tuple[int, int]] = set()
    revisit = 0
    prev = None
    again = False
    for c in cells:
        if c != prev:  # entering a cell: a revisit when it was visited (and left) before
            again = c in visited
            visited.add(c)
        revisit += again
        prev = c
    return revisit / len(cells)


def _resample(p: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.r_[0.0, np.cumsum(seg)]
    if s[-1] <= 0:
        return p[:1]
    t = np.arange(0.0, s[-1] + 1e-9, step)
    return np.stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])], axis=1)


def free_floor(scene, cell_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The ground-truth free floor of a synthetic scene: (2,) origin and (nx, ny) bool cells
    whose centre is inside the floor plan and outside every object footprint."""
    from shapely import contains_xy

    minx, miny, maxx, maxy = scene.floorplan.bounds
    origin = np.array([minx, miny])
    nx, ny = int(math.ceil((maxx - minx) / cell_m)), int(math.ceil((maxy - miny) / cell_m))
    gx, gy = np.meshgrid(minx + (np.arange(nx) + 0.5) * cell_m, miny + (np.arange(ny) + 0.5) * cell_m, indexing="ij")
    free = contains_xy(scene.floorplan, gx, gy)
    for fp in scene.obstacle_footprints():
        free &= ~contains_xy(fp, gx, gy)
    return origin, free


def _footprint_below(obj, height_m: float):
    """The floor-plane shadow of an object's mesh below ``height_m`` (a shapely geometry), or None."""
    import trimesh
    from shapely import polygons, unary_union

    mesh = obj.mesh_world()
    part = trimesh.intersections.slice_mesh_plane(mesh, plane_normal=[0, 0, -1], plane_origin=[0, 0, height_m])
    if part is None or len(part.faces) == 0:
        return None
    tri = np.asarray(part.vertices)[np.asarray(part.faces)][:, :, :2]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    tri = tri[area > 1e-10]
    if not len(tri):  # only vertical faces: their edges are the shadow
        from shapely import MultiPoint

        return MultiPoint(np.asarray(part.vertices)[:, :2]).convex_hull
    return unary_union(polygons(tri)).buffer(0)


def simulate_coverage(scene, path_xy: np.ndarray, waypoint_index: list[int], waypoint_yaw: list[float],
                      camera: CameraModel | None = None, config: SimulationConfig | None = None) -> SimulationReport:
    """Drive a plan through a synthetic scene and measure coverage, backtracking and collisions.

    Args:
        scene: a :class:`assetmap.synth.scenes.Scene`.
        path_xy: (M, 2) the plan's path, world metres.
        waypoint_index: index in ``path_xy`` of each waypoint.
        waypoint_yaw: heading of each waypoint, radians.
        camera: the robot's camera (height, pitch, range).
        config: rendering and measuring options.
    """
    import shapely
    from shapely.geometry import box as shapely_box
    from shapely.ops import unary_union

    from assetmap.geometry.camera import CameraIntrinsics, pixel_rays
    from assetmap.synth.render import SceneRenderer
    from assetmap.synth.trajectory import camera_pose

    camera = camera or CameraModel()
    cfg = config or SimulationConfig()
    K = CameraIntrinsics.realsense_d435().scaled(cfg.image_scale)
    renderer = SceneRenderer(scene.render_meshes(), K)
    origin, free = free_floor(scene, cfg.eval_cell_m)
    seen = np.zeros_like(free)
    poses = robot_poses(path_xy, waypoint_index, waypoint_yaw, cfg.step_m, cfg.turn_step_deg)
    pitch = math.radians(camera.pitch_up_deg)
    nx, ny = free.shape
    rays = pixel_rays(K).reshape(-1, 3).astype(np.float32)  # z = 1: depth scales them
    for x, y, yaw in poses:
        T = camera_pose(x, y, camera.height_m, yaw, pitch)
        r = renderer.render(T)
        d = np.where(r.glass, 0.0, r.depth_m).ravel()
        ok = d > 0
        rc, dc = rays[ok], d[ok]
        # Element-wise products (matrix products through BLAS spin threads on shared cores).
        w = [T[k, 0] * rc[:, 0] * dc + T[k, 1] * rc[:, 1] * dc + T[k, 2] * dc + T[k, 3] for k in range(3)]
        near = (w[0] - x) ** 2 + (w[1] - y) ** 2 <= camera.range_m ** 2
        floor = near & (np.abs(w[2]) <= cfg.floor_tolerance_m)
        ij = np.floor((np.stack([w[0][floor], w[1][floor]], axis=1) - origin) / cfg.eval_cell_m).astype(np.int64)
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        seen[ij[ok, 0], ij[ok, 1]] = True
    area = cfg.eval_cell_m ** 2
    free_m2 = float(free.sum() * area)
    observed_m2 = float((seen & free).sum() * area)

    # Collisions against the ground truth: the objects' geometry below robot height and
    # everything outside the floor plan (and, stricter, the objects' whole box footprints).
    minx, miny, maxx, maxy = scene.floorplan.bounds
    outside = shapely_box(minx - 5, miny - 5, maxx + 5, maxy + 5).difference(scene.floorplan)
    samples = _resample(np.asarray(path_xy, float).reshape(-1, 2), 0.05)
    low = [fp for o in scene.objects if (fp := _footprint_below(o, cfg.robot_height_m)) is not None]

    def clearance_to(geoms: list) -> np.ndarray:
        obstacles = unary_union(geoms)
        d = shapely.distance(obstacles, shapely.points(samples))
        return np.where(shapely.contains_xy(obstacles, samples[:, 0], samples[:, 1]), 0.0, d)

    limit = cfg.robot_radius_m - cfg.collision_tolerance_m
    clearance = clearance_to([outside, *low])
    hits = clearance < limit
    box_hits = clearance_to([outside, *scene.obstacle_footprints()]) < limit
    from assetmap.planning.paths import polyline_length

    return SimulationReport(
        observed_fraction=observed_m2 / free_m2 if free_m2 > 0 else 0.0,
        observed_m2=observed_m2, free_m2=free_m2,
        path_length_m=polyline_length(path_xy),
        backtracking_share=backtracking_share(path_xy, cfg.revisit_cell_m),
        collisions=int(hits.sum()), collision_length_m=float(hits.sum() * 0.05),
        min_clearance_m=float(clearance.min()) if len(clearance) else math.inf,
        box_collisions=int(box_hits.sum()),
        frames=len(poses),
    )
