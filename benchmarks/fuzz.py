"""Fuzz campaign: N mutation variants per reader, outcomes counted (``tests/fuzz``).

Every variant damages one file of a small valid fixture (bit flips, truncation, random
headers, token and line edits) and reads it back through the reader's public entry
point; ``tests/fuzz/harness.py`` says how each outcome is classified. The variants of a
reader are run in chunks of ``--chunk`` (chunk ``c`` draws from seed ``1000 * seed + c``),
spread over ``--workers`` processes, so a campaign is reproducible from its arguments.

    .venv/bin/python benchmarks/fuzz.py [--n 10000] [--seed 0] [--workers 2] [--targets tum bags ...]

Writes benchmarks/results/fuzz.md and fuzz.json.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import sys
import time
from collections import Counter
from pathlib import Path

HERE = Path(__file__).resolve().parent
# The harness lives with the tests (tests/fuzz), which import each other from tests/.
sys.path.insert(0, str(HERE.parent / "tests"))

from assetmap.io.atomic import atomic_write_text, write_json  # noqa: E402
from fuzz.harness import FAILURES, OUTCOMES, run_campaign  # noqa: E402
from fuzz.targets import TARGETS  # noqa: E402

OUT = HERE / "results"
LABELS = {"clean_error": "clean error", "skip": "counted skip", "identical": "identical", "altered": "altered, valid",
          "undetectable": "altered, no checksum", "unnamed_error": "error not naming the file",
          "unexpected": "unexpected exception", "garbage": "garbage accepted", "hang": "hang"}


def _chunk(job: tuple[str, int, int, float]) -> dict:
    name, n, seed, limit = job
    camp = run_campaign(TARGETS[name], n, seed=seed, time_limit_s=limit, examples_per_outcome=2)
    return camp.to_dict()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=10000, help="variants per reader")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=500, help="variants per job")
    ap.add_argument("--time-limit", type=float, default=10.0, help="seconds one variant may take before it counts as a hang")
    ap.add_argument("--targets", nargs="*", default=sorted(TARGETS), choices=sorted(TARGETS))
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()

    jobs = []
    for name in args.targets:
        for c, start in enumerate(range(0, args.n, args.chunk)):
            jobs.append((name, min(args.chunk, args.n - start), 1000 * args.seed + c, args.time_limit))
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    results: dict[str, dict] = {}
    with mp.get_context("fork").Pool(args.workers) as pool:
        for done, part in enumerate(pool.imap_unordered(_chunk, jobs), 1):
            r = results.setdefault(part["target"], {"counts": Counter(), "seconds": 0.0, "slowest_variant_s": 0.0,
                                                    "examples": {}, "n": 0})
            r["counts"].update(part["counts"])
            r["n"] += part["n"]
            r["seconds"] += part["seconds"]
            r["slowest_variant_s"] = max(r["slowest_variant_s"], part["slowest_variant_s"])
            for k, ex in part["examples"].items():
                keep = 20 if k in FAILURES else 3
                r["examples"].setdefault(k, []).extend(ex[: max(0, keep - len(r["examples"].get(k, [])))])
            print(f"[{done}/{len(jobs)}] {part['target']}: {dict(part['counts'])}", flush=True)
    wall = time.perf_counter() - t0
    load_after = os.getloadavg()

    rows = []
    for name in args.targets:
        r = results[name]
        counts = {k: int(r["counts"][k]) for k in OUTCOMES}
        rows.append({"target": name, "description": TARGETS[name].description, "variants": r["n"], "counts": counts,
                     "failures": sum(counts[k] for k in FAILURES), "cpu_seconds": round(r["seconds"], 1),
                     "ms_per_variant": round(1000 * r["seconds"] / max(r["n"], 1), 1),
                     "slowest_variant_s": round(r["slowest_variant_s"], 3), "examples": r["examples"]})
    meta = {"n_per_reader": args.n, "seed": args.seed, "chunk": args.chunk, "workers": args.workers,
            "time_limit_s": args.time_limit, "wall_s": round(wall, 1), "python": platform.python_version(),
            "machine": platform.machine(), "cpus": os.cpu_count(),
            "loadavg_before": [round(x, 2) for x in load_before], "loadavg_after": [round(x, 2) for x in load_after]}
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "fuzz.json", {"meta": meta, "readers": rows})
    atomic_write_text(args.out / "fuzz.md", _markdown(rows, meta))
    total = sum(r["failures"] for r in rows)
    print(f"{sum(r['variants'] for r in rows)} variants in {wall:.0f} s: {total} failures; wrote {args.out}/fuzz.md")
    return 1 if total else 0


def _markdown(rows: list[dict], meta: dict) -> str:
    cols = list(OUTCOMES)
    lines = [
        "# Fuzz campaign",
        "",
        f"`benchmarks/fuzz.py --n {meta['n_per_reader']} --seed {meta['seed']} --workers {meta['workers']}`: "
        f"{meta['n_per_reader']} mutation variants per reader (chunks of {meta['chunk']}, chunk c from seed "
        f"1000 x seed + c), each read under a {meta['time_limit_s']:g} s limit. Wall time {meta['wall_s']:.0f} s on "
        f"{meta['cpus']} CPUs (load average {meta['loadavg_before'][0]:.1f} before, {meta['loadavg_after'][0]:.1f} after).",
        "",
        "Outcomes (`tests/fuzz/harness.py`): *clean error* = a ValueError naming the damaged file; *counted skip* = "
        "the undamaged data or part of it, with the reader's counters saying what it skipped or repaired; "
        "*identical* = the damage changed nothing read; *altered, valid* = a value in a text file changed "
        "(a pose digit, a depth scale) and every invariant holds; *altered, no checksum* = pixels or geometry "
        "changed inside a format that has no checksum (JPEG colour, raw images inside a bag, glTF buffers), "
        "every other invariant holding. The last four columns are failures: an error that does not name the "
        "file, any other exception, garbage accepted (non-finite values, frames out of order or duplicated, "
        "PNG pixels that differ without an error), a hang.",
        "",
        "| reader | variants | " + " | ".join(LABELS[c] for c in cols) + " | ms / variant | slowest (s) |",
        "|---|" + "---:|" * (len(cols) + 3),
    ]
    for r in rows:
        lines.append(f"| {r['target']} | {r['variants']} | " + " | ".join(str(r["counts"][c]) for c in cols)
                     + f" | {r['ms_per_variant']:.0f} | {r['slowest_variant_s']:.2f} |")
    tot = {c: sum(r["counts"][c] for r in rows) for c in cols}
    lines.append(f"| **all** | {sum(r['variants'] for r in rows)} | " + " | ".join(str(tot[c]) for c in cols) + " | | |")
    lines += ["", "## Readers", ""]
    lines += [f"- **{r['target']}**: {r['description']}" for r in rows]
    failing = [r for r in rows if r["failures"]]
    lines += ["", "## Failures", ""]
    if not failing:
        lines.append("None.")
    for r in failing:
        for k in FAILURES:
            for ex in r["examples"].get(k, []):
                lines.append(f"- {r['target']}, {LABELS[k]}: `{ex[:300]}`")
    lines += ["", "## Examples of the other outcomes", ""]
    for r in rows:
        for k in ("clean_error", "skip", "altered", "undetectable"):
            for ex in r["examples"].get(k, [])[:1]:
                lines.append(f"- {r['target']}, {LABELS[k]}: `{ex[:240]}`")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
