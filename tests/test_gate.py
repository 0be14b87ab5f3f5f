"""The frame gate: bad depth and pose jumps are skipped and counted; after an odometry
reset the run re-anchors on the new poses instead of skipping everything after it."""

from __future__ import annotations

import numpy as np

from assetmap.config import FrameConfig
from assetmap.geometry import CameraIntrinsics
from assetmap.geometry.se3 import yaw_transform
from assetmap.stages.gate import FrameGate
from assetmap.types import Frame

K = CameraIntrinsics(8, 6, 5.0, 5.0, 4.0, 3.0)


def frame(i: int, x: float, depth: float = 1.0) -> Frame:
    return Frame(i, i / 10.0, np.zeros((6, 8, 3), np.uint8), np.full((6, 8), depth, np.float32), K,
                 yaw_transform(0.0, [x, 0.0, 0.4]))


def test_a_teleport_is_skipped_then_the_new_poses_are_accepted():
    gate = FrameGate(FrameConfig(max_speed_mps=1.0, jump_accept_after=3))
    verdicts = [gate.check(frame(i, 0.05 * i)) for i in range(5)]
    assert verdicts == [None] * 5
    # The odometry resets 20 m away and goes on from there.
    after = [gate.check(frame(5 + k, 20.0 + 0.05 * k)) for k in range(6)]
    assert [v is None for v in after] == [False, False, False, True, True, True]
    assert all("pose jumped" in v for v in after[:3])
    assert sum(len(v) for v in gate.skipped.values()) == 3


def test_erratic_poses_are_never_accepted():
    gate = FrameGate(FrameConfig(max_speed_mps=1.0, jump_accept_after=3))
    gate.check(frame(0, 0.0))
    rng = np.random.default_rng(0)
    verdicts = [gate.check(frame(1 + k, float(rng.uniform(10, 50)))) for k in range(10)]
    assert all(v is not None for v in verdicts)


def test_little_valid_depth_is_skipped_and_the_state_round_trips():
    gate = FrameGate(FrameConfig())
    assert gate.check(frame(0, 0.0, depth=0.0)).startswith("only 0.0% valid depth")
    assert gate.check(frame(1, 0.0)) is None
    restored = FrameGate(FrameConfig())
    restored.load_state(gate.state())
    assert restored.check(frame(2, 30.0)) == gate.check(frame(2, 30.0))
    assert restored.skipped == gate.skipped
