"""Pose refinement end to end: `assetmap run --poses refined` writes the refined TUM
trajectory and counts what it could not refine, a killed run resumes to the same
trajectory, and the TUM cabinet mapped on drifted poses is found where it stands."""

from __future__ import annotations

import json

import numpy as np
import pytest

from assetmap.config import MapperConfig
from assetmap.io.folder import FolderSource, load_gt_poses
from assetmap.localization.trajectory import read_tum, trajectory_errors
from assetmap.pipeline import run_sequence
from conftest import SHARED

CABINET = SHARED / "data" / "tum_fr3_cabinet"


@pytest.fixture(scope="module")
def drifting_office(synth_sequence):
    """The small office (seed 1), 24 frames: its recorded poses drift."""
    return synth_sequence("small_office", seed=1, frames=24)


def quick_config() -> MapperConfig:
    cfg = MapperConfig(settle=None)
    cfg.fit_every_n_frames = 8
    cfg.checkpoint_every = 6
    cfg.registration.n_yaw_starts = 4
    cfg.localization.enabled = True
    return cfg


class _KilledAfter:
    """A source that dies (like a killed process) when asked for frame ``n``."""

    def __init__(self, source, n: int):
        self.source, self.n = source, n

    def __len__(self) -> int:
        return len(self.source)

    def __getattr__(self, name: str):
        return getattr(self.source, name)

    def __iter__(self):
        for i, frame in enumerate(self.source):
            if i == self.n - 1:
                raise RuntimeError("killed")
            yield frame


@pytest.mark.slow
def test_run_with_refined_poses_writes_the_trajectory(library_dir, drifting_office, tmp_path):
    from assetmap.cli import main

    out = tmp_path / "run"
    assert main(["run", str(drifting_office), "--assets", str(library_dir), "--out", str(out), "--preset", "fast",
                 "--poses", "refined"]) == 0
    stamps, T = read_tum(out / "trajectory_refined.txt")
    report = json.loads((out / "report.json").read_text())
    assert len(T) == report["frames_processed"] == 24
    assert report["localization"]["frames"] == 24
    assert sum(len(v) for v in report["frames_unrefined"].values()) == sum(report["localization"]["unrefined"].values())
    assert json.loads((out / "config.json").read_text())["localization"]["enabled"] is True
    timings = json.loads((out / "timings.json").read_text())
    assert timings["stages_per_frame"]["localization"]["mean_s"] > 0
    # The trajectory written is the one mapped: the refined poses of the 24 frames, within
    # centimetres of the truth (on these sparse frames, 0.4 m apart, the odometry drifts
    # little and refinement is no better than it: 3.3 vs 2.2 cm ATE, measured).
    gt = load_gt_poses(drifting_office)
    odom = np.array([f.T_world_cam for f in FolderSource(drifting_office)])
    assert trajectory_errors(T, gt).ate_rmse_m < 0.06
    assert not np.allclose(T, odom, atol=1e-4)
    # --poses recorded maps the odometry as it is and writes no refined trajectory.
    out2 = tmp_path / "recorded"
    assert main(["run", str(drifting_office), "--assets", str(library_dir), "--out", str(out2), "--preset", "fast",
                 "--poses", "recorded", "--max-frames", "6"]) == 0
    assert not (out2 / "trajectory_refined.txt").exists()
    assert json.loads((out2 / "config.json").read_text())["localization"]["enabled"] is False


@pytest.mark.slow
def test_a_killed_refined_run_resumes_to_the_same_trajectory(library, drifting_office, tmp_path):
    cfg = quick_config()
    run_sequence(FolderSource(drifting_office), library, cfg, tmp_path / "full")
    killed = tmp_path / "killed"
    with pytest.raises(RuntimeError, match="killed"):
        run_sequence(_KilledAfter(FolderSource(drifting_office), 15), library, cfg, killed)
    assert (killed / "checkpoint.npz").exists()
    run_sequence(FolderSource(drifting_office), library, cfg, killed, resume=True)
    s_full, T_full = read_tum(tmp_path / "full" / "trajectory_refined.txt")
    s_res, T_res = read_tum(killed / "trajectory_refined.txt")
    np.testing.assert_array_equal(s_full, s_res)
    np.testing.assert_allclose(T_res, T_full, atol=1e-6)
    r_full = json.loads((tmp_path / "full" / "report.json").read_text())
    r_res = json.loads((killed / "report.json").read_text())
    assert r_full["frames_unrefined"] == r_res["frames_unrefined"]


@pytest.mark.slow
@pytest.mark.skipif(not (CABINET / "rgb.txt").is_file(), reason=f"TUM cabinet fixture not found at {CABINET}")
def test_the_cabinet_is_mapped_on_drifted_poses(tmp_path):
    """The TUM cabinet with its ground-truth poses replaced by the synthetic drift model's,
    refined: the cabinet is placed on the annotated box with IoU >= 0.6."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    from localization import DriftedSource, cabinet_iou, cabinet_library

    from assetmap.io.tum import TumSource
    from assetmap.synth.sensor import SensorConfig, odometry_poses

    T_gt = np.array([f.T_world_cam for f in TumSource(CABINET)])
    T_drift = odometry_poses(T_gt, SensorConfig(), np.random.default_rng([0, 1234]))
    cfg = MapperConfig()
    cfg.localization.enabled = True
    result = run_sequence(DriftedSource(TumSource(CABINET), T_drift), cabinet_library(tmp_path / "lib"), cfg,
                          tmp_path / "run")
    iou, n = cabinet_iou(result.scene)
    assert n == 1 and iou >= 0.6, (iou, n)
    _, T_ref = read_tum(tmp_path / "run" / "trajectory_refined.txt")
    assert trajectory_errors(T_ref, T_gt).ate_rmse_m < 0.05
