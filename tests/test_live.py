"""Live mapping (`assetmap run --live`): frames offered on the wall clock at the sensor's
rate; a frame is dropped only when a newer one arrived before the mapper was free."""

from __future__ import annotations

import json

import numpy as np
import pytest

from assetmap.geometry.camera import CameraIntrinsics
from assetmap.live import LivePacer
from assetmap.types import Frame


class FakeClock:
    """A clock that only moves when slept on or when the 'mapper' works."""

    def __init__(self) -> None:
        self.t = 100.0
        self.slept = 0.0

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        assert s > 0
        self.t += s
        self.slept += s


def frames(n: int, dt: float = 1 / 30) -> list[Frame]:
    K = CameraIntrinsics(8, 6, 5.0, 5.0, 4.0, 3.0)
    return [Frame(i, 50.0 + i * dt, np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), K, np.eye(4))
            for i in range(n)]


def replay(pacer: LivePacer, clock: FakeClock, items: list[Frame], cost_s: float) -> list[tuple[int, bool, float]]:
    """(position, taken, clock time when the mapper was free for it) for every frame."""
    out = []
    for position, _, take in pacer.pace(items):
        out.append((position, take, clock.t - 100.0))
        if take:
            clock.t += cost_s  # the mapper's work on it
            pacer.mapped()
    return out


def test_a_fast_mapper_takes_every_frame_at_its_arrival():
    clock = FakeClock()
    pacer = LivePacer(rate_hz=10.0, clock=clock, sleep=clock.sleep)
    log = replay(pacer, clock, frames(20), cost_s=0.02)
    assert all(take for _, take, _ in log)
    # Each frame waited for its arrival: the replay lasts as long as the recording.
    assert [round(t, 9) for _, _, t in log] == [round(i / 10, 9) for i in range(20)]
    s = pacer.summary()
    assert s["frames_offered"] == 20 and s["frames_mapped"] == 20 and s["frames_dropped"] == 0
    assert s["latency"]["max_s"] == pytest.approx(0.02) and s["latency"]["median_s"] == pytest.approx(0.02)


def test_a_slow_mapper_takes_the_newest_frame_and_drops_the_rest():
    clock = FakeClock()
    pacer = LivePacer(rate_hz=10.0, clock=clock, sleep=clock.sleep)
    n, cost = 40, 0.33
    log = replay(pacer, clock, frames(n), cost_s=cost)
    taken = [p for p, take, _ in log if take]
    for p, take, t in log:
        arrived_next = (p + 1) / 10 if p + 1 < n else np.inf
        # Dropped exactly when the next frame had arrived by the time the mapper was free.
        assert take == (t < arrived_next), (p, take, t)
        if take:
            assert t >= p / 10 - 1e-9  # never taken before it arrived
    assert taken[0] == 0 and taken[-1] == n - 1  # the last frame is always mapped
    s = pacer.summary()
    assert s["frames_mapped"] == len(taken) and s["frames_dropped"] == n - len(taken)
    # About one frame in 3.3 is mapped; at most three in a row are dropped.
    assert 10 <= len(taken) <= 14 and s["longest_drop_run"] == 3
    lat = np.array(pacer.latencies_s)
    assert (lat >= cost - 1e-9).all() and (lat <= cost + 0.1 + 1e-9).all()


def test_arrivals_follow_the_stamps_without_a_rate():
    clock = FakeClock()
    pacer = LivePacer(clock=clock, sleep=clock.sleep)
    items = frames(10, dt=0.2)
    log = replay(pacer, clock, items, cost_s=0.05)
    assert all(take for _, take, _ in log)
    assert log[-1][2] == pytest.approx(9 * 0.2)
    assert pacer.summary()["clock"] == "stamps"
    with pytest.raises(ValueError, match="--rate"):
        LivePacer(rate_hz=0.0)


def test_a_live_run_maps_what_it_can_and_reports_the_drops(tmp_path, synth_sequence, library):
    from assetmap.config import MapperConfig
    from assetmap.io.folder import FolderSource
    from assetmap.pipeline import run_sequence

    seq = synth_sequence("small_office", seed=0, frames=16)
    # 200 frames per second: far faster than this machine maps, so frames are dropped.
    result = run_sequence(FolderSource(seq, poses="ground_truth"), library, MapperConfig(settle=None),
                          tmp_path / "run", live=LivePacer(rate_hz=200.0))
    live = json.loads((tmp_path / "run" / "timings.json").read_text())["live"]
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert live["frames_offered"] == 16 == report["frames"]
    assert live["frames_mapped"] + live["frames_dropped"] == 16 and live["frames_dropped"] > 0
    assert report["frames_processed"] == live["frames_mapped"] == result.timings["frames"]
    assert live["latency"]["p95_s"] >= live["latency"]["median_s"] > 0
    assert (tmp_path / "run" / "map.json").is_file()


def test_rate_without_live_is_refused(tmp_path, library_dir, capsys):
    from assetmap.cli import main

    assert main(["run", str(tmp_path), "--assets", str(library_dir), "--out", str(tmp_path / "o"),
                 "--rate", "10"]) == 2
    assert "--rate applies to --live runs only" in capsys.readouterr().err.replace("\n", " ")
