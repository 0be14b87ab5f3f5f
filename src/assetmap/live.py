"""Live mapping: frames offered at the sensor's rate, dropped when the mapper falls behind.

A recording replayed with ``assetmap run --live`` behaves like a camera: frame ``i``
arrives at ``t0 + (stamp_i - stamp_0)`` (or ``t0 + i / rate`` with ``--rate``) on the
wall clock, whether or not the mapper is ready for it. The rule is a sensor queue one
frame deep: when the mapper is free it takes the newest frame that has arrived; a frame
is dropped when a newer one arrived before the mapper was free for it. A frame is never
taken before it arrives (the replay waits).

The latency of a mapped frame is from its arrival to the end of its ``Mapper.add`` (the
map holds it). Live runs depend on the machine's speed, so their maps are not
reproducible; the drops and latencies go to ``timings.json`` (``live``), not to
``report.json``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from assetmap.types import Frame


@dataclass
class LivePacer:
    """Replays frames on the wall clock (see the module docstring)."""

    rate_hz: float | None = None
    """Frames per second; ``None`` takes the frames' own stamps."""
    clock: Callable[[], float] = time.perf_counter
    sleep: Callable[[float], None] = time.sleep
    offered: int = 0
    dropped: int = 0
    longest_drop_run: int = 0
    latencies_s: list[float] = field(default_factory=list)
    _t0: float | None = None
    _stamp0: float | None = None
    _last_arrival: float = float("-inf")
    _current_arrival: float = 0.0
    _run: int = 0

    def __post_init__(self) -> None:
        if self.rate_hz is not None and not (np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ValueError(f"--rate must be a positive number of frames per second, got {self.rate_hz}")

    def arrival(self, position: int, frame: Frame) -> float:
        """Seconds after the first frame at which ``frame`` (the ``position``-th) arrives.
        Stamps that do not increase (a source without real stamps) keep the previous
        frame's arrival, so such frames compete for one slot."""
        if self.rate_hz is not None:
            return position / self.rate_hz
        if self._stamp0 is None:
            self._stamp0 = frame.stamp
        return max(self._last_arrival, frame.stamp - self._stamp0)

    def pace(self, frames: Iterable[Frame]) -> Iterator[tuple[int, Frame, bool]]:
        """``(position, frame, take)`` for every frame, in order: ``take`` is False for a
        frame dropped because the next one had arrived before the mapper was free. Waits
        until a taken frame has arrived. Reads one frame ahead (to know the next arrival)."""
        it = iter(frames)
        try:
            current = next(it)
        except StopIteration:
            return
        position = 0
        self._t0 = self.clock()
        arrival = self._last_arrival = self.arrival(0, current)
        while True:
            try:
                upcoming: Frame | None = next(it)
            except StopIteration:
                upcoming = None
            next_arrival = None
            if upcoming is not None:
                next_arrival = self.arrival(position + 1, upcoming)
                self._last_arrival = next_arrival
            self.offered += 1
            now = self.clock() - self._t0
            take = next_arrival is None or now < next_arrival
            if take:
                if now < arrival:
                    self.sleep(arrival - now)
                self._run = 0
            else:
                self.dropped += 1
                self._run += 1
                self.longest_drop_run = max(self.longest_drop_run, self._run)
            self._current_arrival = arrival
            yield position, current, take
            if upcoming is None:
                return
            position, current, arrival = position + 1, upcoming, next_arrival

    def mapped(self) -> None:
        """Call after the taken frame is in the map: records its latency."""
        self.latencies_s.append(self.clock() - self._t0 - self._current_arrival)

    def summary(self) -> dict[str, Any]:
        """For ``timings.json`` ``live``."""
        lat = np.asarray(self.latencies_s, float)
        stats = {"mean_s": float(lat.mean()), "median_s": float(np.median(lat)),
                 "p95_s": float(np.percentile(lat, 95)), "max_s": float(lat.max())} if len(lat) else {}
        return {"rate_hz": self.rate_hz, "clock": "stamps" if self.rate_hz is None else "rate",
                "frames_offered": self.offered, "frames_mapped": len(lat), "frames_dropped": self.dropped,
                "longest_drop_run": self.longest_drop_run, "latency": stats}
