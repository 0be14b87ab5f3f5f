"""Depth-unit check: false refusals at the right scale, and detection of wrong scales.

The sequence-level check (``assetmap.io.units.DepthUnitCheck``) is fed the frames of
real and synthetic sequences, starting at 5 points spread over each, with the depth
multiplied by 1 (the right scale: it must not refuse) and by 0.2, 0.5, 2 and 5 (it must
refuse and name the likely scale), with the floor cue on (the world's floor height
known) and off (motion only). The TUM fr3 cabinet is read from ../shared/data when
present; the synthetic sequences are generated once into benchmarks/.cache.

    .venv/bin/python benchmarks/depth_units.py [--windows 5]

Writes benchmarks/results/depth_units.md and depth_units.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import time
from pathlib import Path

import numpy as np

from assetmap.io.atomic import atomic_write_text, write_json
from assetmap.io.folder import FolderSource
from assetmap.io.tum import TumSource
from assetmap.io.units import DepthUnitCheck

HERE = Path(__file__).resolve().parent
CACHE = HERE / ".cache"
OUT = HERE / "results"
TUM = HERE.parent.parent / "shared" / "data" / "tum_fr3_cabinet"
SYNTH = (("small_office", 0, None), ("small_office", 1, None), ("hallway", 2, None), ("lounge", 3, None))
FACTORS = (1.0, 0.2, 0.5, 2.0, 5.0)


def synthetic(scene: str, seed: int, frames: int | None) -> Path:
    from assetmap.synth.sequence import SynthConfig, synthesize
    from assetmap.synth.trajectory import TrajectoryConfig

    out = CACHE / "sequences" / (f"{scene}_{seed}" + ("" if frames is None else f"_{frames}f"))
    if not (out / "sequence.json").exists():
        synthesize(SynthConfig(scene=scene, seed=seed, trajectory=TrajectoryConfig(frames=frames),
                               previews=False, scene_files=False), out)
    return out


def run_window(frames: list, factor: float, floor_z: float | None, scale: float) -> dict:
    """Feed ``frames`` (depth times ``factor``) to a check; its verdict and cost."""
    chk = DepthUnitCheck("sequence", scale, "per_metre", "depth_scale", floor_z=floor_z)
    t = time.perf_counter()
    likely = None
    try:
        for f in frames:
            chk.observe(dataclasses.replace(f, depth_m=f.depth_m * np.float32(factor)) if factor != 1.0 else f)
            if chk.verdict != "pending":
                break
        verdict = chk.verdict
    except ValueError as e:
        verdict = "refused"
        likely = float(re.search(r"likely depth scale is ([\d.e+-]+)", str(e)).group(1))
    return {"verdict": verdict, "frames": chk.n_seen, "seconds": time.perf_counter() - t, "likely": likely}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--windows", type=int, default=5, help="start points per sequence")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    sequences: list[tuple[str, list, float | None, float]] = []
    if TUM.is_dir():
        src = TumSource(TUM, check_units=False)
        sequences.append(("TUM fr3 cabinet", list(src), src.floor_z, src.depth_scale))
    for scene, seed, frames in SYNTH:
        src = FolderSource(synthetic(scene, seed, frames), check_units=False)
        sequences.append((f"{scene} seed {seed}", list(src), src.floor_z, src.depth_scale))
    rows = []
    for name, frames, floor_z, scale in sequences:
        n = len(frames)
        starts = sorted({int(round(s)) for s in np.linspace(0, max(0, n - 20), args.windows)})
        for floor in (floor_z, None):
            for factor in FACTORS:
                for s in starts:
                    r = run_window(frames[s:], factor, floor, scale)
                    want = scale * factor  # the scale that makes this depth right
                    rows.append({"sequence": name, "start": s, "floor_cue": floor is not None, "factor": factor,
                                 "expected_scale": want, **r})
                    print(name, s, floor, factor, r, flush=True)
    right = [r for r in rows if r["factor"] == 1.0]
    wrong = [r for r in rows if r["factor"] != 1.0]
    refused = [r for r in wrong if r["verdict"] == "refused"]
    errs = [abs(np.log(r["likely"] / r["expected_scale"])) for r in refused]
    summary = {
        "false_refusals": sum(r["verdict"] == "refused" for r in right), "right_scale_runs": len(right),
        "right_scale_verified": sum(r["verdict"] == "ok" for r in right),
        "wrong_scale_refused": len(refused), "wrong_scale_runs": len(wrong),
        "likely_scale_within_10pct": int(sum(e < np.log(1.1) for e in errs)),
        "frames_to_refuse": [int(min(r["frames"] for r in refused)), int(max(r["frames"] for r in refused))] if refused else None,
        "seconds_to_decide_max": round(max(r["seconds"] for r in rows), 3),
        "loadavg": [round(x, 2) for x in os.getloadavg()],
    }
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "depth_units.json", {"summary": summary, "runs": rows})
    atomic_write_text(args.out / "depth_units.md", _markdown(rows, summary, [s[0] for s in sequences], args.windows))
    print(summary)
    return 0


def _markdown(rows: list[dict], summary: dict, names: list[str], windows: int) -> str:
    lines = [
        "# Depth-unit check",
        "",
        f"`benchmarks/depth_units.py --windows {windows}`: `DepthUnitCheck` fed each sequence from {windows} start "
        "points, the depth multiplied by a factor (1 = the right scale), with the floor cue on (floor height known) "
        f"and off. Load average {summary['loadavg'][0]:.1f} (timings are pessimistic).",
        "",
        f"- right scale: refused **{summary['false_refusals']} of {summary['right_scale_runs']}** runs "
        f"(verified `ok` in {summary['right_scale_verified']})",
        f"- wrong scale (x0.2, x0.5, x2, x5): refused **{summary['wrong_scale_refused']} of {summary['wrong_scale_runs']}**, "
        f"the likely scale within 10 % of the true one in {summary['likely_scale_within_10pct']}, after "
        f"{summary['frames_to_refuse']} frames; at most {summary['seconds_to_decide_max']:.2f} s of checking per run",
        "",
        "| sequence | floor cue | " + " | ".join(f"x{f:g}" for f in FACTORS) + " |",
        "|---|---|" + "---|" * len(FACTORS),
    ]
    for name in names:
        for floor in (True, False):
            cells = []
            for f in FACTORS:
                rs = [r for r in rows if r["sequence"] == name and r["floor_cue"] == floor and r["factor"] == f]
                if not rs:
                    continue
                if f == 1.0:
                    cells.append(f"{sum(r['verdict'] == 'ok' for r in rs)}/{len(rs)} ok, {sum(r['verdict'] == 'refused' for r in rs)} refused")
                else:
                    cells.append(f"{sum(r['verdict'] == 'refused' for r in rs)}/{len(rs)} refused")
            if len(cells) == len(FACTORS):
                lines.append(f"| {name} | {'on' if floor else 'off'} | " + " | ".join(cells) + " |")
    lines += ["", "The TUM cabinet's floor cue uses its motion-capture floor (z = 0); synthetic sequences have "
              "their floor at z = 0. Without the cue only the camera motion is used."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
