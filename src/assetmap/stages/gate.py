"""The frame gate: a frame is mapped only with enough valid depth and a plausible pose
step since the last mapped frame; anything else is skipped and counted, never raised."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from assetmap.types import Frame


@dataclass
class FrameGate:
    """Checks frames against ``config`` (a ``FrameConfig``) and counts the skipped ones.

    Attributes:
        skipped: reason -> indices of the frames skipped for it.
    """

    config: Any
    skipped: dict[str, list[int]] = field(default_factory=dict)
    _last_pose: np.ndarray | None = None
    _last_index: int | None = None
    _last_stamp: float = 0.0

    def check(self, frame: Frame) -> str | None:
        """Why ``frame`` cannot be mapped (and count it), or None after recording it as
        the last mapped frame."""
        reason = self._reason(frame)
        if reason is not None:
            self.skipped.setdefault(reason, []).append(frame.index)
            return reason
        self._last_pose, self._last_index, self._last_stamp = frame.T_world_cam, frame.index, frame.stamp
        return None

    def _reason(self, frame: Frame) -> str | None:
        cfg = self.config
        if frame.valid_depth_fraction < cfg.min_valid_depth_fraction:
            return f"only {frame.valid_depth_fraction:.1%} valid depth"
        if self._last_pose is not None:
            dt = frame.stamp - self._last_stamp
            jump = float(np.linalg.norm(frame.T_world_cam[:3, 3] - self._last_pose[:3, 3]))
            allowed = cfg.max_speed_mps * dt if dt > 0 else cfg.max_speed_mps / 30.0
            if jump > max(allowed, 0.05):
                return f"pose jumped {jump:.2f} m in {dt:.2f} s since frame {self._last_index}"
        return None

    # --- checkpoint part ----------------------------------------------------------

    def state(self) -> dict[str, Any]:
        return {"skipped": self.skipped,
                "last_pose": None if self._last_pose is None else self._last_pose.tolist(),
                "last_index": self._last_index, "last_stamp": self._last_stamp}

    def load_state(self, state: dict[str, Any]) -> None:
        self.skipped = {k: list(v) for k, v in state["skipped"].items()}
        self._last_pose = None if state["last_pose"] is None else np.asarray(state["last_pose"])
        self._last_index = state["last_index"]
        self._last_stamp = float(state["last_stamp"])
