"""Accuracy benchmark: the synthetic scenes x seeds, tables laid out like the paper's.

For every scene and seed: synthesise the sequence (cached), map it with the embedded
default, evaluate against ground truth; then mean +- std over seeds per scene. The main
rows use the ground-truth camera poses (a localised robot, as the seed paper assumes);
the "odometry drift" rows map the same frames with the drifting odometry the synthetic
sensor records, and the "refined" rows map that odometry refined against the map as it
is built (``assetmap run --poses refined``, docs/localization.md). Ablations (without
retrieval re-ranking, without reconciliation, without settling, with the ground-truth
segmentation oracle) run on --ablation-scenes.

    .venv/bin/python benchmarks/accuracy.py [--split in_library|unseen|both]
        [--scenes small_office hallway lounge] [--seeds 0 1 2] [--stride 1]
        [--variants full "odometry drift" refined] [--ablation-scenes small_office] [--ablations "no settling"] [--quick] [--reuse-runs] [--ray [--address auto|ray://HOST:10001]]

``--split`` picks the scene kinds (``assetmap.synth.splits``): ``in_library`` (the
built-in scenes), ``unseen`` (furnished only with models outside the library) or
``both`` (default); ``--scenes`` overrides it. Both splits are reported separately.

``--ray`` maps the (scene, seed, variant) runs as Ray tasks (a local Ray, or the cluster at
``--address``; see docs/scale-out.md): the same runs, the same results, in parallel.

Writes benchmarks/results/accuracy.json and accuracy.md. Intermediate sequences and
runs live in benchmarks/.cache/ (delete it to start afresh).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time
from pathlib import Path

from assetmap.assets.library import AssetLibrary, build_library
from assetmap.config import MapperConfig
from assetmap.evaluation.inputs import evaluate_map
from assetmap.evaluation.tables import aggregate, markdown_report
from assetmap.io.atomic import atomic_write_text, write_json
from assetmap.io.folder import FolderSource
from assetmap.pipeline import run_sequence
from assetmap.synth.splits import SPLITS, kinds_of, split_of

HERE = Path(__file__).parent
OUT = HERE / "results"
CACHE = HERE / ".cache"
MAIN_VARIANTS = ("full", "odometry drift", "refined")
ABLATIONS = ("no re-ranking", "no reconciliation", "no settling", "oracle segmenter")


def variant_config(name: str) -> MapperConfig:
    cfg = MapperConfig()
    if name == "no re-ranking":
        # Retrieval's top-1 only: no registration-based choice among candidates.
        cfg.explain.k = 1
        cfg.explain.per_category_k = 0
    elif name == "no reconciliation":
        cfg.reconcile.enabled = False
    elif name == "no settling":
        cfg.settle = None
    elif name == "oracle segmenter":
        cfg.segmenter.backend = "oracle"
    elif name == "refined":
        cfg.localization.enabled = True
    elif name not in ("full", "odometry drift"):
        raise ValueError(f"unknown variant {name!r}")
    return cfg


def sequence(scene: str, seed: int, frames: int | None) -> Path:
    from assetmap.synth.sequence import SynthConfig, synthesize
    from assetmap.synth.trajectory import TrajectoryConfig

    out = CACHE / "sequences" / (f"{scene}_{seed}" + ("" if frames is None else f"_{frames}f"))
    if not (out / "sequence.json").exists():
        synthesize(SynthConfig(scene=scene, seed=seed, trajectory=TrajectoryConfig(frames=frames),
                               previews=False, scene_files=False), out)
    return out


def run_one(library: AssetLibrary, seq: Path, variant: str, stride: int, reuse: bool = False) -> tuple[dict, dict]:
    """Map ``seq`` with ``variant`` and evaluate it; with ``reuse``, a finished run of the
    same config in the cache is evaluated instead of mapped again."""
    from assetmap.types import SceneMap

    cfg = variant_config(variant)
    out = CACHE / "runs" / variant.replace(" ", "_") / f"{seq.name}_s{stride}"
    if reuse and finished_with(out, cfg):
        scene, timings = SceneMap.load(out / "map.json"), json.loads((out / "timings.json").read_text())
        wall = timings["wall_s"]
    else:
        t = time.perf_counter()
        poses = "recorded" if variant in ("odometry drift", "refined") else "ground_truth"
        result = run_sequence(FolderSource(seq, stride=stride, poses=poses), library, cfg, out)
        wall, scene, timings = time.perf_counter() - t, result.scene, result.timings
    physics = scene.metadata.get("settling") or None
    ev, _, _ = evaluate_map(scene, seq)
    d = ev.to_dict()
    info = {"wall_s": wall, "frames": timings["frames"], "objects": len(scene.objects),
            "per_frame_s": timings["end_to_end_per_frame"]["mean_s"],
            "at_rest": None if physics is None else physics.get("at_rest")}
    return d, info


def finished_with(out: Path, cfg: MapperConfig) -> bool:
    """A run folder holding a finished run (map, report, timings, no checkpoint) of ``cfg``."""
    if not all((out / n).is_file() for n in ("map.json", "report.json", "timings.json", "config.json")) \
            or (out / "checkpoint.npz").exists():
        return False
    return json.loads((out / "config.json").read_text()) == json.loads(json.dumps(cfg.to_dict()))


def run_in_task(lib_dir: Path, seq: Path, variant: str, stride: int, reuse: bool = False) -> tuple[dict, dict]:
    """``run_one`` in a Ray task: the library travels as its folder, not as an object."""
    return run_one(AssetLibrary.load(lib_dir), seq, variant, stride, reuse)


def run_all(library: AssetLibrary, runs: list[tuple[Path, str]], stride: int, ray_address: str | None,
            use_ray: bool, reuse: bool = False) -> list[tuple[dict, dict]]:
    """``run_one`` over ``runs`` ((sequence, variant) pairs), in this process or as Ray tasks."""
    if not use_ray:
        out = []
        for seq, variant in runs:
            print(f"{seq.name}: {variant} ...", flush=True)
            out.append(run_one(library, seq, variant, stride, reuse))
        return out
    from assetmap.batch.cluster import RayConfig, ray_session
    from assetmap.retrieval.embedder import make_embedder
    from assetmap.retrieval.index import AssetIndex

    AssetIndex.load_or_build(library, make_embedder(MapperConfig().retrieval.embedder))  # once, not per task
    ray_config = RayConfig(address=ray_address)
    with ray_session(ray_config) as ray:
        task = ray.remote(run_in_task).options(**ray_config.task_options())
        refs = [task.remote(library.root.resolve(), seq.resolve(), variant, stride, reuse) for seq, variant in runs]
        print(f"{len(refs)} runs as Ray tasks on {ray.cluster_resources().get('CPU', 0):g} CPUs", flush=True)
        return ray.get(refs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--split", choices=["in_library", "unseen", "both"], default="both")
    ap.add_argument("--scenes", nargs="+", default=None, help="scene kinds (default: those of --split)")
    ap.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    ap.add_argument("--stride", type=int, default=1, help="use every N-th frame of each sequence")
    ap.add_argument("--frames", type=int, default=None, help="frames per synthetic sequence (default: scene's)")
    ap.add_argument("--variants", nargs="+", default=list(MAIN_VARIANTS), choices=MAIN_VARIANTS,
                    help="main rows to map on every scene (default: all three)")
    ap.add_argument("--ablation-scenes", nargs="*", default=["small_office"])
    ap.add_argument("--ablations", nargs="*", default=list(ABLATIONS), choices=ABLATIONS,
                    help="ablation rows to map on --ablation-scenes (default: all four)")
    ap.add_argument("--quick", action="store_true", help="one seed, small office only, stride 2")
    ap.add_argument("--reuse-runs", action="store_true",
                    help="evaluate the finished runs of the same config in benchmarks/.cache/runs instead of "
                         "mapping them again (a sweep resumed; clear the cache after changing the code)")
    ap.add_argument("--ray", action="store_true", help="map the runs as Ray tasks")
    ap.add_argument("--address", default=None, help="Ray cluster (default: a local Ray in this process)")
    args = ap.parse_args()
    if args.quick:
        args.scenes, args.seeds, args.stride, args.ablation_scenes = ["small_office"], [0], 2, []
    if args.scenes is None:
        args.scenes = list(kinds_of(args.split))

    lib_dir = CACHE / "library"
    library = AssetLibrary.load(lib_dir) if (lib_dir / "catalog.json").exists() else build_library(lib_dir, 0)

    runs: dict[str, dict[str, list]] = {}
    infos: dict[str, dict[str, list]] = {}
    plan = [(s, v) for v in args.variants for s in args.scenes]
    plan += [(s, v) for s in args.ablation_scenes for v in args.ablations]
    items = [(scene, seed, variant) for scene, variant in plan for seed in args.seeds]
    seqs = [sequence(scene, seed, args.frames) for scene, seed, _ in items]
    results = run_all(library, [(q, v) for q, (_, _, v) in zip(seqs, items, strict=True)], args.stride,
                      args.address, args.ray, args.reuse_runs)
    for (scene, seed, variant), (d, info) in zip(items, results, strict=True):
        print(f"{scene} seed {seed}: {variant}", flush=True)
        runs.setdefault(variant, {}).setdefault(scene, []).append(d)
        infos.setdefault(variant, {}).setdefault(scene, []).append(info | {"seed": seed})
        c = d["consolidated"] if "consolidated" in d else d
        print(f"  {json.dumps({k: c.get(k) for k in ('f1_strict', 'f1_relaxed', 'miou')})} "
              f"{info['per_frame_s'] * 1000:.0f} ms/frame", flush=True)

    rows = []
    summary: dict[str, dict] = {}
    for variant, by_scene in runs.items():
        for scene, ds in by_scene.items():
            agg = aggregate(ds)
            label = "assetmap (localised)" if variant == "full" else f"assetmap, {variant}"
            rows.append((scene, f"{label} ({len(ds)} seeds)", agg))
            summary.setdefault(variant, {})[scene] = {"split": split_of(scene), "runs": infos[variant][scene],
                                                      "aggregate": agg.to_dict() if hasattr(agg, "to_dict")
                                                      else dataclasses.asdict(agg)}
    meta = {"machine": platform.platform(), "python": platform.python_version(), "seeds": args.seeds,
            "stride": args.stride, "frames": args.frames, "note": "synthetic scenes, embedded default backends"}
    OUT.mkdir(exist_ok=True)
    splits = {name: [s for s in args.scenes if s in kinds] for name, kinds in SPLITS.items()}
    write_json(OUT / "accuracy.json", {"schema": "assetmap.bench.accuracy/1", "meta": meta,
                                       "splits": {k: v for k, v in splits.items() if v}, "variants": summary})
    md = "# Accuracy on the synthetic scenes (mean ± std over seeds)\n\n"
    for name, kinds in splits.items():
        if kinds:
            md += markdown_report([r for r in rows if r[0] in kinds], title=f"Split: {name}").replace("# ", "## ", 1)
            md += "\n"
    md += "\n" + "\n".join(f"- {k}: {v}" for k, v in meta.items()) + "\n"
    atomic_write_text(OUT / "accuracy.md", md)
    print(md)


if __name__ == "__main__":
    main()
