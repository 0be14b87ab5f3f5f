"""A tiny in-memory asset library of box-built furniture, for tests and benchmarks.

The real library lives in :mod:`assetmap.assets`; this one needs no files on disk except
its GLBs (written on demand) and follows the same conventions: z up, metres, origin at the
footprint centre on the floor (min z = 0), front facing +x, per-face RGBA colours.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from assetmap.types import Asset

__all__ = ["ToyLibrary", "toy_mesh", "TOY_FAMILIES"]


def _box(size, centre, color):
    import trimesh

    m = trimesh.creation.box(extents=size)
    m.apply_translation(centre)
    m.visual.face_colors = np.tile(np.asarray(list(color) + [255], np.uint8), (len(m.faces), 1))
    return m


def _cyl(radius, height, centre, color, sections=24):
    import trimesh

    m = trimesh.creation.cylinder(radius=radius, height=height, sections=sections)
    m.apply_translation(centre)
    m.visual.face_colors = np.tile(np.asarray(list(color) + [255], np.uint8), (len(m.faces), 1))
    return m


def _legs(w, d, h, t, color, inset=0.03):
    xs, ys = w / 2 - inset - t / 2, d / 2 - inset - t / 2
    return [_box((t, t, h), (sx * xs, sy * ys, h / 2), color) for sx in (-1, 1) for sy in (-1, 1)]


def toy_mesh(family: str, p: dict):
    """A furniture mesh of ``family`` with parameters ``p`` (sizes in metres, colours RGB)."""
    import trimesh

    c = tuple(p.get("color", (150, 110, 70)))
    c2 = tuple(p.get("color2", (60, 60, 70)))
    parts = []
    if family == "chair":
        w, d, sh, bh = p.get("w", 0.46), p.get("d", 0.46), p.get("seat_h", 0.45), p.get("back_h", 0.45)
        parts += _legs(w, d, sh - 0.04, 0.035, c2)
        parts.append(_box((d, w, 0.04), (0, 0, sh - 0.02), c))
        parts.append(_box((0.04, w, bh), (-d / 2 + 0.02, 0, sh + bh / 2), c))  # back at -x: seat opens to +x
    elif family == "stool":
        r, h = p.get("r", 0.18), p.get("h", 0.65)
        parts.append(_cyl(0.025, h - 0.04, (0, 0, (h - 0.04) / 2), c2))
        parts.append(_cyl(r * 1.1, 0.03, (0, 0, 0.015), c2))
        parts.append(_cyl(r, 0.04, (0, 0, h - 0.02), c))
    elif family == "table":
        w, d, h = p.get("w", 1.2), p.get("d", 0.7), p.get("h", 0.74)
        parts += _legs(d, w, h - 0.03, 0.05, c2)
        parts.append(_box((d, w, 0.03), (0, 0, h - 0.015), c))
    elif family == "round_table":
        r, h = p.get("r", 0.4), p.get("h", 0.74)
        parts.append(_cyl(0.04, h - 0.03, (0, 0, (h - 0.03) / 2), c2))
        parts.append(_cyl(0.25 * r + 0.1, 0.03, (0, 0, 0.015), c2))
        parts.append(_cyl(r, 0.03, (0, 0, h - 0.015), c, sections=32))
    elif family == "couch":
        w, d, h = p.get("w", 1.8), p.get("d", 0.85), p.get("h", 0.8)
        sh = p.get("seat_h", 0.42)
        parts.append(_box((d, w, sh), (0, 0, sh / 2), c))
        parts.append(_box((0.2, w, h - sh), (-d / 2 + 0.1, 0, sh + (h - sh) / 2), c))
        for s in (-1, 1):
            parts.append(_box((d - 0.2, 0.18, 0.22), (0.1, s * (w / 2 - 0.09), sh + 0.11), c2))
    elif family == "cabinet":
        w, d, h = p.get("w", 0.8), p.get("d", 0.45), p.get("h", 1.0)
        parts.append(_box((d, w, h), (0, 0, h / 2), c))
        for z in np.linspace(0.25 * h, 0.85 * h, p.get("drawers", 3)):
            parts.append(_box((0.03, 0.16, 0.03), (d / 2 + 0.015, 0, z), c2))  # handles on the front
    elif family == "shelf":
        w, d, h = p.get("w", 0.9), p.get("d", 0.35), p.get("h", 1.8)
        for s in (-1, 1):
            parts.append(_box((d, 0.03, h), (0, s * (w / 2 - 0.015), h / 2), c))
        parts.append(_box((0.02, w, h), (-d / 2 + 0.01, 0, h / 2), c))
        for z in np.linspace(0.02, h - 0.02, p.get("levels", 5)):
            parts.append(_box((d, w - 0.06, 0.025), (0, 0, z), c2))
    elif family == "door":
        w, h = p.get("w", 0.9), p.get("h", 2.05)
        parts.append(_box((0.05, w, h), (0, 0, h / 2), c))
        parts.append(_box((0.06, 0.12, 0.03), (0.055, w / 2 - 0.12, 1.0), c2))
    elif family == "monitor":
        w, h = p.get("w", 0.55), p.get("h", 0.45)
        parts.append(_box((0.2, 0.25, 0.02), (0, 0, 0.01), c2))
        parts.append(_box((0.04, 0.06, 0.12), (-0.02, 0, 0.08), c2))
        parts.append(_box((0.03, w, h - 0.12), (0, 0, 0.12 + (h - 0.12) / 2), (20, 20, 25)))
    else:
        raise ValueError(f"toy_mesh: unknown family {family!r}")
    mesh = trimesh.util.concatenate(parts)
    mesh.apply_translation([0.0, 0.0, -mesh.bounds[0, 2]])
    return mesh


TOY_FAMILIES = {
    "chair": ("chair", "chair"), "stool": ("chair", "stool"), "couch": ("chair", "couch"),
    "table": ("table", "table"), "round_table": ("table", "round table"),
    "cabinet": ("storage", "cabinet"), "shelf": ("storage", "shelf"),
    "door": ("door", "door"), "monitor": ("monitor", "monitor"),
}

_RANGES = {
    "chair": {"w": (0.4, 0.55), "d": (0.4, 0.55), "seat_h": (0.4, 0.5), "back_h": (0.3, 0.55)},
    "stool": {"r": (0.14, 0.22), "h": (0.45, 0.8)},
    "couch": {"w": (1.2, 2.2), "d": (0.75, 0.95), "h": (0.7, 0.9), "seat_h": (0.38, 0.46)},
    "table": {"w": (0.8, 1.8), "d": (0.6, 0.9), "h": (0.7, 1.05)},
    "round_table": {"r": (0.3, 0.6), "h": (0.5, 1.05)},
    "cabinet": {"w": (0.5, 1.2), "d": (0.35, 0.6), "h": (0.6, 1.3)},
    "shelf": {"w": (0.6, 1.2), "d": (0.25, 0.4), "h": (1.0, 2.0)},
    "door": {"w": (0.8, 1.0), "h": (2.0, 2.2)},
    "monitor": {"w": (0.45, 0.7), "h": (0.35, 0.55)},
}


class ToyLibrary:
    """An in-memory library of toy furniture: iterate :class:`Asset`, get meshes by id.

    Meshes are written as GLB under ``root`` on construction so that the catalog hash
    of an index built over it sees file contents, like a real library.
    """

    def __init__(self, root: str | Path, specs: list[tuple[str, str, dict]]):
        self.root = Path(root)
        self._assets: dict[str, Asset] = {}
        self._meshes: dict[str, object] = {}
        (self.root / "meshes").mkdir(parents=True, exist_ok=True)
        for asset_id, family, params in specs:
            mesh = toy_mesh(family, params)
            path = self.root / "meshes" / f"{asset_id}.glb"
            mesh.export(path)
            category, label = TOY_FAMILIES[family]
            self._assets[asset_id] = Asset(asset_id, category, label, path, None, mesh.extents, dict(params))
            self._meshes[asset_id] = mesh

    @classmethod
    def random(cls, root: str | Path, n_per_family: int = 3, seed: int = 0,
               families: list[str] | None = None) -> ToyLibrary:
        """``n_per_family`` random variants of each family (deterministic in ``seed``)."""
        rng = np.random.default_rng(seed)
        specs = []
        for family in families or list(TOY_FAMILIES):
            for i in range(n_per_family):
                p = {k: float(rng.uniform(*r)) for k, r in _RANGES[family].items()}
                p["color"] = rng.integers(40, 230, 3).tolist()
                p["color2"] = rng.integers(20, 120, 3).tolist()
                specs.append((f"{family}_{i:02d}", family, p))
        return cls(root, specs)

    def __iter__(self) -> Iterator[Asset]:
        return iter(self._assets.values())

    def __len__(self) -> int:
        return len(self._assets)

    def __getitem__(self, asset_id: str) -> Asset:
        return self._assets[asset_id]

    def mesh(self, asset_id: str):
        return self._meshes[asset_id]


def observe(mesh, T_world_asset: np.ndarray, rng: np.random.Generator, n_views: int = 1,
            azimuth_rad: float | None = None, spread_rad: float = 0.6, distance_m: tuple = (1.6, 2.6),
            height_m: tuple = (0.3, 0.45), noise_m: float = 0.0025, voxel_m: float = 0.015,
            width: int = 320, height: int = 240):
    """Simulate a robot observing an asset placed at ``T_world_asset``.

    Cameras at knee height (``height_m``), ``distance_m`` from the asset, pitched up a
    little, around ``azimuth_rad`` (asset frame; random when None) within
    ``spread_rad``. Depth noise grows with range squared (``noise_m`` at 1 m: 1 cm at 2 m).

    Returns:
        points_world (N, 3) float32 voxel-downsampled, colors (N, 3) uint8 and the
        (4, 4) camera-to-world poses.
    """
    from assetmap.geometry.camera import CameraIntrinsics
    from assetmap.geometry.voxels import voxel_downsample
    from assetmap.retrieval.views import MeshScene, look_at, render_view

    scene = mesh if isinstance(mesh, MeshScene) else MeshScene.from_trimesh(mesh)
    K = CameraIntrinsics.realsense_d435().scaled(width / 640)
    az0 = rng.uniform(-np.pi, np.pi) if azimuth_rad is None else azimuth_rad
    pts, cols, poses = [], [], []
    for _ in range(n_views):
        az = az0 + rng.uniform(-spread_rad, spread_rad) / 2
        d = rng.uniform(*distance_m)
        eye = np.array([d * np.cos(az), d * np.sin(az), rng.uniform(*height_m)])
        fwd = -np.array([np.cos(az), np.sin(az), 0.0])
        target = eye + fwd + np.array([0.0, 0.0, np.tan(np.radians(rng.uniform(0, 15)))])
        T_asset_cam = look_at(eye, target)
        v = render_view(scene, T_asset_cam, K)
        rng_dist = np.linalg.norm(v.points - eye, axis=1, keepdims=True)
        ray = (v.points - eye) / np.maximum(rng_dist, 1e-9)
        noisy = v.points + ray * rng.normal(0.0, noise_m * rng_dist**2, rng_dist.shape)
        pts.append(noisy)
        cols.append(v.colors)
        poses.append(T_world_asset @ T_asset_cam)
    p = np.concatenate(pts)
    p_world = (p @ T_world_asset[:3, :3].T + T_world_asset[:3, 3]).astype(np.float32)
    p_world, c = voxel_downsample(p_world, voxel_m, np.concatenate(cols))
    return p_world, c, poses
