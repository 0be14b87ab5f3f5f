"""Kill campaign: a run killed (SIGKILL) at random moments and resumed each time ends
with the same map as an uninterrupted run.

One synthetic sequence is mapped once without interruption (the reference), then again
as a chain of ``assetmap run --resume`` processes, each killed after a random delay,
until the chain has been killed ``--kills`` times; a last resume runs to the end. The
final ``map.json`` must be byte-identical to the reference. Kills land anywhere: in the
first seconds (before any checkpoint), mid-frame, while a checkpoint is written.

    .venv/bin/python benchmarks/resume.py [--kills 20] [--frames 40] [--seed 1]

Writes benchmarks/results/resume.json and resume.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from assetmap.io.atomic import atomic_write_text, write_json

HERE = Path(__file__).parent
OUT = HERE / "results"
CACHE = HERE / ".cache" / "resume"
CLI = [sys.executable, "-m", "assetmap.cli"]


def _run(args: list[str], timeout: float | None = None) -> subprocess.Popen:
    return subprocess.Popen(CLI + args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env=os.environ | {"PYTHONUNBUFFERED": "1"})


def _checkpoint_frame(run: Path) -> int | None:
    path = run / "checkpoint.npz"
    if not path.exists():
        return None
    try:
        with np.load(path) as z:
            return int(json.loads(z["__state__"].tobytes())["next_frame"])
    except Exception:  # a half-visible file cannot exist (atomic rename); be safe anyway
        return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kills", type=int, default=20)
    ap.add_argument("--frames", type=int, default=40, help="frames of the synthetic sequence")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--checkpoint-every", type=int, default=5, help="frames between checkpoints")
    ap.add_argument("--checkpoint-every-s", type=float, default=4.0, help="seconds between checkpoints")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    CACHE.mkdir(parents=True, exist_ok=True)
    lib, seq = CACHE / "library", CACHE / f"small_office_{args.seed}_{args.frames}f"
    if not (lib / "catalog.json").exists():
        subprocess.run(CLI + ["assets", "build", "--out", str(lib)], check=True, stdout=subprocess.DEVNULL)
    if not (seq / "sequence.json").exists():
        subprocess.run(CLI + ["synth", "--scene", "small_office", "--seed", str(args.seed), "--frames",
                              str(args.frames), "--out", str(seq)], check=True, stdout=subprocess.DEVNULL)
    from assetmap.config import MapperConfig

    cfg = MapperConfig()
    cfg.checkpoint_every, cfg.checkpoint_every_s = args.checkpoint_every, args.checkpoint_every_s
    config_file = CACHE / "config.json"
    config_file.write_text(json.dumps(cfg.to_dict()))
    base = [str(seq), "--assets", str(lib), "--config", str(config_file), "--poses", "ground_truth"]

    ref = CACHE / "reference"
    t = time.perf_counter()
    if _run(["run", *base, "--out", str(ref)]).wait() != 0:
        raise SystemExit("the reference run failed")
    duration = time.perf_counter() - t

    run = CACHE / "killed"
    if run.exists():
        import shutil

        shutil.rmtree(run)
    kills = []
    while len(kills) < args.kills:
        before = _checkpoint_frame(run)
        proc = _run(["run", *base, "--out", str(run), "--resume"])
        delay = float(rng.uniform(0.5, duration))
        try:
            rc = proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            kills.append({"after_s": round(delay, 2), "resumed_at_frame": before,
                          "checkpoint_frame": _checkpoint_frame(run)})
            print(f"kill {len(kills)} after {delay:.1f} s (resumed at {before}, checkpoint now at "
                  f"{kills[-1]['checkpoint_frame']})", flush=True)
            continue
        if rc != 0:
            raise SystemExit(f"a resumed run exited with {rc}")
        # It finished before the kill: start over, so every kill interrupts real work.
        import shutil

        shutil.rmtree(run)
    rc = _run(["run", *base, "--out", str(run), "--resume"]).wait()
    identical = rc == 0 and (run / "map.json").read_bytes() == (ref / "map.json").read_bytes()
    report = {"schema": "assetmap.bench.resume/1", "kills": kills, "identical_map": identical,
              "reference_s": duration, "frames": args.frames, "machine": platform.platform(),
              "load_average": os.getloadavg()}
    OUT.mkdir(exist_ok=True)
    write_json(OUT / "resume.json", report)
    lines = ["# Kill campaign: SIGKILL at random moments, resume, compare", "",
             f"{len(kills)} kills of `assetmap run --resume` on a {args.frames}-frame synthetic small office "
             f"(reference run {duration:.0f} s; checkpoints every {args.checkpoint_every} frames and "
             f"{args.checkpoint_every_s:g} s); load average {os.getloadavg()[0]:.1f}.", "",
             "| kill | after (s) | resumed at frame | checkpoint at kill |", "|---|---|---|---|"]
    lines += [f"| {i + 1} | {k['after_s']} | {k['resumed_at_frame']} | {k['checkpoint_frame']} |"
              for i, k in enumerate(kills)]
    lines += ["", f"Final map.json byte-identical to the uninterrupted run: **{identical}**", ""]
    atomic_write_text(OUT / "resume.md", "\n".join(lines))
    print("\n".join(lines))
    if not identical:
        raise SystemExit(1)


if __name__ == "__main__":
    main()
