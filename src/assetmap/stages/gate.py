"""The frame gate: a frame is mapped only with enough valid depth and a plausible pose
step since the last mapped frame; anything else is skipped and counted, never raised.

A pose jump (a teleport, an odometry reset) is skipped, but when the frames after it
move plausibly among themselves for ``FrameConfig.jump_accept_after`` frames, the new
poses are accepted (the run re-anchors instead of skipping the rest of the sequence).
"""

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
    _jumped: list[tuple[np.ndarray, float]] = field(default_factory=list)  # consistent frames since a jump

    def check(self, frame: Frame) -> str | None:
        """Why ``frame`` cannot be mapped (and count it), or None after recording it as
        the last mapped frame."""
        reason = self._reason(frame)
        if reason is not None and reason.startswith("pose jumped") and self._after_jump(frame):
            reason = None  # the poses after the jump agree among themselves: re-anchor
        if reason is not None:
            self.skipped.setdefault(reason, []).append(frame.index)
            return reason
        self._last_pose, self._last_index, self._last_stamp = frame.T_world_cam, frame.index, frame.stamp
        self._jumped = []
        return None

    def _after_jump(self, frame: Frame) -> bool:
        """Record a frame past a jump; True once enough consecutive ones move plausibly."""
        if self._jumped:
            pose, stamp = self._jumped[-1]
            if not self._plausible(pose, stamp, frame):
                self._jumped = []
        self._jumped.append((frame.T_world_cam, frame.stamp))
        return len(self._jumped) > self.config.jump_accept_after

    def _plausible(self, pose: np.ndarray, stamp: float, frame: Frame) -> bool:
        cfg = self.config
        dt = frame.stamp - stamp
        jump = float(np.linalg.norm(frame.T_world_cam[:3, 3] - pose[:3, 3]))
        return jump <= max(cfg.max_speed_mps * dt if dt > 0 else cfg.max_speed_mps / 30.0, 0.05)

    def _reason(self, frame: Frame) -> str | None:
        cfg = self.config
        if frame.valid_depth_fraction < cfg.min_valid_depth_fraction:
            return f"only {frame.valid_depth_fraction:.1%} valid depth"
        if self._last_pose is not None and not self._plausible(self._last_pose, self._last_stamp, frame):
            dt = frame.stamp - self._last_stamp
            jump = float(np.linalg.norm(frame.T_world_cam[:3, 3] - self._last_pose[:3, 3]))
            return f"pose jumped {jump:.2f} m in {dt:.2f} s since frame {self._last_index}"
        return None

    # --- checkpoint part ----------------------------------------------------------

    def state(self) -> dict[str, Any]:
        return {"skipped": self.skipped,
                "last_pose": None if self._last_pose is None else self._last_pose.tolist(),
                "last_index": self._last_index, "last_stamp": self._last_stamp,
                "jumped": [[p.tolist(), t] for p, t in self._jumped]}

    def load_state(self, state: dict[str, Any]) -> None:
        self.skipped = {k: list(v) for k, v in state["skipped"].items()}
        self._last_pose = None if state["last_pose"] is None else np.asarray(state["last_pose"])
        self._last_index = state["last_index"]
        self._last_stamp = float(state["last_stamp"])
        self._jumped = [(np.asarray(p), float(t)) for p, t in state.get("jumped", [])]
