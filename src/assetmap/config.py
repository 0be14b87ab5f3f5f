"""The pipeline's configuration: one dataclass per component, nested in ``MapperConfig``,
and named presets. The resolved configuration is saved beside every run's output
(``config.json``); ``MapperConfig.from_dict`` reads it back, so ``assetmap run --config
config.json`` repeats a run exactly.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from assetmap.fusion.floor_grid import FloorGridConfig
from assetmap.fusion.volume import VolumeConfig
from assetmap.localization.config import LocalizationConfig
from assetmap.perception.geometric import GeometricSegmenterConfig
from assetmap.perception.oracle import OracleConfig
from assetmap.perception.structure import StructureConfig
from assetmap.perception.volume import VolumeSegmenterConfig
from assetmap.perception.yoloe import YoloeConfig
from assetmap.physics.config import SettleConfig
from assetmap.reconcile.clusters import ReconcileConfig
from assetmap.registration.config import RegistrationConfig
from assetmap.registration.rerank import ExplainConfig
from assetmap.retrieval.clip import ClipEmbedderConfig
from assetmap.retrieval.embedder import GeometricEmbedderConfig
from assetmap.retrieval.fused import FusedEmbedderConfig
from assetmap.retrieval.index import IndexConfig
from assetmap.stages.evidence import EvidenceConfig
from assetmap.stages.growth import GrowthConfig
from assetmap.tracking.slots import TrackerConfig


@dataclass
class FrameConfig:
    """Which frames are mapped, and how much of each."""

    stride: int = 2
    """Work on every stride-th pixel (2: 320 x 240 for a 640 x 480 frame)."""
    max_range_m: float = 4.0
    """Ignore depth beyond this range (noisy, and seen again closer later)."""
    min_valid_depth_fraction: float = 0.02
    """Frames with less valid depth than this are skipped and counted."""
    max_speed_mps: float = 3.0
    """Frames whose pose implies a faster motion than this since the last frame are skipped
    (an odometry jump); with equal timestamps, a 30 Hz frame interval is assumed."""
    jump_accept_after: int = 5
    """After a jump, once this many consecutive frames move plausibly among themselves,
    their poses are accepted (the odometry was reset, not broken)."""

    def __post_init__(self) -> None:
        if self.stride < 1:
            raise ValueError(f"FrameConfig.stride must be >= 1, got {self.stride}")
        if not self.max_range_m > 0:
            raise ValueError(f"FrameConfig.max_range_m must be positive, got {self.max_range_m}")


@dataclass
class SegmenterConfig:
    """Segmentation: which backend, and each backend's parameters."""

    backend: str = "geometric"
    """Backend (see `assetmap info`): geometric (the fused volume, no weights),
    geometric-2d (each frame's depth), oracle (synthetic ground truth, an ablation), yoloe
    (YOLOE two-pass + BoT-SORT: the [neural] extra and weights, docs/backends.md), or auto
    (the best one installed)."""
    geometric: VolumeSegmenterConfig = field(default_factory=VolumeSegmenterConfig)
    """The fused-volume segmenter."""
    geometric_2d: GeometricSegmenterConfig = field(default_factory=GeometricSegmenterConfig)
    """The per-frame depth segmenter."""
    oracle: OracleConfig = field(default_factory=OracleConfig)
    """The ground-truth oracle."""
    yoloe: YoloeConfig = field(default_factory=YoloeConfig)
    """YOLOE two-pass open-set segmentation with BoT-SORT ([neural] extra, weights files)."""


@dataclass
class RetrievalConfig:
    """Retrieval of candidate assets for a slot."""

    embedder: str = "geometric"
    """Embedder backend (see `assetmap info`): geometric (no weights), clip or fused (the
    [neural] extra and a weights file, docs/backends.md), or auto."""
    label_filter: bool = True
    """Restrict candidates to the slot's canonical label when the segmenter gives one."""
    geometric: GeometricEmbedderConfig = field(default_factory=GeometricEmbedderConfig)
    """The geometric descriptor."""
    clip: ClipEmbedderConfig = field(default_factory=ClipEmbedderConfig)
    """CLIP image embeddings ([neural] extra, a weights file)."""
    fused: FusedEmbedderConfig = field(default_factory=FusedEmbedderConfig)
    """Weights of the CLIP and geometric scores of the fused embedder."""
    index: IndexConfig = field(default_factory=IndexConfig)
    """The FAISS index over the library's rendered views."""


@dataclass
class MapperConfig:
    """Everything the mapper does, per stage."""

    frames: FrameConfig = field(default_factory=FrameConfig)
    """Frame selection and preprocessing."""
    localization: LocalizationConfig = field(default_factory=LocalizationConfig)
    """Pose refinement against the fused map before each frame is fused (off unless
    enabled; `assetmap run --poses refined`, the default, turns it on)."""
    volume: VolumeConfig = field(default_factory=VolumeConfig)
    """The world volume every frame is fused into (TSDF and keyframes)."""
    floor_grid: FloorGridConfig = field(default_factory=FloorGridConfig)
    """The floor plan of observed floor, free space and obstacles (floor_grid.npz)."""
    structure: StructureConfig = field(default_factory=StructureConfig)
    """Per-frame floor and wall recognition (per-frame segmenters; the fused-volume
    segmenter fits its own on the whole map)."""
    segmenter: SegmenterConfig = field(default_factory=SegmenterConfig)
    """Segmentation."""
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    """Association of detections into slots."""
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    """Asset retrieval."""
    registration: RegistrationConfig = field(default_factory=lambda: RegistrationConfig(min_fitness=0.35))
    """Registration of candidates to slot points. Fits explaining under 35 % of a slot's
    points are rejected (the paper's 0.10 let people and posters in a real room through
    as chairs; on the synthetic benchmark no true object fitted below 0.45)."""
    explain: ExplainConfig = field(default_factory=ExplainConfig)
    """How many candidates are registered per slot, and fitting several assets to one slot."""
    evidence: EvidenceConfig = field(default_factory=EvidenceConfig)
    """The observed support and free space a placed asset needs."""
    reconcile: ReconcileConfig = field(default_factory=ReconcileConfig)
    """Clustering and selection of placed assets."""
    growth: GrowthConfig = field(default_factory=GrowthConfig)
    """Assets made from observation for well-observed slots with no good match (off by
    default; `assetmap run --grow`)."""
    settle: SettleConfig | None = field(default_factory=SettleConfig)
    """Physics settling at the end (its backend: pybullet); None: no settling (physics 'none')."""
    slot_min_frames: int = 2
    """A slot is fitted once seen in this many frames (keyframes, for the fused volume) ..."""
    slot_min_points: int = 60
    """... and holding this many points (voxel-downsampled: 3 cm in the fused volume, 2 cm
    in per-frame slots)."""
    refit_growth: float = 0.5
    """A fitted slot is refitted when its point count grew by this fraction."""
    final_refit_growth: float = 0.1
    """At the end, a fitted slot is refitted when its points changed by more than this fraction."""
    fit_every_n_frames: int = 15
    """How often slots are (re)fitted while running."""
    fit_workers: int = 0
    """Processes the slots due at one fit are shared among (forked, Linux only; the maps
    are the same for any count): 0 = the CPUs this process may use, at most 4; 1 = this
    process only."""
    checkpoint_every: int = 50
    """Frames between checkpoints of a CLI run (0: none)."""
    checkpoint_every_s: float = 30.0
    """Seconds between checkpoints of a CLI run, whatever the frame count (0: none)."""

    @property
    def physics(self) -> str:
        """The physics backend's name (``none`` when settling is off)."""
        return "none" if self.settle is None else self.settle.backend

    def to_dict(self) -> dict[str, Any]:
        return _jsonable(dataclasses.asdict(self))

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> MapperConfig:
        """The config a ``to_dict`` (a run's ``config.json``) describes; unknown or
        mistyped keys are a ValueError naming them."""
        return _from_dict(cls, data, source)

    @classmethod
    def load(cls, path: str | Path) -> MapperConfig:
        """Read a run's ``config.json``."""
        from assetmap.io.atomic import read_json

        return cls.from_dict(read_json(path, "config"), source=str(path))


def preset(name: str) -> MapperConfig:
    """Named configurations: ``default``, ``fast`` (fewer yaw starts, no settling),
    ``paper`` (the seed paper's parameters where they differ)."""
    if name == "default":
        return MapperConfig()
    if name == "fast":
        cfg = MapperConfig(settle=None)
        cfg.registration.n_yaw_starts = 4
        cfg.explain.k = 3
        cfg.explain.per_category_k = 0
        return cfg
    if name == "paper":
        cfg = MapperConfig()
        cfg.registration.n_yaw_starts = 4
        cfg.registration.use_fgr = True
        cfg.registration.icp_metric = "point_to_point"
        cfg.registration.min_fitness = 0.10
        cfg.registration.fpfh_voxel_m = 0.01
        cfg.reconcile.scores.voxel_m = 0.10
        cfg.reconcile.scores.variant = "code"
        return cfg
    raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESETS)}")


PRESETS = ("default", "fast", "paper")


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value


def _from_dict(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise ValueError(f"{where}: expected an object for {cls.__name__}, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown {cls.__name__} key(s) {', '.join(unknown)}")
    kwargs = {name: _convert(hints[name], value, f"{where}.{name}") for name, value in data.items()}
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{where}: {e}") from e


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        errors = []
        for a in options:
            try:
                return _convert(a, value, where)
            except ValueError as e:
                errors.append(str(e))
        raise ValueError(errors[0] if errors else f"{where}: cannot read {value!r}")
    if dataclasses.is_dataclass(tp):
        return _from_dict(tp, value, where)
    if origin is typing.Literal:
        if value not in args:
            raise ValueError(f"{where}: {value!r} is not one of {', '.join(map(repr, args))}")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise ValueError(f"{where}: expected a list, got {type(value).__name__}")
        inner = args[0] if args else Any
        return tuple(_convert(inner, v, where) for v in value)
    if origin is dict:
        if not isinstance(value, dict):
            raise ValueError(f"{where}: expected an object, got {type(value).__name__}")
        return {k: _convert(args[1], v, f"{where}.{k}") for k, v in value.items()}
    if tp is Path:
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a path string, got {type(value).__name__}")
        return Path(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"{where}: expected a string, got {value!r}")
        return value
    return value
