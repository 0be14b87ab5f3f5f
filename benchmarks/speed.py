"""Speed benchmark: per-stage timing like the paper's table, and scaling with map size.

1. A hallway run (synthetic, embedded default): end-to-end time per frame and per
   object, segmentation, tracking, retrieval, registration, reconciliation and settling
   per frame (mean +- std), against the floor under any mapper: reading the frames
   and unprojecting their depth, measured in the same process.
2. Scaling: the per-frame cost of ``Mapper.add`` when the map already holds 50, 500
   and 2,000 objects (slots with fitted assets spread over a large floor, out of the
   camera's view, so only the map's size changes), and one reconciliation call at
   those sizes.
3. Peak resident memory of the process.

    .venv/bin/python benchmarks/speed.py [--scene hallway] [--seed 0] [--frames N] [--stride 1]

Writes benchmarks/results/speed.json and speed.md. Retrieval query time at 100, 1,000
and 10,000 assets is measured by benchmarks/retrieval.py (results/retrieval.md).
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time
from pathlib import Path

import numpy as np

from assetmap.assets.library import AssetLibrary, build_library
from assetmap.config import MapperConfig
from assetmap.geometry.camera import unproject_depth
from assetmap.geometry.se3 import yaw_transform
from assetmap.io.atomic import atomic_write_text, write_json
from assetmap.io.folder import FolderSource
from assetmap.mapper import Mapper
from assetmap.pipeline import run_sequence
from assetmap.reconcile.clusters import reconcile
from assetmap.reconcile.scores import ExplanationScores
from assetmap.stages.fitting import SlotFit
from assetmap.types import Registration

HERE = Path(__file__).parent
OUT = HERE / "results"
CACHE = HERE / ".cache"


def ms(values) -> str:
    v = np.asarray(values, float) * 1000
    return f"{v.mean():.1f} ± {v.std():.1f}"


def floor_cost(seq: Path, stride: int) -> dict:
    """Read every frame and unproject its depth: the cost under any mapper."""
    times = []
    src = FolderSource(seq, stride=stride)
    it = iter(src)
    while True:
        t = time.perf_counter()
        try:
            frame = next(it)
        except StopIteration:
            break
        unproject_depth(frame.depth_m, frame.intrinsics, T_world_cam=frame.T_world_cam)
        times.append(time.perf_counter() - t)
    return {"mean_s": float(np.mean(times)), "std_s": float(np.std(times)), "frames": len(times)}


def populate(mapper: Mapper, library: AssetLibrary, n: int, rng: np.random.Generator) -> None:
    """Add ``n`` fitted slots on a grid 50+ m away from the trajectory."""
    assets = [a for a in library if a.category in ("chair", "table", "storage")]
    side = int(np.ceil(np.sqrt(n)))
    for k in range(n):
        x, y = 60.0 + 2.0 * (k % side), 60.0 + 2.0 * (k // side)
        asset = assets[k % len(assets)]
        T = yaw_transform(float(rng.uniform(-np.pi, np.pi)), [x, y, 0.0])
        sid = mapper.tracker._new_slot()
        s = mapper.tracker.slots[sid]
        pts = (rng.uniform(-0.3, 0.3, (400, 3)) + [x, y, 0.4]).astype(np.float32)
        from assetmap.types import Detection, Frame

        fake = Frame(10**6 + k, 0.0, np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2), np.float32),
                     _TINY_K, np.eye(4))
        mapper.tracker._add(s, fake, Detection(np.ones((2, 2), bool)), pts, np.zeros((400, 3), np.uint8))
        reg = Registration(asset.asset_id, T, 1.0, 0.8, 0.01, 0.5)
        cand = mapper.fitting._candidate(sid, 0, reg, 0.9)
        cand.scores = ExplanationScores(400, 0.5, 0.5, 400 * 0.5)
        mapper.fitting.fits[sid] = SlotFit(s.version, s.n_points, [cand])


def _tiny_intrinsics():
    from assetmap.geometry.camera import CameraIntrinsics

    return CameraIntrinsics(2, 2, 1.0, 1.0, 0.5, 0.5)


_TINY_K = _tiny_intrinsics()


def scaling(library: AssetLibrary, seq: Path, sizes: list[int], n_frames: int) -> list[dict]:
    rows = []
    frames = list(FolderSource(seq, max_frames=n_frames))
    for n in sizes:
        cfg = MapperConfig(settle=None)
        cfg.fit_every_n_frames = 10**9  # time association and bookkeeping, not fitting
        cfg.reconcile.every_n_frames = 10**9
        mapper = Mapper(cfg, library)
        populate(mapper, library, n, np.random.default_rng(0))
        times = []
        for f in frames:
            t = time.perf_counter()
            mapper.add(f)
            times.append(time.perf_counter() - t)
        cands = mapper.fitting.candidates()
        t = time.perf_counter()
        reps = 5
        for _ in range(reps):
            reconcile(cands, cfg.reconcile)
        rec = (time.perf_counter() - t) / reps
        rows.append({"objects": n, "per_frame_mean_s": float(np.mean(times[1:])),
                     "per_frame_std_s": float(np.std(times[1:])), "reconcile_call_s": rec})
        print(f"  {n} objects: {np.mean(times[1:]) * 1000:.1f} ms per frame, reconcile {rec * 1000:.2f} ms",
              flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scene", default="hallway")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=None, help="frames to synthesise (default: the scene's)")
    ap.add_argument("--stride", type=int, default=1)
    ap.add_argument("--sizes", nargs="+", type=int, default=[50, 500, 2000])
    ap.add_argument("--scaling-frames", type=int, default=12)
    args = ap.parse_args()

    from assetmap.synth.sequence import SynthConfig, synthesize
    from assetmap.synth.trajectory import TrajectoryConfig

    lib_dir = CACHE / "library"
    library = AssetLibrary.load(lib_dir) if (lib_dir / "catalog.json").exists() else build_library(lib_dir, 0)
    seq = CACHE / "sequences" / (f"{args.scene}_{args.seed}" + ("" if args.frames is None else f"_{args.frames}f"))
    if not (seq / "sequence.json").exists():
        synthesize(SynthConfig(scene=args.scene, seed=args.seed, trajectory=TrajectoryConfig(frames=args.frames),
                               previews=False, scene_files=False), seq)

    print("floor: reading + unprojecting frames", flush=True)
    floor = floor_cost(seq, args.stride)
    print(f"mapping {seq.name}", flush=True)
    cfg = MapperConfig()
    t = time.perf_counter()
    result = run_sequence(FolderSource(seq, stride=args.stride), library, cfg, CACHE / "runs" / "speed" / seq.name)
    wall = time.perf_counter() - t
    tm = result.timings
    per_frame = [r for r in tm["per_frame"] if r["skipped"] is None]
    stage = {k: [r["timings"].get(k, 0.0) for r in per_frame]
             for k in ("segmentation", "tracking", "retrieval", "registration", "reconciliation")}
    n_obj = max(1, len(result.scene.objects))
    fin = tm["finish"]
    print("scaling with map size", flush=True)
    scale_rows = scaling(library, seq, args.sizes, args.scaling_frames)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    e2e = wall / max(1, len(per_frame))
    data = {
        "schema": "assetmap.bench.speed/1",
        "machine": platform.platform(), "python": platform.python_version(), "cpus": _cpus(),
        "sequence": seq.name, "frames": len(per_frame), "objects": len(result.scene.objects),
        "end_to_end_per_frame_s": e2e, "end_to_end_per_object_s": wall / n_obj,
        "stages_per_frame": {k: {"mean_s": float(np.mean(v)), "std_s": float(np.std(v))} for k, v in stage.items()},
        "finish_s": fin, "floor_per_frame": floor, "ratio_to_floor": e2e / floor["mean_s"],
        "scaling": scale_rows, "peak_rss_mb": peak_mb,
        "load_average_1_5_15": list(os.getloadavg()),
    }
    OUT.mkdir(exist_ok=True)
    write_json(OUT / "speed.json", data)
    lines = [
        f"# Speed ({seq.name}, {len(per_frame)} frames, {len(result.scene.objects)} objects)",
        "",
        f"Machine: {data['machine']}, {data['cpus']} CPUs, Python {data['python']}, load average at the end "
        f"{data['load_average_1_5_15'][1]:.1f} (5 min; other jobs shared the cores). Per-frame stage times",
        "include the slot fits that fall on that frame; `finish` is the final fit, reconciliation and settling.",
        "",
        "| stage | time |",
        "|---|---|",
        f"| end to end, per frame (wall / frames) | {e2e * 1000:.0f} ms |",
        f"| end to end, per object | {wall / n_obj:.2f} s |",
        *(f"| {k}, per frame | {ms(v)} ms |" for k, v in stage.items()),
        f"| finish: fit | {fin.get('fit', 0):.2f} s |",
        f"| finish: reconciliation | {fin.get('reconciliation', 0) * 1000:.1f} ms |",
        f"| finish: settling | {fin.get('settling', 0):.2f} s |",
        f"| floor: read + unproject a frame | {ms([floor['mean_s']])} ms |",
        f"| ratio end to end / floor | {data['ratio_to_floor']:.1f} |",
        f"| peak resident memory | {peak_mb:.0f} MB |",
        "",
        "## Scaling with map size",
        "",
        "| objects in the map | `Mapper.add` per frame | reconciliation call |",
        "|---|---|---|",
        *(f"| {r['objects']} | {r['per_frame_mean_s'] * 1000:.1f} ± {r['per_frame_std_s'] * 1000:.1f} ms "
          f"| {r['reconcile_call_s'] * 1000:.2f} ms |" for r in scale_rows),
        "",
        "Retrieval query time against library size: see retrieval.md.",
    ]
    atomic_write_text(OUT / "speed.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


def _cpus() -> int:
    return len(os.sched_getaffinity(0))


if __name__ == "__main__":
    main()
