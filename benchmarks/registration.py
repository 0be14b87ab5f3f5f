"""Registration benchmark: accuracy and time per object on the procedural library.

Each asset (up to --n) is observed from 2 low, robot-like views at a random world pose
(RealSense-like noise) and registered back (its own mesh: pose error modulo the
rotational symmetry recorded for the family, none assumed otherwise), then the top-5
re-ranking (retrieval + registering 5 candidates) is timed. Asset models (surface
samples, k-d tree, FPFH) are built once per asset, as the mapper's cache does, and not
counted in the per-object time.

    .venv/bin/python benchmarks/registration.py [--library DIR] [--n 30]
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--library", type=Path, default=Path("/tmp/assetmap_bench_lib"))
    ap.add_argument("--n", type=int, default=30)
    args = ap.parse_args()
    lib = AssetLibrary.load(args.library) if (args.library / "catalog.json").is_file() else build_library(args.library)
    retriever = Retriever.for_library(lib)
    rng = np.random.default_rng(0)
    assets = list(lib)
    assets = [assets[i] for i in np.linspace(0, len(assets) - 1, min(args.n, len(assets))).round().astype(int)]
    rows = []
    for use_fgr in (True, False):
        cfg = RegistrationConfig(use_fgr=use_fgr)
        cache = ModelCache(lib, cfg)
        for a in assets:
            yaw = rng.uniform(-np.pi, np.pi)
            t = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), 0.0])
            p, c, views = observe(lib.mesh(a.asset_id), yaw_transform(yaw, t), rng, n_views=2)
            model = cache.get(a.asset_id)
            t0 = time.perf_counter()
            reg = register(p, model, cfg, rng, views=views)
            ms = (time.perf_counter() - t0) * 1e3
            dyaw = abs(float(np.degrees(np.angle(np.exp(1j * (yaw_of(reg.T_world_asset) - yaw))))))
            dpos = float(np.linalg.norm(reg.T_world_asset[:2, 3] - t[:2]))
            slot = Slot(0, p, c, views=views)
            t0 = time.perf_counter()
            ranked = rank_candidates(slot, retriever.query(slot, k=5), lib, cfg, rng, cache)
            ms5 = (time.perf_counter() - t0) * 1e3
            rows.append({"asset": a.asset_id, "category": a.category, "fgr": use_fgr, "ms": ms, "top5_ms": ms5,
                         "yaw_err_deg": dyaw, "pos_err_m": dpos, "fitness": reg.fitness, "coverage": reg.coverage,
                         "rerank_top1": bool(ranked and ranked[0].asset_id == a.asset_id)})
    summary = []
    for use_fgr in (True, False):
        r = [x for x in rows if x["fgr"] == use_fgr]
        ok = [x["pos_err_m"] < 0.03 and (x["yaw_err_deg"] < 3 or abs(x["yaw_err_deg"] - 180) < 3) for x in r]
        summary.append({"fgr": use_fgr, "n": len(r), "ms_median": float(np.median([x["ms"] for x in r])),
                        "ms_p90": float(np.percentile([x["ms"] for x in r], 90)),
                        "top5_rerank_ms_median": float(np.median([x["top5_ms"] for x in r])),
                        "within_3cm_3deg_mod180": float(np.mean(ok)),
                        "within_3cm": float(np.mean([x["pos_err_m"] < 0.03 for x in r])),
                        "rerank_top1": float(np.mean([x["rerank_top1"] for x in r]))})
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "registration.json").write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))
    md = ["# Registration benchmark", "", f"{len(assets)} library assets, 2 noisy low views each, "
          "2 CPU cores shared; target 50 ms per object.", "",
          "| FGR start | n | ms median | ms p90 | top-5 re-rank ms | 3 cm & 3 deg (mod 180) | 3 cm | re-rank top-1 |",
          "|---|---|---|---|---|---|---|---|"]
    md += [f"| {s['fgr']} | {s['n']} | {s['ms_median']:.0f} | {s['ms_p90']:.0f} | {s['top5_rerank_ms_median']:.0f} | "
           f"{s['within_3cm_3deg_mod180']:.2f} | {s['within_3cm']:.2f} | {s['rerank_top1']:.2f} |" for s in summary]
    (OUT / "registration.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
