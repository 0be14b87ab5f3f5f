"""Typed records passed between the stages and into the run's reports."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

TIMED_STAGES = ("fusion", "segmentation", "tracking", "retrieval", "registration", "reconciliation", "settling")
"""Per-frame stage timings recorded in every ``FrameReport`` (seconds)."""


@dataclass
class FrameReport:
    """What one ``Mapper.add`` did.

    Attributes:
        index: the frame's index in its sequence.
        skipped: why the frame was skipped, or None.
        detections: detections the segmenter reported.
        slots: slots after the frame.
        objects: kept objects after the frame.
        fitted_slots: slots (re)fitted during the frame.
        timings: seconds per stage (``TIMED_STAGES``, plus ``fit_total``).
    """

    index: int
    skipped: str | None = None
    detections: int = 0
    slots: int = 0
    objects: int = 0
    fitted_slots: int = 0
    timings: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FrameReport:
        return cls(int(d["index"]), d.get("skipped"), int(d.get("detections", 0)), int(d.get("slots", 0)),
                   int(d.get("objects", 0)), int(d.get("fitted_slots", 0)), dict(d.get("timings", {})))


@dataclass(frozen=True)
class PerceptionUpdate:
    """One frame's perception: how many detections, which slots changed.

    Attributes:
        detections: detections the segmenter reported.
        associated: detections that added points to a slot.
        changed: ids of the slots that changed.
        segmentation_s: seconds spent segmenting.
        tracking_s: seconds spent associating.
    """

    detections: int
    associated: int
    changed: frozenset[int]
    segmentation_s: float
    tracking_s: float


@dataclass(frozen=True)
class FitUpdate:
    """One fitting pass over the slots.

    Attributes:
        fitted: ids of the slots (re)fitted.
        retrieval_s: seconds spent in retrieval.
        registration_s: seconds spent registering and explaining.
    """

    fitted: tuple[int, ...]
    retrieval_s: float
    registration_s: float

    @property
    def total_s(self) -> float:
        return self.retrieval_s + self.registration_s
