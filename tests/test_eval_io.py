"""Reading maps and ground truth, the tables, the top-down plot and `assetmap eval`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from assetmap.evaluation.inputs import (
    evaluate_files,
    evaluate_map,
    load_ground_truth,
    load_predictions,
)
from assetmap.evaluation.metrics import EvalConfig, EvalObject, evaluate
from assetmap.evaluation.plot import GT_MATCHED, GT_UNMATCHED, UNMATCHED_PRED, plot_topdown
from assetmap.evaluation.tables import (
    aggregate,
    consolidated_table,
    markdown_report,
    per_class_table,
)
from assetmap.geometry.boxes import OrientedBox
from assetmap.geometry.se3 import yaw_transform
from assetmap.types import MapObject, SceneMap

TUM_GT = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "tum_fr3_cabinet" / "gt_box.json"


def gt_entry(oid, category, label, xy, size, yaw=0.0, symmetry=None) -> dict:
    return {
        "id": oid, "category": category, "label": label, "family": label, "asset_id": None,
        "variant_of": None, "params": {"symmetry": symmetry} if symmetry else {},
        "T_world_object": yaw_transform(yaw, [xy[0], xy[1], 0.0]).tolist(),
        "box": {"center": [xy[0], xy[1], size[2] / 2], "size": list(size), "yaw": yaw},
    }


def map_object(oid, category, label, xy, size, yaw=0.0) -> MapObject:
    return MapObject(
        object_id=oid, asset_id=f"asset_{oid}", category=category, label=label,
        T_world_object=yaw_transform(yaw, [xy[0], xy[1], 0.0]), scale=np.ones(3),
        box=OrientedBox.from_yaw([xy[0], xy[1], size[2] / 2], size, yaw),
    )


@pytest.fixture
def scene(tmp_path):
    """A sequence folder with gt/objects.json and a map.json beside it."""
    gt = {"schema": "assetmap.gt/1", "objects": [
        gt_entry("c0", "chair", "barstool", (0, 0), (0.4, 0.4, 0.8), symmetry="inf"),
        gt_entry("c1", "chair", "office chair", (2, 0), (0.6, 0.6, 1.0), yaw=0.5),
        gt_entry("t0", "table", "round table", (1, 2), (1.0, 1.0, 0.75)),
        gt_entry("d0", "door", "door", (4, 1), (0.05, 0.9, 2.0)),
        gt_entry("k0", "clutter", "box", (3, 3), (0.2, 0.2, 0.2)),
    ]}
    seq = tmp_path / "small_office"
    (seq / "gt").mkdir(parents=True)
    (seq / "gt" / "objects.json").write_text(json.dumps(gt))
    m = SceneMap(objects=[
        map_object(0, "chair", "stool", (0.03, 0.0), (0.4, 0.4, 0.8), yaw=1.0),
        map_object(1, "other", "couch", (2.05, 0.0), (0.6, 0.6, 1.0), yaw=0.55),  # label decides
        map_object(2, "table", "desk", (1.0, 2.1), (1.0, 1.0, 0.75)),
        map_object(3, "door", "door", (4.1, 1.0), (0.05, 0.9, 2.0)),
        map_object(4, "chair", "chair", (6.0, 6.0), (0.5, 0.5, 0.9)),
        map_object(5, "storage", "cabinet", (3.0, 3.0), (0.5, 0.5, 0.5)),
    ])
    m.save(tmp_path / "map.json")
    return tmp_path / "map.json", seq


def test_load_ground_truth_accepts_folder_file_and_bare_list(scene, tmp_path):
    _, seq = scene
    from_dir = load_ground_truth(seq)
    from_gt_dir = load_ground_truth(seq / "gt")
    from_file = load_ground_truth(seq / "gt" / "objects.json")
    bare = tmp_path / "bare.json"
    bare.write_text(json.dumps(json.loads((seq / "gt" / "objects.json").read_text())["objects"]))
    from_list = load_ground_truth(bare)
    for objs in (from_gt_dir, from_file, from_list):
        assert [o.id for o in objs] == [o.id for o in from_dir]
    labels = [o.label for o in from_dir]
    assert labels == ["chair", "chair", "table", "door", "clutter"]
    assert from_dir[0].symmetry == "inf" and from_dir[1].symmetry is None
    assert from_dir[1].yaw == pytest.approx(0.5)


def test_predictions_take_category_when_canonical_else_label(scene):
    map_path, _ = scene
    _, preds = load_predictions(map_path)
    assert [p.label for p in preds] == ["chair", "chair", "table", "door", "chair", "storage"]
    assert preds[1].raw_label == "couch"
    assert preds[0].yaw == pytest.approx(1.0)


def test_evaluate_files_end_to_end(scene):
    map_path, seq = scene
    r, preds, gts = evaluate_files(map_path, seq)
    assert r.n_gt == 4 and r.n_pred == 5 and r.n_pred_all == 6
    assert r.per_class["chair"].obj == "3/2" and r.per_class["chair"].sacc == 1.0
    assert r.osr_strict == 1.0 and r.osp_strict == pytest.approx(4 / 5)
    # c0 is round ("inf"): its 1 rad yaw error does not count; c1 is 0.05 rad off.
    yaw = {m.gt_id: m.yaw_error_deg for m in r.matches}
    assert yaw["c0"] == 0.0 and yaw["c1"] == pytest.approx(math.degrees(0.05))
    assert r.scan2cad_acc == 1.0


@pytest.mark.skipif(not TUM_GT.is_file(), reason="shared data not present")
def test_real_tum_cabinet_box_file_reads():
    objs = load_ground_truth(TUM_GT)
    assert len(objs) == 1 and objs[0].label == "storage"
    assert objs[0].box.size == pytest.approx([0.502, 0.851, 0.627])
    r = evaluate([objs[0]], objs, EvalConfig(classes=("storage",)))
    assert r.osr_strict == 1.0 and r.miou == pytest.approx(1.0)


@pytest.mark.parametrize(
    ("content", "match"),
    [
        ("{not json", "not valid JSON"),
        ('{"schema": "other/9", "objects": []}', "schema"),
        ('{"objects": {"a": 1}}', "must be a list"),
        ('{"objects": [{"id": 1, "category": "chair"}]}', "box"),
        ('{"objects": [{"id": 1, "box": {"center": [0, 0, 0], "size": [1, 1, 1]}}]}', "category"),
        ('{"objects": [{"id": 1, "category": "chair", "box": {"center": [0, 0], "size": [1, 1, 1]}}]}', "malformed box"),
        ('{"objects": [{"id": 1, "category": "chair", "box": {"center": [0, 0, 0], "size": [1, 1, -1]}}]}', "malformed box"),
        ('{"objects": [{"id": 1, "category": "chair", "T_world_object": [[1, 0], [0, 1]], "box": {"center": [0, 0, 0], "size": [1, 1, 1]}}]}', "T_world_object"),
        ('{"objects": [{"id": 1, "category": "chair", "params": {"symmetry": "5"}, "box": {"center": [0, 0, 0], "size": [1, 1, 1]}}]}', "symmetry"),
        ('[{"id": 1, "category": "chair", "box": {"center": [0, 0, 0], "size": [1, 1, 1]}}, {"id": 1, "category": "chair", "box": {"center": [0, 0, 0], "size": [1, 1, 1]}}]', "duplicate id"),
    ],
)
def test_malformed_ground_truth_names_the_file(tmp_path, content, match):
    path = tmp_path / "bad_gt.json"
    path.write_text(content)
    with pytest.raises(ValueError, match=match) as err:
        load_ground_truth(path)
    assert "bad_gt.json" in str(err.value)


def test_missing_inputs_name_the_path(tmp_path):
    with pytest.raises(ValueError, match="nowhere.json"):
        load_ground_truth(tmp_path / "nowhere.json")
    with pytest.raises(ValueError, match="objects.json"):
        load_ground_truth(tmp_path)  # a folder without gt/objects.json


@pytest.mark.parametrize(
    "content",
    ["[]", '{"schema": "assetmap.map/1", "objects": [{"id": 0}]}', "{bad"],
)
def test_malformed_map_names_the_file(tmp_path, content):
    path = tmp_path / "bad_map.json"
    path.write_text(content)
    with pytest.raises(ValueError, match="bad_map.json"):
        load_predictions(path)


# ---------------------------------------------------------------- tables


def _result(shift: float, n_extra: int = 0):
    size = (0.5, 0.5, 0.9)
    gts = [EvalObject(f"g{k}", "chair", "chair", OrientedBox.from_yaw([2.0 * k, 0, 0.45], size, 0), 0.0)
           for k in range(4)]
    gts.append(EvalObject("d", "door", "door", OrientedBox.from_yaw([0, 5, 1], (0.05, 0.9, 2), 0), 0.0))
    preds = [EvalObject(f"p{k}", "chair", "chair", OrientedBox.from_yaw([2.0 * k + shift, 0, 0.45], size, 0), 0.0)
             for k in range(2 + n_extra)]
    return evaluate(preds, gts)


def test_tables_have_the_papers_layout_and_values():
    r = _result(0.1)
    md = per_class_table([("office", "ours", r)])
    header, _, row = md.splitlines()[:3]
    assert "door mIOU*" in header and "chair #obj" in header and header.strip().endswith("Objs |")
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[:2] == ["office", "ours"]
    assert cells[2] == f"{r.per_class['chair'].miou:.3f}"
    assert cells[3] == "0.500" and cells[5] == "2/4"
    assert cells[-1] == "2/5"
    assert "padded by" in md or "grown by 0.5 m" in md
    cons = consolidated_table([("office", "ours", r)]).splitlines()[2]
    assert f"{r.f1_strict:.3f}" in cons and f"{r.osp_relaxed:.3f}" in cons


def test_aggregate_mean_and_std_over_seeds():
    runs = [_result(0.05), _result(0.15, n_extra=1), _result(0.10, n_extra=2)]
    agg = aggregate(runs)
    f1 = [r.f1_strict for r in runs]
    assert agg.n_runs == 3
    assert agg.get("f1_strict").mean == pytest.approx(np.mean(f1))
    assert agg.get("f1_strict").std == pytest.approx(np.std(f1, ddof=1))
    miou = [r.per_class["chair"].miou for r in runs]
    assert agg.get("chair/miou").mean == pytest.approx(np.mean(miou))
    # Dicts (loaded metrics.json) aggregate the same way.
    agg2 = aggregate([json.loads(json.dumps(r.to_dict())) for r in runs])
    assert agg2.get("osp_strict").mean == pytest.approx(agg.get("osp_strict").mean)
    md = per_class_table([("office", "ours", agg)])
    assert f"{np.mean(miou):.3f} ± {np.std(miou, ddof=1):.3f}" in md
    assert "3.0 ± 1.0/4" in md  # #obj chair: 2, 3, 4 predictions over 4 GT
    report = markdown_report([("office", "ours", agg), ("office", "single", runs[0])], title="x")
    assert report.count("| office |") == 6
    with pytest.raises(ValueError):
        aggregate([])


def test_class_without_gt_shows_a_dash_and_is_left_out_of_means():
    r = _result(0.1)
    d = r.to_dict()
    assert d["per_class"]["table"]["n_gt"] == 0
    agg = aggregate([r, r])
    assert agg.get("table/sacc").mean is None and agg.get("chair/sacc").mean == 0.5
    row = per_class_table([("o", "m", r)]).splitlines()[2]
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[6:9] == ["–", "–", "–"] and cells[9] == "0/0"


def test_physics_table_only_when_present():
    r = _result(0.1)
    assert "Physical plausibility" not in markdown_report([("o", "m", r)])
    r.physics = {"n_interpenetrating_pairs": 3, "max_penetration_m": 0.012}
    md = markdown_report([("o", "m", r)])
    assert "Physical plausibility" in md and "0.012" in md and "3.000" in md


# ---------------------------------------------------------------- plot


def _pixels(img: Image.Image, colour) -> int:
    a = np.asarray(img)
    return int(np.all(a == np.array(colour, dtype=np.uint8), axis=2).sum())


def test_topdown_plot_draws_gt_matches_and_unmatched(scene, tmp_path):
    map_path, seq = scene
    r, preds, gts = evaluate_files(map_path, seq)
    out = tmp_path / "plots" / "topdown.png"
    img = plot_topdown(preds, gts, r, out, title="small office")
    assert out.is_file()
    assert Image.open(out).size == img.size
    assert _pixels(img, GT_MATCHED) > 100
    assert _pixels(img, UNMATCHED_PRED) > 50  # the stray chair at (6, 6)
    # Nothing unmatched: no red dashes; every GT matched: no gold outline beyond the legend's.
    r2 = evaluate(gts[:4], gts)
    img2 = plot_topdown(gts[:4], gts, r2)
    legend_only = _pixels(img2, UNMATCHED_PRED)
    assert legend_only < _pixels(img, UNMATCHED_PRED)
    assert _pixels(img2, GT_UNMATCHED) < _pixels(plot_topdown([], gts, evaluate([], gts)), GT_UNMATCHED)


def test_topdown_plot_of_empty_inputs():
    r = evaluate([], [])
    img = plot_topdown([], [], r)
    assert img.size[0] > 300 and img.size[1] > 300


# ---------------------------------------------------------------- CLI


def test_cli_writes_metrics_tables_and_png(scene, tmp_path):
    from assetmap.cli import main

    map_path, seq = scene
    out = tmp_path / "eval_out"
    rc = main(["eval", str(map_path), str(seq), "--out", str(out), "--tau", "0.05", "--classes", "chair", "table"])
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["config"]["tau"] == 0.05 and metrics["classes"] == ["chair", "table"]
    assert metrics["inputs"]["scene"] == "small_office"
    assert metrics["n_gt"] == 3  # the door is not an evaluation class here
    assert "| small_office | assetmap |" in (out / "tables.md").read_text()
    assert Image.open(out / "topdown.png").size[0] > 300


def test_cli_bad_input_is_a_one_line_error(tmp_path, scene):
    from assetmap.cli import main

    map_path, _ = scene
    bad = tmp_path / "gt_bad.json"
    bad.write_text("{")
    assert main(["eval", str(map_path), str(bad), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o" / "metrics.json").exists()


def test_cli_physics_file_and_map_metadata(scene, tmp_path):
    from assetmap.cli import main

    map_path, seq = scene
    phys = tmp_path / "phys.json"
    phys.write_text(json.dumps({"interpenetrating_pairs": 1, "max_penetration_m": 0.004}))
    out = tmp_path / "o1"
    assert main(["eval", str(map_path), str(seq), "--out", str(out), "--physics", str(phys)]) == 0
    assert json.loads((out / "metrics.json").read_text())["physics"]["interpenetrating_pairs"] == 1
    assert "Physical plausibility" in (out / "tables.md").read_text()
    # Without --physics, the map's metadata.physics is used.
    m = SceneMap.load(map_path)
    m.metadata["physics"] = {"floating_objects": 2}
    m.save(map_path)
    r, _, _ = evaluate_files(map_path, seq)
    assert r.physics == {"floating_objects": 2}
    phys.write_text("[1, 2]")
    assert main(["eval", str(map_path), str(seq), "--out", str(tmp_path / "o2"), "--physics", str(phys)]) == 2


def test_evaluate_map_accepts_gt_in_memory(scene):
    map_path, seq = scene
    m = SceneMap.load(map_path)
    data = json.loads((seq / "gt" / "objects.json").read_text())
    ref, _, gts = evaluate_files(map_path, seq)
    for gt in (seq, data, data["objects"], gts):
        r, preds, _ = evaluate_map(m, gt)
        assert (r.f1_strict, r.miou, r.n_gt) == (ref.f1_strict, ref.miou, ref.n_gt)
    assert len(preds) == 6


def test_physics_table_reads_settle_report_layout():
    r = _result(0.1)
    r.physics = {
        "before": {"n_interpenetrating_pairs": 4, "max_penetration_m": 0.05, "n_floating": 1,
                   "max_support_gap_m": 0.03, "interpenetrating_pairs": [{"a": 1, "b": 2, "depth_m": 0.05}]},
        "after": {"n_interpenetrating_pairs": 0, "max_penetration_m": 0.002, "n_floating": 0,
                  "max_support_gap_m": 0.004},
        "settle": {"mean_displacement_m": 0.031, "at_rest": True},
    }
    md = markdown_report([("o", "m", r), ("o", "seeds", aggregate([r, r]))])
    table = md.split("## Physical plausibility")[1]
    header = table.strip().splitlines()[0]
    assert header.startswith("| Scene | Method | interpenetrating pairs | max penetration (m)")
    assert "pairs before settling" in header and "mean settle displacement (m)" in header
    row = table.strip().splitlines()[2]
    assert "| 0.002 |" in row and "| 4.000 |" in row and "| 0.031 |" in row
    assert "0.031 ± 0.000" in table
