"""The ``Segmenter`` protocol, which the geometric default, the oracle and YOLOE fit,
and the ``FrameContext`` every segmenter is given."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from assetmap.geometry.frame_points import FrameGeometry
from assetmap.perception.structure import FrameStructure
from assetmap.types import Detection, Frame


@dataclass(frozen=True)
class FrameContext:
    """What the stages before segmentation found in a frame.

    Attributes:
        geometry: the frame's strided world points and normals.
        structure: the floor and walls (the run's model and this frame's own wall fits).
    """

    geometry: FrameGeometry
    structure: FrameStructure


@runtime_checkable
class Segmenter(Protocol):
    """Finds object instances in a frame.

    ``segment`` returns full-resolution masks. A semantic segmenter fills
    ``Detection.label`` (a fine label, canonicalised later) and may fill
    ``Detection.track_id`` from its 2D tracker; a class-agnostic one leaves both None.
    Image segmenters may ignore ``context``; geometric ones read the frame's points and
    structure from it instead of recomputing them.
    """

    name: str

    def segment(self, frame: Frame, context: FrameContext) -> list[Detection]:
        ...
