"""Localization benchmark: how far pose refinement takes drifting odometry back to the
ground truth, what it adds per frame, and what the TUM cabinet looks like mapped on
drifted poses.

1. Synthetic scenes x seeds (the recorded poses are the drifting odometry of
   ``assetmap.synth.sensor.odometry_poses``; ground truth in ``gt/poses.json``): each
   sequence is mapped as ``assetmap run --poses refined`` does (the embedded default,
   settling off), and the odometry and the refined trajectory are scored against the
   ground truth with TUM's ATE RMSE (rigid alignment) and RPE (one mapped frame apart),
   plus the position error of the last frame without alignment. The refinement's own
   seconds per frame are read from the stage (loop closures and re-fusion included).
   ``--reuse-accuracy`` scores the "refined" runs of benchmarks/accuracy.py instead (the
   same mapping, settling aside).
2. The TUM RGB-D cabinet (``../shared/data/tum_fr3_cabinet``) with its ground-truth
   poses replaced by drifted ones (the synthetic drift model applied to them), mapped
   with the poses as they are (ground truth), drifted, and drifted then refined: the
   cabinet's 3D IoU with its annotated box, and the ATE of each trajectory.

    .venv/bin/python benchmarks/localization.py [--scenes hallway lounge small_office]
        [--seeds 0 1] [--stride 2] [--no-cabinet] [--drift-seeds 0 1 2] [--reuse-accuracy]

Writes benchmarks/results/localization.json and localization.md; sequences and runs are
cached in benchmarks/.cache/ (shared with benchmarks/accuracy.py). The load average of
the machine is recorded beside every timing (2 cores shared with other work).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from assetmap.assets.library import AssetLibrary, build_library
from assetmap.config import MapperConfig
from assetmap.io.atomic import atomic_write_text, write_json
from assetmap.io.folder import FolderSource
from assetmap.localization.trajectory import read_tum, trajectory_errors
from assetmap.pipeline import run_sequence

HERE = Path(__file__).parent
OUT = HERE / "results"
CACHE = HERE / ".cache"
CABINET = HERE.parents[1] / "shared" / "data" / "tum_fr3_cabinet"


def loadavg() -> list[float]:
    return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]


def sequence(scene: str, seed: int) -> Path:
    from assetmap.synth.sequence import SynthConfig, synthesize

    out = CACHE / "sequences" / f"{scene}_{seed}"
    if not (out / "sequence.json").exists():
        synthesize(SynthConfig(scene=scene, seed=seed, previews=False, scene_files=False), out)
    return out


def refined_config(loops: bool = False) -> MapperConfig:
    cfg = MapperConfig(settle=None)
    cfg.localization.enabled = True
    cfg.localization.loops.enabled = loops
    return cfg


def stage_timing(timings: dict) -> dict:
    """Refinement's milliseconds per mapped frame (its stage's own clock) beside the other
    per-frame stages' and the end-to-end time, from a run's ``timings.json``."""
    loc = timings["stages_per_frame"].get("localization", {})
    per_frame = [r["timings"] for r in timings["per_frame"] if r.get("skipped") is None]
    other = [sum(v for k, v in t.items() if k != "fit_total") for t in per_frame]
    return {"localization_mean_ms": 1000 * loc.get("mean_s", float("nan")),
            "localization_median_ms": 1000 * loc.get("median_s", float("nan")),
            "other_stages_mean_ms": 1000 * float(np.mean(other)) if other else float("nan"),
            "end_to_end_ms": 1000 * timings["end_to_end_per_frame"]["mean_s"]}


def synthetic(library: AssetLibrary, scene: str, seed: int, stride: int, reuse: bool, loops: bool = False) -> dict:
    """Map one synthetic sequence with refinement (or, with ``reuse``, take the "refined"
    run benchmarks/accuracy.py made of it at the same stride) and score both trajectories."""
    from assetmap.io.folder import load_gt_poses

    seq = sequence(scene, seed)
    accuracy_run = CACHE / "runs" / "refined" / f"{seq.name}_s{stride}"
    out = accuracy_run if reuse and not loops and (accuracy_run / "trajectory_refined.txt").is_file() \
        else CACHE / "localization" / f"{scene}_{seed}_s{stride}{'_loops' if loops else ''}"
    load = loadavg()
    wall = None
    if out != accuracy_run:
        t = time.perf_counter()
        run_sequence(FolderSource(seq, stride=stride), library, refined_config(loops), out)
        wall = time.perf_counter() - t
    stamps, T_ref = read_tum(out / "trajectory_refined.txt")
    recorded = {round(f.stamp, 6): (f.index, f.T_world_cam) for f in FolderSource(seq, stride=stride)}
    idx = np.array([recorded[round(float(s), 6)][0] for s in stamps])
    T_odom = np.array([recorded[round(float(s), 6)][1] for s in stamps])
    gt = load_gt_poses(seq)[idx]
    report = json.loads((out / "report.json").read_text())["localization"]
    timings = json.loads((out / "timings.json").read_text())
    return {
        "scene": scene, "seed": seed, "stride": stride, "loops": loops, "frames": len(idx),
        "run": str(out.relative_to(HERE)),
        "odometry": trajectory_errors(T_odom, gt).to_dict(),
        "refined": trajectory_errors(T_ref, gt).to_dict(),
        "unrefined": report["unrefined"], "loop_edges": report["loops"], "corrections": report["corrections"],
        "wall_landmarks": report["wall_landmarks"],
        "timing": stage_timing(timings), "wall_s": wall, "loadavg": {"before": load, "after": loadavg()},
    }


# --- the TUM cabinet on drifted poses ---------------------------------------------------------


class DriftedSource:
    """A source whose poses are replaced by ``T_world_cam`` (one per frame, in order)."""

    def __init__(self, source, T_world_cam: np.ndarray):
        self.source, self.T = source, np.asarray(T_world_cam)

    def __len__(self) -> int:
        return len(self.source)

    def __getattr__(self, name: str):
        return getattr(self.source, name)

    def __iter__(self):
        for frame, T in zip(self.source, self.T, strict=True):
            frame.T_world_cam = T.copy()
            yield frame


def cabinet_library(root: Path) -> AssetLibrary:
    """The library of tests/test_tum_cabinet.py: drawer cabinets, a tall cabinet, and a
    few chairs and tables that must not be placed."""
    from assetmap.assets.procedural import generate, library_specs

    if (root / "catalog.json").exists():
        return AssetLibrary.load(root)
    lib = AssetLibrary.create(root)
    for k, (w, d, h, n) in enumerate([(0.8, 0.5, 0.62, 3), (0.9, 0.55, 0.66, 4), (0.45, 0.55, 0.64, 3)]):
        a = generate("drawer_unit", {"width": w, "depth": d, "height": h, "n_drawers": n, "casters": False})
        lib.add_mesh(f"drawers_{k}", a.mesh, a.category, a.label, a.params, source="procedural", save=False)
    a = generate("cabinet", {})
    lib.add_mesh("cabinet_tall", a.mesh, a.category, a.label, a.params, source="procedural", save=False)
    for asset_id, family, params in library_specs(0):
        if family in ("office_chair", "stacking_chair", "side_table", "desk") and asset_id.endswith("_00"):
            a = generate(family, params)
            lib.add_mesh(asset_id, a.mesh, a.category, a.label, a.params, source="procedural", save=False)
    lib.save()
    return AssetLibrary.load(root)


def cabinet_iou(scene) -> tuple[float, int]:
    """Best 3D IoU of a storage object with the annotated cabinet, and how many storage
    objects overlap it."""
    from assetmap.geometry.boxes import OrientedBox, iou3d

    gt = json.loads((CABINET / "gt_box.json").read_text())["objects"][0]["bbox"]
    box = OrientedBox.from_yaw(gt["center"], gt["size"], gt["yaw"])
    ious = [iou3d(o.box, box) for o in scene.objects if o.category == "storage"]
    return (max(ious) if ious else 0.0), sum(i > 0 for i in ious)


def cabinet(drift_seed: int) -> list[dict]:
    from assetmap.io.tum import TumSource
    from assetmap.synth.sensor import SensorConfig, odometry_poses

    library = cabinet_library(CACHE / "cabinet_library")
    T_gt = np.array([f.T_world_cam for f in TumSource(CABINET)])
    T_drift = odometry_poses(T_gt, SensorConfig(), np.random.default_rng([drift_seed, 1234]))
    rows = []
    for name, poses, refine in (("ground truth", T_gt, False), ("drifted", T_drift, False),
                                ("drifted, refined", T_drift, True)):
        if name == "ground truth" and drift_seed != 0:
            continue  # the same run for every drift seed
        cfg = MapperConfig()
        cfg.localization.enabled = refine
        out = CACHE / "localization" / f"cabinet_{name.replace(', ', '_').replace(' ', '_')}_{drift_seed}"
        load = loadavg()
        result = run_sequence(DriftedSource(TumSource(CABINET), poses), library, cfg, out)
        T_used = read_tum(out / "trajectory_refined.txt")[1] if refine else poses
        iou, n = cabinet_iou(result.scene)
        row = {"poses": name, "drift_seed": drift_seed, "cabinet_iou": iou, "storage_on_cabinet": n,
               "ate": trajectory_errors(T_used, T_gt).to_dict(), "loadavg": {"before": load, "after": loadavg()}}
        if refine:
            row["timing"] = stage_timing(result.timings)
            row["unrefined"] = json.loads((out / "report.json").read_text())["localization"]["unrefined"]
        rows.append(row)
        print(f"cabinet, {name} (drift seed {drift_seed}): IoU {iou:.3f}, ATE {row['ate']['ate_rmse_m']:.3f} m",
              flush=True)
    return rows


# --- the report --------------------------------------------------------------------------------


def markdown(rows: list[dict], cab: list[dict], meta: dict) -> str:
    md = ["# Localization: drifting odometry refined against the map", "",
          "ATE RMSE after rigid alignment and RPE over one mapped frame (TUM's definitions), "
          "against ground truth; final: the last frame's position error without alignment.", "",
          "| scene | seed | loops | frames | ATE odom (m) | ATE refined (m) | ratio | RPE odom (m) | RPE refined (m) "
          "| final odom (m) | final refined (m) | not refined | loops | refine ms/frame (mean, median) "
          "| other stages ms/frame | load |",
          "|:--|--:|:--|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|:--|"]
    for r in rows:
        o, f, t = r["odometry"], r["refined"], r["timing"]
        md.append(f"| {r['scene']} | {r['seed']} | {'on' if r['loops'] else 'off'} | {r['frames']} | {o['ate_rmse_m']:.3f} | {f['ate_rmse_m']:.3f} | "
                  f"{o['ate_rmse_m'] / max(f['ate_rmse_m'], 1e-9):.1f}x | {o['rpe_trans_rmse_m']:.3f} | "
                  f"{f['rpe_trans_rmse_m']:.3f} | {o['final_error_m']:.3f} | {f['final_error_m']:.3f} | "
                  f"{sum(r['unrefined'].values())} | {r['loop_edges']} | {t['localization_mean_ms']:.1f}, "
                  f"{t['localization_median_ms']:.1f} | {t['other_stages_mean_ms']:.0f} | "
                  f"{r['loadavg']['before'][0]:.1f}-{r['loadavg']['after'][0]:.1f} |")
    if rows:
        groups: dict[tuple, list] = {}
        for r in rows:
            groups.setdefault((r["scene"], r["loops"]), []).append(r)
        md += ["", "| scene | loops | ATE odom (mean) | ATE refined (mean) | ratio of means | refine ms/frame (mean) |",
               "|:--|:--|--:|--:|--:|--:|"]
        for (scene, loops), rs in groups.items():
            a = np.mean([r["odometry"]["ate_rmse_m"] for r in rs])
            b = np.mean([r["refined"]["ate_rmse_m"] for r in rs])
            t = np.mean([r["timing"]["localization_mean_ms"] for r in rs])
            md.append(f"| {scene} | {'on' if loops else 'off'} | {a:.3f} | {b:.3f} | {a / max(b, 1e-9):.1f}x | {t:.1f} |")
        ms = np.array([r["timing"]["localization_mean_ms"] for r in rows if not r["loops"]])
        md += ["", f"Refinement cost, loop closure off: {ms.mean():.1f} ms per frame (mean of the runs' means)."]
    if cab:
        md += ["", "## TUM cabinet (freiburg3), poses replaced by drifted ones", "",
               "| poses | drift seed | cabinet IoU | storage objects on it | ATE (m) | refine ms/frame |",
               "|:--|--:|--:|--:|--:|--:|"]
        for r in cab:
            t = r.get("timing", {}).get("localization_mean_ms")
            md.append(f"| {r['poses']} | {r['drift_seed']} | {r['cabinet_iou']:.3f} | {r['storage_on_cabinet']} | "
                      f"{r['ate']['ate_rmse_m']:.3f} | {'' if t is None else f'{t:.1f}'} |")
    md += ["", *[f"- {k}: {v}" for k, v in meta.items()], ""]
    return "\n".join(md)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenes", nargs="*", default=["hallway", "lounge", "small_office"])
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--stride", type=int, default=2)
    ap.add_argument("--no-cabinet", action="store_true")
    ap.add_argument("--drift-seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--loops", nargs="*", default=None, metavar="SCENE",
                    help="also map the synthetic sequences of these scenes (all, with no names) with loop closure on")
    ap.add_argument("--reuse-accuracy", action="store_true",
                    help="score the refined runs benchmarks/accuracy.py made (same stride) instead of mapping again")
    args = ap.parse_args()
    lib_dir = CACHE / "library"
    library = AssetLibrary.load(lib_dir) if (lib_dir / "catalog.json").exists() else build_library(lib_dir, 0)
    rows = []
    for scene in args.scenes:
        for seed in args.seeds:
            print(f"{scene} seed {seed} ...", flush=True)
            with_loops = args.loops is not None and (not args.loops or scene in args.loops)
            for loops in (False, True) if with_loops else (False,):
                r = synthetic(library, scene, seed, args.stride, args.reuse_accuracy, loops)
                rows.append(r)
                print(f"  loops {loops}: ATE odometry {r['odometry']['ate_rmse_m']:.3f} m, refined "
                      f"{r['refined']['ate_rmse_m']:.3f} m; {r['timing']['localization_mean_ms']:.1f} ms/frame", flush=True)
    cab = [] if args.no_cabinet or not (CABINET / "rgb.txt").is_file() else \
        [row for s in args.drift_seeds for row in cabinet(s)]
    meta = {"machine": platform.platform(), "python": platform.python_version(), "cores": 2,
            "note": "embedded default backends, settling off for the synthetic runs; timings on a shared 2-core "
                    "machine, load averages beside them"}
    OUT.mkdir(exist_ok=True)
    write_json(OUT / "localization.json", {"schema": "assetmap.bench.localization/1", "meta": meta,
                                           "synthetic": rows, "cabinet": cab})
    md = markdown(rows, cab, meta)
    atomic_write_text(OUT / "localization.md", md)
    print(md)


if __name__ == "__main__":
    main()
