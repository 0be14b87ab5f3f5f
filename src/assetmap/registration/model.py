"""Asset models for registration: surface samples, k-d tree, FPFH, ray-casting scene.

Built once per asset and cached (:class:`ModelCache`), so registering many slots to the
same asset only pays for the queries.
"""

from __future__ import annotations

import hashlib
import logging
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from assetmap.geometry.voxels import voxel_downsample
from assetmap.registration.config import RegistrationConfig

log = logging.getLogger(__name__)

__all__ = ["AssetModel", "ModelCache"]


@dataclass
class AssetModel:
    """An asset prepared for registration (asset frame: z up, floor at z = 0).

    Attributes:
        asset_id: id of the asset.
        points: (M, 3) float64 surface samples, voxel-downsampled to the config's voxel.
        normals: (M, 3) float64 unit outward normals of those samples (zeros if unknown).
        tree: k-d tree over ``points``.
        sub: indices of a fixed random subset of ``points`` (visibility, coverage, reverse pairs).
        scene: ray-casting scene of the mesh for visibility, or None (point-only models).
    """

    asset_id: str
    points: np.ndarray
    normals: np.ndarray
    tree: cKDTree
    sub: np.ndarray
    scene: object | None = None
    _fpfh: dict = field(default_factory=dict, repr=False)
    _grid: tuple | None = field(default=None, repr=False)

    @classmethod
    def from_mesh(cls, mesh, config: RegistrationConfig, asset_id: str = "asset",
                  rng: np.random.Generator | None = None) -> AssetModel:
        """Sample the surface uniformly (``config.sample_spacing_m`` apart on average)."""
        import trimesh

        from assetmap.retrieval.views import MeshScene

        if isinstance(mesh, trimesh.Scene):
            mesh = mesh.to_geometry() if hasattr(mesh, "to_geometry") else mesh.dump(concatenate=True)
        if len(mesh.faces) == 0:
            raise ValueError(f"asset {asset_id!r}: mesh has no faces")
        rng = rng if rng is not None else np.random.default_rng(0)
        seed = int(rng.integers(0, 2**31 - 1))
        n = int(np.clip(mesh.area / config.sample_spacing_m**2, 1000, config.max_model_samples))
        pts, face_idx = trimesh.sample.sample_surface(mesh, n, seed=seed)
        normals = np.asarray(mesh.face_normals)[face_idx]
        return cls._from_samples(asset_id, np.asarray(pts), normals, config, MeshScene.from_trimesh(mesh))

    @classmethod
    def from_points(cls, points: np.ndarray, config: RegistrationConfig, asset_id: str = "asset",
                    normals: np.ndarray | None = None) -> AssetModel:
        """A model from (M, 3) asset-frame samples (visibility then uses normals only)."""
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) < 10:
            raise ValueError(f"asset {asset_id!r}: need (M >= 10, 3) sample points, got {points.shape}")
        if not np.all(np.isfinite(points)):
            raise ValueError(f"asset {asset_id!r}: sample points contain non-finite values")
        n = np.zeros_like(points) if normals is None else np.asarray(normals, dtype=np.float64)
        return cls._from_samples(asset_id, points, n, config, None)

    @classmethod
    def _from_samples(cls, asset_id, pts, normals, config, scene) -> AssetModel:
        down, n = voxel_downsample(pts, config.voxel_m, normals)
        n = n.astype(np.float64)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
        down = down.astype(np.float64)
        k = min(len(down), config.max_reverse_points)
        sub = np.sort(np.random.default_rng(len(down)).choice(len(down), k, replace=False))
        return cls(asset_id, down, n, cKDTree(down), sub, scene)

    def __post_init__(self) -> None:
        self.sub_points = self.points[self.sub]
        self.sub_normals = self.normals[self.sub]
        self.has_normals = bool(np.any(self.normals))

    def prepare(self) -> AssetModel:
        """Build what :meth:`nearest` builds on first use (its lookup table), now: a forked
        fit worker then inherits it instead of building its own."""
        if self._grid is None:
            self._grid = _nearest_grid(self.points)
        return self

    def nearest(self, q: np.ndarray, d_max: float) -> tuple[np.ndarray, np.ndarray]:
        """Approximate nearest samples of (N, 3) asset-frame points: (distances, indices).

        Distances beyond ``d_max`` are inf. Within ``GRID_MARGIN_M`` of the asset a lookup
        table (a sample of the nearest occupied 1.5 cm cell, built once by a distance
        transform) replaces the k-d tree: the sample returned may be up to about a cell
        farther than the true nearest, which ICP iterations tolerate; use ``tree`` for
        exact distances.
        """
        if d_max > GRID_MARGIN_M:
            return self.tree.query(q, distance_upper_bound=d_max)
        origin, shape, table = self.prepare()._grid
        cell = np.floor((q - origin) / GRID_CELL_M)
        inside = ((cell >= 0) & (cell < shape)).all(axis=1)
        dist = np.full(len(q), np.inf)
        idx = np.full(len(q), len(self.points), dtype=np.int64)
        rows = np.flatnonzero(inside)
        j = table[cell[rows].astype(np.int64) @ np.array([shape[1] * shape[2], shape[2], 1])].astype(np.int64)
        d = np.linalg.norm(q[rows] - self.points[j], axis=1)
        near = d <= d_max
        dist[rows[near]] = d[near]
        idx[rows[near]] = j[near]
        return dist, idx

    def yaw_symmetry(self, tol_m: float = 0.01) -> int:
        """Rotational symmetry order of the asset about its z axis: 1 (none), 2, 4, or 0
        (continuous: also maps onto itself at 30 and 45 degrees). A rotation counts when the
        rotated samples lie on average within ``tol_m`` of the surface."""

        def maps_onto_itself(angle: float) -> bool:
            c, s = np.cos(angle), np.sin(angle)
            p = self.sub_points @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
            return float(self.tree.query(p)[0].mean()) < tol_m

        if maps_onto_itself(np.pi / 6) and maps_onto_itself(np.pi / 4):
            return 0
        if maps_onto_itself(np.pi / 2):
            return 4
        return 2 if maps_onto_itself(np.pi) else 1

    def fpfh(self, voxel_m: float):
        """(open3d PointCloud, Feature) at ``voxel_m``, computed once per voxel size."""
        if voxel_m not in self._fpfh:
            self._fpfh[voxel_m] = _fpfh(self.points, voxel_m, self.normals if np.any(self.normals) else None)
        return self._fpfh[voxel_m]


GRID_CELL_M = 0.015
"""Cell size of the nearest-sample lookup table, metres."""
GRID_MARGIN_M = 0.07
"""The lookup table covers the asset's bounds plus this margin (queries up to this distance)."""


def _nearest_grid(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origin, shape, flat table of a nearest sample index per cell), by a Euclidean
    distance transform of the cells that hold samples (fast to build; the sample is the
    one of the nearest occupied cell)."""
    from scipy.ndimage import distance_transform_edt

    origin = points.min(axis=0) - GRID_MARGIN_M
    shape = np.ceil((points.max(axis=0) + GRID_MARGIN_M - origin) / GRID_CELL_M).astype(np.int64)
    cells = np.clip(np.floor((points - origin) / GRID_CELL_M).astype(np.int64), 0, shape - 1)
    occupied = np.zeros(shape, bool)
    occupied[cells[:, 0], cells[:, 1], cells[:, 2]] = True
    sample_of_cell = np.zeros(shape, np.int32)
    sample_of_cell[cells[:, 0], cells[:, 1], cells[:, 2]] = np.arange(len(points), dtype=np.int32)
    inds = distance_transform_edt(~occupied, return_distances=False, return_indices=True)
    table = sample_of_cell[inds[0], inds[1], inds[2]].reshape(-1)
    dtype = np.uint16 if len(points) < 2**16 else np.int32
    return origin, shape, table.astype(dtype)


def _fpfh(points: np.ndarray, voxel_m: float, normals: np.ndarray | None = None,
          orient_toward: np.ndarray | None = None):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(normals)
    pc = pc.voxel_down_sample(voxel_m)
    if normals is None:
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel_m, max_nn=30))
        if orient_toward is not None:
            pc.orient_normals_towards_camera_location(orient_toward)
    feat = o3d.pipelines.registration.compute_fpfh_feature(
        pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5.0 * voxel_m, max_nn=40))
    return pc, feat


class ModelCache:
    """LRU cache of :class:`AssetModel` per asset id, built from a library on demand."""

    def __init__(self, library, config: RegistrationConfig, capacity: int = 96, seed: int = 0):
        self.library = library
        self.config = config
        self.capacity = capacity
        self.seed = seed
        self._models: OrderedDict[str, AssetModel] = OrderedDict()

    def get(self, asset_id: str) -> AssetModel:
        model = self._models.get(asset_id)
        if model is None:
            try:
                mesh = self.library.mesh(asset_id)
            except KeyError:
                raise ValueError(f"asset {asset_id!r} is not in the library") from None
            # A per-asset seed: the samples do not depend on the order assets are requested in.
            rng = np.random.default_rng([self.seed, int(hashlib.sha1(asset_id.encode()).hexdigest()[:8], 16)])
            model = AssetModel.from_mesh(mesh, self.config, asset_id, rng)
            self._models[asset_id] = model
            if len(self._models) > self.capacity:
                self._models.popitem(last=False)
        else:
            self._models.move_to_end(asset_id)
        return model

    def forget(self, asset_id: str) -> None:
        """Drop the asset's model (its id was taken out of the library, or will name another
        mesh: an asset grown later in the run may get a removed one's id)."""
        self._models.pop(asset_id, None)
