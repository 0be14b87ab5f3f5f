"""Speed benchmark: end to end against the floor and the TSDF peer, in one run on the
same frames; per-stage timing like the paper's table; scaling with map size; memory.

1. The frames of one synthetic sequence are read once (warming the disk cache), then,
   in this process and on the same frames:
   - **floor**: reading a frame from disk and unprojecting its depth (the cost under any
     mapper);
   - **TSDF peer**: Open3D's voxel-block TSDF integration of the full 640 x 480 frame
     (3 cm voxels, 4 m): the dense step of Kimera, Hydra and Clio;
   - **assetmap**: ``run_sequence`` end to end (every stage, checkpoints, the final fit,
     settling, the output files): wall time / frames.
2. Per-stage times per frame (mean +- std) and the final fit at ``finish``; the same run
   again with every slot fit in the mapper's own process (``fit_workers=1``), which must
   give the same map.
3. Scaling: the per-frame cost of ``Mapper.add`` with 50, 500 and 2,000 fitted objects
   already in the map (slots and candidates far from the trajectory, out of view), and
   one reconciliation call at those sizes (incremental segmentation, see ``scaling``).
4. Peak resident memory.

    .venv/bin/python benchmarks/speed.py [--scene hallway] [--seed 0] [--stride 2] [--name speed]

Writes benchmarks/results/NAME.json and NAME.md (``speed`` by default; the results for
a 150-frame room, the size issue 17 was measured on: ``--scene unseen_office --stride 1
--name speed_room``).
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
from assetmap.parallel import resolve_workers
from assetmap.pipeline import run_sequence
from assetmap.reconcile.clusters import reconcile
from assetmap.reconcile.scores import ExplanationScores
from assetmap.stages.fitting import SlotFit
from assetmap.tracking.slots import SlotState
from assetmap.types import Registration

HERE = Path(__file__).parent
OUT = HERE / "results"
CACHE = HERE / ".cache"


def ms(values) -> str:
    v = np.asarray(values, float) * 1000
    return f"{v.mean():.1f} ± {v.std():.1f}"


def floor_cost(source: FolderSource) -> list[float]:
    """Per frame: read it from disk (decode) and unproject its depth into world points."""
    times = []
    it = iter(source)
    while True:
        t = time.perf_counter()
        try:
            frame = next(it)
        except StopIteration:
            break
        unproject_depth(frame.depth_m, frame.intrinsics, T_world_cam=frame.T_world_cam)
        times.append(time.perf_counter() - t)
    return times


def tsdf_peer(frames) -> list[float]:
    """Per frame: Open3D VoxelBlockGrid TSDF integration of the whole frame (3 cm, 4 m)."""
    import open3d as o3d
    import open3d.core as o3c

    grid = o3d.t.geometry.VoxelBlockGrid(["tsdf", "weight", "color"], [o3c.float32, o3c.uint16, o3c.uint16],
                                         [[1], [1], [3]], voxel_size=0.03, block_resolution=8, block_count=40000)
    times = []
    for f in frames:
        t = time.perf_counter()
        K = f.intrinsics
        intr = o3c.Tensor(np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1]]), o3c.float64)
        extr = o3c.Tensor(np.linalg.inv(f.T_world_cam), o3c.float64)
        depth = o3d.t.geometry.Image(o3c.Tensor(np.round(f.depth_m * 1000).astype(np.uint16)))
        color = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(f.rgb)))
        blocks = grid.compute_unique_block_coordinates(depth, intr, extr, 1000.0, 4.0, 4.0)
        grid.integrate(blocks, depth, color, intr, intr, extr, 1000.0, 4.0, 4.0)
        times.append(time.perf_counter() - t)
    return times


def populate(mapper: Mapper, library: AssetLibrary, n: int, rng: np.random.Generator) -> None:
    """``n`` fitted slots with candidates on a grid 60+ m from the trajectory."""
    from assetmap.geometry.voxels import pack_keys, voxel_keys

    assets = [a for a in library if a.category in ("chair", "table", "storage")]
    side = int(np.ceil(np.sqrt(n)))
    slots = mapper.perception.slots
    for k in range(n):
        x, y = 60.0 + 2.0 * (k % side), 60.0 + 2.0 * (k // side)
        asset = assets[k % len(assets)]
        T = yaw_transform(float(rng.uniform(-np.pi, np.pi)), [x, y, 0.0])
        pts = rng.uniform(-0.3, 0.3, (400, 3)) + [x, y, 0.4]
        sid = 10**6 + k
        keys, first = np.unique(pack_keys(voxel_keys(pts, 0.03)), return_index=True)
        p = pts[first]
        slots[sid] = SlotState(sid, keys, p, np.full((len(p), 3), 128.0), np.ones(len(p), np.int64),
                               np.unique(pack_keys(voxel_keys(p, 0.1))), p.min(0), p.max(0), frames=[0, 1],
                               views=[np.eye(4), np.eye(4)], version=1)
        reg = Registration(asset.asset_id, T, 1.0, 0.8, 0.01, 0.5)
        cand = mapper.fitting._candidate(sid, 0, reg, 0.9)
        cand.scores = ExplanationScores(400, 0.5, 0.5, 400 * 0.5)
        mapper.fitting.fits[sid] = SlotFit(1, len(p), [cand])


def scaling(library: AssetLibrary, frames, sizes: list[int]) -> list[dict]:
    """``Mapper.add`` per frame with ``n`` objects already in the map. The segmentation is
    incremental here (the placed slots lie outside every changed region and stay; a full
    pass would segment them away, as they have no voxels in the fused volume)."""
    rows = []
    for n in sizes:
        cfg = MapperConfig(settle=None)
        cfg.segmenter.geometric.incremental = True
        mapper = Mapper(cfg, library)
        populate(mapper, library, n, np.random.default_rng(0))
        times = []
        for f in frames:
            t = time.perf_counter()
            mapper.add(f)
            times.append(time.perf_counter() - t)
        cands = mapper.fitting.candidates()
        t = time.perf_counter()
        reps = 3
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
    ap.add_argument("--stride", type=int, default=2, help="map every N-th frame (the benchmark's protocol)")
    ap.add_argument("--sizes", nargs="+", type=int, default=[50, 500, 2000])
    ap.add_argument("--scaling-frames", type=int, default=40)
    ap.add_argument("--name", default="speed", help="stem of the result files in benchmarks/results/")
    args = ap.parse_args()

    from assetmap.synth.sequence import SynthConfig, synthesize
    from assetmap.synth.trajectory import TrajectoryConfig

    lib_dir = CACHE / "library"
    library = AssetLibrary.load(lib_dir) if (lib_dir / "catalog.json").exists() else build_library(lib_dir, 0)
    seq = CACHE / "sequences" / (f"{args.scene}_{args.seed}" + ("" if args.frames is None else f"_{args.frames}f"))
    if not (seq / "sequence.json").exists():
        synthesize(SynthConfig(scene=args.scene, seed=args.seed, trajectory=TrajectoryConfig(frames=args.frames),
                               previews=False, scene_files=False), seq)
    source = FolderSource(seq, stride=args.stride, poses="ground_truth")
    frames = list(source)  # warms the disk cache: the floor is measured warm
    print(f"{len(frames)} frames; floor", flush=True)
    floor = floor_cost(source)
    print("TSDF peer", flush=True)
    peer = tsdf_peer(frames)
    print(f"assetmap on {seq.name}", flush=True)
    t = time.perf_counter()
    result = run_sequence(source, library, MapperConfig(), CACHE / "runs" / "speed" / seq.name)
    wall = time.perf_counter() - t
    tm = result.timings
    per_frame = [r for r in tm["per_frame"] if r["skipped"] is None]
    stages = ("fusion", "segmentation", "tracking", "retrieval", "registration", "reconciliation")
    stage = {k: [r["timings"].get(k, 0.0) for r in per_frame] for k in stages}
    n_obj = max(1, len(result.scene.objects))
    fin = tm["finish"]
    workers = resolve_workers(MapperConfig().fit_workers)
    print("assetmap again, every fit in this process", flush=True)
    serial_cfg = MapperConfig()
    serial_cfg.fit_workers = 1
    t = time.perf_counter()
    serial = run_sequence(source, library, serial_cfg, CACHE / "runs" / "speed_serial" / seq.name)
    serial_wall = time.perf_counter() - t
    serial_reg = float(np.mean([r["timings"].get("registration", 0.0) for r in serial.timings["per_frame"]
                                if r["skipped"] is None]))
    same = [o.to_dict() for o in serial.scene.objects] == [o.to_dict() for o in result.scene.objects]
    print("scaling with map size", flush=True)
    scale_rows = scaling(library, frames[: args.scaling_frames], args.sizes)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    e2e = wall / max(1, len(per_frame))
    floor_s, peer_s = float(np.mean(floor)), float(np.mean(peer))
    flat = scale_rows[-1]["per_frame_mean_s"] / scale_rows[0]["per_frame_mean_s"] - 1 if scale_rows else None
    data = {
        "schema": "assetmap.bench.speed/2",
        "machine": platform.platform(), "python": platform.python_version(), "cpus": _cpus(),
        "sequence": seq.name, "stride": args.stride, "frames": len(per_frame), "objects": len(result.scene.objects),
        "end_to_end_per_frame_s": e2e, "end_to_end_per_object_s": wall / n_obj,
        "floor_per_frame_s": floor_s, "tsdf_peer_per_frame_s": peer_s,
        "ratio_to_floor": e2e / floor_s, "ratio_to_tsdf_peer": e2e / peer_s,
        "stages_per_frame": {k: {"mean_s": float(np.mean(v)), "std_s": float(np.std(v))} for k, v in stage.items()},
        "fit_workers": workers, "serial_end_to_end_per_frame_s": serial_wall / max(1, len(per_frame)),
        "serial_registration_per_frame_s": serial_reg, "serial_finish_fit_s": serial.timings["finish"].get("fit"),
        "serial_map_is_the_same": same,
        "finish_s": fin, "scaling": scale_rows, "scaling_50_to_2000": flat, "peak_rss_mb": peak_mb,
        "peak_rss_fit_worker_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024,
        "load_average_1_5_15": list(os.getloadavg()),
    }
    OUT.mkdir(exist_ok=True)
    write_json(OUT / f"{args.name}.json", data)
    lines = [
        f"# Speed ({seq.name}, stride {args.stride}: {len(per_frame)} frames, {len(result.scene.objects)} objects)",
        "",
        f"Machine: {data['machine']}, {data['cpus']} CPUs, Python {data['python']}; load average at the end "
        f"{data['load_average_1_5_15'][1]:.1f} (5 min; other jobs may share the cores). The floor, the TSDF peer "
        "and assetmap were measured in this one process on the same frames. Per-frame stage times include the "
        "slot fits that fall on that frame; `finish` is the final fit, reconciliation and settling. "
        f"The slot fits were shared among {workers} processes (`fit_workers`); the serial rows ran every fit "
        f"in the mapper's process ({'the same map' if same else 'a DIFFERENT map'}).",
        "",
        "| measure | time | target (first bar) |",
        "|---|---|---|",
        f"| assetmap end to end, per frame (wall / frames) | {e2e * 1000:.0f} ms | 66 ms (100 ms) |",
        f"| floor: read + unproject a frame, warm | {floor_s * 1000:.1f} ms | |",
        f"| TSDF peer: Open3D voxel-block integration, 640 x 480, 3 cm | {peer_s * 1000:.1f} ms | |",
        f"| end to end / floor | {data['ratio_to_floor']:.1f} | 4.5 (8) |",
        f"| end to end / TSDF peer | {data['ratio_to_tsdf_peer']:.1f} | 4 (8) |",
        f"| end to end, per object | {wall / n_obj:.2f} s | |",
        f"| end to end, per frame, serial fits | {data['serial_end_to_end_per_frame_s'] * 1000:.0f} ms | |",
        f"| registration, per frame, serial fits | {serial_reg * 1000:.1f} ms | |",
        f"| finish: final fit, serial | {data['serial_finish_fit_s']:.2f} s | |",
        *(f"| {k}, per frame | {ms(v)} ms | |" for k, v in stage.items()),
        f"| finish: final fit | {fin.get('fit', 0):.2f} s | 1 s |",
        f"| finish: reconciliation | {fin.get('reconciliation', 0) * 1000:.1f} ms | |",
        f"| finish: settling | {fin.get('settling', 0):.2f} s | |",
        f"| peak resident memory | {peak_mb:.0f} MB (a fit worker: {data['peak_rss_fit_worker_mb']:.0f} MB, "
        "mostly pages shared with the mapper) | |",
        "",
        "## Scaling with map size",
        "",
        "| objects in the map | `Mapper.add` per frame | reconciliation call |",
        "|---|---|---|",
        *(f"| {r['objects']} | {r['per_frame_mean_s'] * 1000:.1f} ± {r['per_frame_std_s'] * 1000:.1f} ms "
          f"| {r['reconcile_call_s'] * 1000:.2f} ms |" for r in scale_rows),
        "",
        (f"Per-frame cost at {args.sizes[-1]} objects vs {args.sizes[0]}: {flat * 100:+.0f} % (target: within 20 %)."
         if flat is not None else ""),
        "",
        "Retrieval query time against library size: see retrieval.md.",
    ]
    atomic_write_text(OUT / f"{args.name}.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


def _cpus() -> int:
    return len(os.sched_getaffinity(0))


if __name__ == "__main__":
    main()
