"""Settling benchmark: speed, plausibility and motion on furnished scenes; accuracy before
and after settling on the mapper's own (pre-settling) maps; the written USD at rest.

1. **Furnished scenes** of 10, 50 and 100 procedural-library objects (chairs, tables with
   a monitor on every other one, storage) on a grid with random headings, up to 5 cm of
   drop, 1 cm of sinking into the floor, monitors up to 5 cm into their desk top and
   jitter that makes some neighbours interpenetrate. Settling is timed with a warm
   collider cache read from disk (as a new process would), best and median of 3; the
   convex decomposition of the whole library is timed once from a cold cache. The
   50-object scene is written to map.usda, read back from the USD alone and simulated
   for 2 s with PyBullet (roll and pitch free, as in Isaac Sim).
2. **Mapper maps**: the mapper's map.json (run with ``--no-settle``, ground-truth poses,
   every second frame) of small_office seeds 0 and 1 and lounge seed 0, settled as
   ``assetmap settle`` does (the run's slots.npz as observed points), without walls and
   with the map's walls; strict F1, relaxed F1 and mIOU (``assetmap eval``'s defaults)
   before and after; the settled map's USD simulated for 2 s.

    .venv/bin/python benchmarks/settle.py [--library DIR] [--work DIR]

``--work`` holds the sequences and the pre-settling runs (``<work>/<scene>_<seed>/`` and
``<work>/run_<scene>_<seed>/``); missing ones are made with the current code (synth, then
the mapper without settling). Writes benchmarks/results/settle.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from assetmap.assets.library import AssetLibrary, build_library
from assetmap.commands.settle import map_walls, slot_points
from assetmap.geometry.se3 import yaw_transform
from assetmap.physics import (
    ColliderCache,
    SettleConfig,
    SettleResult,
    object_box,
    rest_check,
    settle,
)
from assetmap.types import MapObject, SceneMap

OUT = Path(__file__).parent / "results"
MAPPER_SCENES = [("small_office", 0), ("small_office", 1), ("lounge", 0)]


def furnished_scene(lib: AssetLibrary, n: int, rng: np.random.Generator, spacing_m: float = 2.2) -> SceneMap:
    """``n`` library objects on a grid; every other table carries a monitor."""
    pools = {c: [a.asset_id for a in lib.by_category(c)] for c in ("chair", "table", "storage", "monitor")}
    cycle = ["chair", "table", "chair", "storage"]
    cols = int(np.ceil(np.sqrt(n)))
    objects: list[MapObject] = []

    def add(asset_id: str, x: float, y: float, z: float, yaw: float) -> None:
        a = lib[asset_id]
        T = yaw_transform(yaw, [x, y, z])
        objects.append(MapObject(object_id=len(objects), asset_id=asset_id, category=a.category, label=a.label,
                                 T_world_object=T, scale=np.ones(3), box=object_box(lib.mesh(asset_id), T, np.ones(3))))

    k = 0
    while len(objects) < n:
        i, j = divmod(k, cols)
        category = cycle[k % len(cycle)]
        asset_id = pools[category][rng.integers(len(pools[category]))]
        x, y = i * spacing_m + rng.uniform(-0.1, 0.1), j * spacing_m + rng.uniform(-0.1, 0.1)
        yaw = rng.uniform(-np.pi, np.pi)
        add(asset_id, x, y, rng.uniform(-0.01, 0.05), yaw)
        if category == "table" and pools["monitor"] and k % 2 and len(objects) < n:
            top = lib[asset_id].extents[2]
            add(pools["monitor"][rng.integers(len(pools["monitor"]))], x, y, top + rng.uniform(-0.05, 0.05), yaw)
        k += 1
    return SceneMap(objects=objects[:n], metadata={"scene": f"furnished_{n}"})


def _plaus(p) -> dict:
    return {"pairs_over_5mm": p.n_interpenetrating_pairs, "max_penetration_m": p.max_penetration_m,
            "floating_over_2cm": p.n_floating, "max_support_gap_m": p.max_support_gap_m,
            "max_floor_penetration_m": p.max_floor_penetration_m,
            "max_structure_penetration_m": p.max_structure_penetration_m}


def _summary(r: SettleResult) -> dict:
    return {"before": _plaus(r.before), "after": _plaus(r.after), "max_translation_m": r.max_translation_m,
            "max_rotation_deg": r.max_rotation_deg, "mean_displacement_m": r.mean_displacement_m,
            "dropped": len(r.dropped), "held_not_static": sum(1 for x in r.records if x.status.value == "held"
                                                              and not x.static),
            "rest_check": r.rest.to_dict() if r.rest else None}


def usd_rest(scene: SceneMap, lib: AssetLibrary, cfg: SettleConfig) -> dict:
    """Write map.usda, read it back alone and simulate it 2 s (roll and pitch free)."""
    from assetmap.export.usd import load_map_usd, write_map_usd

    with tempfile.TemporaryDirectory(prefix="assetmap-bench-usd-") as tmp:
        write_map_usd(scene, Path(tmp) / "map.usda", lib, mesh_for=lib.mesh)
        loaded, mesh_for = load_map_usd(Path(tmp) / "map.usda")
        check = rest_check(loaded, mesh_for, SettleConfig(cache_dir=cfg.cache_dir, upright=False), duration_s=2.0)
    return {"simulated_s": check.simulated_s, "max_displacement_m": max(check.displacement_m.values(), default=0.0),
            "max_rotation_deg": max(check.rotation_deg.values(), default=0.0),
            "max_speed_mps": max(check.max_speed_mps.values(), default=0.0), "n_objects": len(loaded.objects)}


def furnished(lib: AssetLibrary, cache_dir: Path, cfg: SettleConfig) -> list[dict]:
    rows = []
    for n in (10, 50, 100):
        scene = furnished_scene(lib, n, np.random.default_rng(n))
        times, parts = [], []
        for _ in range(3):
            result = settle(scene, lib.mesh, cfg, colliders=ColliderCache(cache_dir, cfg.decomposition))
            times.append(result.timings.settle_s)
            parts.append(result.timings)
        best = min(range(3), key=lambda i: times[i])
        row = {"n_objects": n, "settle_s_best": times[best], "settle_s_median": statistics.median(times),
               "solve_s": parts[best].solve_s, "rest_check_s": parts[best].rest_check_s,
               "plausibility_s": parts[best].plausibility_s, "load_avg": os.getloadavg()[0]} | _summary(result)
        if n == 50:
            row["usd_2s"] = usd_rest(result.scene_map, lib, cfg)
        rows.append(row)
        print(json.dumps(row))
    return rows


def _make_run(work: Path, scene: str, seed: int, library: Path) -> tuple[Path, Path]:
    seq, run = work / f"{scene}_{seed}", work / f"run_{scene}_{seed}"
    exe = [str(Path(os.sys.executable).parent / "assetmap")]
    if not (seq / "sequence.json").is_file():
        subprocess.run([*exe, "synth", "--scene", scene, "--seed", str(seed), "--out", str(seq)], check=True)
    if not (run / "map.json").is_file():
        subprocess.run([*exe, "run", str(seq), "--assets", str(library), "--out", str(run), "--poses",
                        "ground_truth", "--stride", "2", "--no-settle"], check=True)
    return seq, run


def _scores(scene: SceneMap, seq: Path) -> dict:
    from assetmap.evaluation.inputs import evaluate_map

    ev, _, _ = evaluate_map(scene, seq)
    return {"f1_strict": ev.f1_strict, "f1_relaxed": ev.f1_relaxed, "miou": ev.miou, "n_pred": ev.n_pred}


def mapper_maps(lib: AssetLibrary, library: Path, work: Path, cfg: SettleConfig) -> list[dict]:
    rows = []
    for scene_name, seed in MAPPER_SCENES:
        seq, run = _make_run(work, scene_name, seed, library)
        scene = SceneMap.load(run / "map.json")
        points = slot_points(scene, run / "slots.npz") if (run / "slots.npz").is_file() else None
        floor_cfg = SettleConfig(cache_dir=cfg.cache_dir, floor_z=float(scene.metadata.get("floor_z") or 0.0))
        before = _scores(scene, seq)
        for variant, structure in (("no walls", []), ("map walls", map_walls(scene))):
            t = time.perf_counter()
            result = settle(scene, lib.mesh, floor_cfg, structure, object_points=points)
            call_s = time.perf_counter() - t
            after = _scores(result.scene_map, seq)
            row = {"scene": scene_name, "seed": seed, "variant": variant, "n_objects": len(scene.objects),
                   "n_walls": len(structure), "before_scores": before, "after_scores": after,
                   "settle_s": result.timings.settle_s, "call_s": call_s, "load_avg": os.getloadavg()[0],
                   "usd_2s": usd_rest(result.scene_map, lib, cfg),
                   "reasons": {str(r.object_id): f"{r.status.value}: {r.reason}" for r in result.records
                               if r.reason and r.reason != "static category"}} | _summary(result)
            rows.append(row)
            print(json.dumps({k: v for k, v in row.items() if k != "reasons"}))
    return rows


def _md(out: dict) -> str:
    d = out["decomposition"]
    lines = [
        "# Settling benchmark",
        "",
        f"{out['machine']}; load average at the start {out['load_avg_start']:.1f}. Procedural library "
        f"({d['n_assets']} assets), PyBullet DIRECT; caps {out['caps']['translation_m']} m / "
        f"{out['caps']['rotation_deg']} deg; rest check {out['rest_check_s']} s simulated inside settling.",
        "",
        f"Convex decomposition, cold cache, whole library: {d['total_s']:.2f} s (median {d['median_s'] * 1e3:.0f} ms, "
        f"max {d['max_s']:.2f} s per asset; methods {d['methods']}).",
        "",
        "## Furnished scenes (speed, motion, plausibility)",
        "",
        "| objects | settle s best / median | of which rest check s | pairs > 5 mm before -> after "
        "| max penetration mm before -> after | floating > 2 cm before -> after | max support gap mm after "
        "| largest motion m / deg | dropped | load |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in out["furnished"]:
        b, a = r["before"], r["after"]
        lines.append(
            f"| {r['n_objects']} | {r['settle_s_best']:.3f} / {r['settle_s_median']:.3f} | {r['rest_check_s']:.3f} | "
            f"{b['pairs_over_5mm']} -> {a['pairs_over_5mm']} | {b['max_penetration_m'] * 1e3:.1f} -> "
            f"{a['max_penetration_m'] * 1e3:.1f} | {b['floating_over_2cm']} -> {a['floating_over_2cm']} | "
            f"{a['max_support_gap_m'] * 1e3:.1f} | {r['max_translation_m']:.3f} / {r['max_rotation_deg']:.1f} | "
            f"{r['dropped']} | {r['load_avg']:.1f} |")
    u = next(r["usd_2s"] for r in out["furnished"] if "usd_2s" in r)
    lines += ["", f"50-object scene written to map.usda, read back alone, 2 s of PyBullet (roll/pitch free): "
              f"largest motion {u['max_displacement_m'] * 1e3:.1f} mm, {u['max_rotation_deg']:.2f} deg; "
              f"top speed {u['max_speed_mps']:.3f} m/s.", "",
              "## Mapper maps (pre-settling map.json of `assetmap run --no-settle`, ground-truth poses, stride 2)",
              "",
              "| scene | walls | objects | strict F1 before -> after | relaxed F1 | mIOU | pairs > 5 mm | "
              "max penetration mm after | floating after | largest motion m / deg | dropped | held | "
              "USD 2 s max motion mm | settle s |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in out["mapper"]:
        b, a = r["before_scores"], r["after_scores"]
        lines.append(
            f"| {r['scene']} {r['seed']} | {r['variant']} ({r['n_walls']}) | {r['n_objects']} | "
            f"{b['f1_strict']:.3f} -> {a['f1_strict']:.3f} | {b['f1_relaxed']:.3f} -> {a['f1_relaxed']:.3f} | "
            f"{b['miou']:.4f} -> {a['miou']:.4f} | {r['before']['pairs_over_5mm']} -> {r['after']['pairs_over_5mm']} | "
            f"{r['after']['max_penetration_m'] * 1e3:.1f} | {r['after']['floating_over_2cm']} | "
            f"{r['max_translation_m']:.3f} / {r['max_rotation_deg']:.1f} | {r['dropped']} | {r['held_not_static']} | "
            f"{r['usd_2s']['max_displacement_m'] * 1e3:.1f} | {r['settle_s']:.2f} |")
    lines += ["", "Why objects were dropped or held (mapper maps, without walls):", ""]
    for r in out["mapper"]:
        if r["variant"] == "no walls":
            for k, why in r["reasons"].items():
                lines.append(f"- {r['scene']} {r['seed']}, object {k}: {why}")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--library", type=Path, default=Path("/tmp/assetmap_bench_lib"))
    ap.add_argument("--work", type=Path, default=Path("/tmp/assetmap_bench_settle"))
    args = ap.parse_args()
    load_start = os.getloadavg()[0]
    lib = AssetLibrary.load(args.library) if (args.library / "catalog.json").is_file() else build_library(args.library)
    cache_dir = args.library / ".collision-bench"
    shutil.rmtree(cache_dir, ignore_errors=True)
    cfg = SettleConfig(cache_dir=cache_dir)

    colliders = ColliderCache(cache_dir, cfg.decomposition)
    per_asset, methods = [], {}
    t0 = time.perf_counter()
    for asset_id in lib.ids:
        parts = colliders.get(asset_id, lib.mesh(asset_id))
        per_asset.append(parts.seconds)
        methods[parts.method] = methods.get(parts.method, 0) + 1
    decomposition = {"n_assets": len(lib), "total_s": time.perf_counter() - t0,
                     "max_s": max(per_asset), "median_s": statistics.median(per_asset), "methods": methods}

    args.work.mkdir(parents=True, exist_ok=True)
    out = {"machine": f"{platform.processor() or platform.machine()}, 2 shared CPU cores",
           "load_avg_start": load_start, "caps": {"translation_m": cfg.max_translation_m,
                                                  "rotation_deg": cfg.max_rotation_deg},
           "rest_check_s": cfg.rest_check_s, "target_s_at_50": 1.0, "decomposition": decomposition,
           "furnished": furnished(lib, cache_dir, cfg),
           "mapper": mapper_maps(lib, args.library, args.work, cfg)}
    OUT.mkdir(exist_ok=True)
    (OUT / "settle.json").write_text(json.dumps(out, indent=1) + "\n")
    text = _md(out)
    (OUT / "settle.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
