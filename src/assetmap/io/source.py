"""The ``FrameSource`` protocol: anything that yields posed RGB-D frames in order."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol, runtime_checkable

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.types import Frame


@runtime_checkable
class FrameSource(Protocol):
    """A posed RGB-D sequence.

    Implementations read lazily (one frame in memory at a time), name the file and
    frame in every error, and yield ``Frame`` objects whose ``T_world_cam`` is
    camera-to-world in a z-up world frame (see ``docs/datasets.md``).
    """

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """Intrinsics shared by every frame."""
        ...

    def __len__(self) -> int:
        """Number of frames the iteration will yield (after stride / max-frames)."""
        ...

    def __iter__(self) -> Iterator[Frame]:
        """Frames in time order."""
        ...
