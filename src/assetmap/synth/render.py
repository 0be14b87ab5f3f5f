"""CPU RGB-D rendering of a synthetic scene with Open3D's ``RaycastingScene``.

One geometry per object or structure part; the geometry id of a hit gives the
instance, its primitive id the per-face colour. RGB is the face colour under a
simple lighting model (ambient + a soft overhead light + a weak headlight, a mild
distance falloff, gamma). Glass faces are rendered transparent: the ray goes on to
the surface behind, whose colour is tinted; the glass surface's own depth is kept,
so the sensor model can choose what a depth camera would measure there.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from assetmap.geometry.camera import CameraIntrinsics, pixel_rays
from assetmap.geometry.se3 import check_transform

# Class ids of the class mask (0 = nothing hit).
CLASS_IDS: dict[str, int] = {
    "none": 0,
    "structure": 1,
    "chair": 2,
    "table": 3,
    "door": 4,
    "storage": 5,
    "monitor": 6,
    "other": 7,
    "clutter": 8,
}


@dataclass
class RenderMesh:
    """A triangle mesh in world coordinates, ready to be ray cast.

    Attributes:
        vertices: (V, 3) float32 world-frame vertices, metres.
        faces: (F, 3) int32 vertex indices.
        face_colors: (F, 3) uint8 albedo per face.
        glass: (F,) bool faces that are transparent glass.
        instance_id: ground-truth instance id (0 for structure).
        class_id: entry of ``CLASS_IDS``.
        name: for logs and debugging.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_colors: np.ndarray
    glass: np.ndarray
    instance_id: int = 0
    class_id: int = 1
    name: str = ""

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32)
        self.face_colors = np.ascontiguousarray(self.face_colors, dtype=np.uint8)[:, :3]
        self.glass = np.asarray(self.glass, dtype=bool).reshape(-1)
        n = len(self.faces)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"RenderMesh {self.name!r}: vertices must be (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or n == 0:
            raise ValueError(f"RenderMesh {self.name!r}: faces must be (F>0, 3), got {self.faces.shape}")
        if len(self.face_colors) != n or len(self.glass) != n:
            raise ValueError(f"RenderMesh {self.name!r}: face_colors/glass must have one row per face ({n})")
        if not np.all(np.isfinite(self.vertices)):
            raise ValueError(f"RenderMesh {self.name!r}: non-finite vertices")


@dataclass
class RenderConfig:
    """Lighting of the synthetic RGB."""

    ambient: float = 0.42
    """Light reaching every surface (fraction of albedo)."""
    overhead: float = 0.50
    """Strength of the soft overhead light (Lambert on the face normal)."""
    headlight: float = 0.22
    """Strength of a light at the camera (keeps vertical surfaces readable)."""
    light_direction: tuple[float, float, float] = (0.25, 0.15, 1.0)
    """World direction towards the overhead light."""
    falloff_m: float = 18.0
    """Distance at which the brightness has dropped to half (soft room-scale falloff)."""
    glass_tint: tuple[float, float, float] = (0.78, 0.86, 0.88)
    """Multiplier on what is seen through glass."""
    glass_reflect: float = 0.12
    """Fraction of a light sky-blue reflection added on glass."""
    gamma: float = 1.0 / 1.15
    """Display gamma applied after shading."""
    background_rgb: tuple[int, int, int] = (18, 18, 20)
    """Colour where a ray hits nothing."""
    threads: int = 0
    """Ray casting threads (0: all cores)."""


@dataclass
class RenderOutput:
    """One rendered view (ideal sensor).

    Attributes:
        depth_m: (H, W) float32 z-depth of the first surface, glass included; 0 = no hit.
        depth_through_m: (H, W) float32 z-depth of the first non-glass surface; 0 = no hit.
        glass: (H, W) bool pixels whose first surface is glass.
        rgb: (H, W, 3) uint8 shaded colour.
        instance: (H, W) uint16 instance id (0 = structure / nothing); a glass pane
            counts for its owner (a door's glass is the door).
        class_ids: (H, W) uint8 class of ``CLASS_IDS``.
        cos_incidence: (H, W) float32 cosine of the angle between ray and first-surface normal.
        timings_ms: raycast / shading times of this view.
    """

    depth_m: np.ndarray
    depth_through_m: np.ndarray
    glass: np.ndarray
    rgb: np.ndarray
    instance: np.ndarray
    class_ids: np.ndarray
    cos_incidence: np.ndarray
    timings_ms: dict[str, float] = field(default_factory=dict)


class SceneRenderer:
    """Render RGB-D, instance and class masks of a set of meshes from camera poses.

    Args:
        meshes: the scene (structure and objects) in world coordinates.
        intrinsics: pinhole camera (640x480 D435-like by default upstream).
        config: lighting.
    """

    def __init__(self, meshes: list[RenderMesh], intrinsics: CameraIntrinsics, config: RenderConfig | None = None) -> None:
        import open3d as o3d

        if not meshes:
            raise ValueError("SceneRenderer: the scene has no meshes")
        self._o3d = o3d
        self.config = config or RenderConfig()
        self.intrinsics = intrinsics
        self._scene = o3d.t.geometry.RaycastingScene()
        offsets = [0]
        inst, cls = [], []
        for m in meshes:
            gid = self._scene.add_triangles(
                o3d.core.Tensor(m.vertices), o3d.core.Tensor(m.faces.astype(np.uint32))
            )
            if gid != len(inst):
                raise RuntimeError("RaycastingScene returned non-sequential geometry ids")
            offsets.append(offsets[-1] + len(m.faces))
            inst.append(m.instance_id)
            cls.append(m.class_id)
        # Lookup tables with a last "nothing hit" entry, so that misses index it.
        n_tri, n_geom = int(offsets[-1]), len(meshes)
        bg = np.asarray(self.config.background_rgb, dtype=np.float32) / 255.0
        self._face_offset = np.asarray(offsets, dtype=np.int64)  # offsets[n_geom] = n_tri
        self._face_colors = np.vstack([np.concatenate([m.face_colors for m in meshes]).astype(np.float32) / 255.0, bg])
        self._face_glass = np.r_[np.concatenate([m.glass for m in meshes]), False]
        self._geom_instance = np.asarray([*inst, 0], dtype=np.uint16)
        self._geom_class = np.asarray([*cls, 0], dtype=np.uint8)
        self.n_triangles = n_tri
        self.n_geometries = n_geom
        rays_cam = pixel_rays(intrinsics).reshape(-1, 3)  # z = 1: t_hit is z-depth
        self._rx = np.ascontiguousarray(rays_cam[:, 0], dtype=np.float32)
        self._ry = np.ascontiguousarray(rays_cam[:, 1], dtype=np.float32)
        self._inv_len = (1.0 / np.linalg.norm(rays_cam, axis=1)).astype(np.float32)
        self._rays = np.empty((len(rays_cam), 6), dtype=np.float32)
        self._invalid = np.uint32(o3d.t.geometry.RaycastingScene.INVALID_ID)
        L = np.asarray(self.config.light_direction, dtype=np.float32)
        self._light = L / np.linalg.norm(L)
        # Gamma as a lookup table on 10-bit linear values.
        self._gamma_lut = (np.linspace(0.0, 1.0, 1024) ** self.config.gamma * 255.0 + 0.5).astype(np.uint8)

    def _cast(self, rays: np.ndarray) -> dict[str, np.ndarray]:
        out = self._scene.cast_rays(self._o3d.core.Tensor(rays), nthreads=self.config.threads)
        return {k: out[k].numpy() for k in ("t_hit", "geometry_ids", "primitive_ids", "primitive_normals")}

    def _faces(self, gid: np.ndarray, pid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clamped geometry ids (misses -> sentinel) and global face ids (misses -> sentinel)."""
        g = np.minimum(gid, self.n_geometries).astype(np.int64)
        face = np.where(gid != self._invalid, self._face_offset[g] + pid.astype(np.int64), self.n_triangles)
        return g, face

    def render(self, T_world_cam: np.ndarray) -> RenderOutput:
        """Render the view of a camera at ``T_world_cam`` (4, 4), OpenCV axes."""
        T = check_transform(T_world_cam, "SceneRenderer.render: T_world_cam")
        cfg = self.config
        H, W = self.intrinsics.shape
        t0 = time.perf_counter()
        # Element-wise products only: small matrix products through BLAS spin threads.
        R = T[:3, :3].astype(np.float32)
        rays = self._rays
        rays[:, :3] = T[:3, 3].astype(np.float32)
        for k in range(3):
            rays[:, 3 + k] = R[k, 0] * self._rx + R[k, 1] * self._ry + R[k, 2]
        dx, dy, dz = rays[:, 3], rays[:, 4], rays[:, 5]
        hit = self._cast(rays)
        t_hit, gid, normals = hit["t_hit"], hit["geometry_ids"], hit["primitive_normals"]
        valid = gid != self._invalid
        g, face = self._faces(gid, hit["primitive_ids"])
        glass = self._face_glass[face]
        depth = np.where(valid, t_hit, 0.0).astype(np.float32)
        instance = self._geom_instance[g]
        classes = self._geom_class[g]
        ndotd = normals[:, 0] * dx + normals[:, 1] * dy + normals[:, 2] * dz
        cos_inc = np.abs(ndotd) * self._inv_len

        # Continue rays through glass (up to three panes) to the surface behind.
        t_sh, face_sh, n_sh, ndotd_sh = t_hit, face, normals, ndotd
        if glass.any():
            t_sh, face_sh, n_sh = t_hit.copy(), face.copy(), normals.copy()
            pending = np.flatnonzero(glass)
            t_acc = t_hit[pending].copy()
            for _ in range(3):
                if len(pending) == 0:
                    break
                r2 = rays[pending]
                r2[:, :3] += r2[:, 3:] * (t_acc + 1e-3)[:, None]
                h2 = self._cast(r2)
                _, f2 = self._faces(h2["geometry_ids"], h2["primitive_ids"])
                t2 = t_acc + 1e-3 + h2["t_hit"]
                t_sh[pending], face_sh[pending], n_sh[pending] = t2, f2, h2["primitive_normals"]
                still = self._face_glass[f2]
                pending, t_acc = pending[still], t2[still]
            ndotd_sh = n_sh[:, 0] * dx + n_sh[:, 1] * dy + n_sh[:, 2] * dz
        hit_sh = face_sh != self.n_triangles
        depth_through = np.where(hit_sh, t_sh, 0.0).astype(np.float32)
        t1 = time.perf_counter()

        # Lambert shading of the first opaque surface; normals are flipped to face the camera.
        head = np.abs(ndotd_sh) * self._inv_len
        L = self._light
        n_dot_l = n_sh[:, 0] * L[0] + n_sh[:, 1] * L[1] + n_sh[:, 2] * L[2]
        over = np.clip(-np.sign(ndotd_sh) * n_dot_l, 0.0, 1.0)
        dist = np.where(hit_sh, t_sh, 0.0) / self._inv_len
        light = (cfg.ambient + cfg.overhead * over + cfg.headlight * head) / (1.0 + (dist / cfg.falloff_m) ** 2)
        light = np.where(hit_sh | glass, light, 1.0).astype(np.float32)
        rgb = self._face_colors[face_sh] * light[:, None]
        if glass.any():
            tint = np.asarray(cfg.glass_tint, dtype=np.float32) * (1.0 - cfg.glass_reflect)
            sky = cfg.glass_reflect * np.asarray([0.80, 0.88, 0.95], dtype=np.float32)
            rgb[glass] = rgb[glass] * tint + sky
        rgb8 = self._gamma_lut[np.minimum(rgb * 1023.0, 1023.0).astype(np.uint16)]
        t2_ = time.perf_counter()
        return RenderOutput(
            depth_m=depth.reshape(H, W),
            depth_through_m=depth_through.reshape(H, W),
            glass=glass.reshape(H, W),
            rgb=rgb8.reshape(H, W, 3),
            instance=instance.reshape(H, W),
            class_ids=classes.reshape(H, W),
            cos_incidence=np.where(valid, cos_inc, 0.0).astype(np.float32).reshape(H, W),
            timings_ms={"raycast": (t1 - t0) * 1e3, "shading": (t2_ - t1) * 1e3},
        )
