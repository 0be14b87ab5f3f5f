"""Open-set growth benchmark: a library without storage (``assets build --categories
chair,table,door``) maps synthetic rooms with ``assetmap run --grow-into``; the grown
library then maps another trajectory through the same room.

Measured, per grown asset: the 3D IoU of the placed object's box with the ground-truth
box of the object it was grown from (the gt object whose box overlaps the placed one
most), the Chamfer distance (symmetric mean, :func:`assetmap.growth.quality.chamfer`)
between the asset's mesh and the true mesh regenerated from gt/objects.json (family +
params) both as made (the generation pose) and as placed (the map's pose and scale),
whether it is watertight, its face count, and the growth cost (generate, write, index,
refit; the finish timings of the run) with the machine's load average. Per library:
that it loads, its saved index is fresh and its contact sheet renders.

Scenes: small_office seed 0 (the target: its bookshelf) and a second trajectory of the
same room (``--trajectory-seed 1``) mapped with the grown library; small_office seeds 1,
4 and 5 (a drawer unit and two cabinets); lounge seed 1 (two identical bookshelves: the
second should be mapped by the first one's asset, grown earlier in the same run).

    .venv/bin/python benchmarks/growth.py [--work DIR] [--quick]

``--quick``: the small office seed 0 pair only. Writes benchmarks/results/growth.json
and growth.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from assetmap.assets.library import AssetLibrary, build_library
from assetmap.assets.procedural import generate
from assetmap.geometry.boxes import OrientedBox, iou3d
from assetmap.growth.quality import chamfer

OUT = Path(__file__).parent / "results"
ASSETMAP = str(Path(sys.executable).parent / "assetmap")
OTHER_SCENES = [("small_office", 1), ("small_office", 4), ("small_office", 5), ("lounge", 1)]


def loadavg() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def sh(*args: str) -> float:
    t = time.perf_counter()
    proc = subprocess.run([ASSETMAP, *args], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"assetmap {' '.join(args)} failed:\n{proc.stderr[-3000:]}")
    return time.perf_counter() - t


def sequence(work: Path, scene: str, seed: int, trajectory_seed: int | None = None) -> Path:
    name = f"{scene}_{seed}" + ("" if trajectory_seed is None else f"_t{trajectory_seed}")
    out = work / name
    if not (out / "sequence.json").is_file():
        extra = [] if trajectory_seed is None else ["--trajectory-seed", str(trajectory_seed)]
        sh("synth", "--scene", scene, "--seed", str(seed), "--out", str(out), *extra)
    return out


def gt_objects(seq: Path) -> list[dict]:
    return json.loads((seq / "gt" / "objects.json").read_text())["objects"]


def gt_mesh(obj: dict):
    mesh = generate(obj["family"], obj["params"]).mesh
    mesh.apply_transform(np.asarray(obj["T_world_object"]))
    return mesh


def placed_mesh(lib: AssetLibrary, obj: dict):
    mesh = lib.mesh(obj["asset_id"])
    mesh.vertices = np.asarray(mesh.vertices) * np.asarray(obj["scale"])
    mesh.apply_transform(np.asarray(obj["T_world_object"]))
    return mesh


def evaluate_run(run: Path, seq: Path, lib_dir: Path, grown_here: bool) -> dict:
    """The run's observed objects against the ground truth."""
    lib = AssetLibrary.load(lib_dir)
    scene = json.loads((run / "map.json").read_text())
    report = json.loads((run / "report.json").read_text())
    timings = json.loads((run / "timings.json").read_text())["finish"]
    gts = gt_objects(seq)
    gt_boxes = [OrientedBox.from_dict(o["box"]) for o in gts]
    rng = np.random.default_rng(0)
    placed = []
    for o in scene["objects"]:
        if lib.entry(o["asset_id"]).get("source") != "observed":
            continue
        box = OrientedBox.from_dict(o["box"])
        ious = [iou3d(box, g) for g in gt_boxes]
        k = int(np.argmax(ious))
        if ious[k] <= 0:
            placed.append({"asset_id": o["asset_id"], "gt_id": None, "gt_category": "none", "gt_family": "none",
                           "iou": 0.0, "chamfer_placed_cm": None, "chamfer_made_cm": None,
                           "scale": [round(v, 3) for v in o["scale"]]})
            continue
        cd_placed = chamfer(placed_mesh(lib, o), gt_mesh(gts[k]), rng=rng)
        made = json.loads((lib_dir / lib.entry(o["asset_id"])["files"]["observation.json"]).read_text())
        as_made = lib.mesh(o["asset_id"])
        as_made.apply_transform(np.asarray(made["T_world_asset"]))
        T_made = np.asarray(made["T_world_asset"])
        made_box = OrientedBox.from_points(np.asarray(as_made.vertices), float(np.arctan2(T_made[1, 0], T_made[0, 0])))
        k_made = int(np.argmax([iou3d(made_box, g) for g in gt_boxes]))  # the object it was made from
        cd_made = chamfer(as_made, gt_mesh(gts[k_made]), rng=rng)
        placed.append({
            "asset_id": o["asset_id"], "gt_id": gts[k]["id"], "gt_category": gts[k]["category"],
            "gt_family": gts[k]["family"], "iou": round(float(ious[k]), 3),
            "chamfer_placed_cm": round(100 * cd_placed[0], 2), "chamfer_made_cm": round(100 * cd_made[0], 2),
            "scale": [round(v, 3) for v in o["scale"]],
        })
    growth = report.get("growth")
    n_grown = len(growth["assets"]) if growth else 0
    cost = {k: round(v, 3) for k, v in timings.items() if k.startswith("growth")}
    out = {"run": run.name, "sequence": seq.name, "placed_observed": placed, "objects": len(scene["objects"]),
           "settling_s": round(timings.get("settling", 0.0), 3)}
    if grown_here:
        out["grown"] = growth["assets"] if growth else []
        out["matched_grown"] = growth["matched_grown"] if growth else {}
        out["cost_s"] = cost
        out["generated"] = growth.get("generated", n_grown) if growth else 0
        out["cost_per_asset_s"] = round(cost.get("growth", 0.0) / max(1, n_grown), 3)
        out["cost_per_generated_s"] = round(cost.get("growth", 0.0) / max(1, out["generated"]), 3)
    return out


def library_check(lib_dir: Path, tmp: Path) -> dict:
    from assetmap.assets.sheet import contact_sheet
    from assetmap.retrieval.embedder import make_embedder
    from assetmap.retrieval.index import AssetIndex

    lib = AssetLibrary.load(lib_dir)
    embedder = make_embedder()
    stale = AssetIndex.stale_reason(lib, embedder)
    index = AssetIndex.load(lib_dir, embedder.name)
    sheet = contact_sheet(lib, tmp / f"{lib_dir.name}_sheet.png", cell_px=64)
    return {"assets": len(lib), "skipped": len(lib.skipped), "observed": sum(
        lib.entry(a)["source"] == "observed" for a in lib.ids), "index_stale": stale,
        "index_assets": len(index.asset_ids), "sheet_bytes": sheet.stat().st_size}


def markdown(res: dict) -> str:
    lines = ["# Open-set growth", "",
             f"Machine: {res['machine']['cpus']} CPUs, load average before {res['machine']['load_before']}, "
             f"after {res['machine']['load_after']}; library `assets build --categories chair,table,door` "
             f"({res['library_assets']} assets). `{res['command']}`", ""]
    t = res["target"]
    lines += ["## Targets", "", "| measure | target | measured |", "|---|---|---|",
              f"| small office seed 0, storage unit mapped by an observed asset, IoU | >= 0.5 | {t['iou_run1']} |",
              f"| second trajectory, grown library: retrieved and placed again, IoU | >= 0.5 | {t['iou_run2']} |",
              f"| Chamfer observed mesh vs true mesh, as placed, grown assets mapping their object "
              f"(IoU >= 0.5; {t['chamfer_n']} assets), mean / max | <= 3 cm | "
              f"{t['chamfer_mean_cm']} / {t['chamfer_max_cm']} cm |",
              f"| growth cost per new asset: a run's growth time over the meshes it made, mean / max over runs "
              f"(load {res['machine']['load_before']}) | <= 2 s | {t['cost_mean_s']} / {t['cost_max_s']} s "
              f"(per asset kept: {t['cost_per_kept_mean_s']} s) |",
              f"| grown libraries load, index (fresh cache) and render | yes | {t['libraries_ok']} |", "",
              f"Meshes made: {t['generated']}; grown and kept: {t['grown']} assets over "
              f"{len([r for r in res['runs'] if 'grown' in r])} runs (the others were not chosen by their slot's "
              f"refit or not kept by reconciliation, and were taken out again), "
              f"{t['grown_placed']} of them in the final maps; on a true object (IoU >= 0.25) by its "
              f"category: {t['grown_on_objects']}.", ""]
    lines += ["## Grown assets", "",
              "| run | asset | gt object | IoU | Chamfer made / placed (cm) | faces | watertight | points | "
              "keyframes | cost (s): generate, write, index, refit |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["runs"]:
        if "grown" not in r:
            continue
        by_id = {p["asset_id"]: p for p in r["placed_observed"]}
        c = r["cost_s"]
        for a in r["grown"]:
            p = by_id.get(a["asset_id"])
            gt = f"{p['gt_family']} ({p['gt_id']})" if p else "not placed"
            lines.append(f"| {r['run']} | {a['asset_id']} | {gt} | {p['iou'] if p else '-'} | "
                         f"{p['chamfer_made_cm'] if p else '-'} / {p['chamfer_placed_cm'] if p else '-'} | "
                         f"{a['faces']} | {a['watertight']} | {a['points']} | {a['quality']['keyframes']} | "
                         f"{c.get('growth_generate', 0):.2f}, {c.get('growth_write', 0):.2f}, "
                         f"{c.get('growth_index', 0):.2f}, {c.get('growth_refit', 0):.2f} |")
        for slot, aid in r.get("matched_grown", {}).items():
            lines.append(f"| {r['run']} | slot {slot} mapped by {aid} (grown earlier in the run) | | | | | | | | |")
    lines += ["", "## Every observed asset placed", "", "| run | asset | gt object | IoU | Chamfer placed (cm) |",
              "|---|---|---|---|---|"]
    for r in res["runs"]:
        for p in r["placed_observed"]:
            lines.append(f"| {r['run']} | {p['asset_id']} | {p['gt_family']} ({p['gt_id']}) | {p['iou']} | "
                         f"{p['chamfer_placed_cm']} |")
    lines += ["", "## Libraries after growth", "", "| library | assets | observed | index stale | sheet |",
              "|---|---|---|---|---|"]
    for name, c in res["libraries"].items():
        lines.append(f"| {name} | {c['assets']} | {c['observed']} | {c['index_stale']} | {c['sheet_bytes']} B |")
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=None, help="sequences and runs (default: a temporary folder)")
    ap.add_argument("--quick", action="store_true", help="the small office seed 0 pair only")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="growth-bench-"))
    work.mkdir(parents=True, exist_ok=True)
    lib_dir = work / "lib_ctd"
    if not (lib_dir / "catalog.json").is_file():
        build_library(lib_dir, categories=["chair", "table", "door"])
    sh("index", "build", str(lib_dir))
    load_before = loadavg()
    runs, libraries = [], {}
    plan = [("small_office", 0)] + ([] if args.quick else OTHER_SCENES)
    for scene, seed in plan:
        seq = sequence(work, scene, seed)
        grown = work / f"grown_{scene}_{seed}"
        run = work / f"run_{scene}_{seed}"
        for p in (grown, run):
            shutil.rmtree(p, ignore_errors=True)
        sh("run", str(seq), "--assets", str(lib_dir), "--out", str(run), "--grow-into", str(grown))
        runs.append(evaluate_run(run, seq, grown, grown_here=True))
        libraries[grown.name] = library_check(grown, work)
        if (scene, seed) == ("small_office", 0):
            seq2 = sequence(work, scene, seed, trajectory_seed=1)
            run2 = work / "run_small_office_0_t1"
            shutil.rmtree(run2, ignore_errors=True)
            sh("run", str(seq2), "--assets", str(grown), "--out", str(run2))
            runs.append(evaluate_run(run2, seq2, grown, grown_here=False))
    load_after = loadavg()

    def storage_iou(r: dict) -> float:
        return max([p["iou"] for p in r["placed_observed"] if p["gt_category"] == "storage"], default=0.0)

    grown_rows = [(r, a) for r in runs if "grown" in r for a in r["grown"]]
    placed = {(r["run"], p["asset_id"]): p for r in runs for p in r["placed_observed"]}
    on_objects = [placed[(r["run"], a["asset_id"])] for r, a in grown_rows if (r["run"], a["asset_id"]) in placed]
    # Chamfer of the grown assets that map their object (IoU >= 0.5): a well-observed object.
    chamfers = [p["chamfer_placed_cm"] for p in on_objects if p["iou"] >= 0.5]
    costs = [r["cost_per_generated_s"] for r in runs if "grown" in r and r.get("generated")]
    kept_costs = [r["cost_per_asset_s"] for r in runs if "grown" in r and r["grown"]]
    res = {
        "command": "python benchmarks/growth.py" + (" --quick" if args.quick else ""),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "load_before": load_before,
                    "load_after": load_after},
        "library_assets": len(AssetLibrary.load(lib_dir)),
        "runs": runs, "libraries": libraries,
        "target": {
            "iou_run1": storage_iou(runs[0]), "iou_run2": storage_iou(runs[1]),
            "grown": len(grown_rows), "grown_placed": len(on_objects),
            "grown_on_objects": {c: sum(1 for p in on_objects if p["gt_category"] == c and p["iou"] >= 0.25)
                                 for c in sorted({p["gt_category"] for p in on_objects})},
            "chamfer_n": len(chamfers),
            "chamfer_mean_cm": round(float(np.mean(chamfers)), 2) if chamfers else None,
            "chamfer_max_cm": round(float(np.max(chamfers)), 2) if chamfers else None,
            "cost_mean_s": round(float(np.mean(costs)), 3) if costs else None,
            "cost_max_s": round(float(np.max(costs)), 3) if costs else None,
            "cost_per_kept_mean_s": round(float(np.mean(kept_costs)), 3) if kept_costs else None,
            "generated": sum(r.get("generated", 0) for r in runs),
            "libraries_ok": all(c["index_stale"] is None and c["skipped"] == 0 for c in libraries.values()),
        },
    }
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "growth.json").write_text(json.dumps(res, indent=1) + "\n")
    (OUT / "growth.md").write_text(markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
