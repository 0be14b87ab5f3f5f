"""Frame-to-model tracking: a frame's depth aligned to the fused TSDF.

The model is the TSDF's surface in view (``WorldVolume.surface_in_view``: the surface
voxels of the blocks around the frame's depth at the predicted pose, extracted fresh,
moved onto the zero crossing along the TSDF gradient, with their normals). Each frame
point is matched to its nearest surface voxel and the pose is solved by Gauss-Newton
on point-to-plane residuals (Huber weights, each divided by the stereo depth noise at
its range). Wall landmarks add rows of their own: they reach beyond the fused surface,
so a corridor's walls hold lateral position and yaw where the map ends.

Open3D's ``VoxelBlockGrid.ray_cast`` renders the same TSDF as vertex and normal maps
(5 ms at 80 x 60, 14 ms at 160 x 120 on this machine), but it reads the nearest voxel
while marching: on ideal depth of the synthetic office its surface lies 9-10 mm RMS off
the true one at 3 cm voxels, the surface voxels 2.5 mm, and a turn in place drifted
0.1-0.9 degrees per frame on the rendered model against 0.03 on the true surface.

The solution is a maximum a posteriori estimate: the odometry increment is a prior
on the correction, with the covariance the odometry model gives it (``OdometryPrior``).
A turn in place keeps the odometry's position (which hardly drifts without travel)
and takes the model's yaw; a long step takes the model's position.

Degenerate directions are never moved: the normal matrix of the rows is
eigen-decomposed and the step is taken only along the eigenvectors whose eigenvalue
(per correspondence, metres and radians times one metre) clears ``min_eigenvalue``.
A blank wall leaves its in-plane motion to odometry; a featureless corridor, its axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from assetmap.types import Frame

PLANAR = (0, 1, 5)
"""Parameter indices of planar motion (x, y, yaw) in (tx, ty, tz, rx, ry, rz)."""


@dataclass
class TrackingConfig:
    """Frame-to-model alignment."""

    dof: Literal["planar", "full"] = "planar"
    """planar: x, y and yaw about world z are refined (a ground robot whose IMU keeps
    roll, pitch and height, as legged and wheeled robots' odometry does); full: 6-DoF."""
    point_stride: int = 8
    """Frame pixels taken as points: every point_stride-th in both directions ..."""
    max_points: int = 2000
    """... thinned evenly to at most this many (the model's information is capped at
    ``max_effective_points`` anyway; 2,000 instead of 3,000 cut the refinement from 32 to
    24 ms per frame on the hallway)."""
    iterations: int = 10
    """Gauss-Newton iterations at most."""
    distances_m: tuple[float, ...] = (0.08, 0.05, 0.04, 0.03)
    """Correspondence distance per iteration, metres (the last repeats)."""
    inlier_m: float = 0.04
    """A correspondence with a residual under this is an inlier (fitness, RMSE), metres."""
    min_eigenvalue: float = 0.01
    """Directions of the normal matrix with a smaller eigenvalue per correspondence are
    not moved (degenerate: a blank wall, a featureless corridor)."""
    model_min_weight: int = 1
    """Model surface voxels need this many fused observations (1: what the last frame
    alone saw is model too, which the next frame mostly overlaps)."""
    depth_sigma0_m: float = 0.002
    """Depth noise at zero range, metres (residuals are weighted by the noise at their range) ..."""
    depth_sigma_k: float = 0.003
    """... growing with range squared (stereo): sigma = sigma0 + k z^2."""
    max_effective_points: int = 100
    """The model's information counts at most this many independent points (neighbouring
    residuals share the errors of the fused map)."""
    walls: bool = True
    """Match frame points to the wall landmarks too."""
    wall_band_m: float = 0.05
    """A point this close to a wall plane (within its extent) is matched to it, metres
    (or within 1.5 sigma of its depth noise, where that is wider)."""
    wall_weight: float = 0.5
    """Weight of a wall row relative to a model row."""


@dataclass
class OdometryPrior:
    """The odometry increment's standard deviations (1 sigma), which weigh it against
    the model: a floor, plus a part per metre travelled and per radian turned.

    The parts per metre and per radian are those of the synthetic sensor's odometry
    (``SensorConfig.odom_*``: 1 % of the distance, 0.4 degrees per metre, 1 % of the turn),
    a legged robot's with an IMU; set your robot's. A prior twice as wide let the map's own
    errors into the poses: on the lounge the tracker's yaw corrections were twice the
    odometry's yaw error per step and the map's rotation (3-5 degrees) carried over to
    the trajectory (docs/localization.md)."""

    xy_m: float = 0.003
    """Horizontal position, floor, metres."""
    xy_per_m: float = 0.01
    """Horizontal position per metre travelled."""
    yaw_deg: float = 0.05
    """Yaw, floor, degrees."""
    yaw_deg_per_m: float = 0.4
    """Yaw per metre travelled, degrees."""
    yaw_per_rad: float = 0.01
    """Yaw per radian turned (a fraction of the turn)."""
    z_m: float = 0.005
    """Height, floor, metres (dof full)."""
    z_per_m: float = 0.01
    """Height per metre travelled (dof full)."""
    tilt_deg: float = 0.2
    """Roll and pitch, floor, degrees (dof full)."""
    tilt_deg_per_m: float = 0.5
    """Roll and pitch per metre travelled, degrees (dof full)."""

    def variances(self, distance_m: float, turn_rad: float) -> np.ndarray:
        """(6,) variances of (tx, ty, tz, rx, ry, rz) for one increment."""
        xy = self.xy_m + self.xy_per_m * distance_m
        z = self.z_m + self.z_per_m * distance_m
        tilt = np.radians(self.tilt_deg + self.tilt_deg_per_m * distance_m)
        yaw = np.radians(self.yaw_deg + self.yaw_deg_per_m * distance_m) + self.yaw_per_rad * abs(turn_rad)
        return np.array([xy, xy, z, tilt, tilt, yaw]) ** 2


@dataclass(frozen=True)
class PlaneLandmark:
    """A plane ``normal . p = offset`` of the fused map (world frame), with the region a
    matched point must lie in.

    Attributes:
        normal: (3,) unit normal.
        offset: metres.
        tangent: (3,) direction along the plane for the extent test, or None (anywhere).
        extent: (lo, hi) metres along ``tangent``.
        z_range: lowest and highest height of a matched point, metres.
    """

    normal: np.ndarray
    offset: float
    tangent: np.ndarray | None = None
    extent: tuple[float, float] = (-np.inf, np.inf)
    z_range: tuple[float, float] = (-np.inf, np.inf)

    def region(self, points: np.ndarray) -> np.ndarray:
        """(N,) bool: (N, 3) world points inside the plane's region."""
        ok = (points[:, 2] >= self.z_range[0]) & (points[:, 2] <= self.z_range[1])
        if self.tangent is not None:
            s = points @ self.tangent
            ok &= (s >= self.extent[0]) & (s <= self.extent[1])
        return ok


@dataclass(frozen=True)
class SurfaceModel:
    """The fused surface in view of a predicted pose.

    Attributes:
        T_world_cam: (4, 4) the predicted pose it was gathered for.
        points: (M, 3) float64 surface points, world frame, metres.
        normals: (M, 3) float64 unit normals, world frame.
    """

    T_world_cam: np.ndarray
    points: np.ndarray
    normals: np.ndarray

    def __len__(self) -> int:
        return len(self.points)


def surface_model(volume, frame: Frame, T_world_cam: np.ndarray, config: TrackingConfig,
                  max_range_m: float) -> SurfaceModel:
    """The surface of ``volume`` around ``frame``'s depth seen from ``T_world_cam``."""
    s = config.point_stride
    K = frame.intrinsics
    Ks = np.array([[K.fx / s, 0, K.cx / s], [0, K.fy / s, K.cy / s], [0, 0, 1]])
    surf = volume.surface_in_view(T_world_cam, Ks, frame.depth_m[::s, ::s], max_range_m, config.model_min_weight)
    return SurfaceModel(np.asarray(T_world_cam, np.float64), surf.points.astype(np.float64),
                        surf.normals.astype(np.float64))


@dataclass(frozen=True)
class TrackResult:
    """One frame's alignment to the model.

    Attributes:
        T_world_cam: (4, 4) the aligned pose (the prediction where nothing was solved).
        correction: (6,) (tx, ty, tz, rx, ry, rz) from the prediction, metres and radians
            (rotation about the predicted camera centre).
        inliers: frame points on the model surface within ``inlier_m`` at the end.
        wall_points: other frame points on a wall landmark within ``inlier_m`` at the end.
        valid_points: frame points considered.
        fitness: (inliers + wall_points) / valid_points.
        rmse_m: root mean square residual of the inliers and wall points, metres (inf: none).
        eigenvalues: (k,) eigenvalues per correspondence of the normal matrix in the refined
            parameters (ascending).
        constrained: how many of the k directions were solved (the rest kept).
        iterations: Gauss-Newton iterations run.
        model_points: surface voxels of the model (how much of the view the map covers).
    """

    T_world_cam: np.ndarray
    correction: np.ndarray
    inliers: int
    wall_points: int
    valid_points: int
    fitness: float
    rmse_m: float
    eigenvalues: np.ndarray
    constrained: int
    iterations: int
    model_points: int


def source_points(frame: Frame, stride: int, max_range_m: float, max_points: int) -> np.ndarray:
    """(N, 3) float64 camera-frame points of every ``stride``-th pixel with valid depth
    in (0.1, ``max_range_m``) metres, thinned evenly to at most ``max_points``."""
    K = frame.intrinsics
    v, u = np.mgrid[0:K.height:stride, 0:K.width:stride]
    z = frame.depth_m[::stride, ::stride].astype(np.float64)
    ok = (z > 0.1) & (z < max_range_m)
    z, u, v = z[ok], u[ok], v[ok]
    pts = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], 1)
    if len(pts) > max_points:
        pts = pts[np.linspace(0, len(pts) - 1, max_points).astype(int)]
    return pts


@dataclass
class _Rows:
    """Stacked point-to-plane rows: world points, unit normals, residuals, weights."""

    points: list[np.ndarray] = field(default_factory=list)
    normals: list[np.ndarray] = field(default_factory=list)
    residuals: list[np.ndarray] = field(default_factory=list)
    weights: list[np.ndarray] = field(default_factory=list)

    def add(self, p: np.ndarray, n: np.ndarray, r: np.ndarray, w: np.ndarray) -> None:
        self.points.append(p)
        self.normals.append(n)
        self.residuals.append(r)
        self.weights.append(w)

    def stacked(self, c: np.ndarray, idx: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(R, k) Jacobian (rotation about ``c``) in the parameters ``idx``, residuals, weights."""
        if not self.points:
            return np.zeros((0, len(idx))), np.zeros(0), np.zeros(0)
        p, n = np.vstack(self.points), np.vstack(self.normals)
        J = np.hstack([n, np.cross(p - c, n)])[:, idx]
        return J, np.concatenate(self.residuals), np.concatenate(self.weights)


def align(points_cam: np.ndarray, model: SurfaceModel, planes: list[PlaneLandmark], prior_var: np.ndarray,
          config: TrackingConfig) -> TrackResult:
    """Align camera-frame points to the model surface (and plane landmarks), starting at
    and regularised towards the pose the model was gathered for.

    Args:
        points_cam: (N, 3) frame points, camera frame, metres.
        model: the fused surface in view of the predicted pose.
        planes: plane landmarks (world frame).
        prior_var: (6,) variances of the prediction (``OdometryPrior.variances``).
        config: the tracking parameters.
    """
    from scipy.spatial import cKDTree

    T_pred = model.T_world_cam
    R_pred, c = T_pred[:3, :3], T_pred[:3, 3]
    z_cam = points_cam[:, 2]
    sigma = config.depth_sigma0_m + config.depth_sigma_k * z_cam ** 2
    inv_var = 1.0 / sigma ** 2
    band_far = 1.5 * sigma  # far points' noise exceeds the band
    tree = cKDTree(model.points) if len(model) else None
    p0 = points_cam @ R_pred.T + c
    idx = list(range(6)) if config.dof == "full" else list(PLANAR)
    k = len(idx)
    prior_info = 1.0 / np.asarray(prior_var, np.float64)[idx]
    R, t = np.eye(3), np.zeros(3)  # the correction: p -> R (p - c) + c + t
    x_cur = np.zeros(6)
    eig, constrained, it = np.zeros(k), 0, 0
    for it in range(1, config.iterations + 1):  # noqa: B007 (the count is reported)
        dist = config.distances_m[min(it - 1, len(config.distances_m) - 1)]
        p = (p0 - c) @ R.T + c + t
        rows = _Rows()
        if tree is not None:
            sel, j = _nearest(tree, p, 2 * dist)
            q, nq, pm = model.points[j], model.normals[j], p[sel]
            r = np.einsum("ij,ij->i", pm - q, nq)
            close = np.abs(r) < dist
            rows.add(pm[close], nq[close], r[close], _huber(r[close], 0.5 * config.inlier_m) * inv_var[sel][close])
        for pl in planes:
            d = p @ pl.normal - pl.offset
            near = (np.abs(d) < np.maximum(min(dist, config.wall_band_m), band_far)) & pl.region(p)
            if near.any():
                rows.add(p[near], np.broadcast_to(pl.normal, (int(near.sum()), 3)), d[near],
                         config.wall_weight * _huber(d[near], 0.5 * config.inlier_m) * inv_var[near])
        J, res, wts = rows.stacked(c, idx)
        n_rows = len(res)
        if n_rows < 6 * k:
            eig, constrained = np.zeros(k), 0
            break
        # Conditioning of the geometry alone (unweighted by range), per correspondence.
        eig, vec = np.linalg.eigh(J.T @ J / n_rows)
        keep = eig > config.min_eigenvalue
        constrained = int(keep.sum())
        if constrained == 0:
            break
        scale = min(1.0, config.max_effective_points / n_rows)
        H = scale * (J * wts[:, None]).T @ J + np.diag(prior_info)
        g = scale * (J * wts[:, None]).T @ res + prior_info * x_cur[idx]
        V = vec[:, keep]
        step = -V @ np.linalg.solve(V.T @ H @ V, V.T @ g)
        x = np.zeros(6)
        x[idx] = step
        dR = _rotation(x[3:])
        R, t = dR @ R, dR @ t + x[:3]
        x_cur = np.concatenate([t, _log_rotation(R)])
        if np.linalg.norm(x[:3]) < 1e-4 and np.linalg.norm(x[3:]) < 1e-5:
            break
    T = np.eye(4)
    T[:3, :3] = R @ R_pred
    T[:3, 3] = c + t
    # Inliers and RMSE at the solution: model points first, then wall points.
    p = points_cam @ T[:3, :3].T + T[:3, 3]
    on_model = np.zeros(len(p), bool)
    residuals = [np.zeros(0)]
    if tree is not None:
        sel, j = _nearest(tree, p, 2 * config.inlier_m)
        r = np.einsum("ij,ij->i", p[sel] - model.points[j], model.normals[j])
        inl = np.abs(r) < config.inlier_m
        on_model[sel[inl]] = True
        residuals.append(r[inl])
    on_wall = np.zeros(len(p), bool)
    for pl in planes:
        d = p @ pl.normal - pl.offset
        near = (np.abs(d) < np.maximum(config.inlier_m, 1.5 * sigma)) & pl.region(p) & ~on_model & ~on_wall
        on_wall |= near
        residuals.append(d[near])
    res_all = np.concatenate(residuals)
    n_inl, n_wall = int(on_model.sum()), int(on_wall.sum())
    return TrackResult(
        T_world_cam=T, correction=x_cur, inliers=n_inl, wall_points=n_wall, valid_points=len(points_cam),
        fitness=(n_inl + n_wall) / max(1, len(points_cam)),
        rmse_m=float(np.sqrt(np.mean(res_all ** 2))) if len(res_all) else float("inf"),
        eigenvalues=eig, constrained=constrained, iterations=it, model_points=len(model))


def _nearest(tree, p: np.ndarray, max_distance: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the points ``p`` with a model point within ``max_distance`` and, for
    each, the nearest model point's index."""
    d, j = tree.query(p, distance_upper_bound=max_distance)
    sel = np.flatnonzero(np.isfinite(d))
    return sel, j[sel]


def _huber(r: np.ndarray, k: float) -> np.ndarray:
    a = np.abs(r)
    return np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))


def _rotation(omega: np.ndarray) -> np.ndarray:
    """Rodrigues: (3, 3) rotation of the rotation vector ``omega`` (radians)."""
    theta = float(np.linalg.norm(omega))
    if theta < 1e-12:
        return np.eye(3)
    k = omega / theta
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * Kx @ Kx


def _log_rotation(R: np.ndarray) -> np.ndarray:
    """(3,) rotation vector of a rotation matrix (radians)."""
    c = np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)
    theta = float(np.arccos(c))
    if theta < 1e-9:
        return np.zeros(3)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return v * theta / (2 * np.sin(theta))
