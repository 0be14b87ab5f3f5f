"""Scale-out benchmark: a batch of sequences on a local Ray vs serial runs, Ray's start-up
overhead, and the projection of a 100,000-asset index build on a cluster.

1. Batch vs serial: ``--sequences`` synthetic small offices (seeds 0..N-1, ``--frames``
   frames) mapped by ``assetmap run`` one after the other, then by one ``assetmap batch``
   (a local Ray with all CPUs, one CPU per task); wall times of the commands, and whether
   the batch's map.json files equal the serial ones byte for byte.
2. Start-up overhead: ``assetmap batch`` of one short sequence minus ``assetmap run`` of
   it (medians over ``--repeats``), ``ray.init`` + ``ray.shutdown`` alone, and the same
   batch joining a Ray already running (``ray start --head``, ``--address auto``).
3. Index build: core-seconds per asset (render 8 views + embed) measured inside 1-CPU Ray
   tasks on the procedural library, on the 92 third-party furniture models of
   ``shared/data/furniture`` and on an 82k-face mesh; the sharded build's wall time and
   identity with the serial one; the time to assemble a large index (HNSW per category
   and over all rows) from synthetic rows; then a projection for 100,000 assets on a
   32-node cluster (assumptions in the output).

    .venv/bin/python benchmarks/batch.py [--sequences 4] [--frames 40] [--repeats 3]

Writes benchmarks/results/batch.json and batch.md; intermediate files in
benchmarks/.cache/batch/. The machine is shared: the load average is recorded beside
every timing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from assetmap.assets.library import AssetLibrary, build_library
from assetmap.io.atomic import atomic_write_text, write_json

HERE = Path(__file__).parent
OUT = HERE / "results"
CACHE = HERE / ".cache" / "batch"
ASSETMAP = str(Path(sys.executable).with_name("assetmap"))
FURNITURE = HERE.parents[1] / "shared" / "data" / "furniture"
FURNITURE_CATEGORY = {"bed": "other", "cabinet": "storage", "chair": "chair", "desk": "table", "door": "door",
                      "monitor": "monitor", "other": "other", "shelf": "storage", "sofa": "chair", "table": "table"}

# Projection assumptions (stated in the report).
N_ASSETS = 100_000
NODES = 32
CORES_PER_NODE = 16
EFFICIENCY = 0.8  # stragglers, scheduling, shared-storage reads
VIEWS_PER_ASSET = 8
PARTS = ("batch_vs_serial", "startup", "index")  # measured parts; batch_vs_serial_runs keeps the history


def loadavg() -> list[float]:
    return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]


def timed(cmd: list[str]) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def sequences(n: int, frames: int) -> list[Path]:
    from assetmap.synth.sequence import SynthConfig, synthesize
    from assetmap.synth.trajectory import TrajectoryConfig

    out = []
    for seed in range(n):
        seq = CACHE / "sequences" / f"small_office_{seed}_{frames}f"
        if not (seq / "sequence.json").exists():
            synthesize(SynthConfig(scene="small_office", seed=seed, trajectory=TrajectoryConfig(frames=frames),
                                   previews=False, scene_files=False), seq)
        out.append(seq)
    return out


def bench_batch_vs_serial(lib: Path, seqs: list[Path]) -> dict:
    serial_dir, batch_dir = CACHE / "serial", CACHE / "batch"
    load_before = loadavg()
    serial = [timed([ASSETMAP, "run", str(s.resolve()), "--assets", str(lib.resolve()),
                     "--out", str((serial_dir / s.name).resolve())]) for s in seqs]
    load_mid = loadavg()
    peak_rss_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    batch = timed([ASSETMAP, "batch", *[str(s) for s in seqs], "--assets", str(lib), "--out", str(batch_dir),
                   "--force"])
    load_after = loadavg()
    identical = all((serial_dir / s.name / "map.json").read_bytes() == (batch_dir / s.name / "map.json").read_bytes()
                    for s in seqs)
    summary = json.loads((batch_dir / "summary.json").read_text())
    return {"sequences": len(seqs), "serial_s": sum(serial), "serial_per_sequence_s": serial, "batch_s": batch,
            "speedup": sum(serial) / batch, "maps_identical": identical,
            "batch_tasks_s": [s["wall_s"] for s in summary["sequences"]],
            "objects": [s["objects"] for s in summary["sequences"]], "peak_rss_mb_of_a_run": peak_rss_mb,
            "loadavg": {"before": load_before, "between": load_mid, "after": load_after}}


def bench_startup(lib: Path, seq: Path, repeats: int) -> dict:
    from assetmap.batch.cluster import RayConfig, ray_session

    runs, batches = [], []
    load_before = loadavg()
    for i in range(repeats):
        runs.append(timed([ASSETMAP, "run", str(seq.resolve()), "--assets", str(lib.resolve()),
                           "--out", str((CACHE / "startup" / f"run{i}").resolve())]))
        batches.append(timed([ASSETMAP, "batch", str(seq), "--assets", str(lib), "--out",
                              str(CACHE / "startup" / f"batch{i}"), "--force"]))
    inits = []
    for _ in range(repeats):
        t = time.perf_counter()
        with ray_session(RayConfig()):
            pass
        inits.append(time.perf_counter() - t)
    # The same batch of one on a Ray that is already running (`ray start --head`, joined
    # with --address auto): what a machine that maps recordings all day pays per batch.
    ray_bin = str(Path(sys.executable).with_name("ray"))
    subprocess.run([ray_bin, "start", "--head", f"--num-cpus={os.cpu_count()}", "--include-dashboard=false",
                    "--disable-usage-stats"], check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    joined = []
    try:
        for i in range(repeats):
            joined.append(timed([ASSETMAP, "batch", str(seq), "--assets", str(lib), "--out",
                                 str(CACHE / "startup" / f"joined{i}"), "--force", "--address", "auto"]))
    finally:
        subprocess.run([ray_bin, "stop"], check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return {"run_s": runs, "batch_s": batches,
            "overhead_s": statistics.median(batches) - statistics.median(runs),
            "ray_init_shutdown_s": inits, "batch_joined_s": joined,
            "overhead_joined_s": statistics.median(joined) - statistics.median(runs),
            "loadavg": {"before": load_before, "after": loadavg()}}


def furniture_library() -> AssetLibrary:
    root = CACHE / "furniture_lib"
    if (root / "catalog.json").exists():
        return AssetLibrary.load(root)
    lib = AssetLibrary.create(root)
    models = json.loads((FURNITURE / "catalog.json").read_text())["models"]
    for m in models:
        lib.import_mesh(FURNITURE / m["file"], FURNITURE_CATEGORY[m["category"]], label=m["name"], save=False)
    lib.save()
    return AssetLibrary.load(root)


def heavy_library() -> AssetLibrary:
    import trimesh

    root = CACHE / "heavy_lib"
    if (root / "catalog.json").exists():
        return AssetLibrary.load(root)
    lib = AssetLibrary.create(root)
    mesh = trimesh.creation.icosphere(subdivisions=6)  # 81,920 faces
    mesh.apply_scale([0.3, 0.3, 0.45])
    mesh.apply_translation([0, 0, -mesh.bounds[0, 2]])
    mesh.visual.face_colors = np.tile(np.array([150, 110, 70, 255], np.uint8), (len(mesh.faces), 1))
    for i in range(4):
        lib.add_mesh(f"blob_{i}", mesh.copy(), "other", "blob", {}, source="benchmark", save=False)
    lib.save()
    return AssetLibrary.load(root)


def _timed_shard(library_root: str, assets, embedder, views):
    """A Ray task: embed a shard and say how long that took inside the worker."""
    from assetmap.batch.index import embed_shard

    t = time.perf_counter()
    rows = embed_shard(library_root, assets, embedder, views)
    return time.perf_counter() - t, len(assets), rows


def per_asset_core_s(ray, library: AssetLibrary, shard_size: int = 8) -> dict:
    """Core-seconds per asset measured inside 1-CPU Ray tasks (what a cluster task does)."""
    from assetmap.batch.cluster import RayConfig
    from assetmap.batch.index import shards
    from assetmap.retrieval import IndexConfig, make_embedder

    task = ray.remote(_timed_shard).options(**RayConfig(memory_gb_per_task=1.0).task_options())
    emb = ray.put(make_embedder("geometric"))
    by_id = {a.asset_id: a for a in library}
    refs = [task.remote(str(library.root.resolve()), [by_id[a] for a in shard], emb, IndexConfig().views)
            for shard in shards(sorted(by_id), shard_size)]
    out = ray.get(refs)
    total_s, n = sum(o[0] for o in out), sum(o[1] for o in out)
    faces = [int(library.entry(a)["n_faces"]) for a in by_id]
    return {"assets": n, "core_s_per_asset": total_s / n, "median_faces": int(np.median(faces)),
            "max_faces": int(max(faces))}


def sharded_vs_serial(ray, library: AssetLibrary) -> dict:
    from assetmap.batch.cluster import RayConfig
    from assetmap.batch.index import ray_embed_assets
    from assetmap.retrieval import AssetIndex, make_embedder

    emb = make_embedder("geometric")
    load = loadavg()
    t = time.perf_counter()
    serial = AssetIndex.build(library, emb)
    serial_s = time.perf_counter() - t
    t = time.perf_counter()
    sharded = AssetIndex.build(library, emb, embed_many=ray_embed_assets(RayConfig(memory_gb_per_task=1.0), 8))
    sharded_s = time.perf_counter() - t
    return {"assets": len(library), "serial_s": serial_s, "sharded_s": sharded_s,
            "identical": bool(sharded.vectors.tobytes() == serial.vectors.tobytes()
                              and sharded.asset_ids == serial.asset_ids
                              and np.array_equal(sharded.row_asset, serial.row_asset)),
            "loadavg": {"before": load, "after": loadavg()}}


def assemble_time(dim: int, rows_list: tuple[int, ...] = (20_000, 40_000)) -> dict:
    """Seconds to assemble and save an index from rows (``from_embeddings`` + ``save``, what
    the driver of a build does), and to build the HNSW search structures a mapping run
    builds on its first query of a large index (over all rows and per category)."""
    import tempfile

    from assetmap.retrieval import AssetIndex, IndexConfig

    rng = np.random.default_rng(0)
    out: dict[str, dict[int, float]] = {"assemble_and_save_s": {}, "first_query_hnsw_s": {}}
    for rows in rows_list:
        vecs = rng.normal(size=(rows, dim)).astype(np.float32)
        vecs /= np.linalg.norm(vecs, axis=1, keepdims=True)
        n_assets = rows // VIEWS_PER_ASSET
        row_asset = np.repeat(np.arange(n_assets), VIEWS_PER_ASSET)
        cats = [("chair", "table", "storage", "door", "other")[i % 5] for i in range(n_assets)]
        ids = [f"a{i:06d}" for i in range(n_assets)]
        meta = {"embedder": "geometric"}
        with tempfile.TemporaryDirectory() as tmp:
            t = time.perf_counter()
            idx = AssetIndex(vecs, row_asset, ids, cats, meta, IndexConfig(threads=0), [f"h{i}" for i in ids])
            idx.save(tmp)
            out["assemble_and_save_s"][rows] = time.perf_counter() - t
        t = time.perf_counter()
        idx.search(vecs[0], 5)
        for cat in sorted(set(cats)):
            idx.search(vecs[0], 5, category=cat)
        out["first_query_hnsw_s"][rows] = time.perf_counter() - t
    return out


def project(core_s: dict[str, float], assemble: dict[str, dict], task_overhead_s: float, shard_size: int) -> dict:
    rows = N_ASSETS * VIEWS_PER_ASSET
    n_max, t_save = max(assemble["assemble_and_save_s"].items(), key=lambda kv: int(kv[0]))
    assemble_s = t_save * rows / int(n_max)  # concatenation and file writes: linear in rows
    n_max, t_hnsw = max(assemble["first_query_hnsw_s"].items(), key=lambda kv: int(kv[0]))
    hnsw_s = t_hnsw * (rows * np.log(rows)) / (int(n_max) * np.log(int(n_max)))  # HNSW: ~n log n
    cores = NODES * CORES_PER_NODE
    n_tasks = -(-N_ASSETS // shard_size)
    out = {}
    for name, t in core_s.items():
        embed_s = N_ASSETS * t / (cores * EFFICIENCY)
        total = embed_s + assemble_s + n_tasks * task_overhead_s
        out[name] = {"core_s_per_asset": t, "embed_s": float(embed_s), "assemble_s": float(assemble_s),
                     "driver_task_overhead_s": n_tasks * task_overhead_s, "total_s": float(total),
                     "total_h": float(total / 3600), "meets_1h": bool(total < 3600),
                     "first_query_hnsw_s_of_a_mapping_run": float(hnsw_s)}
    return out


def task_overhead(ray, n: int = 200) -> float:
    """Driver-side seconds per trivial task (submit + schedule + get) on the local Ray."""
    noop = ray.remote(lambda: None)
    ray.get([noop.remote() for _ in range(10)])
    t = time.perf_counter()
    ray.get([noop.remote() for _ in range(n)])
    return (time.perf_counter() - t) / n


def markdown(r: dict) -> str:
    lines = [
        "# Scale-out on Ray (local, 2 shared CPU cores)",
        "",
        f"Machine: {r['meta']['machine']}, {r['meta']['cpus']} CPUs (shared with other engineers' jobs: "
        "load averages below), Ray " + r["meta"]["ray"] + ".",
        "",
        "| measure | result | target | load average (1, 5, 15 min) |",
        "|---|---|---|---|",
    ]
    if "batch_vs_serial" in r:
        b = r["batch_vs_serial"]
        lines += [
            f"| batch of {b['sequences']} sequences ({b['frames']} frames each) vs serial `assetmap run` | "
            f"{b['speedup']:.2f}x ({b['serial_s']:.0f} s -> {b['batch_s']:.0f} s) | >= 1.7x | "
            f"{b['loadavg']['before']} -> {b['loadavg']['after']} |",
            f"| batch maps equal serial maps (map.json bytes) | {b['maps_identical']} | yes | |",
            f"| peak memory of one `assetmap run` ({b['frames']} frames) | {b['peak_rss_mb_of_a_run']:.0f} MB "
            "| (sets --memory-gb-per-task) | |",
        ]
    if "startup" in r:
        s = r["startup"]
        lines.append(f"| Ray start-up overhead, local batch of 1 | {s['overhead_s']:.1f} s (ray.init + shutdown "
                     f"alone {statistics.median(s['ray_init_shutdown_s']):.1f} s) | < 5 s | {s['loadavg']['before']} |")
        if "overhead_joined_s" in s:
            lines.append(f"| the same on a running Ray (`ray start --head`, `--address auto`) | "
                         f"{s['overhead_joined_s']:.1f} s | | {s['loadavg']['after']} |")
    if "index" in r:
        ix = r["index"]
        for name, p in ix["projection"].items():
            lines.append(f"| 100,000-asset index, 32 nodes, core-s/asset of {name} | {p['total_h'] * 60:.1f} min "
                         f"(embed {p['embed_s'] / 60:.1f} min + assemble {p['assemble_s'] / 60:.1f} min) | < 1 h | "
                         f"{ix['loadavg']['before']} |")
    if len(r.get("batch_vs_serial_runs", [])) > 1:
        lines += ["", "## Batch vs serial, recent runs", "",
                  "The spread is the shared machine's. A likely reason: at a load average well above "
                  "the 2 cores, every runnable thread gets a similar share of them, so the batch's two "
                  "1-thread tasks get about what one multi-threaded serial run gets.", "",
                  "| date | frames | serial s | batch s | speedup | load average before -> after |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {h['date']} | {h['frames']} | {h['serial_s']:.0f} | {h['batch_s']:.0f} | {h['speedup']:.2f}x | "
                  f"{h['loadavg']['before']} -> {h['loadavg']['after']} |" for h in r["batch_vs_serial_runs"]]
    if "index" in r:
        ix = r["index"]
        lines += [
            "",
            "## Index build",
            "",
            "| library | assets | median / max faces | core-s per asset (1-CPU Ray task) |",
            "|---|---|---|---|",
        ]
        for name, m in ix["per_asset"].items():
            lines.append(f"| {name} | {m['assets']} | {m['median_faces']} / {m['max_faces']} | "
                         f"{m['core_s_per_asset']:.3f} |")
        sv = ix["sharded_vs_serial"]
        lines += [
            "",
            f"Sharded build of the procedural library ({sv['assets']} assets, shards of 8, 2 local CPUs): "
            f"{sv['sharded_s']:.1f} s vs {sv['serial_s']:.1f} s serial in-process; identical index: "
            f"{sv['identical']}. Assembling and saving an index from rows: "
            + ", ".join(f"{int(k):,} rows {v:.1f} s" for k, v in ix["assemble_s"]["assemble_and_save_s"].items())
            + ". Driver overhead per Ray task: " + f"{ix['task_overhead_s'] * 1000:.1f} ms.",
            "",
            "Not part of the build, but paid by every mapping run on a large library: its first queries "
            "build the HNSW search structures (over all rows and per category; the index file holds the "
            "flat rows): " + ", ".join(f"{int(k):,} rows {v:.1f} s"
                                       for k, v in ix["assemble_s"]["first_query_hnsw_s"].items())
            + f", about {next(iter(ix['projection'].values()))['first_query_hnsw_s_of_a_mapping_run'] / 60:.0f} "
            "min at 800,000 rows (n log n) on this machine.",
            "",
            "Projection assumptions: " + ix["assumptions"],
        ]
    return "\n".join(lines) + "\n"


def bench_index(library: AssetLibrary, shard_size: int) -> dict:
    from assetmap.batch.cluster import RayConfig, ray_session
    from assetmap.retrieval import make_embedder

    furniture = furniture_library()
    heavy = heavy_library()
    load = loadavg()
    with ray_session(RayConfig()) as ray:
        per_asset = {"procedural library": per_asset_core_s(ray, library),
                     "third-party furniture (shared/data)": per_asset_core_s(ray, furniture),
                     "82k-face mesh": per_asset_core_s(ray, heavy, shard_size=1)}
        sharded = sharded_vs_serial(ray, library)
        overhead = task_overhead(ray)
    assemble = assemble_time(make_embedder("geometric").dim)
    projection = project({k: v["core_s_per_asset"] for k, v in per_asset.items()}, assemble, overhead, shard_size)
    assumptions = (f"{N_ASSETS:,} assets x {VIEWS_PER_ASSET} views, {NODES} nodes x {CORES_PER_NODE} cores "
                   f"(one 1-CPU task per core), {EFFICIENCY:.0%} parallel efficiency, {shard_size} assets "
                   "per task, meshes read from shared storage at the per-asset times measured here (the "
                   "read is inside them), the assembly and save on the driver scaled linearly from the "
                   "largest measurement; the embedder is the geometric default (an image embedder on GPUs has "
                   "other costs).")
    return {"per_asset": per_asset, "sharded_vs_serial": sharded, "assemble_s": assemble,
            "task_overhead_s": overhead, "projection": projection, "assumptions": assumptions,
            "loadavg": {"before": load, "after": loadavg()}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequences", type=int, default=4)
    ap.add_argument("--frames", type=int, default=40, help="frames per synthetic sequence")
    ap.add_argument("--startup-frames", type=int, default=12, help="frames of the batch-of-1 sequence")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--shard-size", type=int, default=32, help="assets per task in the projection")
    ap.add_argument("--only", nargs="+", choices=PARTS, default=list(PARTS),
                    help="measure only these parts; the others are kept from an existing batch.json")
    args = ap.parse_args()

    import ray as ray_module

    from assetmap.retrieval import AssetIndex, make_embedder

    lib_dir = CACHE / "library"
    library = AssetLibrary.load(lib_dir) if (lib_dir / "catalog.json").exists() else build_library(lib_dir, 0)
    AssetIndex.load_or_build(library, make_embedder("geometric"))
    seqs = sequences(args.sequences, args.frames)
    short = sequences(1, args.startup_frames)[0]

    previous = json.loads((OUT / "batch.json").read_text()) if (OUT / "batch.json").exists() else {}
    result = {k: previous[k] for k in PARTS if k in previous and k not in args.only}
    history = previous.get("batch_vs_serial_runs", [])
    if "batch_vs_serial" in args.only:
        print("batch vs serial ...", flush=True)
        result["batch_vs_serial"] = bench_batch_vs_serial(lib_dir, seqs) | {"frames": args.frames}
        history.append(result["batch_vs_serial"] | {"date": time.strftime("%Y-%m-%d %H:%M")})
        print(json.dumps(result["batch_vs_serial"]), flush=True)
    result["batch_vs_serial_runs"] = history[-10:]  # the machine is shared: keep the spread of recent runs
    if "startup" in args.only:
        print("start-up overhead ...", flush=True)
        result["startup"] = bench_startup(lib_dir, short, args.repeats)
        print(json.dumps(result["startup"]), flush=True)
    if "index" in args.only:
        print("index ...", flush=True)
        result["index"] = bench_index(library, args.shard_size)
        print(json.dumps(result["index"]), flush=True)
    result = {"schema": "assetmap.bench.batch/1",
              "meta": {"machine": platform.platform(), "python": platform.python_version(), "cpus": os.cpu_count(),
                       "ray": ray_module.__version__, "frames": args.frames, "startup_frames": args.startup_frames},
              **{k: result[k] for k in (*PARTS, "batch_vs_serial_runs") if k in result}}
    OUT.mkdir(exist_ok=True)
    write_json(OUT / "batch.json", result)
    md = markdown(result)
    atomic_write_text(OUT / "batch.md", md)
    print(md)


if __name__ == "__main__":
    main()
