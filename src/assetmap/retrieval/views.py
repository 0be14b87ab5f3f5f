"""Render partial views of an asset mesh without OpenGL (Open3D ray casting).

An asset is looked at the way the robot looks at furniture: a camera about 0.35 m above
the floor, 1.5-2.5 m away, level or pitched slightly up, from 8 azimuths around the
object. Each view gives the depth image, the hit points in the asset frame with their
normals and face colours (the partial point cloud the robot would get) and a shaded RGB
image (for image embedders). ``elevation_deg`` switches to the seed paper's layout: a
camera on a sphere around the object at that elevation, looking at its centre.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from assetmap.geometry.camera import CameraIntrinsics, pixel_rays
from assetmap.geometry.se3 import transform_points

__all__ = ["AssetView", "MeshScene", "ViewConfig", "look_at", "render_asset_views", "render_view"]


@dataclass
class ViewConfig:
    """How the views of an asset are rendered for indexing."""

    n_azimuths: int = 8
    """Number of views, at azimuths evenly spaced around the asset."""
    azimuth_offset_deg: float = 22.5
    """Azimuth of the first view, degrees from the asset's front (+x); off-axis views see two sides."""
    camera_height_m: float = 0.35
    """Camera height above the floor (robot vantage), metres; ignored when elevation_deg is set."""
    pitch_deg: float = 8.0
    """Upward pitch of the robot-vantage camera, degrees (0 = level)."""
    min_distance_m: float = 1.5
    """Closest camera distance to the asset's origin, metres."""
    max_distance_m: float = 2.5
    """Farthest camera distance, metres; the distance grows with the asset's footprint."""
    elevation_deg: float | None = None
    """If set, the paper's layout: camera on a sphere at this elevation looking at the centre."""
    width: int = 160
    """Rendered image width, pixels."""
    height: int = 120
    """Rendered image height, pixels."""
    fx: float = 154.0
    """Focal length, pixels (154 at 160 px width is a RealSense D435's ~55 deg field of view)."""
    max_range_m: float = 6.0
    """Hits farther than this are dropped, metres."""

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return CameraIntrinsics(self.width, self.height, self.fx, self.fx, (self.width - 1) / 2, (self.height - 1) / 2)

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass
class AssetView:
    """One rendered view of an asset (asset frame: z up, origin at the footprint centre).

    Attributes:
        T_asset_cam: (4, 4) camera-to-asset pose (OpenCV camera axes).
        depth_m: (H, W) float32 depth along the optical axis, metres; 0 = no hit.
        rgb: (H, W, 3) uint8 shaded face colours (black background).
        points: (N, 3) float32 hit points, asset frame, metres.
        normals: (N, 3) float32 unit face normals of the hits, facing the camera.
        colors: (N, 3) uint8 face colours of the hits (unshaded).
        azimuth_rad: azimuth of the camera around the asset, radians from +x.
    """

    T_asset_cam: np.ndarray
    depth_m: np.ndarray
    rgb: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    azimuth_rad: float = 0.0


@dataclass
class MeshScene:
    """A triangle mesh ready for ray casting, with per-face RGB colours.

    Build it once per mesh with :meth:`from_trimesh`; casting against it is cheap.
    """

    scene: object
    face_colors: np.ndarray
    bounds: np.ndarray
    _extra: dict = field(default_factory=dict, repr=False)

    @classmethod
    def from_trimesh(cls, mesh) -> MeshScene:
        """Wrap a ``trimesh.Trimesh`` (or Scene, concatenated) in an Open3D raycasting scene."""
        import open3d as o3d
        import trimesh

        if isinstance(mesh, trimesh.Scene):
            mesh = mesh.to_geometry() if hasattr(mesh, "to_geometry") else mesh.dump(concatenate=True)
        faces = np.asarray(mesh.faces, dtype=np.uint32)
        verts = np.asarray(mesh.vertices, dtype=np.float32)
        if len(faces) == 0:
            raise ValueError("MeshScene: mesh has no faces")
        if not np.all(np.isfinite(verts)):
            raise ValueError("MeshScene: mesh has non-finite vertices")
        try:
            colors = np.asarray(mesh.visual.face_colors)[:, :3].astype(np.uint8)
        except Exception:  # textured or colourless meshes: a neutral grey
            colors = np.full((len(faces), 3), 160, np.uint8)
        if len(colors) != len(faces):
            colors = np.full((len(faces), 3), 160, np.uint8)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(verts), o3d.core.Tensor(faces))
        bounds = np.stack([verts.min(axis=0), verts.max(axis=0)]).astype(np.float64)
        return cls(scene=scene, face_colors=colors, bounds=bounds)

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast (N, 3) rays; returns hit distance (N,) (inf on miss), face ids (N,), normals (N, 3)."""
        import open3d as o3d

        rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
        ans = self.scene.cast_rays(o3d.core.Tensor(rays))
        t = ans["t_hit"].numpy()
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        normals = ans["primitive_normals"].numpy()
        return t, prim, normals


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) camera-to-frame pose of an OpenCV camera at ``eye`` looking at ``target`` (z up)."""
    eye = np.asarray(eye, dtype=np.float64)
    fwd = np.asarray(target, dtype=np.float64) - eye
    fwd /= np.linalg.norm(fwd)
    up = np.array([0.0, 0.0, 1.0]) if up is None else np.asarray(up, dtype=np.float64)
    right = np.cross(fwd, up)
    if np.linalg.norm(right) < 1e-8:  # looking straight up or down
        right = np.cross(fwd, np.array([1.0, 0.0, 0.0]))
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = right, down, fwd, eye
    return T


def render_view(scene: MeshScene, T_frame_cam: np.ndarray, intrinsics: CameraIntrinsics,
                max_range_m: float = 6.0) -> AssetView:
    """Render the mesh from a camera at ``T_frame_cam`` (the mesh's frame, OpenCV camera axes).

    Returns an :class:`AssetView` whose points, normals and colours are in the mesh's frame.
    """
    rays_cam = pixel_rays(intrinsics).reshape(-1, 3)
    R = T_frame_cam[:3, :3]
    dirs = rays_cam @ R.T
    norms = np.linalg.norm(dirs, axis=1, keepdims=True)
    dirs_unit = dirs / norms
    origins = np.broadcast_to(T_frame_cam[:3, 3], dirs.shape)
    t, prim, normals = scene.cast(origins, dirs_unit)
    hit = np.isfinite(t) & (t < max_range_m)
    depth = np.zeros(len(t), np.float32)
    depth[hit] = (t[hit] / norms[hit, 0]).astype(np.float32)  # ray length -> z depth
    points = (origins[hit] + dirs_unit[hit] * t[hit, None]).astype(np.float32)
    n = normals[hit].astype(np.float32)
    flip = np.einsum("ij,ij->i", n, dirs_unit[hit]) > 0  # make normals face the camera
    n[flip] *= -1
    colors = scene.face_colors[prim[hit]]
    shade = 0.35 + 0.65 * np.abs(np.einsum("ij,ij->i", n, dirs_unit[hit]))
    rgb = np.zeros((len(t), 3), np.uint8)
    rgb[hit] = np.clip(colors * shade[:, None], 0, 255).astype(np.uint8)
    H, W = intrinsics.shape
    return AssetView(
        T_asset_cam=np.asarray(T_frame_cam, dtype=np.float64),
        depth_m=depth.reshape(H, W),
        rgb=rgb.reshape(H, W, 3),
        points=points,
        normals=n,
        colors=colors,
    )


def view_poses(bounds: np.ndarray, config: ViewConfig) -> list[tuple[float, np.ndarray]]:
    """(azimuth, T_asset_cam) of each indexing view of an asset with (2, 3) ``bounds``."""
    bounds = np.asarray(bounds, dtype=np.float64)
    size = bounds[1] - bounds[0]
    centre = bounds.mean(axis=0)
    footprint = float(np.hypot(size[0], size[1]))
    dist = float(np.clip(1.1 + 0.8 * footprint, config.min_distance_m, config.max_distance_m))
    out = []
    for i in range(config.n_azimuths):
        az = np.radians(config.azimuth_offset_deg) + 2 * np.pi * i / config.n_azimuths
        direction = np.array([np.cos(az), np.sin(az), 0.0])
        if config.elevation_deg is None:
            eye = np.array([centre[0], centre[1], 0.0]) + dist * direction
            eye[2] = config.camera_height_m
            target = eye - direction + np.array([0.0, 0.0, np.tan(np.radians(config.pitch_deg))])
        else:
            el = np.radians(config.elevation_deg)
            eye = centre + dist * np.array([np.cos(el) * direction[0], np.cos(el) * direction[1], np.sin(el)])
            target = centre
        out.append((float(az), look_at(eye, target)))
    return out


def render_asset_views(mesh, config: ViewConfig | None = None) -> list[AssetView]:
    """Render ``config.n_azimuths`` partial views of an asset mesh (trimesh or :class:`MeshScene`).

    Views with no hit are kept (empty points) so view indices stay aligned with azimuths.
    """
    config = config or ViewConfig()
    scene = mesh if isinstance(mesh, MeshScene) else MeshScene.from_trimesh(mesh)
    views = []
    for az, T_asset_cam in view_poses(scene.bounds, config):
        view = render_view(scene, T_asset_cam, config.intrinsics, config.max_range_m)
        view.azimuth_rad = az
        views.append(view)
    return views


def views_to_world(views: Sequence[AssetView], T_world_asset: np.ndarray) -> np.ndarray:
    """Stack the views' points and map them to the world frame: (N, 3) float32."""
    pts = [v.points for v in views if len(v.points)]
    if not pts:
        return np.zeros((0, 3), np.float32)
    return transform_points(T_world_asset, np.concatenate(pts)).astype(np.float32)
