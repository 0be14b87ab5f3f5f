"""Long run: a synthetic trajectory looped to many frames (default 10,000) through the
whole pipeline, as ``assetmap run`` does it (checkpoints included); peak memory and the
per-frame time along the run, which must stay flat: the world volume, the keyframes and
the slots are bounded by the space seen, not by the number of frames.

    .venv/bin/python benchmarks/long_run.py [--frames 10000] [--scene small_office] [--seed 0]

Writes benchmarks/results/long_run.json and long_run.md.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from assetmap.assets.library import AssetLibrary, build_library
from assetmap.config import MapperConfig
from assetmap.io.atomic import atomic_write_text, write_json
from assetmap.io.folder import FolderSource
from assetmap.pipeline import run_sequence

HERE = Path(__file__).parent
OUT = HERE / "results"
CACHE = HERE / ".cache"


class Looped:
    """A sequence played forward and back again and again (no jump at the turns), with
    increasing frame indices and stamps, up to ``n`` frames."""

    def __init__(self, source: FolderSource, n: int):
        self.source, self.n = source, n
        self.path = source.path
        self.intrinsics = source.intrinsics

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        frames = list(self.source)
        cycle = frames + frames[-2:0:-1]
        dt = float(np.median(np.diff([f.stamp for f in frames]))) if len(frames) > 1 else 0.1
        for i in range(self.n):
            f = cycle[i % len(cycle)]
            yield replace(f, index=i, stamp=i * dt)


def _rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--scene", default="small_office")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--window", type=int, default=500, help="frames per reported window")
    args = ap.parse_args()
    from assetmap.synth.sequence import SynthConfig, synthesize

    seq = CACHE / "sequences" / f"{args.scene}_{args.seed}"
    if not (seq / "sequence.json").exists():
        synthesize(SynthConfig(scene=args.scene, seed=args.seed, previews=False, scene_files=False), seq)
    lib_dir = CACHE / "library"
    library = AssetLibrary.load(lib_dir) if (lib_dir / "catalog.json").exists() else build_library(lib_dir, 0)
    source = Looped(FolderSource(seq, poses="ground_truth"), args.frames)
    windows: list[dict] = []
    t_window, rss_peak = time.perf_counter(), _rss_mb()
    count = 0

    def on_frame(report) -> None:
        nonlocal t_window, rss_peak, count
        count += 1
        rss_peak = max(rss_peak, _rss_mb())
        if count % args.window == 0:
            now = time.perf_counter()
            windows.append({"frames": count, "per_frame_s": (now - t_window) / args.window, "rss_mb": _rss_mb(),
                            "slots": report.slots, "objects": report.objects, "load": os.getloadavg()[0]})
            print(f"{count} frames: {windows[-1]['per_frame_s'] * 1000:.0f} ms/frame, rss {windows[-1]['rss_mb']:.0f} MB, "
                  f"{report.slots} slots, {report.objects} objects", flush=True)
            t_window = now

    t = time.perf_counter()
    result = run_sequence(source, library, MapperConfig(), CACHE / "long_run", on_frame=on_frame)
    wall = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    per = np.array([w["per_frame_s"] for w in windows])
    first, last = (per[:2].mean(), per[-2:].mean()) if len(per) >= 4 else (per[0], per[-1])
    summary = {"schema": "assetmap.bench.long_run/1", "frames": args.frames, "scene": f"{args.scene} seed {args.seed}",
               "wall_s": wall, "peak_rss_mb": peak, "objects": len(result.scene.objects), "windows": windows,
               "per_frame_first_s": float(first), "per_frame_last_s": float(last),
               "machine": platform.platform(), "note": "trajectory played forward and back, ground-truth poses"}
    OUT.mkdir(exist_ok=True)
    write_json(OUT / "long_run.json", summary)
    lines = [f"# Long run: {args.frames} frames ({args.scene}, looped)", "",
             f"Peak memory **{peak:.0f} MB** (target < 1,500 MB); per frame {first * 1000:.0f} ms in the first "
             f"windows, {last * 1000:.0f} ms in the last ({(last / first - 1) * 100:+.0f} %); {wall / 60:.0f} min "
             f"in all; {len(result.scene.objects)} objects.", "",
             "| frames | ms per frame | RSS (MB) | slots | objects | load |", "|---|---|---|---|---|---|"]
    lines += [f"| {w['frames']} | {w['per_frame_s'] * 1000:.0f} | {w['rss_mb']:.0f} | {w['slots']} | {w['objects']} | "
              f"{w['load']:.1f} |" for w in windows]
    atomic_write_text(OUT / "long_run.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
