"""Convex collision parts of asset meshes, cached on disk by mesh hash.

Each asset mesh (z up, metres, asset frame) is decomposed into convex parts with CoACD;
when CoACD fails it falls back to V-HACD (``pybullet.vhacd``) and then to the single
convex hull, and logs which one it used. The parts are written as one OBJ file per
asset (one ``o part_<k>`` group per convex part), which PyBullet loads as a compound
of convex hulls, plus a JSON sidecar with the part count, volume and centroid. The
cache key is a hash of the mesh's vertices and faces and of the decomposition
settings, so an edited asset or a changed setting never reuses a stale collider.
"""

from __future__ import annotations

import hashlib
import logging
import re
import shutil
import tempfile
import time
import weakref
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import trimesh

from assetmap.io.atomic import atomic_write_text, read_json, write_json
from assetmap.physics.config import DecompositionConfig

log = logging.getLogger(__name__)

__all__ = ["ColliderCache", "ConvexParts", "decompose", "mesh_hash"]

_MIN_PART_VOLUME_M3 = 1e-9


@dataclass(frozen=True)
class ConvexParts:
    """The convex collider of one asset.

    Attributes:
        asset_id: the asset it belongs to.
        path: OBJ file of the parts (asset frame, metres), one ``o`` group per part.
        n_parts: number of convex parts.
        volume_m3: summed volume of the parts at scale 1, m^3.
        centroid: (3,) volume centroid of the parts, asset frame, metres.
        method: what produced them: "convex-input", "components" (one hull per convex
            connected component), "components+coacd", "coacd", "vhacd" or "hull".
        key: cache key (mesh hash + settings).
        seconds: decomposition time of this call (0 when read from the cache).
        cached: whether the parts were read from the cache.
    """

    asset_id: str
    path: Path
    n_parts: int
    volume_m3: float
    centroid: np.ndarray
    method: str
    key: str
    seconds: float = 0.0
    cached: bool = False


def mesh_hash(mesh: trimesh.Trimesh) -> str:
    """Stable hex digest of a mesh's vertices (rounded to 1 um) and faces."""
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(np.round(np.asarray(mesh.vertices, dtype=np.float64), 6)).tobytes())
    h.update(np.ascontiguousarray(np.asarray(mesh.faces, dtype=np.int64)).tobytes())
    return h.hexdigest()


def _check_mesh(asset_id: str, mesh: trimesh.Trimesh) -> None:
    if not isinstance(mesh, trimesh.Trimesh):
        raise ValueError(f"asset {asset_id!r}: expected a trimesh.Trimesh, got {type(mesh).__name__}")
    v = np.asarray(mesh.vertices)
    if len(v) < 4 or len(mesh.faces) == 0:
        raise ValueError(f"asset {asset_id!r}: mesh is empty ({len(v)} vertices, {len(mesh.faces)} faces)")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"asset {asset_id!r}: mesh has non-finite vertices")
    if np.ptp(v, axis=0).min() <= 0:
        raise ValueError(f"asset {asset_id!r}: mesh is flat (zero extent along an axis)")


def _hulls(parts: list[tuple[np.ndarray, np.ndarray]], bounds: np.ndarray) -> list[trimesh.Trimesh]:
    """Convex hulls of the parts, clipped to the mesh's bounds.

    Decomposers inflate their hulls slightly (CoACD by up to ~1 % of the size); clipping
    keeps an asset's colliders within its own box so that a chair standing on the
    floor in the map also stands on the floor in the simulation.
    """
    out = []
    for verts, _faces in parts:
        v = np.clip(np.asarray(verts, dtype=np.float64), bounds[0], bounds[1])
        if len(v) < 4:
            continue
        try:
            hull = trimesh.convex.convex_hull(v)
        except Exception:  # qhull on a degenerate (flat) part
            continue
        if hull.volume > _MIN_PART_VOLUME_M3:
            out.append(hull)
    return out


def _coacd(mesh: trimesh.Trimesh, cfg: DecompositionConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    import coacd

    coacd.set_log_level("error")
    return coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)),
        threshold=cfg.threshold,
        max_convex_hull=cfg.max_convex_hulls,
        preprocess_resolution=cfg.preprocess_resolution,
        resolution=cfg.resolution,
        mcts_nodes=cfg.mcts_nodes,
        mcts_iterations=cfg.mcts_iterations,
        mcts_max_depth=cfg.mcts_max_depth,
        seed=cfg.seed,
    )


def _vhacd(mesh: trimesh.Trimesh, cfg: DecompositionConfig) -> list[tuple[np.ndarray, np.ndarray]]:
    import pybullet

    with tempfile.TemporaryDirectory(prefix="assetmap-vhacd-") as tmp:
        src, dst, logf = Path(tmp, "in.obj"), Path(tmp, "out.obj"), Path(tmp, "log.txt")
        mesh.export(src)
        pybullet.vhacd(str(src), str(dst), str(logf), maxNumVerticesPerCH=64,
                       resolution=max(10000, cfg.resolution * 50))
        if not dst.exists():
            raise RuntimeError("pybullet.vhacd wrote no output")
        return [(p.vertices, p.faces) for p in _read_parts(dst)]


def _is_convex(mesh: trimesh.Trimesh, tolerance: float) -> bool:
    try:
        return bool(mesh.is_volume and mesh.volume >= (1.0 - tolerance) * mesh.convex_hull.volume)
    except Exception:  # qhull on a flat piece
        return False


def _decompose_whole(asset_id: str, mesh: trimesh.Trimesh, cfg: DecompositionConfig,
                     chain: list[str]) -> tuple[list[trimesh.Trimesh], str]:
    bounds = np.asarray(mesh.bounds, dtype=np.float64)
    for method in chain:
        if method == "hull":
            return _hulls([(mesh.vertices, mesh.faces)], bounds), "hull"
        try:
            raw = _coacd(mesh, cfg) if method == "coacd" else _vhacd(mesh, cfg)
            parts = _hulls(raw, bounds)
            if parts:
                return parts, method
            log.warning("asset %r: %s produced no usable convex part, falling back", asset_id, method)
        except Exception as e:  # any decomposer failure falls back to the next one
            log.warning("asset %r: %s decomposition failed (%s), falling back", asset_id, method, e)
    raise AssertionError("unreachable: the chain ends with 'hull'")


def decompose(asset_id: str, mesh: trimesh.Trimesh, cfg: DecompositionConfig) -> tuple[list[trimesh.Trimesh], str]:
    """Convex parts of ``mesh`` (asset frame) and the method that produced them.

    A mesh that is already convex (volume within ``cfg.convex_tolerance`` of its
    hull's) is its own single part ("convex-input"). With ``cfg.split_components``
    every connected component that is convex becomes one part and only the others are
    decomposed ("components", or "components+<method>"). Decomposition tries
    ``cfg.method`` and falls back along coacd -> vhacd -> hull, logging a warning at
    each fallback.
    """
    _check_mesh(asset_id, mesh)
    chain = {"coacd": ["coacd", "vhacd", "hull"], "vhacd": ["vhacd", "hull"], "hull": ["hull"]}
    if cfg.method not in chain:
        raise ValueError(f"decomposition method must be one of {sorted(chain)}, got {cfg.method!r}")
    # Merge coincident vertices: meshes written with per-face vertices (for flat colours)
    # would otherwise be neither watertight nor connected.
    mesh = mesh.copy()
    mesh.merge_vertices()
    if _is_convex(mesh, cfg.convex_tolerance):
        return [mesh.convex_hull], "convex-input"
    if cfg.method == "hull" or not cfg.split_components:
        return _decompose_whole(asset_id, mesh, cfg, chain[cfg.method])
    components = mesh.split(only_watertight=False)
    if not 1 < len(components) <= cfg.max_components:
        return _decompose_whole(asset_id, mesh, cfg, chain[cfg.method])
    parts: list[trimesh.Trimesh] = []
    used: set[str] = set()
    for comp in components:
        if len(comp.vertices) < 4:
            continue
        if _is_convex(comp, cfg.component_tolerance) or not comp.is_volume:
            # Open pieces (a single-sided panel) get their hull too; flat ones drop out.
            parts.extend(_hulls([(comp.vertices, comp.faces)], np.asarray(comp.bounds)))
            continue
        sub, method = _decompose_whole(asset_id, comp, cfg, chain[cfg.method])
        parts.extend(sub)
        used.add(method)
    if not parts:
        return _decompose_whole(asset_id, mesh, cfg, chain[cfg.method])
    return parts, "+".join(["components", *sorted(used)])


def _write_parts(path: Path, parts: list[trimesh.Trimesh]) -> None:
    lines = ["# assetmap convex collider: one object per convex part, asset frame, metres"]
    offset = 1
    for k, part in enumerate(parts):
        lines.append(f"o part_{k}")
        lines.extend(f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in part.vertices)
        lines.extend(f"f {a + offset} {b + offset} {c + offset}" for a, b, c in part.faces)
        offset += len(part.vertices)
    atomic_write_text(path, "\n".join(lines) + "\n")


def _read_parts(path: Path) -> list[trimesh.Trimesh]:
    """Parts of a multi-object OBJ (one ``o`` group per part), without trimesh's merging."""
    parts, verts, faces = [], [], []
    base = 0  # OBJ indices are global across groups

    def flush() -> None:
        nonlocal verts, faces, base
        if verts and faces:
            f = np.asarray(faces, dtype=np.int64) - 1 - base
            parts.append(trimesh.Trimesh(np.asarray(verts, dtype=np.float64), f, process=False))
        base += len(verts)
        verts, faces = [], []

    for line in Path(path).read_text().splitlines():
        if line.startswith(("o ", "g ")):
            flush()
        elif line.startswith("v "):
            verts.append([float(x) for x in line.split()[1:4]])
        elif line.startswith("f "):
            faces.append([int(tok.split("/")[0]) for tok in line.split()[1:4]])
    flush()
    return parts


def _safe_name(asset_id: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", asset_id)[:80] or "asset"


class ColliderCache:
    """Convex colliders of assets, decomposed once and cached on disk.

    Args:
        cache_dir: folder of the cache (e.g. ``<library>/.collision``); None keeps the
            files in a temporary folder that lives as long as this object.
        config: decomposition settings (part of the cache key).
    """

    def __init__(self, cache_dir: str | Path | None = None, config: DecompositionConfig | None = None):
        self.config = config or DecompositionConfig()
        if cache_dir is None:
            tmp = tempfile.mkdtemp(prefix="assetmap-collision-")
            weakref.finalize(self, shutil.rmtree, tmp, ignore_errors=True)
            cache_dir = tmp
        self.cache_dir = Path(cache_dir)
        self._memo: dict[str, ConvexParts] = {}
        self._vertices: dict[str, np.ndarray] = {}

    def vertices(self, parts: ConvexParts) -> np.ndarray:
        """(V, 3) vertices of all convex parts of ``parts`` (asset frame, scale 1, metres)."""
        if parts.key not in self._vertices:
            lines = [ln[2:] for ln in Path(parts.path).read_text().splitlines() if ln.startswith("v ")]
            self._vertices[parts.key] = np.array(" ".join(lines).split(), dtype=np.float64).reshape(-1, 3)
        return self._vertices[parts.key]

    def get(self, asset_id: str, mesh: trimesh.Trimesh) -> ConvexParts:
        """The convex parts of ``mesh``, from memory, the disk cache or a new decomposition."""
        _check_mesh(asset_id, mesh)
        key = hashlib.sha1(f"{mesh_hash(mesh)}|{self.config.fingerprint()}".encode()).hexdigest()[:16]
        if key in self._memo:
            return replace(self._memo[key], seconds=0.0, cached=True)
        stem = self.cache_dir / f"{_safe_name(asset_id)}-{key}"
        obj_path, meta_path = stem.with_suffix(".obj"), stem.with_suffix(".json")
        parts = self._load(asset_id, key, obj_path, meta_path)
        if parts is None:
            t0 = time.perf_counter()
            hulls, method = decompose(asset_id, mesh, self.config)
            parts = self.put(asset_id, mesh, hulls, method, time.perf_counter() - t0)
        self._memo[key] = parts
        return parts

    def put(self, asset_id: str, mesh: trimesh.Trimesh, hulls: list[trimesh.Trimesh], method: str,
            seconds: float = 0.0) -> ConvexParts:
        """Cache ``hulls`` (convex parts, asset frame) as the collider of ``mesh``, as a
        decomposition would (an asset made with its own parts, e.g. from observation)."""
        _check_mesh(asset_id, mesh)
        key = hashlib.sha1(f"{mesh_hash(mesh)}|{self.config.fingerprint()}".encode()).hexdigest()[:16]
        stem = self.cache_dir / f"{_safe_name(asset_id)}-{key}"
        obj_path, meta_path = stem.with_suffix(".obj"), stem.with_suffix(".json")
        volumes = np.array([h.volume for h in hulls])
        centroid = (np.array([h.center_mass for h in hulls]) * volumes[:, None]).sum(0) / volumes.sum()
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        _write_parts(obj_path, hulls)
        write_json(meta_path, {
            "asset_id": asset_id, "key": key, "method": method, "n_parts": len(hulls),
            "volume_m3": float(volumes.sum()), "centroid": centroid.tolist(),
            "seconds": seconds, "settings": self.config.fingerprint(),
        })
        log.debug("asset %r: %d convex parts by %s in %.2f s", asset_id, len(hulls), method, seconds)
        parts = ConvexParts(asset_id, obj_path, len(hulls), float(volumes.sum()), centroid, method,
                            key, seconds=seconds, cached=False)
        self._memo[key] = parts
        return parts

    @staticmethod
    def _load(asset_id: str, key: str, obj_path: Path, meta_path: Path) -> ConvexParts | None:
        if not (obj_path.exists() and meta_path.exists()):
            return None
        try:
            meta = read_json(meta_path, "collider metadata")
            return ConvexParts(asset_id, obj_path, int(meta["n_parts"]), float(meta["volume_m3"]),
                               np.asarray(meta["centroid"], dtype=np.float64), str(meta["method"]),
                               key, seconds=0.0, cached=True)
        except (ValueError, KeyError, TypeError) as e:
            log.warning("%s: unreadable collider cache entry (%s), decomposing again", meta_path, e)
            return None
