"""Segmenters: from a frame to instance masks (``Detection``)."""

from assetmap.perception.geometric import (
    FrameGeometry,
    GeometricSegmenter,
    GeometricSegmenterConfig,
)
from assetmap.perception.protocol import Segmenter
from assetmap.perception.structure import StructureConfig, StructureModel

__all__ = [
    "FrameGeometry",
    "GeometricSegmenter",
    "GeometricSegmenterConfig",
    "Segmenter",
    "StructureConfig",
    "StructureModel",
]
