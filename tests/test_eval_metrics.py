"""Hand-built cases for every metric of design/METRICS.md, including the paper's edge cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from assetmap.evaluation.metrics import (
    EvalConfig,
    EvalObject,
    evaluate,
    pair_test,
    relaxed_containment,
    scale_ratio_error,
    strict_containment,
    yaw_error_deg,
)
from assetmap.geometry.boxes import OrientedBox, iou3d

CHAIR = (0.5, 0.5, 0.9)
TABLE = (1.2, 0.7, 0.75)
DOOR = (0.05, 0.9, 2.0)  # the leaf is the y-z plane


def obj(label, x, y, size, yaw=0.0, oid=None, symmetry=None, heading=None) -> EvalObject:
    """An object standing on the floor at (x, y)."""
    box = OrientedBox.from_yaw([x, y, size[2] / 2], size, yaw)
    return EvalObject(str(oid if oid is not None else f"{label}@{x},{y}"), label, label, box,
                      yaw if heading is None else heading, symmetry)


def small_office():
    """7 GT (4 chairs, 2 tables, 1 door) and 7 relevant predictions (6 chairs, 1 door).

    P0, P1: strict on C0, C1. P2: a larger chair box beside C0 holding C0's centroid
    (relaxed only; C0 is already taken by P0). P3: overlaps C2 with no centroid inside
    (valid, matched, neither strict nor relaxed). P4: far false positive. P5: a "chair"
    on a table (wrong label). P6: a door 0.15 m off the GT door across its thin side.
    """
    gt = [
        obj("chair", 1, 1, CHAIR, oid="C0"), obj("chair", 2, 1, CHAIR, oid="C1"),
        obj("chair", 1, 3, CHAIR, oid="C2"), obj("chair", 2, 3, CHAIR, oid="C3"),
        obj("table", 1.5, 2, TABLE, oid="T0"), obj("table", 4, 2, TABLE, oid="T1"),
        obj("door", 5, 0, DOOR, oid="D0"),
    ]
    pred = [
        obj("chair", 1.05, 1, CHAIR, oid="P0"), obj("chair", 2, 1.04, CHAIR, oid="P1"),
        obj("chair", 0.6, 1, (1.0, 1.0, 0.9), oid="P2"), obj("chair", 1.3, 3, CHAIR, oid="P3"),
        obj("chair", 7, 5, CHAIR, oid="P4"), obj("chair", 4, 2, CHAIR, oid="P5"),
        obj("door", 5.15, 0, DOOR, oid="P6"),
    ]
    return pred, gt


# ---------------------------------------------------------------- pair tests


def test_containment_strict_relaxed_and_neither():
    g = OrientedBox.from_yaw([0, 0, 0.45], CHAIR, 0.0)
    assert strict_containment(OrientedBox.from_yaw([0.1, 0, 0.45], CHAIR, 0.3), g)
    big = OrientedBox.from_yaw([0.6, 0, 0.45], (2.0, 2.0, 0.9), 0.0)
    assert relaxed_containment(big, g) and not strict_containment(big, g)
    off = OrientedBox.from_yaw([0.3, 0, 0.45], CHAIR, 0.0)
    assert not relaxed_containment(off, g)
    # Oriented containment: a point inside the axis-aligned hull but outside the rotated box.
    thin = OrientedBox.from_yaw([0, 0, 0.45], (2.0, 0.1, 0.9), math.pi / 4)
    probe = OrientedBox.from_yaw([0.6, -0.6, 0.45], CHAIR, 0.0)
    assert not thin.contains(probe.center[None])[0]
    assert not relaxed_containment(thin, probe)


def test_pair_test_requires_valid_iou_for_containment_flags():
    g = OrientedBox.from_yaw([0, 0, 0.45], CHAIR, 0.0)
    big = OrientedBox.from_yaw([0.6, 0, 0.45], (2.0, 2.0, 0.9), 0.0)
    t = pair_test(big, g, "chair")
    assert t.iou == pytest.approx(0.25 / 4.0)  # the chair lies fully inside the big box
    assert t.valid and t.relaxed and not t.strict
    # Same geometry with a threshold above its IoU: no longer valid, so neither flag.
    t2 = pair_test(big, g, "chair", EvalConfig(tau=0.1))
    assert not t2.valid and not t2.relaxed and not t2.strict


def test_tau_boundary_is_inclusive():
    g = OrientedBox.from_yaw([0, 0, 0.45], CHAIR, 0.0)
    p = OrientedBox.from_yaw([0.4, 0.1, 0.45], CHAIR, 0.2)
    iou = iou3d(p, g)
    assert 0 < iou < 0.5
    assert pair_test(p, g, "chair", EvalConfig(tau=iou)).valid
    assert not pair_test(p, g, "chair", EvalConfig(tau=float(np.nextafter(iou, 1.0)))).valid
    # tau = 0 still needs some overlap.
    far = OrientedBox.from_yaw([5, 5, 0.45], CHAIR, 0.0)
    assert not pair_test(far, g, "chair", EvalConfig(tau=0.0)).valid


def test_door_padding_makes_thin_doors_comparable_and_only_applies_to_doors():
    g = OrientedBox.from_yaw([5, 0, 1.0], DOOR, 0.0)
    p = OrientedBox.from_yaw([5.15, 0, 1.0], DOOR, 0.0)  # 0.15 m apart across a 5 cm leaf
    unpadded = pair_test(p, g, "door", EvalConfig(door_padding_m=0.0))
    assert unpadded.iou == 0.0 and not unpadded.valid
    padded = pair_test(p, g, "door")
    # Padded footprints 0.55 x 1.4 shifted by 0.15 along x: overlap 0.40 / (2 * 0.55 - 0.40).
    assert padded.iou == pytest.approx(0.40 / 0.70)
    assert padded.strict
    # The same boxes labelled chair are not padded.
    assert pair_test(p, g, "chair").iou == 0.0
    # Padding keeps the height: a door above the other does not overlap.
    high = OrientedBox.from_yaw([5, 0, 3.5], DOOR, 0.0)
    assert pair_test(high, g, "door").iou == 0.0


def test_yaw_error_respects_symmetry():
    a = math.radians(10.0)
    assert yaw_error_deg(a + math.pi, a, "none") == pytest.approx(180.0)
    assert yaw_error_deg(a + math.pi, a, "2") == pytest.approx(0.0, abs=1e-9)
    assert yaw_error_deg(a + math.radians(100), a, "2") == pytest.approx(80.0)
    assert yaw_error_deg(a + math.radians(100), a, "4") == pytest.approx(10.0)
    assert yaw_error_deg(a + 1.234, a, "inf") == 0.0
    assert yaw_error_deg(math.radians(179), math.radians(-179), "none") == pytest.approx(2.0)
    with pytest.raises(ValueError):
        yaw_error_deg(0.0, 0.0, "3")


def test_scale_ratio_error_pairs_axes_a_quarter_turn_apart():
    g = OrientedBox.from_yaw([0, 0, 0.5], (1.0, 2.0, 1.0), 0.0)
    same_turned = OrientedBox.from_yaw([0, 0, 0.5], (2.0, 1.0, 1.0), math.pi / 2)
    assert scale_ratio_error(same_turned, g) == pytest.approx(0.0, abs=1e-12)
    bigger = OrientedBox.from_yaw([0, 0, 0.5], (1.1, 2.0, 1.3), 0.0)
    assert scale_ratio_error(bigger, g) == pytest.approx(0.3)


# ---------------------------------------------------------------- the paper's small office


def test_small_office_reproduces_the_papers_ours_row():
    pred, gt = small_office()
    r = evaluate(pred, gt)
    assert r.tasks == ["chair", "table", "door"]
    assert r.n_relevant == 7 and r.n_gt == 7
    assert (r.n_correct_strict, r.n_correct_relaxed) == (3, 4)
    assert r.osp_strict == pytest.approx(3 / 7) and r.osp_relaxed == pytest.approx(4 / 7)
    assert r.osr_strict == pytest.approx(3 / 7) and r.osr_relaxed == pytest.approx(3 / 7)
    assert r.f1_strict == pytest.approx(0.429, abs=5e-4)
    assert r.f1_relaxed == pytest.approx(0.490, abs=5e-4)
    chair, table, door = (r.per_class[c] for c in ("chair", "table", "door"))
    assert (chair.sacc, chair.racc, chair.obj) == (0.5, 0.5, "6/4")
    assert (table.sacc, table.racc, table.miou, table.obj) == (0.0, 0.0, 0.0, "0/2")
    assert (door.sacc, door.racc, door.obj) == (1.0, 1.0, "1/1") and door.padded
    assert r.objs == pytest.approx(1.0) and r.objs_str == "7/7"
    # Matched: P0-C0, P1-C1, P3-C2 (valid but neither containment) and P6-D0.
    pairs = sorted((m.pred_id, m.gt_id) for m in r.matches)
    assert pairs == [("P0", "C0"), ("P1", "C1"), ("P3", "C2"), ("P6", "D0")]
    ious = {m.pred_id: m.iou for m in r.matches}
    assert chair.miou == pytest.approx(np.mean([ious["P0"], ious["P1"], ious["P3"]]))
    assert ious["P3"] == pytest.approx(0.09 / 0.36)
    assert r.miou == pytest.approx(np.mean(list(ious.values())))
    verdict = {v.id: v for v in r.predictions}
    assert verdict["P2"].correct_relaxed and not verdict["P2"].correct_strict
    assert verdict["P2"].matched_gt_index is None and verdict["P2"].best_gt_index == 0
    assert not verdict["P5"].correct_relaxed and verdict["P5"].best_iou == 0.0
    assert [gt[j].id for j in r.unmatched_gt] == ["C3", "T0", "T1"]


def test_osp_unique_gt_variant_counts_duplicates_against_precision():
    pred, gt = small_office()
    r = evaluate(pred, gt, EvalConfig(osp_unique_gt=True))
    # P2 (relaxed duplicate on C0) no longer counts: each GT makes one prediction correct.
    assert r.osp_relaxed == pytest.approx(3 / 7) and r.osp_strict == pytest.approx(3 / 7)


def test_duplicate_predictions_one_matched_the_other_against_osp():
    gt = [obj("chair", 0, 0, CHAIR, oid="g")]
    dup_offset = [obj("chair", 0.02, 0, CHAIR, oid="a"), obj("chair", 0.3, 0.0, CHAIR, oid="b")]
    r = evaluate(dup_offset, gt)
    assert [m.pred_id for m in r.matches] == ["a"]  # the higher IoU wins the GT
    assert r.per_class["chair"].obj == "2/1"
    assert r.osr_strict == 1.0 and r.osp_strict == 0.5 and r.osp_relaxed == 0.5
    assert r.f1_strict == pytest.approx(2 * 0.5 / 1.5)
    # An exact duplicate is judged against its best-IoU GT (METRICS.md): it counts as correct
    # unless osp_unique_gt is set.
    exact = [obj("chair", 0.02, 0, CHAIR, oid="a"), obj("chair", 0.02, 0, CHAIR, oid="b")]
    assert evaluate(exact, gt).osp_strict == 1.0
    assert evaluate(exact, gt, EvalConfig(osp_unique_gt=True)).osp_strict == 0.5


def test_wrong_label_gives_no_pair():
    gt = [obj("chair", 0, 0, CHAIR)]
    r = evaluate([obj("table", 0, 0, CHAIR)], gt)
    assert r.matches == [] and r.osr_strict == 0.0
    assert r.n_relevant == 0  # no GT table: "table" is not a task
    assert r.osp_strict == 0.0 and r.f1_strict == 0.0
    assert r.per_class["table"].obj == "1/0" and r.objs == 1.0
    # Once tables are a task, the wrong-label chair counts against osP.
    gt2 = gt + [obj("table", 5, 5, TABLE)]
    r2 = evaluate([obj("table", 0, 0, CHAIR), obj("chair", 0, 0, CHAIR)], gt2)
    assert r2.n_relevant == 2 and r2.osp_strict == 0.5 and r2.osr_strict == 0.5


def test_large_box_covering_several_gt_is_relaxed_not_strict():
    gt = [obj("chair", x, 0, CHAIR, oid=f"c{x}") for x in (0.0, 0.8, 1.6)]
    # Clio's clustered "chair": one box over three chairs, its centre between two of them.
    big = obj("chair", 0.4, 0.05, (2.6, 0.8, 1.0), oid="big")
    r = evaluate([big], gt)
    assert len(r.matches) == 1
    m = r.matches[0]
    assert m.relaxed and not m.strict
    assert m.gt_id == "c0.0"  # c0.0 and c0.8 lie wholly inside (equal IoU): ties go to the earlier GT
    assert r.per_class["chair"].sacc == 0.0 and r.per_class["chair"].racc == pytest.approx(1 / 3)
    assert r.osp_relaxed == 1.0 and r.osp_strict == 0.0
    assert r.osr_relaxed == pytest.approx(1 / 3)


def test_greedy_matching_is_by_iou_not_by_order():
    gt = [obj("chair", 0, 0, CHAIR, oid="g0"), obj("chair", 0.45, 0, CHAIR, oid="g1")]
    # p0's best GT is g0, but p1 fits g0 better: by IoU p1 takes g0 and p0 gets g1
    # (in list order p0 would take g0 first).
    pred = [obj("chair", 0.15, 0, CHAIR, oid="p0"), obj("chair", 0.02, 0, CHAIR, oid="p1")]
    r = evaluate(pred, gt)
    assert sorted((m.pred_id, m.gt_id) for m in r.matches) == [("p0", "g1"), ("p1", "g0")]


def test_osr_keeps_only_top_n_predictions_by_best_iou():
    gt = [obj("chair", 0, 0, CHAIR, oid="g0"), obj("chair", 3, 0, CHAIR, oid="g1")]
    # Two good predictions on g0, a weak (relaxed) one on g1: the top-2 by best IoU are
    # both on g0, so g1 is not recalled although the per-class matching finds it.
    pred = [obj("chair", 0.01, 0, CHAIR, oid="a"), obj("chair", 0.03, 0, CHAIR, oid="b"),
            obj("chair", 3.3, 0, (1.2, 1.2, 0.9), oid="c")]
    r = evaluate(pred, gt)
    assert r.per_class["chair"].n_matched == 2 and r.per_class["chair"].racc == 1.0
    assert r.osr_relaxed == 0.5 and r.osr_strict == 0.5


def test_hallway_chairs_sacc_8_of_33():
    rng = np.random.default_rng(3)
    gt = [obj("chair", 3.0 * (k % 11), 3.0 * (k // 11), CHAIR, oid=f"g{k}") for k in range(33)]
    pred = []
    for k in range(8):  # strict: small offsets
        dx, dy = rng.uniform(-0.08, 0.08, 2)
        pred.append(obj("chair", gt[k].box.center[0] + dx, gt[k].box.center[1] + dy, CHAIR))
    for k in range(8, 13):  # relaxed only: a larger box holding the GT centroid
        pred.append(obj("chair", gt[k].box.center[0] + 0.45, gt[k].box.center[1], (1.2, 1.2, 0.9)))
    for k in range(13, 20):  # valid but no centroid inside
        pred.append(obj("chair", gt[k].box.center[0] + 0.3, gt[k].box.center[1] + 0.3, CHAIR))
    for k in range(4):  # far false positives
        pred.append(obj("chair", -10.0 - 2 * k, -10.0, CHAIR))
    r = evaluate(pred, gt)
    c = r.per_class["chair"]
    assert c.obj == "24/33"
    assert c.sacc == pytest.approx(8 / 33) and round(c.sacc, 3) == 0.242
    assert c.racc == pytest.approx(13 / 33) and round(c.racc, 3) == 0.394
    assert c.n_matched == 20
    assert r.osp_strict == pytest.approx(8 / 24) and r.osp_relaxed == pytest.approx(13 / 24)


# ---------------------------------------------------------------- empty inputs


def test_empty_predictions_and_empty_gt_give_zeros_not_errors():
    _, gt = small_office()
    r = evaluate([], gt)
    assert (r.osr_strict, r.osp_strict, r.f1_strict, r.miou, r.objs) == (0.0, 0.0, 0.0, 0.0, 0.0)
    assert r.centroid_error_m is None and r.yaw_error_deg is None and r.scan2cad_acc == 0.0
    assert r.per_class["chair"].obj == "0/4"
    pred, _ = small_office()
    r2 = evaluate(pred, [])
    assert r2.tasks == [] and r2.n_relevant == 0 and r2.n_gt == 0
    assert (r2.osr_strict, r2.osp_strict, r2.f1_relaxed, r2.objs) == (0.0, 0.0, 0.0, 0.0)
    assert r2.per_class["chair"].obj == "6/0" and r2.per_class["chair"].sacc == 0.0
    r3 = evaluate([], [])
    assert r3.to_dict()["f1_strict"] == 0.0


def test_non_class_labels_are_ignored_by_class_metrics_but_in_objs_all():
    gt = [obj("chair", 0, 0, CHAIR), obj("storage", 4, 0, (0.5, 0.9, 0.6))]
    pred = [obj("chair", 0, 0, CHAIR), obj("storage", 4, 0, (0.5, 0.9, 0.6)), obj("other", 8, 0, CHAIR)]
    r = evaluate(pred, gt)
    assert r.n_gt == 1 and r.n_pred == 1 and r.n_pred_all == 3
    assert r.objs == 1.0 and r.objs_all == 3.0
    assert r.osp_strict == 1.0 and r.n_relevant == 1
    assert r.unmatched_gt == []


# ---------------------------------------------------------------- beyond the paper


def test_centroid_yaw_and_scan2cad_accuracy():
    gt = [
        obj("chair", 0, 0, CHAIR, oid="a", symmetry="none"),
        obj("chair", 3, 0, CHAIR, oid="b", symmetry="none"),
        obj("table", 6, 0, TABLE, oid="c"),  # default symmetry: modulo 180 deg
        obj("table", 9, 0, TABLE, oid="d"),
    ]
    pred = [
        obj("chair", 0.1, 0, CHAIR, yaw=math.radians(10)),  # within 20 cm / 20 deg / 20 %
        obj("chair", 3.0, 0, CHAIR, yaw=math.pi),  # facing backwards: 180 deg for a chair
        obj("table", 6.0, 0, TABLE, yaw=math.pi),  # a turned table is the same table
        obj("table", 9.0, 0, (1.6, 0.7, 0.75)),  # 33 % too long
    ]
    r = evaluate(pred, gt)
    by_gt = {m.gt_id: m for m in r.matches}
    assert by_gt["a"].centroid_error_m == pytest.approx(0.1)
    assert by_gt["a"].yaw_error_deg == pytest.approx(10.0)
    assert by_gt["b"].yaw_error_deg == pytest.approx(180.0)
    assert by_gt["c"].yaw_error_deg == pytest.approx(0.0, abs=1e-9)
    assert by_gt["d"].scale_ratio_error == pytest.approx(0.4 / 1.2)
    assert [by_gt[k].scan2cad for k in "abcd"] == [True, False, True, False]
    assert r.scan2cad_acc == 0.5
    assert r.per_class["chair"].scan2cad_acc == 0.5 and r.per_class["table"].scan2cad_acc == 0.5
    assert r.centroid_error_m == pytest.approx(0.1 / 4)
    assert r.yaw_error_deg == pytest.approx((10 + 180 + 0 + 0) / 4)
    assert r.per_class["chair"].yaw_error_deg == pytest.approx(95.0)


def test_physics_section_is_carried_when_present():
    pred, gt = small_office()
    assert evaluate(pred, gt).to_dict()["physics"] is None
    d = evaluate(pred, gt, physics={"n_interpenetrating_pairs": 2}).to_dict()
    assert d["physics"] == {"n_interpenetrating_pairs": 2}


def test_result_to_dict_is_json_and_consistent():
    import json

    pred, gt = small_office()
    d = json.loads(json.dumps(evaluate(pred, gt).to_dict(), allow_nan=False))
    assert d["schema"] == "assetmap.eval/1"
    assert d["per_class"]["chair"]["obj"] == "6/4"
    assert d["osp_relaxed"] == pytest.approx(4 / 7)
    assert d["config"]["tau"] == 0.01 and d["config"]["classes"] == ["chair", "table", "door"]
    assert len(d["predictions"]) == 7 and len(d["matches"]) == 4


def test_config_validation():
    with pytest.raises(ValueError, match="tau"):
        EvalConfig(tau=1.5)
    with pytest.raises(ValueError, match="door_padding_m"):
        EvalConfig(door_padding_m=-0.1)
    with pytest.raises(ValueError, match="class"):
        EvalConfig(classes=())
    with pytest.raises(ValueError, match="symmetry"):
        EvalConfig(default_symmetry="3")


def test_configurable_classes():
    gt = [obj("storage", 0, 0, (0.5, 0.9, 0.6)), obj("chair", 3, 0, CHAIR)]
    pred = [obj("storage", 0.02, 0, (0.5, 0.9, 0.6))]
    r = evaluate(pred, gt, EvalConfig(classes=("storage", "chair")))
    assert r.tasks == ["storage", "chair"]
    assert r.per_class["storage"].sacc == 1.0 and r.osr_strict == 0.5 and r.osp_strict == 1.0
