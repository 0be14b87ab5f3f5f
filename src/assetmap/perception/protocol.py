"""The ``Segmenter`` protocol, which the geometric default and YOLOE both fit."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from assetmap.types import Detection, Frame


@runtime_checkable
class Segmenter(Protocol):
    """Finds object instances in a frame.

    ``segment`` returns full-resolution masks. A semantic segmenter fills
    ``Detection.label`` (a fine label, canonicalised later) and may fill
    ``Detection.track_id`` from its 2D tracker; a class-agnostic one leaves both None.
    """

    name: str

    def segment(self, frame: Frame) -> list[Detection]:
        ...
