"""The pipeline's configuration: one dataclass per component, nested in ``MapperConfig``,
and named presets. The resolved configuration is saved beside every run's output
(``config.json``) so a run can be repeated exactly.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from assetmap.perception.geometric import GeometricSegmenterConfig
from assetmap.physics.config import SettleConfig
from assetmap.reconcile.clusters import ReconcileConfig
from assetmap.registration.config import RegistrationConfig
from assetmap.registration.rerank import ExplainConfig
from assetmap.retrieval.index import IndexConfig
from assetmap.tracking.slots import TrackerConfig


@dataclass
class RetrievalConfig:
    """Retrieval of candidate assets for a slot."""

    embedder: str = "geometric"
    """Embedder backend: ``geometric`` (embedded default, no weights)."""
    label_filter: bool = True
    """Restrict candidates to the slot's canonical label when the segmenter gives one."""
    index: IndexConfig = field(default_factory=IndexConfig)
    """The FAISS index over the library's rendered views."""


@dataclass
class MapperConfig:
    """Everything the mapper does, per stage."""

    segmenter: GeometricSegmenterConfig = field(default_factory=GeometricSegmenterConfig)
    """Segmentation (the geometric default's parameters, and floor/wall recognition)."""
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
    reconcile: ReconcileConfig = field(default_factory=ReconcileConfig)
    """Clustering and selection of placed assets."""
    settle: SettleConfig | None = field(default_factory=SettleConfig)
    """Physics settling at the end; None skips it."""
    slot_min_frames: int = 3
    """A slot is fitted once seen in this many frames ..."""
    slot_min_points: int = 150
    """... and holding this many points."""
    refit_growth: float = 0.5
    """A fitted slot is refitted when its point count grew by this fraction."""
    final_refit_growth: float = 0.1
    """At the end, a fitted slot is refitted when it grew by more than this fraction."""
    fit_every_n_frames: int = 15
    """How often slots are (re)fitted while running."""
    min_valid_depth_fraction: float = 0.02
    """Frames with less valid depth than this are skipped and counted."""
    max_speed_mps: float = 3.0
    """Frames whose pose implies a faster motion than this since the last frame are skipped
    (an odometry jump); with equal timestamps, a 30 Hz frame interval is assumed."""
    checkpoint_every: int = 50
    """Frames between checkpoints of a CLI run (0: none)."""

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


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
