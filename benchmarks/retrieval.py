"""Retrieval benchmark: accuracy on the procedural library and query time at 100 / 1,000 / 10,000 assets.

Accuracy: every library asset is observed from a new low, robot-like viewpoint (camera
0.3-0.45 m high, 1.6-2.6 m away, random azimuth, 2 views, RealSense-like noise) at a
random world pose, and queried; top-1 / top-5 / category-top-1 rates are reported.
Timing: the library's real view descriptors replicated with Gaussian jitter (then
re-normalised) to reach the larger sizes, searched flat (exact) and HNSW.

    .venv/bin/python benchmarks/retrieval.py [--library DIR]
Writes benchmarks/results/retrieval.json and .md.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from assetmap.assets.library import AssetLibrary, build_library
from assetmap.geometry.se3 import yaw_transform
from assetmap.retrieval import AssetIndex, IndexConfig, Retriever
from assetmap.retrieval.toy import observe
from assetmap.types import Slot

OUT = Path(__file__).parent / "results"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--library", type=Path, default=Path("/tmp/assetmap_bench_lib"))
    args = ap.parse_args()
    lib = AssetLibrary.load(args.library) if (args.library / "catalog.json").is_file() else build_library(args.library)
    t0 = time.perf_counter()
    retriever = Retriever.for_library(lib, rebuild=True)
    build_s = time.perf_counter() - t0

    rng = np.random.default_rng(0)
    top1 = top5 = cat1 = 0
    embed_ms = []
    for a in lib:
        T = yaw_transform(rng.uniform(-np.pi, np.pi), [rng.uniform(-3, 3), rng.uniform(-3, 3), 0.0])
        p, c, views = observe(lib.mesh(a.asset_id), T, rng, n_views=2)
        t = time.perf_counter()
        ids = [m.asset_id for m in retriever.query(Slot(0, p, c, views=views), k=5)]
        embed_ms.append((time.perf_counter() - t) * 1e3)
        top1 += ids[0] == a.asset_id
        top5 += a.asset_id in ids
        cat1 += lib[ids[0]].category == a.category
    n = len(lib)
    acc = {"assets": n, "top1": top1 / n, "top5": top5 / n, "category_top1": cat1 / n,
           "query_incl_embedding_ms_median": float(np.median(embed_ms)), "index_build_s": build_s}

    base = retriever.index
    timing = []
    for n_assets in (100, 1000, 10000):
        reps = int(np.ceil(n_assets / len(base.asset_ids)))
        vecs = np.concatenate([base.vectors + (rng.normal(0, 0.02, base.vectors.shape) if r else 0)
                               for r in range(reps)]).astype(np.float32)
        vecs /= np.linalg.norm(vecs, axis=1, keepdims=True)
        rows = np.concatenate([base.row_asset + r * len(base.asset_ids) for r in range(reps)])
        keep = rows < n_assets
        ids = [f"a{i}" for i in range(n_assets)]
        cats = [base.categories[i % len(base.categories)] for i in range(n_assets)]
        queries = vecs[rng.choice(int(keep.sum()), 200)] + rng.normal(0, 0.05, (200, vecs.shape[1])).astype(np.float32)
        queries /= np.linalg.norm(queries, axis=1, keepdims=True)
        for kind in ("flat", "hnsw"):
            idx = AssetIndex(vecs[keep], rows[keep], ids, cats, {}, IndexConfig(kind=kind))
            idx.search(queries[0], 5)
            idx.search(queries[0], 5, category="chair")  # search structures are built on first use
            t = time.perf_counter()
            for q in queries:
                idx.search(q, 5)
            ms = (time.perf_counter() - t) / len(queries) * 1e3
            t = time.perf_counter()
            for q in queries[:50]:
                idx.search(q, 5, category="chair")
            ms_cat = (time.perf_counter() - t) / 50 * 1e3
            timing.append({"assets": n_assets, "rows": int(keep.sum()), "kind": kind,
                           "search_ms": ms, "search_chair_filter_ms": ms_cat})
    result = {"note": "sizes above the library's are its real descriptors replicated with jitter",
              "accuracy": acc, "timing": timing}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "retrieval.json").write_text(json.dumps(result, indent=1))
    md = ["# Retrieval benchmark", "", f"Library: {n} procedural assets, 8 low-vantage views each, "
          f"index built in {build_s:.1f} s.", "",
          f"New robot-like viewpoint per asset: top-1 {acc['top1']:.2f}, top-5 {acc['top5']:.2f}, "
          f"category top-1 {acc['category_top1']:.2f}; query incl. embedding "
          f"{acc['query_incl_embedding_ms_median']:.1f} ms (median).", "",
          "Search time (descriptors replicated with jitter above the library size):", "",
          "| assets | rows | index | search ms | chair-filtered ms |", "|---|---|---|---|---|"]
    md += [f"| {t['assets']} | {t['rows']} | {t['kind']} | {t['search_ms']:.3f} | {t['search_chair_filter_ms']:.3f} |"
           for t in timing]
    (OUT / "retrieval.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))


if __name__ == "__main__":
    main()
