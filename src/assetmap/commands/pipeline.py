"""``assetmap run`` (map a sequence) and ``assetmap demo`` (the whole job on the
embedded default world)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import tyro

SceneName = Literal["small_office", "hallway", "lounge"]


@dataclass
class Run:
    """Map a posed RGB-D sequence with an asset library; write map.json, map.usda, map.glb,
    topdown.png, slots.npz, timings.json, report.json and config.json into OUT."""

    sequence: tyro.conf.Positional[Path]
    """Sequence folder (the project's format, or TUM / ScanNet / 7-Scenes / a bag: see --format)."""
    assets: Path
    """Asset library folder (with catalog.json; `assetmap assets build` makes one)."""
    out: Path
    """Output folder."""
    format: str = "auto"
    """Input format: auto, folder, tum, scannet, 7scenes, rosbag, realsense."""
    preset: Literal["default", "fast", "paper"] = "default"
    """Named configuration (see assetmap.config.preset)."""
    config: Path | None = None
    """A run's config.json to repeat exactly (replaces --preset; the backend flags below still apply)."""
    segmenter: str | None = None
    """Segmenter backend: geometric, oracle (synthetic sequences), or auto (`assetmap info` lists them)."""
    embedder: str | None = None
    """Retrieval embedder backend: geometric, or auto."""
    physics: str | None = None
    """Physics backend for settling: pybullet, none, or auto."""
    stride: int = 1
    """Use every N-th frame."""
    max_frames: int | None = None
    """Stop after this many frames."""
    resume: bool = False
    """Continue a killed run from OUT/checkpoint.npz (refused if it belongs to another run)."""
    no_settle: bool = False
    """Skip physics settling (the same as --physics none)."""
    poses: Literal["refined", "recorded", "ground_truth"] = "refined"
    """refined: the recorded poses (odometry, or a dataset's) refined against the map as it
    is built (docs/localization.md; writes OUT/trajectory_refined.txt); recorded: the
    recorded poses as they are; ground_truth: a sequence folder's gt/poses.json."""
    allow_incomplete: bool = False
    """Map a sequence folder whose writer was interrupted (the frames it finished)."""
    grow: bool = False
    """Grow the library: a well-observed object no asset fits gets an asset made from its
    observations, written into ASSETS in place (with its index entry) and placed in the map."""
    grow_into: Path | None = None
    """Like --grow, but copy ASSETS to this new folder first and grow the copy (ASSETS stays untouched)."""
    generator: str | None = None
    """Generator of the grown assets: observed (no weights), sam3d (SAM 3D Objects), or auto."""
    live: bool = False
    """Replay the frames at the sensor's rate (their stamps, or --rate) on the wall clock, as
    a camera would deliver them: when the mapper falls behind, it takes the newest frame that
    has arrived and the others are dropped; timings.json `live` gives the drops and the
    latency from a frame's arrival to the map (not reproducible: it depends on the machine)."""
    rate: float | None = None
    """With --live: frames per second to offer (default: the frames' own stamps)."""
    workers: int | None = None
    """Processes the slot fits are shared among (forked; Linux only): default the CPUs this
    run may use, at most 4; 1: this process only. The map is the same for any count."""

    def run(self) -> int:
        cfg = resolve_config(self.preset, self.config, self.segmenter, self.embedder,
                             "none" if self.no_settle else self.physics)
        if self.workers is not None:
            from assetmap.parallel import resolve_workers

            resolve_workers(self.workers)  # a negative count fails here
            cfg.fit_workers = self.workers
        assets = self.assets
        if self.grow or self.grow_into is not None or self.generator is not None:
            from assetmap import backends

            cfg.growth.enabled = True
            if self.generator is not None:
                backends.resolve("generator", self.generator, cfg)  # a generator that cannot load fails here
                cfg.growth.generator = self.generator
        if self.grow_into is not None:
            assets = copy_library(self.assets, self.grow_into, reuse=self.resume)
        if self.rate is not None and not self.live:
            raise ValueError("--rate applies to --live runs only")
        live = None
        if self.live:
            from assetmap.live import LivePacer

            live = LivePacer(self.rate)
        result = run_with_progress(self.sequence, assets, self.out, cfg, self.format, self.stride,
                                   self.max_frames, self.resume, self.poses, self.allow_incomplete, live)
        _print_run_summary(result)
        return 0


def copy_library(src: Path, dst: Path, reuse: bool = False) -> Path:
    """Copy the library at ``src`` (catalog, meshes, index and collider caches) to the new
    folder ``dst``; with ``reuse``, an existing copy there (a resumed run) is kept."""
    import shutil

    from assetmap.assets.library import CATALOG_NAME
    from assetmap.console import console

    if not (src / CATALOG_NAME).is_file():
        raise ValueError(f"{src}: asset catalog not found (build one with `assetmap assets build --out {src}`)")
    if dst.exists():
        if reuse and (dst / CATALOG_NAME).is_file():
            console.print(f"growing the library copy {dst} (resumed run)")
            return dst
        raise ValueError(f"--grow-into {dst}: already exists; give a new folder (or --grow to grow {src} in place)")
    if dst.resolve() == src.resolve() or src.resolve() in dst.resolve().parents:
        raise ValueError(f"--grow-into {dst}: must lie outside the library {src}")
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".*.tmp", ".tmp-*"))
    console.print(f"copied the library {src} to {dst}; growing the copy")
    return dst


def resolve_config(preset_name: str = "default", config_file: Path | None = None, segmenter: str | None = None,
                   embedder: str | None = None, physics: str | None = None):
    """A ``MapperConfig`` from a preset or a saved config.json, with backend overrides."""
    from assetmap import backends
    from assetmap.config import MapperConfig, preset
    from assetmap.physics.config import SettleConfig

    cfg = MapperConfig.load(config_file) if config_file is not None else preset(preset_name)
    for stage, name in (("segmenter", segmenter), ("embedder", embedder)):
        if name not in (None, "auto"):
            backends.spec(stage, name)  # an unknown name fails here, before anything is loaded
    if segmenter is not None:
        cfg.segmenter.backend = segmenter
    if embedder is not None:
        cfg.retrieval.embedder = embedder
    if physics is not None:
        chosen = backends.resolve("physics", physics, cfg)
        if chosen == "none":
            cfg.settle = None
        elif cfg.settle is None:
            cfg.settle = SettleConfig(backend=chosen)
        else:
            cfg.settle.backend = chosen
    return cfg


def run_with_progress(sequence: Path, assets: Path, out: Path, cfg, fmt: str = "auto", stride: int = 1,
                      max_frames: int | None = None, resume: bool = False, poses: str = "refined",
                      allow_incomplete: bool = False, live=None):
    """Open the source and library, then run the pipeline with a rich progress bar.
    ``poses``: ``refined`` (the source's poses refined against the map: turns on
    ``cfg.localization``), ``recorded`` or ``ground_truth`` (sequence folders)."""
    from rich.progress import TextColumn

    from assetmap import backends
    from assetmap.assets.library import AssetLibrary
    from assetmap.console import console, progress
    from assetmap.io.open import open_posed_source
    from assetmap.mapper import Mapper
    from assetmap.pipeline import run_sequence
    from assetmap.retrieval.index import Retriever

    source = open_posed_source(sequence, poses, fmt, stride, max_frames, allow_incomplete)
    cfg.localization.enabled = poses == "refined"
    library = AssetLibrary.load(assets)
    context = backends.BuildContext(library=library, sequence_dir=Path(sequence),
                                    run={"sequence": str(Path(sequence).resolve()), "out": str(Path(out).resolve())})
    if cfg.growth.enabled:
        from assetmap.growth.observation import frame_reader_for

        context.frame_reader = frame_reader_for(source)
    embedder = backends.build("embedder", cfg.retrieval.embedder, cfg, context)
    with console.status(f"loading the retrieval index of {len(library)} assets (built once, then cached)"):
        retriever = Retriever.for_library(library, embedder, config=cfg.retrieval.index)
    mapper = Mapper(cfg, library, context, retriever=retriever)
    with progress(TextColumn("slots {task.fields[slots]}  objects {task.fields[objects]}")) as bar:
        task = bar.add_task("mapping", total=len(source), slots=0, objects=0)

        def on_frame(report) -> None:
            bar.update(task, advance=1, slots=report.slots, objects=report.objects)

        return run_sequence(source, library, cfg, out, resume=resume, on_frame=on_frame, mapper=mapper, live=live)


def _print_run_summary(result) -> None:
    from rich.table import Table

    from assetmap.console import console

    t = result.timings
    table = Table(title=f"map: {len(result.scene.objects)} objects")
    table.add_column("category")
    table.add_column("count", justify="right")
    counts: dict[str, int] = {}
    for o in result.scene.objects:
        counts[o.category] = counts.get(o.category, 0) + 1
    for k, v in sorted(counts.items()):
        table.add_row(k, str(v))
    console.print(table)
    console.print(f"{t['frames']} frames, {t['end_to_end_per_frame']['mean_s'] * 1000:.0f} ms per frame end to end"
                  + (" (wall time: the waits for frames to arrive included)" if "live" in t else ""))
    if "live" in t:
        lv, lat = t["live"], t["live"]["latency"]
        console.print(f"live: {lv['frames_mapped']} of {lv['frames_offered']} frames mapped, {lv['frames_dropped']} "
                      f"dropped (the mapper was behind; at most {lv['longest_drop_run']} in a row)"
                      + (f"; latency from arrival to map {lat['median_s'] * 1000:.0f} ms median, "
                         f"{lat['p95_s'] * 1000:.0f} ms p95" if lat else ""))
    growth = result.scene.metadata.get("growth")
    if growth is not None:
        for a in growth["assets"]:
            fit = a["refit"]
            placed = f"refitted, fitness {fit['fitness']:.2f}" if fit else "not chosen by the refit"
            console.print(f"  grew {a['asset_id']} ({a['category']}, {a['faces']} faces) from slot {a['slot_id']}: "
                          f"{placed}")
        if not growth["assets"]:
            console.print("  grew no asset (no well-observed slot without a match)")
    for name, path in result.outputs.items():
        console.print(f"  {name:8s} {path}")


@dataclass
class Demo:
    """The whole job on the embedded default world: build the procedural library (once),
    synthesise a scene, map it, evaluate against ground truth, and say where everything is."""

    out: Path = Path("demo_out")
    """Output folder (library/, sequence/, run/, eval/ inside)."""
    scene: SceneName = "small_office"
    """Synthetic scene type."""
    seed: int = 0
    """Scene seed."""
    frames: int | None = None
    """Frames to synthesise (default: the scene's full trajectory)."""
    preset: Literal["default", "fast", "paper"] = "default"
    """Mapper configuration preset."""

    def run(self) -> int:
        from assetmap.assets.library import AssetLibrary, build_library
        from assetmap.config import preset
        from assetmap.console import console
        from assetmap.synth.sequence import SynthConfig, synthesize
        from assetmap.synth.trajectory import TrajectoryConfig

        out = self.out
        lib_dir = out / "library"
        if (lib_dir / "catalog.json").exists():
            library = AssetLibrary.load(lib_dir)
            console.print(f"library: {len(library)} assets in {lib_dir} (cached)")
        else:
            with console.status("building the procedural asset library"):
                library = build_library(lib_dir, seed=0)
            console.print(f"library: built {len(library)} assets in {lib_dir}")
        seq_dir = out / "sequence" / f"{self.scene}_{self.seed}"
        if not (seq_dir / "sequence.json").exists():
            cfg = SynthConfig(scene=self.scene, seed=self.seed, trajectory=TrajectoryConfig(frames=self.frames))
            with console.status(f"synthesising {self.scene} (seed {self.seed})"):
                synthesize(cfg, seq_dir)
        console.print(f"sequence: {seq_dir}")
        result = run_with_progress(seq_dir, lib_dir, out / "run", preset(self.preset))
        _print_run_summary(result)
        _evaluate(result.outputs["map"], seq_dir, out / "eval", f"{self.scene} seed {self.seed}")
        console.print(f"[bold]done[/]: map {result.outputs['map']}, usd {result.outputs['usd']}, "
                      f"evaluation {out / 'eval'}")
        return 0


def _evaluate(map_path: Path, gt: Path, out: Path, scene: str) -> None:
    """Evaluate a map against ground truth and print the tables (as ``assetmap eval`` does)."""
    from assetmap.commands.eval import Eval

    Eval(map_path, gt, out=out, scene=scene, method="assetmap (embedded default)").run()


COMMANDS = {"run": Run, "demo": Demo}
