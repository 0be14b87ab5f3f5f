"""The world volume: every frame's depth fused into one TSDF, plus the keyframes that
say which space was seen empty.

One owner of the run's dense geometry, read through typed accessors:

- :meth:`WorldVolume.integrate` fuses a frame (Open3D ``VoxelBlockGrid``, CPU) and
  remembers which voxel blocks it touched;
- :meth:`WorldVolume.update_surface` re-extracts the surface voxels of the touched
  blocks only (the zero crossing of the TSDF, moved onto the surface along the TSDF
  gradient), so the cost follows what changed, not the size of the map;
- :meth:`WorldVolume.free_space` says, for world points, in how many keyframes the
  sensor saw through them (the observed depth lies well behind them) and in how many
  they were in view: an object placed where rays passed is not there.

Far, partial views add up in the TSDF: an object seen from 4 m in 30 frames becomes a
surface like one seen close.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from assetmap.geometry.voxels import pack_keys, unpack_keys
from assetmap.types import Frame

log = logging.getLogger(__name__)


@dataclass
class VolumeConfig:
    """The world TSDF and its keyframes."""

    voxel_m: float = 0.03
    """TSDF voxel size, metres."""
    block_resolution: int = 8
    """Voxels per block edge (blocks are allocated where surfaces are seen)."""
    trunc_voxels: float = 4.0
    """Truncation distance of the TSDF, in voxels."""
    stride: int = 2
    """Integrate every stride-th pixel (2: 320 x 240 of a 640 x 480 frame)."""
    min_weight: int = 2
    """Surface voxels need at least this many integrated observations."""
    keyframe_translation_m: float = 0.3
    """A frame becomes a keyframe when it is this far from every keyframe ..."""
    keyframe_rotation_deg: float = 20.0
    """... or turned this much from the nearest ones."""
    keyframe_stride: int = 4
    """Keyframe depth is kept at every keyframe_stride-th pixel (free-space tests)."""
    free_margin_m: float = 0.06
    """A point is seen through when the observed depth lies this much (plus 3 % of the
    range) behind it."""
    initial_blocks: int = 20000
    """Blocks allocated up front (the grid grows beyond them)."""

    def __post_init__(self) -> None:
        if not self.voxel_m > 0 or self.block_resolution < 2 or self.trunc_voxels <= 1:
            raise ValueError("VolumeConfig: voxel_m > 0, block_resolution >= 2 and trunc_voxels > 1 needed")

    @property
    def trunc_m(self) -> float:
        return self.voxel_m * self.trunc_voxels


@dataclass
class SurfaceVoxels:
    """Surface samples of the TSDF, one per surface voxel.

    Attributes:
        keys: (N,) int64 packed integer voxel coordinates.
        blocks: (N,) int64 packed block coordinates of each voxel.
        points: (N, 3) float32 points on the surface, world frame, metres.
        normals: (N, 3) float32 unit normals (pointing to the observed, free side).
        colors: (N, 3) uint8 fused colours.
        weights: (N,) int32 observations fused into the voxel.
    """

    keys: np.ndarray
    blocks: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    weights: np.ndarray

    @classmethod
    def empty(cls) -> SurfaceVoxels:
        return cls(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3), np.float32),
                   np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), np.zeros(0, np.int32))

    def __len__(self) -> int:
        return len(self.keys)

    def select(self, mask: np.ndarray) -> SurfaceVoxels:
        return SurfaceVoxels(self.keys[mask], self.blocks[mask], self.points[mask], self.normals[mask],
                             self.colors[mask], self.weights[mask])

    @classmethod
    def concat(cls, parts: list[SurfaceVoxels]) -> SurfaceVoxels:
        parts = [p for p in parts if len(p)]
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                     ("keys", "blocks", "points", "normals", "colors", "weights")))


@dataclass
class Keyframe:
    """A frame kept for free-space tests: its pose and strided depth.

    Attributes:
        index: the frame's index in its sequence.
        T_world_cam: (4, 4) camera-to-world pose.
        depth_m: (h, w) float16 depth at ``stride``, metres; 0 = invalid.
        K: (3, 3) intrinsics of the strided image.
        nearest_m: (h, w) float16 nearest valid depth in a 5 x 5 window (0 where none):
            a ray passed behind a point only where even its neighbours did, which keeps
            thin parts a few centimetres off (chair legs, slats) from counting as seen
            through.
        rgb: (h, w, 3) uint8 colour at the same stride (re-fusion after a pose change),
            or None.
    """

    index: int
    T_world_cam: np.ndarray
    depth_m: np.ndarray
    K: np.ndarray
    nearest_m: np.ndarray | None = None
    rgb: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.nearest_m is None:
            from scipy.ndimage import minimum_filter

            d = np.where(self.depth_m > 0, self.depth_m.astype(np.float32), np.inf)
            near = minimum_filter(d, size=5, mode="nearest")
            self.nearest_m = np.where(np.isfinite(near), near, 0).astype(np.float16)


@dataclass
class FreeSpace:
    """How the keyframes saw world points.

    Attributes:
        seen_through: (N,) int32 keyframes in which the sensor saw through the point.
        in_view: (N,) int32 keyframes in whose view (and valid depth) the point lay.
    """

    seen_through: np.ndarray
    in_view: np.ndarray

    def fraction(self) -> float:
        """Share of the in-view observations that saw through (0 when never in view)."""
        total = int(self.in_view.sum())
        return float(self.seen_through.sum() / total) if total else 0.0


class WorldVolume:
    """The run's TSDF and keyframes (see the module docstring)."""

    def __init__(self, config: VolumeConfig | None = None):
        import open3d as o3d
        import open3d.core as o3c

        self.config = config or VolumeConfig()
        self._o3d, self._o3c = o3d, o3c
        self._grid = self._new_grid()
        self.dirty: set[int] = set()  # packed block coordinates touched since the last surface update
        self.surface = SurfaceVoxels.empty()
        self.occupied = np.zeros(0, np.int64)  # packed voxel keys on or behind a surface
        self._occupied_blocks = np.zeros(0, np.int64)
        self.keyframes: list[Keyframe] = []
        self.frames_integrated = 0

    def _new_grid(self):
        c, o3c = self.config, self._o3c
        return self._o3d.t.geometry.VoxelBlockGrid(
            ["tsdf", "weight", "color"], [o3c.float32, o3c.uint16, o3c.uint16], [[1], [1], [3]],
            voxel_size=c.voxel_m, block_resolution=c.block_resolution, block_count=c.initial_blocks,
            device=o3c.Device("CPU:0"))

    @property
    def n_blocks(self) -> int:
        return int(self._grid.hashmap().size())

    # --- integration ------------------------------------------------------------------

    def integrate(self, frame: Frame, max_depth_m: float) -> None:
        """Fuse one frame's depth and colour (every ``stride``-th pixel, up to ``max_depth_m``)."""
        o3d, o3c, c = self._o3d, self._o3c, self.config
        s = c.stride
        K = frame.intrinsics
        depth = frame.depth_m[::s, ::s]
        depth_mm = np.where(depth < max_depth_m, np.round(depth * 1000.0), 0).astype(np.uint16)
        rgb = np.ascontiguousarray(frame.rgb[::s, ::s])
        K_strided = np.array([[K.fx / s, 0, K.cx / s], [0, K.fy / s, K.cy / s], [0, 0, 1]])
        intr = o3c.Tensor(_integration_intrinsics(K_strided), o3c.float64)
        extr = o3c.Tensor(np.linalg.inv(frame.T_world_cam), o3c.float64)
        d_img, c_img = o3d.t.geometry.Image(o3c.Tensor(depth_mm)), o3d.t.geometry.Image(o3c.Tensor(rgb))
        blocks = self._grid.compute_unique_block_coordinates(d_img, intr, extr, 1000.0, max_depth_m,
                                                             c.trunc_voxels)
        self._grid.integrate(blocks, d_img, c_img, intr, intr, extr, 1000.0, max_depth_m, c.trunc_voxels)
        self.dirty.update(pack_keys(blocks.numpy()).tolist())
        self.frames_integrated += 1
        self._maybe_keyframe(frame, depth, K_strided)

    def _maybe_keyframe(self, frame: Frame, depth_strided: np.ndarray, K_strided: np.ndarray) -> None:
        c = self.config
        T = frame.T_world_cam
        for kf in self.keyframes:
            close = np.linalg.norm(kf.T_world_cam[:3, 3] - T[:3, 3]) < c.keyframe_translation_m
            cos = (np.trace(kf.T_world_cam[:3, :3].T @ T[:3, :3]) - 1) / 2
            if close and np.degrees(np.arccos(np.clip(cos, -1, 1))) < c.keyframe_rotation_deg:
                return
        k = c.keyframe_stride // c.stride if c.keyframe_stride >= c.stride else 1
        K = K_strided.copy()
        K[:2] /= k
        self.keyframes.append(Keyframe(frame.index, T.copy(), depth_strided[::k, ::k].astype(np.float16), K,
                                       rgb=np.ascontiguousarray(frame.rgb[::c.stride * k, ::c.stride * k])))

    # --- surface ----------------------------------------------------------------------

    def update_surface(self) -> set[int]:
        """Re-extract the surface (and occupied) voxels of the blocks touched since the
        last call; returns those blocks (packed coordinates)."""
        if not self.dirty:
            return set()
        changed = self.dirty
        self.dirty = set()
        keys = np.array(sorted(changed), np.int64)
        fresh, occupied, occupied_blocks = self._extract(keys)
        keep = ~np.isin(self.surface.blocks, keys)
        self.surface = SurfaceVoxels.concat([self.surface.select(keep), fresh])
        keep = ~np.isin(self._occupied_blocks, keys)
        self.occupied = np.concatenate([self.occupied[keep], occupied])
        self._occupied_blocks = np.concatenate([self._occupied_blocks[keep], occupied_blocks])
        return changed

    def occupied_points(self, blocks: np.ndarray | None = None) -> np.ndarray:
        """(M, 3) float64 world positions of the voxels on or just behind a surface (the
        TSDF's shell: it connects the parts of thin furniture that surface voxels alone
        leave apart); only those in ``blocks`` (packed block keys) when given."""
        keys = self.occupied if blocks is None else self.occupied[np.isin(self._occupied_blocks, blocks)]
        return unpack_keys(keys) * self.config.voxel_m

    def blocks_of(self, voxel_keys: np.ndarray) -> np.ndarray:
        """Sorted unique packed block keys holding the given packed voxel keys."""
        return np.unique(pack_keys(np.floor_divide(unpack_keys(voxel_keys), self.config.block_resolution)))

    def _extract(self, packed_blocks: np.ndarray, min_weight: int | None = None,
                 interior: bool = False) -> tuple[SurfaceVoxels, np.ndarray, np.ndarray]:
        """Surface voxels of the given blocks (the voxels within half a voxel of the zero
        crossing, moved onto the surface along the TSDF gradient), and the packed keys
        and blocks of their occupied voxels (at most half a voxel in front of a surface);
        voxels need ``min_weight`` observations (default: the config's). ``interior``
        keeps only surface voxels whose neighbours in their block were all observed (at
        the edge of what was seen the gradient, hence the normal, tilts outwards)."""
        o3c, c = self._o3c, self.config
        r = c.block_resolution
        empty = (SurfaceVoxels.empty(), np.zeros(0, np.int64), np.zeros(0, np.int64))
        coords = unpack_keys(packed_blocks)
        buf, found = self._grid.hashmap().find(o3c.Tensor(coords.astype(np.int32)))
        found = found.numpy()
        buf = buf.numpy()[found]
        coords, packed_blocks = coords[found], packed_blocks[found]
        if len(buf) == 0:
            return empty
        tsdf = self._grid.attribute("tsdf").numpy()[buf, ..., 0]  # (B, z, y, x)
        weight = self._grid.attribute("weight").numpy()[buf, ..., 0]
        color = self._grid.attribute("color").numpy()[buf]
        observed = weight >= (c.min_weight if min_weight is None else min_weight)
        ob, oz, oy, ox = np.nonzero(observed & (tsdf * c.trunc_voxels <= 0.5))
        occupied = pack_keys(coords[ob] * r + np.stack([ox, oy, oz], 1))
        near = (np.abs(tsdf) * c.trunc_voxels <= 0.5) & observed
        if interior:
            from scipy.ndimage import minimum_filter

            near &= minimum_filter(weight > 0, size=(1, 3, 3, 3), mode="nearest")
        if not near.any():
            return SurfaceVoxels.empty(), occupied, packed_blocks[ob]
        # Gradient of the TSDF inside each block (one-sided at block faces), in (z, y, x).
        gz, gy, gx = np.gradient(np.where(weight > 0, tsdf, 1.0), axis=(1, 2, 3))
        b, z, y, x = np.nonzero(near)
        grad = np.stack([gx[b, z, y, x], gy[b, z, y, x], gz[b, z, y, x]], 1)
        norm = np.linalg.norm(grad, axis=1)
        ok = norm > 1e-6
        b, z, y, x, grad, norm = b[ok], z[ok], y[ok], x[ok], grad[ok], norm[ok]
        normal = grad / norm[:, None]
        ijk = coords[b] * r + np.stack([x, y, z], 1)
        # One Newton step to the zero level: a projective TSDF overstates distances to
        # surfaces seen at a slant, its gradient by the same factor.
        sdf_m = np.clip(tsdf[b, z, y, x] / norm, -1.0, 1.0) * c.voxel_m
        points = (ijk * c.voxel_m - normal * sdf_m[:, None]).astype(np.float32)
        rgb = np.clip(color[b, z, y, x], 0, 255).astype(np.uint8)
        surface = SurfaceVoxels(pack_keys(ijk), packed_blocks[b], points, normal.astype(np.float32), rgb,
                                weight[b, z, y, x].astype(np.int32))
        return surface, occupied, packed_blocks[ob]

    # --- free space ---------------------------------------------------------------------

    def free_space(self, points_world: np.ndarray, near: np.ndarray | None = None,
                   max_keyframes: int | None = None) -> FreeSpace:
        """For (N, 3) world points, the keyframes that saw through them and those that had
        them in view (within the image, in front of the camera, valid depth there).
        ``max_keyframes`` limits the test to that many keyframes, the nearest to ``near``
        (default: spread over the run)."""
        pts = np.asarray(points_world, np.float64).reshape(-1, 3)
        through = np.zeros(len(pts), np.int32)
        in_view = np.zeros(len(pts), np.int32)
        kfs = self.keyframes
        if max_keyframes is not None and len(kfs) > max_keyframes:
            if near is not None:
                dist = np.linalg.norm(np.array([k.T_world_cam[:3, 3] for k in kfs]) - near, axis=1)
                kfs = [kfs[i] for i in sorted(np.argsort(dist, kind="stable")[:max_keyframes])]
            else:
                kfs = [kfs[i] for i in np.linspace(0, len(kfs) - 1, max_keyframes).round().astype(int)]
        margin = self.config.free_margin_m
        for kf, z, u, v, inside in _projected(kfs, pts):
            d = np.zeros(len(pts), np.float32)
            d[inside] = kf.nearest_m[v[inside], u[inside]]
            valid = inside & (d > 0)
            in_view += valid
            through += valid & (d > z + margin + 0.03 * z)
        return FreeSpace(through, in_view)

    def seen_empty(self, points_world: np.ndarray, max_keyframes: int = 48) -> np.ndarray:
        """(N,) bool: world points the sensor saw through in most of the keyframes (the
        ``max_keyframes`` nearest) that had them in view: observed empty space."""
        seen = self.free_space(points_world, near=np.mean(points_world, axis=0), max_keyframes=max_keyframes)
        return (seen.seen_through > 0) & (2 * seen.seen_through >= seen.in_view)

    def keyframes_seeing(self, points_world: np.ndarray, min_fraction: float = 0.25,
                         tolerance_m: float = 0.1) -> list[Keyframe]:
        """The keyframes that saw at least ``min_fraction`` of (N, 3) world points (in view
        and unoccluded: the observed depth within ``tolerance_m`` of the point's)."""
        pts = np.asarray(points_world, np.float64).reshape(-1, 3)
        if len(pts) == 0 or not self.keyframes:
            return []
        out = []
        for kf, z, u, v, inside in _projected(self.keyframes, pts):
            if np.count_nonzero(inside) < min_fraction * len(pts):
                continue
            d = np.zeros(len(pts), np.float32)
            d[inside] = kf.depth_m[v[inside], u[inside]]
            seen = inside & (np.abs(d - z) < tolerance_m)
            if np.count_nonzero(seen) >= min_fraction * len(pts):
                out.append(kf)
        return out

    # --- checkpoint part ----------------------------------------------------------------

    def state_arrays(self) -> dict[str, np.ndarray]:
        """The grid's active blocks, the surface cache and the keyframes as arrays."""
        hm = self._grid.hashmap()
        buf = hm.active_buf_indices().numpy()
        out = {
            "keys": hm.key_tensor().numpy()[buf].astype(np.int32),
            "tsdf": self._grid.attribute("tsdf").numpy()[buf],
            "weight": self._grid.attribute("weight").numpy()[buf],
            "color": self._grid.attribute("color").numpy()[buf],
            "dirty": np.array(sorted(self.dirty), np.int64),
            "occupied": self.occupied,
            "occupied_blocks": self._occupied_blocks,
            "kf_index": np.array([k.index for k in self.keyframes], np.int64),
            "kf_pose": np.array([k.T_world_cam for k in self.keyframes], np.float64).reshape(-1, 4, 4),
            "kf_K": np.array([k.K for k in self.keyframes], np.float64).reshape(-1, 3, 3),
            "meta": np.array([self.frames_integrated]),
        }
        for f in ("keys", "blocks", "points", "normals", "colors", "weights"):
            out[f"surf_{f}"] = getattr(self.surface, f)
        for i, k in enumerate(self.keyframes):
            out[f"kf_depth_{i}"] = k.depth_m
            if k.rgb is not None:
                out[f"kf_rgb_{i}"] = k.rgb
        return out

    def load_state(self, arrays: dict[str, np.ndarray]) -> None:
        o3c = self._o3c
        self._grid = self._new_grid()
        keys = arrays["keys"]
        if len(keys):
            buf, _ = self._grid.hashmap().activate(o3c.Tensor(keys.astype(np.int32)))
            buf = buf.numpy()
            for name in ("tsdf", "weight", "color"):
                self._grid.attribute(name).numpy()[buf] = arrays[name]
        self.dirty = set(arrays["dirty"].tolist())
        self.occupied, self._occupied_blocks = arrays["occupied"], arrays["occupied_blocks"]
        self.surface = SurfaceVoxels(*(arrays[f"surf_{f}"] for f in
                                       ("keys", "blocks", "points", "normals", "colors", "weights")))
        self.keyframes = [Keyframe(int(i), T, arrays[f"kf_depth_{n}"], K, rgb=arrays.get(f"kf_rgb_{n}"))
                          for n, (i, T, K) in
                          enumerate(zip(arrays["kf_index"], arrays["kf_pose"], arrays["kf_K"], strict=True))]
        self.frames_integrated = int(arrays["meta"][0])

    # --- the surface in view (frame-to-model tracking) --------------------------------

    def surface_in_view(self, T_world_cam: np.ndarray, K: np.ndarray, depth_m: np.ndarray, max_depth_m: float,
                        min_weight: int | None = None) -> SurfaceVoxels:
        """The surface voxels of the blocks that (h, w) depth ``depth_m`` (metres, 0 =
        invalid; a frame's, strided) with (3, 3) intrinsics ``K`` would touch from
        ``T_world_cam``: extracted fresh from the TSDF (everything integrated so far, with
        at least ``min_weight`` observations, default the config's; only where the
        neighbourhood was observed, so the normals are sound), without touching the
        surface cache, so the cost follows the view, not the map."""
        o3d, o3c, c = self._o3d, self._o3c, self.config
        if self.n_blocks == 0:
            return SurfaceVoxels.empty()
        intr = o3c.Tensor(np.asarray(K, np.float64), o3c.float64)
        extr = o3c.Tensor(np.linalg.inv(T_world_cam), o3c.float64)
        depth_mm = np.where(depth_m < max_depth_m, np.round(depth_m * 1000.0), 0).astype(np.uint16)
        blocks = self._grid.compute_unique_block_coordinates(o3d.t.geometry.Image(o3c.Tensor(depth_mm)), intr, extr,
                                                             1000.0, max_depth_m, c.trunc_voxels)
        if blocks.shape[0] == 0:
            return SurfaceVoxels.empty()
        surface, _, _ = self._extract(np.unique(pack_keys(blocks.numpy())), min_weight, interior=True)
        return surface

    # --- re-fusion (poses changed) ---------------------------------------------------------

    def refuse(self, T_world_cam: np.ndarray, max_depth_m: float) -> None:
        """Rebuild the TSDF from the keyframes at new poses ((K, 4, 4), one per keyframe,
        in order): each keyframe's stored depth and colour is integrated again, the
        keyframes take the new poses, and the whole surface is re-extracted on the next
        :meth:`update_surface`. Frames that were not keyframes are not re-fused, so the
        rebuilt volume has fewer observations than the original."""
        poses = np.asarray(T_world_cam, np.float64).reshape(-1, 4, 4)
        if len(poses) != len(self.keyframes):
            raise ValueError(f"WorldVolume.refuse: {len(poses)} poses for {len(self.keyframes)} keyframes")
        o3d, o3c, c = self._o3d, self._o3c, self.config
        self._grid = self._new_grid()
        for kf, T in zip(self.keyframes, poses, strict=True):
            kf.T_world_cam = T.copy()
            depth = kf.depth_m.astype(np.float32)
            depth_mm = np.where(depth < max_depth_m, np.round(depth * 1000.0), 0).astype(np.uint16)
            rgb = kf.rgb if kf.rgb is not None else np.full((*depth.shape, 3), 128, np.uint8)
            intr = o3c.Tensor(_integration_intrinsics(kf.K), o3c.float64)
            extr = o3c.Tensor(np.linalg.inv(T), o3c.float64)
            d_img = o3d.t.geometry.Image(o3c.Tensor(depth_mm))
            c_img = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(rgb)))
            blocks = self._grid.compute_unique_block_coordinates(d_img, intr, extr, 1000.0, max_depth_m,
                                                                 c.trunc_voxels)
            self._grid.integrate(blocks, d_img, c_img, intr, intr, extr, 1000.0, max_depth_m, c.trunc_voxels)
        hm = self._grid.hashmap()
        self.dirty = set(pack_keys(hm.key_tensor().numpy()[hm.active_buf_indices().numpy()]).tolist())
        self.surface = SurfaceVoxels.empty()
        self.occupied = np.zeros(0, np.int64)
        self._occupied_blocks = np.zeros(0, np.int64)


def _integration_intrinsics(K: np.ndarray) -> np.ndarray:
    """The (3, 3) intrinsics to hand Open3D's TSDF integration for an image with
    intrinsics ``K``: it reads the depth at ``int(u)`` of a voxel's projection ``u``
    (truncation, not rounding), so without half a pixel added to the principal point the
    fused surface lies half a pixel off its rays (measured on a plane slanted 39 degrees at
    2 m: 1.0 / 2.4 / 4.6 mm too near at strides 1 / 2 / 4, 0.04 mm with the shift)."""
    K = np.array(K, np.float64)
    K[0, 2] += 0.5
    K[1, 2] += 0.5
    return K


def _projected(keyframes: list[Keyframe], pts: np.ndarray):
    """For each keyframe with some of (N, 3) world points ``pts`` in its image: (keyframe,
    depth z, pixel column u, pixel row v, inside), each (N,); ``inside``: in front of the
    camera and within the image. Keyframes are projected in groups, each at once (a
    bounded keyframes x points block)."""
    group = max(1, 250_000 // max(len(pts), 1))
    for g in range(0, len(keyframes), group):
        part = keyframes[g:g + group]
        T = np.array([k.T_world_cam for k in part])
        K = np.array([k.K for k in part])
        cam = (pts[None, :, :] - T[:, None, :3, 3]) @ T[:, :3, :3]
        z = cam[..., 2]
        front = z > 0.1
        zf = np.where(front, z, 1.0)
        u = np.floor(K[:, 0, 0, None] * cam[..., 0] / zf + K[:, 0, 2, None] + 0.5).astype(np.int64)
        v = np.floor(K[:, 1, 1, None] * cam[..., 1] / zf + K[:, 1, 2, None] + 0.5).astype(np.int64)
        for i, kf in enumerate(part):
            h, w = kf.depth_m.shape
            inside = front[i] & (u[i] >= 0) & (u[i] < w) & (v[i] >= 0) & (v[i] < h)
            if inside.any():
                yield kf, z[i], u[i], v[i], inside
