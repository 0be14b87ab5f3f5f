"""Typed data passed between the mapping stages.

Every stage takes and returns these dataclasses of numpy arrays. Frames are in the
names: ``T_world_cam`` maps camera-frame points to world; ``points_world`` are in the
world frame (z up, metres). Validation happens in ``__post_init__`` so that a bad value
is reported where it enters, with a ``ValueError`` that says what is wrong.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.camera import CameraIntrinsics
from assetmap.geometry.se3 import check_transform, yaw_of

MAP_SCHEMA = "assetmap.map/1"

__all__ = [
    "MAP_SCHEMA",
    "Asset",
    "AssetMatch",
    "CameraIntrinsics",
    "Detection",
    "Frame",
    "MapObject",
    "OrientedBox",
    "Registration",
    "SceneMap",
    "Slot",
]


@dataclass
class Frame:
    """One posed RGB-D observation.

    Attributes:
        index: position of the frame in its sequence (0-based).
        stamp: capture time, seconds.
        rgb: (H, W, 3) uint8 colour image.
        depth_m: (H, W) float32 depth along the optical axis, metres; 0 = invalid.
        intrinsics: pinhole intrinsics of both images (depth registered to colour).
        T_world_cam: (4, 4) camera-to-world pose (OpenCV camera axes, world z up).
        source: where the frame came from (a path or bag topic), for error messages.
    """

    index: int
    stamp: float
    rgb: np.ndarray
    depth_m: np.ndarray
    intrinsics: CameraIntrinsics
    T_world_cam: np.ndarray
    source: str = ""

    def __post_init__(self) -> None:
        where = f"frame {self.index}" + (f" ({self.source})" if self.source else "")
        rgb = np.asarray(self.rgb)
        depth = np.asarray(self.depth_m)
        if rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"{where}: rgb must be (H, W, 3), got {rgb.shape}")
        if rgb.dtype != np.uint8:
            raise ValueError(f"{where}: rgb must be uint8, got {rgb.dtype}")
        if depth.ndim != 2:
            raise ValueError(f"{where}: depth must be (H, W), got {depth.shape}")
        if depth.shape != rgb.shape[:2]:
            raise ValueError(f"{where}: rgb {rgb.shape[:2]} and depth {depth.shape} differ in size")
        if depth.shape != self.intrinsics.shape:
            raise ValueError(f"{where}: image size {depth.shape} does not match intrinsics {self.intrinsics.shape}")
        if not np.isfinite(self.stamp):
            raise ValueError(f"{where}: timestamp is not finite")
        self.T_world_cam = check_transform(self.T_world_cam, f"{where}: T_world_cam")
        depth = depth.astype(np.float32, copy=False)
        bad = ~np.isfinite(depth) | (depth < 0)
        if bad.any():
            depth = np.where(bad, 0.0, depth).astype(np.float32)
        self.depth_m = depth
        self.rgb = rgb

    @property
    def valid_depth_fraction(self) -> float:
        return float(np.count_nonzero(self.depth_m > 0) / self.depth_m.size)


@dataclass
class Detection:
    """A 2D instance found in one frame.

    Attributes:
        mask: (H, W) bool pixels of the instance.
        score: confidence in [0, 1].
        label: fine label from the segmenter, or None for a class-agnostic segmenter.
        track_id: id from a 2D tracker, or None when tracking happens in 3D.
    """

    mask: np.ndarray
    score: float = 1.0
    label: str | None = None
    track_id: int | None = None

    def __post_init__(self) -> None:
        mask = np.asarray(self.mask)
        if mask.ndim != 2:
            raise ValueError(f"Detection: mask must be (H, W), got {mask.shape}")
        self.mask = mask.astype(bool, copy=False)
        if not 0.0 <= float(self.score) <= 1.0:
            raise ValueError(f"Detection: score must be in [0, 1], got {self.score}")

    @property
    def area(self) -> int:
        return int(np.count_nonzero(self.mask))


@dataclass
class Slot:
    """A spatial slot: the accumulated evidence of one putative object.

    Attributes:
        slot_id: unique id within a run.
        points_world: (N, 3) float32 voxel-downsampled observed points, world frame.
        colors: (N, 3) uint8 colours of those points.
        frames: indices of the frames that observed the slot.
        views: (4, 4) camera-to-world poses of those observations.
        label_votes: fine label -> accumulated detection score.
        crops: a few best (h, w, 3) uint8 RGB crops of the object.
        last_update: index of the last frame that added points.
        counts: (N,) int32 number of raw observations merged into each point, or None.
    """

    slot_id: int
    points_world: np.ndarray
    colors: np.ndarray
    frames: list[int] = field(default_factory=list)
    views: list[np.ndarray] = field(default_factory=list)
    label_votes: dict[str, float] = field(default_factory=dict)
    crops: list[np.ndarray] = field(default_factory=list)
    last_update: int = -1
    counts: np.ndarray | None = None

    @property
    def label(self) -> str | None:
        """Most voted fine label, or None when no detection carried one."""
        if not self.label_votes:
            return None
        return max(sorted(self.label_votes), key=self.label_votes.__getitem__)

    @property
    def n_points(self) -> int:
        return int(len(self.points_world))


@dataclass
class Asset:
    """An entry of the asset library (metadata; the mesh is loaded on demand).

    Attributes:
        asset_id: unique id in its library.
        category: coarse category (``chair``, ``table``, ``door``, ``storage``, ...).
        label: fine label (``"barstool"``, ``"round table"``).
        mesh_path: GLB file, z up, metres, origin at the footprint centre on the floor.
        usd_path: USD file of the same asset, or None.
        extents: (3,) size of the axis-aligned bounding box, metres.
        params: generator parameters or import notes, for provenance.
    """

    asset_id: str
    category: str
    label: str
    mesh_path: Path | None
    usd_path: Path | None
    extents: np.ndarray
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        ext = np.asarray(self.extents, dtype=np.float64).reshape(-1)
        if ext.shape != (3,) or not np.all(np.isfinite(ext)) or np.any(ext <= 0):
            raise ValueError(f"Asset {self.asset_id!r}: extents must be 3 positive numbers, got {ext.tolist()}")
        self.extents = ext
        self.mesh_path = Path(self.mesh_path) if self.mesh_path is not None else None
        self.usd_path = Path(self.usd_path) if self.usd_path is not None else None


@dataclass(frozen=True)
class AssetMatch:
    """One retrieval result: an asset and its similarity to the query (higher is better)."""

    asset_id: str
    score: float
    rank: int = 0


@dataclass
class Registration:
    """An asset placed onto a slot's points.

    Attributes:
        asset_id: the registered asset.
        T_world_asset: (4, 4) asset-to-world pose.
        scale: (3,) per-axis scale applied in the asset frame before the pose.
        fitness: fraction of slot points within the inlier distance of the asset surface.
        rmse: RMS distance of those inliers, metres.
        coverage: fraction of the asset's visible surface samples near a slot point.
    """

    asset_id: str
    T_world_asset: np.ndarray
    scale: np.ndarray
    fitness: float
    rmse: float
    coverage: float = 0.0

    def __post_init__(self) -> None:
        self.T_world_asset = check_transform(self.T_world_asset, f"Registration {self.asset_id!r}: T_world_asset")
        s = np.broadcast_to(np.asarray(self.scale, dtype=np.float64), (3,)).copy()
        if not np.all(np.isfinite(s)) or np.any(s <= 0):
            raise ValueError(f"Registration {self.asset_id!r}: scale must be positive, got {s.tolist()}")
        self.scale = s


@dataclass
class MapObject:
    """An object of the map: an asset at a pose, with its box and provenance.

    Attributes:
        object_id: id within the map.
        asset_id: library asset filling the slot.
        category: canonical category (evaluation class or other).
        label: fine label.
        T_world_object: (4, 4) asset-to-world pose.
        scale: (3,) per-axis scale in the asset frame.
        box: oriented bounding box of the placed asset, world frame.
        confidence: in [0, 1].
        asset_path: asset mesh file, as recorded in the map (may be relative).
        provenance: slot id, frames, scores and backends that produced the object.
    """

    object_id: int
    asset_id: str
    category: str
    label: str
    T_world_object: np.ndarray
    scale: np.ndarray
    box: OrientedBox
    confidence: float = 1.0
    asset_path: str = ""
    provenance: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.T_world_object = check_transform(self.T_world_object, f"MapObject {self.object_id}: T_world_object")
        self.scale = np.broadcast_to(np.asarray(self.scale, dtype=np.float64), (3,)).copy()

    @property
    def yaw(self) -> float:
        return yaw_of(self.T_world_object[:3, :3])

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.object_id,
            "asset_id": self.asset_id,
            "asset_path": self.asset_path,
            "category": self.category,
            "label": self.label,
            "T_world_object": self.T_world_object.tolist(),
            "scale": self.scale.tolist(),
            "box": self.box.to_dict(),
            "confidence": float(self.confidence),
            "provenance": _jsonable(self.provenance),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> MapObject:
        scale = np.asarray(d.get("scale", [1.0, 1.0, 1.0]), dtype=np.float64)
        if scale.size not in (1, 3) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise ValueError(f"object {d['id']}: scale must be 1 or 3 positive numbers, got {scale.tolist()}")
        confidence = float(d.get("confidence", 1.0))
        if not np.isfinite(confidence):
            raise ValueError(f"object {d['id']}: confidence is not finite")
        return cls(
            object_id=int(d["id"]),
            asset_id=str(d["asset_id"]),
            category=str(d["category"]),
            label=str(d.get("label", d["category"])),
            T_world_object=np.asarray(d["T_world_object"], dtype=np.float64),
            scale=scale,
            box=OrientedBox.from_dict(d["box"]),
            confidence=confidence,
            asset_path=str(d.get("asset_path", "")),
            provenance=dict(d.get("provenance", {})),
        )


@dataclass
class SceneMap:
    """The asset-centric map: objects plus run metadata.

    Attributes:
        objects: the placed objects.
        metadata: free-form run information (backends, config, alignment, counts).
        T_world_source: (4, 4) transform applied to the source's world frame to make it
            z-up (identity when the source already is).
        structure: the room (floor polygons, wall segments, doorways; the
            ``assetmap.structure/1`` dict of ``assetmap.export.structure``), or None.
    """

    objects: list[MapObject] = field(default_factory=list)
    metadata: dict[str, Any] = field(default_factory=dict)
    T_world_source: np.ndarray = field(default_factory=lambda: np.eye(4))
    structure: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        out = {
            "schema": MAP_SCHEMA,
            "T_world_source": np.asarray(self.T_world_source).tolist(),
            "metadata": _jsonable(self.metadata),
            "objects": [o.to_dict() for o in self.objects],
        }
        if self.structure is not None:
            out["structure"] = _jsonable(self.structure)
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "map") -> SceneMap:
        schema = d.get("schema")
        if schema != MAP_SCHEMA:
            raise ValueError(f"{source}: expected schema {MAP_SCHEMA!r}, got {schema!r}")
        entries, metadata = d.get("objects", []), d.get("metadata", {})
        if not isinstance(entries, list) or not all(isinstance(o, dict) for o in entries) or not isinstance(metadata, dict):
            raise ValueError(f"{source}: 'objects' must be a list of objects and 'metadata' an object")
        try:
            objects = [MapObject.from_dict(o) for o in entries]
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as e:
            raise ValueError(f"{source}: malformed object entry: {e}") from None
        ids = [o.object_id for o in objects]
        if len(set(ids)) != len(ids):
            raise ValueError(f"{source}: duplicate object id {next(i for i in ids if ids.count(i) > 1)}")
        try:
            T_world_source = check_transform(d.get("T_world_source", np.eye(4)), f"{source}: T_world_source")
        except (TypeError, ValueError) as e:
            raise ValueError(f"{source}: T_world_source must be a 4x4 rigid transform ({e})") from None
        structure = d.get("structure")
        if structure is not None and not isinstance(structure, dict):
            raise ValueError(f"{source}: 'structure' must be an object")
        return cls(objects=objects, metadata=dict(metadata), T_world_source=T_world_source, structure=structure)

    def save(self, path: str | Path) -> Path:
        from assetmap.io.atomic import write_json

        return write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> SceneMap:
        import json

        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise ValueError(f"{path}: map file not found") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})") from None
        return cls.from_dict(data, source=str(path))


def _jsonable(value: Any) -> Any:
    """Convert numpy scalars/arrays and paths inside nested containers to JSON types."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value
