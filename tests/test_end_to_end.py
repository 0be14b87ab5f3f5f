"""End to end on the synthetic scenes (default seeds): the map finds the objects.

Synthesise -> map with the embedded default (every second frame, ground-truth poses:
a localised robot, as the seed paper assumes) -> evaluate. Recall and
precision count a prediction as correct when it overlaps a ground-truth object of its
class with 3D IoU >= 0.25 (doors padded by 0.5 m, as the metric suite does). The
thresholds sit below what `benchmarks/accuracy.py` measures (results/accuracy.md), so
a regression fails the suite.
"""

from __future__ import annotations

import pytest

from assetmap.config import MapperConfig
from assetmap.evaluation.inputs import evaluate_map
from assetmap.evaluation.metrics import EvalConfig
from assetmap.io.folder import FolderSource
from assetmap.pipeline import run_sequence

# scene: (min recall, min precision) at IoU >= 0.25, chairs + tables + doors together.
# Measured on seed 0 (benchmarks/accuracy.py, 2026-12-13): small office 0.80 / 0.80,
# hallway 0.56 / 0.72, lounge 0.57 / 0.51.
THRESHOLDS = {
    "small_office": (0.7, 0.7),
    "hallway": (0.5, 0.6),
    "lounge": (0.5, 0.45),
}


@pytest.mark.slow
@pytest.mark.parametrize("scene", sorted(THRESHOLDS))
def test_map_finds_the_objects(scene, library, synth_sequence, tmp_path):
    seq = synth_sequence(scene, seed=0)
    result = run_sequence(FolderSource(seq, stride=2, poses="ground_truth"), library, MapperConfig(), tmp_path)
    ev, _, _ = evaluate_map(result.scene, seq, config=EvalConfig(tau=0.25))
    recall, precision = ev.osr_relaxed, ev.osp_relaxed
    min_recall, min_precision = THRESHOLDS[scene]
    assert recall >= min_recall, f"{scene}: recall {recall:.2f} < {min_recall}"
    assert precision >= min_precision, f"{scene}: precision {precision:.2f} < {min_precision}"
    # After settling nothing is sunk into the floor or flying above it.
    for obj in result.scene.objects:
        bottom = obj.box.center[2] - obj.box.size[2] / 2
        assert -0.03 < bottom < 1.2, f"{obj.label} {obj.object_id}: bottom at {bottom:.2f} m"


# Issue 10's first bar on the unseen split: furniture that is not in the library (held-out
# families and sizes, third-party CAD models), rooms never tuned on. Measured on seed 0
# (benchmarks/accuracy.py --split unseen, 2026-12-24, docs/benchmark-splits.md): strict F1
# 0.78 / 0.73 / 0.55 and mIOU 0.78 / 0.67 / 0.72 (office, lounge, suite); Scan2CAD over the
# split's objects 0.32 (5 / 8, 4 / 16, 4 / 17 aligned).
UNSEEN_FIRST_BAR = {"strict_f1": 0.5, "miou": 0.4, "scan2cad": 0.3}
UNSEEN_SCENES = ("unseen_office", "unseen_lounge", "unseen_suite")


@pytest.fixture(scope="module")
def unseen_maps(library, synth_sequence, tmp_path_factory):
    """Each unseen scene (seed 0) mapped with the default library: its evaluation."""
    from assetmap.assets.shared_furniture import find_furniture_dir

    if find_furniture_dir() is None:
        pytest.skip("the shared furniture models (../shared/data/furniture) are not here")
    out = {}
    for scene in UNSEEN_SCENES:
        seq = synth_sequence(scene, seed=0)
        result = run_sequence(FolderSource(seq, stride=2, poses="ground_truth"), library, MapperConfig(),
                              tmp_path_factory.mktemp(scene))
        out[scene] = evaluate_map(result.scene, seq)[0]
    return out


@pytest.mark.slow
@pytest.mark.parametrize("scene", UNSEEN_SCENES)
def test_unseen_furniture_is_mapped(scene, unseen_maps):
    ev = unseen_maps[scene]
    assert ev.f1_strict >= UNSEEN_FIRST_BAR["strict_f1"], f"{scene}: strict F1 {ev.f1_strict:.2f}"
    assert ev.miou >= UNSEEN_FIRST_BAR["miou"], f"{scene}: mIOU {ev.miou:.2f}"


@pytest.mark.slow
def test_unseen_furniture_is_aligned_over_the_split(unseen_maps):
    """Scan2CAD accuracy of the split: its objects within 20 cm / 20 degrees / 20 % of
    their true pose and size, over all its objects."""
    aligned = sum(round(c.scan2cad_acc * c.n_gt) for ev in unseen_maps.values() for c in ev.per_class.values())
    total = sum(c.n_gt for ev in unseen_maps.values() for c in ev.per_class.values())
    assert total >= 30  # the three rooms' chairs, tables and doors
    assert aligned / total >= UNSEEN_FIRST_BAR["scan2cad"], f"Scan2CAD {aligned} / {total}"
