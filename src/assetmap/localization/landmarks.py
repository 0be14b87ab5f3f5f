"""Structure landmarks: the fused map's walls, kept as planes that do not drift.

The perception stage refits its walls on the whole fused map every few frames, so a
wall bends with whatever drift the map holds. Tracking needs the opposite: a plane
fixed when it was first seen well, which later frames are held to. ``WallLandmarks``
takes each wall once it is ``min_width_m`` wide, snaps its direction to the building's
axes (rooms and corridors are rectilinear: the axes are those of the first landmark,
folded modulo 90 degrees) and then only grows its extent. A corridor's walls thus fix
the yaw and the lateral position of every frame that sees them, however far along it.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from assetmap.localization.tracking import PlaneLandmark

log = logging.getLogger(__name__)


@dataclass
class LandmarkConfig:
    """Which walls become landmarks."""

    min_width_m: float = 1.5
    """A wall becomes a landmark when its seen segments are this wide, metres."""
    manhattan: bool = True
    """Snap landmark directions to the building's axes (the first landmark's, modulo 90
    degrees); walls further off them than ``axis_tolerance_deg`` are not landmarks."""
    axis_tolerance_deg: float = 5.0
    """See ``manhattan``."""
    match_offset_m: float = 0.2
    """A wall this close to a landmark's plane (same direction) is that landmark."""
    extend_m: float = 3.0
    """Points up to this far beyond a landmark's seen ends are matched to it, metres."""


@dataclass
class WallLandmark:
    """A fixed vertical plane ``normal . p = offset`` with the extent seen along it.

    Attributes:
        normal: (3,) unit normal, z = 0.
        offset: metres.
        extent: (lo, hi) along the tangent ``(-n_y, n_x, 0)``, metres.
        z_range: lowest and highest height seen, metres.
        since_frame: the frame index at which it was established.
    """

    normal: np.ndarray
    offset: float
    extent: tuple[float, float]
    z_range: tuple[float, float]
    since_frame: int

    @property
    def tangent(self) -> np.ndarray:
        return np.array([-self.normal[1], self.normal[0], 0.0])

    def to_dict(self) -> dict:
        return {"normal": self.normal.tolist(), "offset": self.offset, "extent": list(self.extent),
                "z_range": list(self.z_range), "since_frame": self.since_frame}

    @classmethod
    def from_dict(cls, d: dict) -> WallLandmark:
        return cls(np.asarray(d["normal"], float), float(d["offset"]), tuple(d["extent"]), tuple(d["z_range"]),
                   int(d["since_frame"]))


@dataclass
class WallLandmarks:
    """The run's wall landmarks (see the module docstring)."""

    config: LandmarkConfig = field(default_factory=LandmarkConfig)
    walls: list[WallLandmark] = field(default_factory=list)
    axis_rad: float | None = None
    """The building's axis direction (of a normal, modulo 90 degrees), radians."""

    def update(self, walls: list[dict], frame_index: int) -> None:
        """Take perception's current walls (``Wall.to_dict`` entries): extend matching
        landmarks, establish new ones."""
        cfg = self.config
        for w in walls:
            segs = w.get("segments") or []
            if not segs:
                continue
            n = np.asarray(w["normal"], float)
            n = np.array([n[0], n[1], 0.0]) / max(1e-9, float(np.hypot(n[0], n[1])))
            t = np.array([-n[1], n[0], 0.0])
            width = sum(b - a for a, b in segs)
            lo, hi = float(segs[0][0]), float(segs[-1][1])
            mid = float(w["offset"]) * n + 0.5 * (lo + hi) * t
            ends = [float(w["offset"]) * n + u * t for u in (lo, hi)]
            known = self._match(n, ends)
            if known is not None:
                samples = np.linspace(ends[0], ends[1], 24)
                near = np.abs(samples @ known.normal - known.offset) < cfg.match_offset_m
                s = samples[near] @ known.tangent
                known.extent = (min(known.extent[0], float(s.min())), max(known.extent[1], float(s.max())))
                z = w["z_range"]
                known.z_range = (min(known.z_range[0], z[0]), max(known.z_range[1], z[1]))
                continue
            if width < cfg.min_width_m:
                continue
            angle = float(np.arctan2(n[1], n[0]))
            if cfg.manhattan:
                if self.axis_rad is None:
                    self.axis_rad = angle % (np.pi / 2)
                off = (angle - self.axis_rad + np.pi / 4) % (np.pi / 2) - np.pi / 4
                if abs(np.degrees(off)) > cfg.axis_tolerance_deg:
                    continue
                angle -= off
                n = np.array([np.cos(angle), np.sin(angle), 0.0])
            t = np.array([-n[1], n[0], 0.0])
            s = sorted(float(t @ p) for p in ends)
            lm = WallLandmark(n, float(n @ mid), (s[0], s[1]), tuple(w["z_range"]), frame_index)
            self.walls.append(lm)
            log.debug("wall landmark %d at frame %d: normal %s offset %.3f", len(self.walls) - 1, frame_index,
                      np.round(n[:2], 3).tolist(), lm.offset)

    def _match(self, normal: np.ndarray, ends: list[np.ndarray]) -> WallLandmark | None:
        """The landmark a wall (its direction and the two ends of its seen extent) is: the
        same direction, and some of it within ``match_offset_m`` of the landmark's plane
        inside the landmark's extended extent (a wall refitted on a drifted map tilts, so
        its far end may lie well off the landmark)."""
        cfg = self.config
        samples = np.linspace(ends[0], ends[1], 24)
        for lm in self.walls:
            if float(lm.normal @ normal) < np.cos(np.radians(2 * cfg.axis_tolerance_deg)):
                continue
            s = samples @ lm.tangent
            inside = (s >= lm.extent[0] - cfg.extend_m) & (s <= lm.extent[1] + cfg.extend_m)
            if np.any(inside & (np.abs(samples @ lm.normal - lm.offset) < cfg.match_offset_m)):
                return lm
        return None

    def planes(self) -> list[PlaneLandmark]:
        """The landmarks as tracking's plane landmarks (extended by ``extend_m``)."""
        e = self.config.extend_m
        return [PlaneLandmark(lm.normal, lm.offset, lm.tangent, (lm.extent[0] - e, lm.extent[1] + e),
                              (lm.z_range[0] + 0.05, lm.z_range[1] + 0.3)) for lm in self.walls]

    def to_dict(self) -> dict:
        return {"axis_rad": self.axis_rad, "walls": [w.to_dict() for w in self.walls]}

    def load_dict(self, d: dict) -> None:
        self.axis_rad = d.get("axis_rad")
        self.walls = [WallLandmark.from_dict(w) for w in d.get("walls", [])]
