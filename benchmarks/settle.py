"""Settling benchmark: wall time to settle a furnished scene, decomposition time apart.

Scenes of 10, 50 and 100 objects from the procedural library (chairs, tables with a
monitor on every other one, storage) on a grid with random headings, up to 5 cm of
drop, 1 cm of sinking into the floor, monitors up to 5 cm into their desk top (a
monitor's stand through the top is the interlock case) and jitter that makes some
neighbours interpenetrate. The convex decomposition
of every asset (a one-off per library, cached in ``<library>/.collision``) is timed
separately from a cold cache; settling is timed with a warm cache (best and median
of 3 runs), on the 2 shared CPU cores of the development machine.

    .venv/bin/python benchmarks/settle.py [--library DIR]
Writes benchmarks/results/settle.json and .md.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import statistics
import time
from pathlib import Path

import numpy as np

from assetmap.assets.library import AssetLibrary, build_library
from assetmap.geometry.se3 import yaw_transform
from assetmap.physics import ColliderCache, SettleConfig, plausibility, settle
from assetmap.physics.settle import object_box
from assetmap.types import MapObject, SceneMap

OUT = Path(__file__).parent / "results"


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
            add(pools["monitor"][rng.integers(len(pools["monitor"]))], x, y, top + rng.uniform(0.0, 0.05), yaw)
        k += 1
    return SceneMap(objects=objects[:n], metadata={"scene": f"furnished_{n}"})


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--library", type=Path, default=Path("/tmp/assetmap_bench_lib"))
    args = ap.parse_args()
    lib = AssetLibrary.load(args.library) if (args.library / "catalog.json").is_file() else build_library(args.library)
    cache_dir = args.library / ".collision-bench"
    shutil.rmtree(cache_dir, ignore_errors=True)
    cfg = SettleConfig(cache_dir=cache_dir)

    # One-off: decompose every asset of the library from a cold cache.
    colliders = ColliderCache(cache_dir, cfg.decomposition)
    per_asset, methods = [], {}
    t0 = time.perf_counter()
    for asset_id in lib.ids:
        parts = colliders.get(asset_id, lib.mesh(asset_id))
        per_asset.append(parts.seconds)
        methods[parts.method] = methods.get(parts.method, 0) + 1
    decomposition = {"n_assets": len(lib), "total_s": time.perf_counter() - t0,
                     "max_s": max(per_asset), "median_s": statistics.median(per_asset), "methods": methods}

    rows = []
    for n in (10, 50, 100):
        scene = furnished_scene(lib, n, np.random.default_rng(n))
        times, calls = [], []
        for _ in range(3):
            warm = ColliderCache(cache_dir, cfg.decomposition)  # as a new process would: from disk
            t = time.perf_counter()
            result = settle(scene, lib.mesh, cfg, colliders=warm)
            calls.append(time.perf_counter() - t)
            times.append(result.settle_s)
        before = plausibility(scene, lib.mesh, cfg, colliders=colliders)
        after = plausibility(result.scene_map, lib.mesh, cfg, colliders=colliders)
        rows.append({
            "n_objects": n, "settle_s_best": min(times), "settle_s_median": statistics.median(times),
            "call_s_median": statistics.median(calls), "simulated_s": result.simulated_time_s,
            "at_rest": result.at_rest, "max_speed_mps": result.max_speed_mps,
            "mean_displacement_m": result.mean_displacement_m,
            "before": {k: before[k] for k in ("n_interpenetrating_pairs", "max_penetration_m", "n_floating",
                                              "max_support_gap_m")},
            "after": {k: after[k] for k in ("n_interpenetrating_pairs", "max_penetration_m", "n_floating",
                                             "max_support_gap_m")},
        })
        print(json.dumps(rows[-1]))

    out = {"machine": f"{platform.processor() or platform.machine()}, 2 shared CPU cores", "target_s_at_50": 1.0,
           "time_step_s": cfg.time_step_s, "decomposition": decomposition, "rows": rows}
    OUT.mkdir(exist_ok=True)
    (OUT / "settle.json").write_text(json.dumps(out, indent=1) + "\n")
    lines = [
        "# Settling benchmark",
        "",
        f"Procedural library ({len(lib)} assets), PyBullet DIRECT, step {cfg.time_step_s:.5f} s, "
        "2 shared CPU cores; target: 50 objects in under 1 s (decomposition excluded).",
        "",
        f"Convex decomposition, cold cache, whole library: {decomposition['total_s']:.2f} s "
        f"(median {decomposition['median_s'] * 1e3:.0f} ms, max {decomposition['max_s']:.2f} s per asset; "
        f"methods {methods}).",
        "",
        "| objects | settle s (best) | settle s (median) | simulated s | at rest | pairs > 5 mm before -> after "
        "| max penetration mm before -> after | floating before -> after | mean displacement cm |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        b, a = r["before"], r["after"]
        lines.append(
            f"| {r['n_objects']} | {r['settle_s_best']:.3f} | {r['settle_s_median']:.3f} | {r['simulated_s']:.2f} | "
            f"{r['at_rest']} | {b['n_interpenetrating_pairs']} -> {a['n_interpenetrating_pairs']} | "
            f"{b['max_penetration_m'] * 1e3:.1f} -> {a['max_penetration_m'] * 1e3:.1f} | "
            f"{b['n_floating']} -> {a['n_floating']} | {r['mean_displacement_m'] * 100:.1f} |")
    (OUT / "settle.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
