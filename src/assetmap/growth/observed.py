"""An asset made from observation: the CPU default generator (``observed``).

From a slot's fused surface points, their normals and the views that saw them:

1. **frame**: the footprint's axes and the side facing the cameras give the asset frame
   (:mod:`assetmap.growth.canonical`); everything below is done in it.
2. **mirror**: for each horizontal axis, the plane about which the reflected points best
   overlap the observed ones; the reflection completes the unseen half where it is
   supported (enough overlap), fills in without lengthening the object, and is not
   contradicted (no reflected point in space a view saw through).
3. **carve**: a voxel grid over the points' box, extruded down to the floor, keeps every
   voxel no view saw through (space carving against the keyframe depth) and every
   voxel next to an observed point; unseen sides (the back against a wall, the
   underside, the hidden half) stay solid, seen free space goes.
4. **surface**: screened Poisson reconstruction (Open3D) of the observed points with
   their normals plus samples of the carved solid's faces where nothing was observed
   (the completed sides), cropped to the grid: a closed surface through the
   observations.
5. **clean**: decimated to the face budget (quadric), small pieces dropped, colours
   from the nearest observed point.

The mesh comes back in the world frame with the asset frame it was built in
(``GeneratedMesh.info["T_world_asset"]``); it keeps the observations' true scale.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy import ndimage
from scipy.spatial import cKDTree

from assetmap.growth.canonical import canonical_frame
from assetmap.growth.collider import box_parts
from assetmap.growth.protocol import GeneratedMesh, GenerationError, Observation, View

log = logging.getLogger(__name__)


@dataclass
class ObservedMesherConfig:
    """How a mesh is made from a slot's observations."""

    voxel_m: float = 0.02
    """Resolution of the carved solid, metres (coarsened for large objects, see max_voxels)."""
    max_voxels: int = 100_000
    """Most voxels in the carving grid (the voxel grows for large objects: the cost bound)."""
    carve_margin_m: float = 0.02
    """A voxel is seen through when a view's depth lies this far behind it (plus range_margin)."""
    range_margin: float = 0.01
    """... plus this fraction of its distance from the camera (depth noise grows with range)."""
    min_free_views: int = 1
    """Views that must have seen through a voxel for it to be carved away."""
    keep_near_m: float = 0.025
    """Voxels whose centre is this close to an observed point are never carved, metres."""
    extrude_to_floor: bool = True
    """Extend the solid down to the floor wherever no view saw under the object."""
    min_weight_share: float = 0.3
    """Points fused from fewer observations than this share of the median are dropped (flying
    pixels at depth edges, seen in a few frames only)."""
    wall_margin_m: float = 0.03
    """Points this close to a wall plane, facing the room like it, are wall, not object, metres."""
    extend_to_wall_m: float = 1.0
    """Extend the solid back to a wall behind the object when its observed back is at most
    this far from it (the unseen space between stays solid unless a view saw through it)."""
    min_wall_gap_m: float = 0.1
    """... and at least this far (a back observed closer to the wall is taken as it is)."""
    mirror: bool = True
    """Complete the unseen half by reflection about a vertical plane where the points support it."""
    mirror_min_overlap: float = 0.4
    """Least share of reflected points landing on observed ones for a plane to be a symmetry plane."""
    mirror_max_conflict: float = 0.05
    """Most share of the new reflected points lying in space a view saw through."""
    mirror_min_added: float = 0.05
    """Reflect only if it adds at least this share of new points (else nothing is unseen)."""
    mirror_max_stretch: float = 0.1
    """... and if the new points lengthen the object along the plane's normal by at most this
    share of its observed length."""
    poisson_depth: int = 6
    """Deepest octree level of the Poisson reconstruction (6: 64 cells across the object's box)."""
    poisson_cell_m: float = 0.03
    """Finest octree cell wanted, metres: a small object gets a shallower octree than
    poisson_depth (the fused points are 3 cm apart; finer cells only cost time)."""
    poisson_point_weight: float = 16.0
    """Screening weight of the points in the Poisson reconstruction: higher keeps the surface
    closer to the observed points (2 is Open3D's default, which smooths them away)."""
    normal_radius_m: float = 0.06
    """Observed normals are re-estimated from the points within this radius (oriented like the
    fused ones: smoother than the TSDF's gradient on thin parts); 0 keeps the fused normals."""
    face_samples: int = 1
    """Samples per face of the carved solid given to the reconstruction (1 or 4)."""
    smooth_iterations: int = 5
    """Taubin smoothing iterations of the reconstructed surface (0: none)."""
    max_faces: int = 5000
    """Face budget of the mesh (quadric decimation)."""
    min_points: int = 50
    """Fewest observed points to make a mesh from."""
    max_views: int = 32
    """Most views used for carving (those nearest the object)."""
    max_range_m: float = 6.0
    """Views farther than this from the object are not used for carving, metres."""

    def __post_init__(self) -> None:
        if not (self.voxel_m > 0 and self.carve_margin_m >= 0 and self.max_faces >= 100):
            raise ValueError("ObservedMesherConfig: voxel_m > 0, carve_margin_m >= 0 and max_faces >= 100 needed")
        if not 4 <= self.poisson_depth <= 11:
            raise ValueError(f"ObservedMesherConfig.poisson_depth must be in 4..11, got {self.poisson_depth}")
        if not (self.poisson_cell_m > 0 and self.poisson_point_weight >= 0):
            raise ValueError("ObservedMesherConfig: poisson_cell_m > 0 and poisson_point_weight >= 0 needed")


class ObservedMesher:
    """The ``observed`` generator (see the module docstring)."""

    name = "observed"
    needs_images = False

    def __init__(self, config: ObservedMesherConfig | None = None):
        self.config = config or ObservedMesherConfig()

    @classmethod
    def availability(cls, config):
        from assetmap.backends import Availability

        return Availability(True)

    @classmethod
    def from_config(cls, config, context) -> ObservedMesher:
        return cls(config.growth.observed)

    def generate(self, observation: Observation) -> GeneratedMesh:
        """A closed mesh of the observed object in the world frame (see the module docstring)."""
        cfg = self.config
        obs = observation
        t0 = time.perf_counter()
        if obs.n_points < cfg.min_points:
            raise GenerationError(f"slot {obs.slot_id}: {obs.n_points} points, need {cfg.min_points} to make a mesh")
        on_wall = _wall_points(obs, cfg.wall_margin_m)
        on_wall |= obs.weights < cfg.min_weight_share * float(np.median(obs.weights))
        if np.count_nonzero(~on_wall) < cfg.min_points:
            raise GenerationError(f"slot {obs.slot_id}: {np.count_nonzero(~on_wall)} points off the walls, "
                                  f"need {cfg.min_points}")
        world = obs.points_world[~on_wall].astype(np.float64)
        T = canonical_frame(world, obs.floor_z, obs.camera_positions() if obs.views else None,
                            obs.normals_world[~on_wall])
        T = _snap_to_wall(T, world, obs.walls, cfg.extend_to_wall_m)
        R, t = T[:3, :3], T[:3, 3]
        pts = (world - t) @ R
        nrm = obs.normals_world[~on_wall].astype(np.float64) @ R
        cols = obs.colors[~on_wall]
        views = _nearby_views(obs.views, T, pts, cfg)
        carve = _Carver(views, T, cfg)

        lo, hi = np.percentile(pts, 0.5, axis=0), np.percentile(pts, 99.5, axis=0)
        keep = np.all((pts >= lo - cfg.voxel_m) & (pts <= hi + cfg.voxel_m), axis=1)
        pts, nrm, cols = pts[keep], nrm[keep], cols[keep]
        mirrored = []
        if cfg.mirror:
            for _ in range(2):
                found = _mirror(pts, carve, cfg, exclude=[m["axis"] for m in mirrored])
                if found is None:
                    break
                axis, offset, added, overlap, conflict = found
                new = pts[added].copy()
                new[:, axis] = 2 * offset - new[:, axis]
                flip = nrm[added].copy()
                flip[:, axis] *= -1
                pts, nrm, cols = np.vstack([pts, new]), np.vstack([nrm, flip]), np.vstack([cols, cols[added]])
                mirrored.append({"axis": "xy"[axis], "offset_m": round(float(offset), 4), "added": int(len(new)),
                                 "overlap": round(float(overlap), 3), "conflict": round(float(conflict), 3)})
        n_observed = int(np.count_nonzero(keep))
        lo, hi = pts.min(0), pts.max(0)
        if cfg.extrude_to_floor:
            lo[2] = min(lo[2], 0.0)
        back = _wall_behind(obs.walls, T, lo, hi)
        extended = back is not None and cfg.min_wall_gap_m <= lo[0] - back <= cfg.extend_to_wall_m
        if extended:
            lo[0] = back + 0.01

        solid, origin, voxel = self._carve(pts, carve, lo, hi)
        if not solid.any():
            raise GenerationError(f"slot {obs.slot_id}: the views saw through every voxel of its box")
        mesh = self._surface(pts, nrm, solid, origin, voxel)
        mesh = _colour(mesh, pts, cols)
        mesh.apply_transform(T)
        parts = box_parts(solid, origin, voxel)
        for p in parts:
            p.apply_transform(T)
        info = {
            "T_world_asset": T.tolist(), "voxel_m": round(float(voxel), 4), "views": len(views),
            "points": n_observed, "dropped_points": int(on_wall.sum()), "extended_to_wall": bool(extended),
            "mirrored": mirrored, "solid_voxels": int(solid.sum()),
            "watertight": bool(mesh.is_watertight), "faces": int(len(mesh.faces)), "collider_parts": len(parts),
            "seconds": round(time.perf_counter() - t0, 3),
        }
        log.debug("slot %d: observed mesh %s", obs.slot_id, info)
        return GeneratedMesh(mesh, self.name, info, parts, metric=True)

    # --- steps ----------------------------------------------------------------------

    def _carve(self, pts: np.ndarray, carve: _Carver, lo: np.ndarray,
               hi: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(X, Y, Z) bool solid over the asset-frame box ``lo``-``hi``, the grid's origin
        (centre of voxel 0, asset frame) and the voxel size."""
        cfg = self.config
        span = np.maximum(hi - lo, 1e-3)
        voxel = max(cfg.voxel_m, float(np.cbrt(np.prod(span) / cfg.max_voxels)))
        dims = np.ceil(span / voxel).astype(int) + 1
        origin = lo + (span - (dims - 1) * voxel) / 2
        ijk = np.stack(np.meshgrid(*[np.arange(d) for d in dims], indexing="ij"), -1).reshape(-1, 3)
        centres = origin + ijk * voxel
        near = np.isfinite(cKDTree(pts).query(centres, distance_upper_bound=max(cfg.keep_near_m, 0.75 * voxel))[0])
        free = np.zeros(len(centres), bool)
        test = ~near
        free[test] = carve.free_views(centres[test], stop_at=cfg.min_free_views) >= cfg.min_free_views
        solid = (~free).reshape(dims)
        if cfg.extrude_to_floor:
            # The layers just above the floor cannot be carved (the floor's depth is within
            # the carving margin of them, at 2 m): they are solid under solid only.
            band = int(np.ceil((cfg.carve_margin_m + 2.0 * cfg.range_margin) / voxel))
            low = np.flatnonzero(origin[2] + np.arange(dims[2]) * voxel < lo[2] + band * voxel)
            if 0 < len(low) and low[-1] + 2 < dims[2]:
                above = solid[:, :, low[-1] + 1] | solid[:, :, low[-1] + 2]
                near3 = near.reshape(dims)
                for k in low:
                    solid[:, :, k] &= above | near3[:, :, k]
        # Only what connects to the observations is the object.
        labels, n = ndimage.label(solid)
        if n > 1:
            hit = np.unique(labels.reshape(-1)[near])
            hit = hit[hit > 0]
            sizes = ndimage.sum_labels(solid, labels, hit)
            big = hit[sizes >= 0.05 * sizes.max()] if len(hit) else hit
            solid = np.isin(labels, big)
        return solid, origin, voxel

    def _surface(self, pts: np.ndarray, nrm: np.ndarray, solid: np.ndarray, origin: np.ndarray,
                 voxel: float) -> trimesh.Trimesh:
        """Poisson surface through the observed points and the carved solid's unobserved faces."""
        import open3d as o3d

        cfg = self.config
        face_pts, face_nrm = _solid_faces(solid, origin, voxel, cfg.face_samples)
        # Only faces away from every observed point complete the surface.
        far = ~np.isfinite(cKDTree(pts).query(face_pts, distance_upper_bound=1.5 * voxel)[0])
        has = np.linalg.norm(nrm, axis=1) > 0.5
        obs_pts, obs_nrm = pts[has], nrm[has]
        if cfg.normal_radius_m > 0 and len(obs_pts) >= 10:
            est = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(obs_pts))
            est.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius_m, max_nn=30))
            fitted = np.asarray(est.normals)
            obs_nrm = fitted * np.where(np.sum(fitted * obs_nrm, axis=1) < 0, -1.0, 1.0)[:, None]
        P = np.vstack([obs_pts, face_pts[far]])
        N = np.vstack([obs_nrm, face_nrm[far]])
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
        pcd.normals = o3d.utility.Vector3dVector(N)
        scale = 1.1
        span = float(np.max(np.ptp(P, axis=0)))
        depth = int(np.clip(np.ceil(np.log2(scale * span / cfg.poisson_cell_m)), 4, cfg.poisson_depth))
        # full_depth 3: the octree is complete to 8 cells a side only, adaptive below (the
        # same surface as Open3D's default of 5, a third faster).
        mesh, _ = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(
            pcd, depth=depth, scale=scale, linear_fit=False, n_threads=1, full_depth=3,
            point_weight=cfg.poisson_point_weight)
        # The surface's small closed bubbles (where the octree was sparse) go first.
        raw = _largest_parts(trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.triangles), process=True))
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(raw.vertices), o3d.utility.Vector3iVector(raw.faces))
        if cfg.smooth_iterations > 0:
            mesh = mesh.filter_smooth_taubin(number_of_iterations=cfg.smooth_iterations)
        # Clamp (not crop) to the grid's box, the base onto the floor: the surface stays closed.
        lo = origin - voxel / 2
        hi = origin + (np.array(solid.shape) - 1) * voxel + voxel / 2
        if cfg.extrude_to_floor:
            lo[2] = max(lo[2], 0.0)
        mesh.vertices = o3d.utility.Vector3dVector(np.clip(np.asarray(mesh.vertices), lo, hi))
        if len(mesh.triangles) > cfg.max_faces:
            mesh = mesh.simplify_quadric_decimation(cfg.max_faces)
        mesh.remove_degenerate_triangles()
        mesh.remove_duplicated_triangles()
        mesh.remove_duplicated_vertices()
        mesh.remove_non_manifold_edges()
        mesh.remove_unreferenced_vertices()
        out = _largest_parts(trimesh.Trimesh(np.asarray(mesh.vertices), np.asarray(mesh.triangles), process=True))
        if len(out.faces) < 4:
            raise GenerationError("the surface reconstruction left no mesh")
        if not out.is_watertight:
            out = _close(out)
        if len(out.faces) > cfg.max_faces:  # the hole filling added faces
            out = _within_budget(out, cfg.max_faces)
        if not out.is_winding_consistent:  # the face walk costs 0.1 s; Poisson's winding is consistent
            trimesh.repair.fix_winding(out)
        trimesh.repair.fix_inversion(out)
        return out


def _within_budget(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    """``mesh`` decimated to ``max_faces`` again, with a lower target where the decimation
    stops short of it (it refuses collapses that would fold the surface); a closed mesh
    stays closed. The input, with a warning, when no try gets there."""
    import open3d as o3d

    target = max_faces
    for _ in range(3):
        m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(mesh.vertices), o3d.utility.Vector3iVector(mesh.faces))
        m = m.simplify_quadric_decimation(target)
        out = trimesh.Trimesh(np.asarray(m.vertices), np.asarray(m.triangles), process=True)
        if len(out.faces) <= max_faces and (out.is_watertight or not mesh.is_watertight):
            return out
        target = int(target * 0.8)
    log.warning("observed mesh: %d faces, over the budget of %d", len(mesh.faces), max_faces)
    return mesh


def _close(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """``mesh`` with its holes filled where that closes it (Open3D's hole filling, then
    trimesh's); the input when neither does."""
    import open3d as o3d

    t = o3d.t.geometry.TriangleMesh(o3d.core.Tensor(np.asarray(mesh.vertices, np.float64)),
                                    o3d.core.Tensor(np.asarray(mesh.faces, np.int64)))
    filled = t.fill_holes(hole_size=1.0)
    out = trimesh.Trimesh(filled.vertex.positions.numpy(), filled.triangle.indices.numpy(), process=True)
    if out.is_watertight:
        return out
    trimesh.repair.fill_holes(out)
    return out if out.is_watertight else mesh


# --- carving ---------------------------------------------------------------------------


class _Carver:
    """Counts, for points in the asset frame, the views that saw through them."""

    def __init__(self, views: list[View], T_world_asset: np.ndarray, config: ObservedMesherConfig):
        self.views = views
        self.T = T_world_asset
        self.config = config
        self._nearest: list[np.ndarray] | None = None

    def nearest_depths(self) -> list[np.ndarray]:
        """Each view's nearest valid depth in a 5 x 5 window (0 where none): a point is seen
        through only where its neighbours' rays passed behind it too (thin parts, a pixel
        of position error)."""
        if self._nearest is None:
            from scipy.ndimage import minimum_filter

            out = []
            for v in self.views:
                d = np.where(v.depth_m > 0, v.depth_m, np.inf)
                near = minimum_filter(d, size=5, mode="nearest")
                out.append(np.where(np.isfinite(near), near, 0.0).astype(np.float32))
            self._nearest = out
        return self._nearest

    def free_views(self, local: np.ndarray, robust: bool = False, stop_at: int | None = None) -> np.ndarray:
        """(N,) int32: views whose depth lies behind each (N, 3) asset-frame point
        (``robust``: the nearest depth around its pixel, :meth:`nearest_depths`); with
        ``stop_at``, a point stops being tested once that many views saw through it."""
        cfg = self.config
        depths = self.nearest_depths() if robust else [v.depth_m for v in self.views]
        world = local @ self.T[:3, :3].T + self.T[:3, 3]
        count = np.zeros(len(world), np.int32)
        active = np.arange(len(world))
        for v, depth in zip(self.views, depths, strict=True):
            if not len(active):
                break
            cam = (world[active] - v.T_world_cam[:3, 3]) @ v.T_world_cam[:3, :3]
            z = cam[:, 2]
            front = z > 0.1
            if not front.any():
                continue
            h, w = v.depth_m.shape
            zf = z[front]
            u = np.floor(v.K[0, 0] * cam[front, 0] / zf + v.K[0, 2] + 0.5).astype(np.int64)
            r = np.floor(v.K[1, 1] * cam[front, 1] / zf + v.K[1, 2] + 0.5).astype(np.int64)
            inside = (u >= 0) & (u < w) & (r >= 0) & (r < h)
            d = np.zeros(len(zf), np.float32)
            d[inside] = depth[r[inside], u[inside]]
            through = (d > 0) & (d > zf + cfg.carve_margin_m + cfg.range_margin * zf)
            count[active[np.flatnonzero(front)[through]]] += 1
            if stop_at is not None:
                active = active[count[active] < stop_at]
        return count


def _wall_points(obs: Observation, margin_m: float) -> np.ndarray:
    """(N,) bool: the observation's points on a wall plane (close to it, facing the room like it)."""
    out = np.zeros(obs.n_points, bool)
    has_normal = np.linalg.norm(obs.normals_world, axis=1) > 0.5
    for plane in obs.walls:
        n, d = plane[:3], plane[3]
        dist = obs.points_world @ n + d
        facing = (obs.normals_world @ n > 0.7) | ~has_normal
        out |= (np.abs(dist) < margin_m) & facing
    return out


def _snap_to_wall(T: np.ndarray, world: np.ndarray, walls: np.ndarray, reach_m: float,
                  max_deg: float = 15.0) -> np.ndarray:
    """``T`` turned to the nearest wall within ``reach_m`` of the points whose direction is
    within ``max_deg`` of one of its axes (furniture stands square to the wall it is by)."""
    best = None
    for plane in walls:
        dist = float(np.min(np.abs(world @ plane[:3] + plane[3])))
        if dist > reach_m:
            continue
        wall_yaw = np.arctan2(plane[1], plane[0])
        yaw = np.arctan2(T[1, 0], T[0, 0])
        delta = (wall_yaw - yaw + np.pi / 4) % (np.pi / 2) - np.pi / 4
        if abs(np.degrees(delta)) <= max_deg and (best is None or dist < best[0]):
            best = (dist, delta)
    if best is None:
        return T
    from assetmap.growth.canonical import frame_of

    yaw = float(np.arctan2(T[1, 0], T[0, 0]) + best[1])
    return frame_of(world, float(T[2, 3]), yaw)


def _wall_behind(walls: np.ndarray, T: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float | None:
    """Asset-frame x of the nearest wall behind the object's box (a wall facing the way the
    asset's front does), or None."""
    R, t = T[:3, :3], T[:3, 3]
    centre = (lo + hi) / 2
    best = None
    for plane in walls:
        n_local = R.T @ plane[:3]
        if n_local[0] < 0.9:
            continue
        d_local = plane[3] + plane[:3] @ t
        # The wall's x at the box centre's (y, z).
        x = -(d_local + n_local[1] * centre[1] + n_local[2] * centre[2]) / n_local[0]
        if x < centre[0] and (best is None or x > best):
            best = float(x)
    return best


def _nearby_views(views: list[View], T: np.ndarray, local: np.ndarray, cfg: ObservedMesherConfig) -> list[View]:
    """The views (at most ``max_views``, nearest first) that have the object in front of them."""
    centre = T[:3, :3] @ ((local.min(0) + local.max(0)) / 2) + T[:3, 3]
    scored = []
    for i, v in enumerate(views):
        d = float(np.linalg.norm(v.T_world_cam[:3, 3] - centre))
        forward = v.T_world_cam[:3, 2]
        if d <= cfg.max_range_m and float(forward @ (centre - v.T_world_cam[:3, 3])) > 0:
            scored.append((d, i))
    scored.sort()
    return [views[i] for _, i in scored[: cfg.max_views]]


def _mirror(pts: np.ndarray, carve: _Carver, cfg: ObservedMesherConfig,
            exclude: list[str]) -> tuple[int, float, np.ndarray, float, float] | None:
    """The best supported vertical symmetry plane: (axis, offset, indices of the points whose
    reflection is new, overlap, conflict), or None.

    Planes across each horizontal axis (in the middle 60 % of the points' extent) are
    ranked by how much of their reflection lands on observed points; the best few of each
    axis are tried in that order, and the first taken whose overlap is high enough, that
    adds enough new points without lengthening the object, and whose new points do not lie
    in space a view saw through.
    """
    tree = cKDTree(pts)
    tol = 1.5 * cfg.voxel_m
    sample = pts[:: max(1, len(pts) // 600)]
    planes = []
    spans: dict[int, tuple[float, float]] = {}  # the points' 2nd-98th percentile along each axis
    for axis in (0, 1):
        if "xy"[axis] in exclude:
            continue
        lo, hi = np.percentile(pts[:, axis], [2, 98])
        if hi - lo < 4 * cfg.voxel_m:
            continue
        spans[axis] = (lo, hi)
        for offset in np.arange(lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo) + 1e-9, cfg.voxel_m / 2):
            ref = sample.copy()
            ref[:, axis] = 2 * offset - ref[:, axis]
            overlap = float(np.mean(np.isfinite(tree.query(ref, distance_upper_bound=tol)[0])))
            if overlap >= cfg.mirror_min_overlap:
                planes.append((overlap, axis, float(offset)))
    # The planes best supported first (local maxima of the overlap, a few per axis).
    planes.sort(key=lambda p: (-p[0], p[1], p[2]))
    tried: dict[int, list[float]] = {0: [], 1: []}
    complete: set[int] = set()
    for overlap, axis, offset in planes:
        if axis in complete or len(tried[axis]) >= 4 or any(abs(offset - o) < cfg.voxel_m for o in tried[axis]):
            continue
        tried[axis].append(offset)
        ref = pts.copy()
        ref[:, axis] = 2 * offset - ref[:, axis]
        added = np.flatnonzero(~np.isfinite(tree.query(ref, distance_upper_bound=tol)[0]))
        if len(added) < cfg.mirror_min_added * len(pts):
            # The best supported plane across this axis finds nothing unseen: the points
            # already span the object along it (a plane off centre would only stretch it).
            complete.add(axis)
            continue
        lo, hi = spans[axis]
        stretch = max(lo - np.percentile(ref[added, axis], 2), np.percentile(ref[added, axis], 98) - hi, 0.0)
        if stretch > cfg.mirror_max_stretch * (hi - lo):
            log.debug("mirror about %s = %.3f rejected: it stretches the object by %.2f m", "xy"[axis], offset, stretch)
            continue
        conflict = float(np.mean(carve.free_views(ref[added], robust=True) >= 1))
        if conflict > cfg.mirror_max_conflict:
            log.debug("mirror about %s = %.3f rejected: %.0f %% of the reflection in seen free space",
                      "xy"[axis], offset, 100 * conflict)
            continue
        return axis, offset, added, overlap, conflict
    return None


# --- surface ---------------------------------------------------------------------------


def _solid_faces(solid: np.ndarray, origin: np.ndarray, voxel: float,
                 per_face: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Samples (the centre, or 2 x 2 with ``per_face=4``) and outward normals of the faces
    between solid and empty voxels."""
    padded = np.pad(solid, 1)
    pts, nrm = [], []
    sub = np.array([[-0.25, -0.25], [-0.25, 0.25], [0.25, -0.25], [0.25, 0.25]]) * voxel if per_face == 4 \
        else np.zeros((1, 2))
    for axis in range(3):
        for step in (1, -1):
            face = padded & ~np.roll(padded, -step, axis=axis)
            ijk = np.argwhere(face[1:-1, 1:-1, 1:-1])
            if not len(ijk):
                continue
            c = origin + ijk * voxel
            c[:, axis] += step * voxel / 2
            others = [a for a in range(3) if a != axis]
            for du, dv in sub:
                p = c.copy()
                p[:, others[0]] += du
                p[:, others[1]] += dv
                pts.append(p)
                n = np.zeros_like(p)
                n[:, axis] = step
                nrm.append(n)
    if not pts:
        return np.zeros((0, 3)), np.zeros((0, 3))
    return np.vstack(pts), np.vstack(nrm)


def _largest_parts(mesh: trimesh.Trimesh, min_share: float = 0.05) -> trimesh.Trimesh:
    """The mesh without its small disconnected pieces (under ``min_share`` of the faces)."""
    parts = mesh.split(only_watertight=False)
    if len(parts) <= 1:
        return mesh
    big = [p for p in parts if len(p.faces) >= min_share * len(mesh.faces)]
    return trimesh.util.concatenate(big or [max(parts, key=lambda p: len(p.faces))])


def _colour(mesh: trimesh.Trimesh, pts: np.ndarray, cols: np.ndarray) -> trimesh.Trimesh:
    """Vertex colours from the nearest observed point (the median colour beyond 6 cm)."""
    d, j = cKDTree(pts).query(mesh.vertices)
    median = np.median(cols, axis=0)
    vc = np.where((d < 0.06)[:, None], cols[np.minimum(j, len(cols) - 1)], median)
    rgba = np.hstack([np.clip(vc, 0, 255), np.full((len(vc), 1), 255)]).astype(np.uint8)
    mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=rgba)
    return mesh
