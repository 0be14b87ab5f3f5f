"""Segmenters: from a frame to instance masks (``Detection``)."""

from assetmap.perception.geometric import GeometricSegmenter, GeometricSegmenterConfig
from assetmap.perception.protocol import FrameContext, Segmenter
from assetmap.perception.structure import FrameStructure, StructureConfig, StructureModel

__all__ = [
    "FrameContext",
    "FrameStructure",
    "GeometricSegmenter",
    "GeometricSegmenterConfig",
    "Segmenter",
    "StructureConfig",
    "StructureModel",
]
