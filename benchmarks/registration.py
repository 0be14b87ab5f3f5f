"""Registration benchmark: accuracy and time per object on the procedural library.

Each library asset is observed from 2 low, robot-like views at a random world pose
(camera 0.3-0.45 m high, 1.6-2.6 m away, RealSense-like noise of 1 cm at 2 m) and
registered back to its own mesh, 3 times (seeds 0-2). A pose is right within 3 cm and
3 degrees, the yaw compared modulo the asset's rotational symmetry (measured on its
samples: 1, 2, 4 or continuous). Times are the fastest of the 3 runs per object (the
2 CPU cores are shared, wall time is noisy), in CPU and wall milliseconds; asset models
(surface samples, k-d tree, lookup table) are built beforehand, as the mapper's cache
keeps them. The top-5 re-ranking (retrieval + 5 registrations) is timed once per object.

    .venv/bin/python benchmarks/registration.py [--library DIR] [--n N]
Writes benchmarks/results/registration.json and .md.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from assetmap.assets.library import AssetLibrary, build_library
from assetmap.geometry.se3 import yaw_of, yaw_transform
from assetmap.registration import ModelCache, RegistrationConfig, rank_candidates, register
from assetmap.retrieval import Retriever
from assetmap.retrieval.toy import observe
from assetmap.types import Slot

OUT = Path(__file__).parent / "results"


def _yaw_error_deg(est: float, true: float, order: int) -> float:
    if order == 0:
        return 0.0
    period = 2 * np.pi / order
    return abs(float(np.degrees((est - true + period / 2) % period - period / 2)))


def run(lib, retriever, cfg: RegistrationConfig, n: int | None, rerank: bool) -> tuple[dict, list[dict]]:
    cache = ModelCache(lib, cfg)
    rng = np.random.default_rng(0)
    assets = list(lib)[:n] if n else list(lib)
    rows = []
    for a in assets:
        yaw = rng.uniform(-np.pi, np.pi)
        t = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 0.0])
        p, c, views = observe(lib.mesh(a.asset_id), yaw_transform(yaw, t), rng, n_views=2)
        model = cache.get(a.asset_id)
        model.nearest(np.zeros((1, 3)), 0.01)  # builds the lookup table, as a warm cache has
        order = model.yaw_symmetry()
        cpu, wall, ok = [], [], []
        for rep in range(3):
            r = np.random.default_rng(rep)
            w0, c0 = time.perf_counter(), time.process_time()
            reg = register(p, model, cfg, r, views=views)
            wall.append(time.perf_counter() - w0)
            cpu.append(time.process_time() - c0)
            ok.append(bool(np.linalg.norm(reg.T_world_asset[:2, 3] - t[:2]) < 0.03
                           and _yaw_error_deg(yaw_of(reg.T_world_asset), yaw, order) < 3.0))
        row = {"asset": a.asset_id, "category": a.category, "symmetry": order, "points": len(p),
               "cpu_ms": min(cpu) * 1e3, "wall_ms": min(wall) * 1e3, "correct_of_3": int(sum(ok))}
        if rerank:
            slot = Slot(0, p, c, views=views)
            w0, c0 = time.perf_counter(), time.process_time()
            ranked = rank_candidates(slot, retriever.query(slot, k=5), lib, cfg, rng, cache)
            row["top5_cpu_ms"] = (time.process_time() - c0) * 1e3
            row["rerank_top1"] = bool(ranked and ranked[0].asset_id == a.asset_id)
        rows.append(row)
    summary = {
        "use_fgr": cfg.use_fgr, "objects": len(rows),
        "pose_correct_rate": float(np.mean([r["correct_of_3"] for r in rows]) / 3),
        "cpu_ms_median": float(np.median([r["cpu_ms"] for r in rows])),
        "cpu_ms_p90": float(np.percentile([r["cpu_ms"] for r in rows], 90)),
        "wall_ms_median": float(np.median([r["wall_ms"] for r in rows])),
    }
    if rerank:
        summary["top5_rerank_cpu_ms_median"] = float(np.median([r["top5_cpu_ms"] for r in rows]))
        summary["rerank_top1"] = float(np.mean([r["rerank_top1"] for r in rows]))
    return summary, rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--library", type=Path, default=Path("/tmp/assetmap_bench_lib"))
    ap.add_argument("--n", type=int, default=0, help="first N assets only (0 = all)")
    args = ap.parse_args()
    lib = AssetLibrary.load(args.library) if (args.library / "catalog.json").is_file() else build_library(args.library)
    retriever = Retriever.for_library(lib)
    results = [run(lib, retriever, RegistrationConfig(), args.n or None, rerank=True),
               run(lib, retriever, RegistrationConfig(use_fgr=True), args.n or None, rerank=False)]
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "registration.json").write_text(json.dumps(
        {"summaries": [s for s, _ in results], "rows": {("fgr" if s["use_fgr"] else "default"): r
                                                        for s, r in results}}, indent=1))
    md = ["# Registration benchmark", "",
          f"{results[0][0]['objects']} library assets, each observed from 2 noisy low views and registered "
          "3 times; pose correct = within 3 cm and 3 deg modulo the asset's rotational symmetry. "
          "Fastest of 3 runs per object, 2 shared CPU cores; target 50 ms per object.", "",
          "| config | pose correct | CPU ms median | CPU ms p90 | wall ms median | top-5 re-rank CPU ms | re-rank top-1 |",
          "|---|---|---|---|---|---|---|"]
    for s, _ in results:
        md.append(f"| {'+ FGR start' if s['use_fgr'] else 'default'} | {s['pose_correct_rate']:.2f} | "
                  f"{s['cpu_ms_median']:.0f} | {s['cpu_ms_p90']:.0f} | {s['wall_ms_median']:.0f} | "
                  f"{s.get('top5_rerank_cpu_ms_median', float('nan')):.0f} | {s.get('rerank_top1', float('nan')):.2f} |")
    (OUT / "registration.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
