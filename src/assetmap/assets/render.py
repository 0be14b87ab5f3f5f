"""Ray-cast views of a single asset mesh (no OpenGL): colour, depth and face ids.

Uses Open3D's ``RaycastingScene`` on the CPU. Colours are the mesh's face colours shaded
by a headlight and a sky light; glass faces (``mesh.metadata["glass"]``) are drawn
see-through (blended with what lies behind them).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh


@dataclass
class AssetView:
    """One rendered view.

    Attributes:
        rgb: (H, W, 3) uint8; background pixels are ``background``.
        depth_m: (H, W) float32 distance along the optical axis, metres (0 = background).
        face_id: (H, W) int64 index of the first face hit, -1 on background.
        eye: (3,) camera position, asset frame, metres.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    face_id: np.ndarray
    eye: np.ndarray


def _scene(mesh: trimesh.Trimesh, keep: np.ndarray | None = None):
    import open3d as o3d

    faces = np.asarray(mesh.faces, dtype=np.uint32)
    ids = np.arange(len(faces))
    if keep is not None:
        faces, ids = faces[keep], ids[keep]
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(np.asarray(mesh.vertices, dtype=np.float32)), o3d.core.Tensor(np.ascontiguousarray(faces))
    )
    return scene, ids


def render_view(
    mesh: trimesh.Trimesh,
    width: int = 256,
    height: int = 256,
    azimuth_deg: float = -35.0,
    elevation_deg: float = 25.0,
    fov_deg: float = 40.0,
    background: tuple[int, int, int] = (255, 255, 255),
) -> AssetView:
    """Render ``mesh`` (asset frame: z up, front +x) from azimuth/elevation around its box centre.

    Azimuth 0 looks at the front (camera on +x), positive azimuth moves the camera toward
    +y. The distance is chosen so the bounding sphere fills the view.
    """
    import open3d as o3d

    if len(mesh.faces) == 0:
        raise ValueError("render_view: mesh has no faces")
    lo, hi = mesh.bounds
    centre = (lo + hi) / 2.0
    radius = float(np.linalg.norm(hi - lo) / 2.0) or 1.0
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    direction = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    dist = radius / np.sin(np.deg2rad(fov_deg) / 2.0) * 1.02
    eye = centre + dist * direction
    # OpenCV-style camera (x right, y down, z forward), row 0 at the top of the image.
    forward = -direction
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right = right / np.linalg.norm(right) if np.linalg.norm(right) > 1e-9 else np.array([0.0, -1.0, 0.0])
    down = np.cross(forward, right)
    f_px = 0.5 * width / np.tan(np.deg2rad(fov_deg) / 2.0)
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    ray_dirs = (forward[None, None, :] + ((u - width / 2.0) / f_px)[..., None] * right
                + ((v - height / 2.0) / f_px)[..., None] * down)
    rays_np = np.concatenate([np.broadcast_to(eye, ray_dirs.shape), ray_dirs], axis=-1).astype(np.float32)
    rays = o3d.core.Tensor(rays_np)
    scene, ids = _scene(mesh)
    hit = scene.cast_rays(rays)
    t_hit = hit["t_hit"].numpy()
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    valid = np.isfinite(t_hit)
    face_id = np.where(valid, ids[np.where(valid, prim, 0)], -1)

    colors = np.asarray(mesh.visual.face_colors, dtype=np.float64)[:, :3]
    normals = np.asarray(mesh.face_normals, dtype=np.float64)
    rgb = _shade(colors, normals, face_id, ray_dirs, direction, background)

    glass = np.asarray(mesh.metadata.get("glass", np.zeros(len(mesh.faces), bool)), dtype=bool)
    if glass.shape == (len(mesh.faces),) and glass.any():
        behind_scene, behind_ids = _scene(mesh, keep=~glass)
        hit2 = behind_scene.cast_rays(rays)
        v2 = np.isfinite(hit2["t_hit"].numpy())
        fid2 = np.where(v2, behind_ids[np.where(v2, hit2["primitive_ids"].numpy().astype(np.int64), 0)], -1)
        rgb_behind = _shade(colors, normals, fid2, ray_dirs, direction, background)
        on_glass = valid & glass[np.maximum(face_id, 0)]
        tint = np.array([170.0, 210.0, 225.0])
        rgb[on_glass] = 0.7 * rgb_behind[on_glass] + 0.3 * tint

    # Depth along the optical axis (rays from create_rays_pinhole are not normalised).
    axis = -direction
    depth = np.where(valid, t_hit * (ray_dirs @ axis), 0.0).astype(np.float32)
    return AssetView(rgb=np.clip(rgb, 0, 255).astype(np.uint8), depth_m=depth, face_id=face_id, eye=eye)


def _shade(colors, normals, face_id, ray_dirs, view_dir, background) -> np.ndarray:
    valid = face_id >= 0
    fid = np.maximum(face_id, 0)
    n = normals[fid]
    d = ray_dirs / np.linalg.norm(ray_dirs, axis=-1, keepdims=True)
    facing = -(n * d).sum(-1)  # > 0: the face looks at the camera
    key = np.array([0.3, 0.5, 0.8])
    key /= np.linalg.norm(key)
    lambert = 0.45 * np.abs(facing) + 0.35 * np.clip(n @ key, 0.0, 1.0) + 0.3
    rgb = colors[fid] * np.clip(lambert, 0.0, 1.15)[..., None]
    # Back faces seen from outside (inside-out parts) show up magenta: a visible bug.
    back = valid & (facing < -1e-3)
    rgb[back] = 0.5 * rgb[back] + 0.5 * np.array([255.0, 0.0, 255.0])
    rgb[~valid] = background
    return rgb
