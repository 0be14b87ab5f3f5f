"""The backends of the pipeline's stages: which exist, whether each loads here, and how
to build one.

A backend is a class in its own module with two class methods,

    availability(config: MapperConfig) -> Availability    # cheap: no heavy import, no weights read
    from_config(config: MapperConfig, context: BuildContext) -> the backend

plus one line in ``REGISTRY``. Stages get their backends through
:func:`build`; the name ``auto`` resolves (:func:`resolve`) to the most preferred
backend of the stage that is available here. Asking for a backend that cannot load is a
:class:`BackendUnavailable` error that says what is missing and how to get it, never a
silent fallback and never a download.

Stages and the protocol their backends implement:

- ``segmenter``: :class:`assetmap.perception.protocol.Segmenter` (kind ``frame``) or
  :class:`assetmap.stages.perception.Perception` (kind ``volume``)
- ``embedder``: :class:`assetmap.retrieval.embedder.Embedder`
- ``physics``: :class:`assetmap.stages.settle.Settler`
- ``generator``: :class:`assetmap.growth.protocol.AssetGenerator` (assets made from observation)
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from assetmap.config import MapperConfig

__all__ = [
    "REGISTRY",
    "Availability",
    "BackendSpec",
    "BackendUnavailable",
    "BuildContext",
    "availability",
    "build",
    "names",
    "package_missing",
    "resolve",
    "spec",
]

STAGES = ("segmenter", "embedder", "physics", "generator")


@dataclass(frozen=True)
class Availability:
    """Whether a backend can load here; if not, why and how to make it loadable."""

    ok: bool
    reason: str = ""
    hint: str = ""

    def __bool__(self) -> bool:
        return self.ok


@dataclass(frozen=True)
class BackendSpec:
    """One registered backend.

    Attributes:
        stage: the stage it serves (one of ``STAGES``).
        name: its name in configs and on the command line.
        target: ``"package.module:Class"``, imported only when the backend is used.
        summary: one line for ``assetmap info``.
        auto: preference of ``auto`` (higher first); None = never chosen by ``auto``.
        kind: for segmenters, ``frame`` (a 2D ``Segmenter`` whose detections the slot
            tracker associates) or ``volume`` (a perception stage that segments the
            world volume itself).
    """

    stage: str
    name: str
    target: str
    summary: str
    auto: int | None = 0
    kind: str = "frame"


@dataclass
class BuildContext:
    """What a backend may need beyond the config.

    Attributes:
        library: the asset library of the run.
        sequence_dir: the sequence folder being mapped (the oracle reads its ground truth).
        volume: the run's world volume (``assetmap.fusion.volume.WorldVolume``).
        frame_reader: reads a frame of the run by its index (generators that read images);
            None: they get the fused colours.
        run: what the run is (sequence, output folder), recorded with the assets it grows.
    """

    library: Any = None
    sequence_dir: Path | None = None
    volume: Any = None
    frame_reader: Any = None
    run: dict[str, Any] = field(default_factory=dict)


class BackendUnavailable(ValueError):
    """A backend was asked for by name and cannot load here."""


REGISTRY: tuple[BackendSpec, ...] = (
    BackendSpec("segmenter", "geometric", "assetmap.stages.perception:VolumePerception",
                "class-agnostic parts of the fused world volume beside floor and walls (no weights)",
                auto=0, kind="volume"),
    BackendSpec("segmenter", "geometric-2d", "assetmap.perception.geometric:GeometricSegmenter",
                "class-agnostic segments of each frame's depth beside floor and walls (no weights)", auto=None),
    BackendSpec("segmenter", "oracle", "assetmap.perception.oracle:OracleSegmenter",
                "ground-truth masks of a synthetic sequence (an upper bound, for ablations)", auto=None),
    BackendSpec("segmenter", "yoloe", "assetmap.perception.yoloe:YoloeSegmenter",
                "YOLOE two-pass open-set masks with BoT-SORT track ids (the seed's; [neural] + weights)", auto=1),
    BackendSpec("embedder", "geometric", "assetmap.retrieval.embedder:GeometricEmbedder",
                "yaw-invariant shape and colour descriptor of partial point clouds (no weights)", auto=0),
    BackendSpec("embedder", "clip", "assetmap.retrieval.clip:ClipEmbedder",
                "CLIP ViT-B/32 image embeddings of slot crops and rendered views (the seed's; [neural] + weights)",
                auto=None),
    BackendSpec("embedder", "fused", "assetmap.retrieval.fused:FusedEmbedder",
                "weighted sum of CLIP and geometric cosines (geometry alone where there is no image)", auto=1),
    BackendSpec("physics", "pybullet", "assetmap.stages.settle:PyBulletSettler",
                "PyBullet (DIRECT, CPU) settling on convex-decomposed colliders", auto=1),
    BackendSpec("physics", "none", "assetmap.stages.settle:NoSettler",
                "no settling: the reconciled poses are the map's", auto=0),
    BackendSpec("generator", "observed", "assetmap.growth.observed:ObservedMesher",
                "a mesh carved from the slot's fused points and the views' free space (no weights)", auto=0),
    BackendSpec("generator", "sam3d", "assetmap.growth.sam3d:Sam3dGenerator",
                "SAM 3D Objects from an image crop and mask (the seed's; its package, weights and a GPU)", auto=1),
)


def names(stage: str) -> list[str]:
    """The registered backend names of a stage, in registry order."""
    _check_stage(stage)
    return [s.name for s in REGISTRY if s.stage == stage]


def spec(stage: str, name: str) -> BackendSpec:
    """The registry entry of ``stage``/``name``; a ValueError lists the known names."""
    _check_stage(stage)
    for s in REGISTRY:
        if s.stage == stage and s.name == name:
            return s
    raise ValueError(f"unknown {stage} backend {name!r}; choose from auto, {', '.join(names(stage))}")


def _class(s: BackendSpec) -> type:
    module, _, attr = s.target.partition(":")
    return getattr(importlib.import_module(module), attr)


def availability(stage: str, name: str, config: MapperConfig) -> Availability:
    """Whether ``stage``/``name`` can load here with ``config`` (its packages, its weights)."""
    return _class(spec(stage, name)).availability(config)


def resolve(stage: str, name: str, config: MapperConfig) -> str:
    """The backend name to use: ``name`` itself, or for ``auto`` the most preferred
    available one. An explicit name that cannot load raises :class:`BackendUnavailable`."""
    if name == "auto":
        ranked = sorted((s for s in REGISTRY if s.stage == stage and s.auto is not None),
                        key=lambda s: -s.auto)
        for s in ranked:
            if _class(s).availability(config):
                return s.name
        raise BackendUnavailable(f"no {stage} backend can load here")
    avail = availability(stage, name, config)
    if not avail:
        hint = f"; {avail.hint}" if avail.hint else ""
        raise BackendUnavailable(f"{stage} backend {name!r} cannot load: {avail.reason}{hint}")
    return name


def build(stage: str, name: str, config: MapperConfig, context: BuildContext | None = None) -> Any:
    """Build the backend ``name`` (or ``auto``) of ``stage`` from ``config``."""
    chosen = resolve(stage, name, config)
    return _class(spec(stage, chosen)).from_config(config, context or BuildContext())


def package_missing(*packages: str) -> str | None:
    """The first of ``packages`` (import names) that is not installed, else None. Does not
    import them (availability checks must stay cheap)."""
    for p in packages:
        if importlib.util.find_spec(p) is None:
            return p
    return None


def _check_stage(stage: str) -> None:
    if stage not in STAGES:
        raise ValueError(f"unknown stage {stage!r}; stages with backends: {', '.join(STAGES)}")
