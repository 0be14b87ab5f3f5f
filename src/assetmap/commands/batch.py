"""``assetmap batch``: map many sequences as Ray tasks (a local Ray, or a cluster)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import tyro

from assetmap.batch.cluster import RayConfig


@dataclass
class Batch:
    """Map many sequences, one Ray task each, into OUT/<name>/ exactly as `assetmap run` would;
    finished runs are skipped on a rerun, failed tasks retried then reported; OUT/summary.json
    and a table give per-sequence objects, time and errors."""

    sequences: tyro.conf.Positional[list[Path]]
    """Sequence folders or recordings (see `assetmap run`); each writes OUT/<its name>/."""
    assets: Path
    """Asset library folder (with catalog.json)."""
    out: Path
    """Output folder: one run folder per sequence, summary.json."""
    ray: RayConfig = field(default_factory=RayConfig)
    """The Ray cluster and each task's CPUs, memory and retries."""
    format: str = "auto"
    """Input format of every sequence: auto, folder, tum, scannet, 7scenes, rosbag, realsense."""
    preset: Literal["default", "fast", "paper"] = "default"
    """Named configuration (see assetmap.config.preset)."""
    config: Path | None = None
    """A run's config.json to map every sequence with (replaces --preset; the backend flags below still apply)."""
    segmenter: str | None = None
    """Segmenter backend: geometric, oracle (synthetic sequences), or auto (`assetmap info` lists them)."""
    embedder: str | None = None
    """Retrieval embedder backend: geometric, or auto."""
    physics: str | None = None
    """Physics backend for settling: pybullet, none, or auto."""
    stride: int = 1
    """Use every N-th frame."""
    max_frames: int | None = None
    """Stop after this many frames of each sequence."""
    no_settle: bool = False
    """Skip physics settling (the same as --physics none)."""
    poses: Literal["refined", "recorded", "ground_truth"] = "refined"
    """As `assetmap run --poses`: refined (the recorded poses refined against the map, with
    OUT/<name>/trajectory_refined.txt), recorded, or ground_truth (sequence folders only)."""
    force: bool = False
    """Map every sequence again from its first frame, finished or not."""

    def run(self) -> int:
        from contextlib import ExitStack

        from rich.progress import TextColumn

        from assetmap.batch.cluster import RaySession
        from assetmap.batch.sequences import make_jobs, run_batch, to_map
        from assetmap.commands.pipeline import resolve_config
        from assetmap.console import console, progress

        cfg = resolve_config(self.preset, self.config, self.segmenter, self.embedder,
                             "none" if self.no_settle else self.physics)
        jobs = make_jobs(self.sequences, self.assets, self.out, self.format, self.stride, self.max_frames,
                         self.poses)
        where = "a local Ray" if self.ray.address is None else f"Ray at {self.ray.address}"
        n_todo = len(to_map(jobs, self.force))
        with ExitStack() as stack:
            # Ray starts in the background (a rerun with every run finished needs none) while
            # run_batch reads the library and checks its index.
            session = stack.enter_context(RaySession(self.ray)) if n_todo else None
            if n_todo:
                cpus = self.ray.cpus_per_task
                console.print(f"{n_todo} of {len(jobs)} sequences to map on {where} "
                              f"({cpus:g} CPU{'' if cpus == 1 else 's'} per task)")
            with progress(TextColumn("frames {task.fields[frames]}  failed {task.fields[failed]}")) as bar:
                task = bar.add_task("batch", total=len(jobs), frames=0, failed=0)

                def on_progress(p) -> None:
                    bar.update(task, completed=p.fraction, frames=p.frames_done, failed=p.failed)

                result = run_batch(jobs, cfg, self.ray, force=self.force, on_progress=on_progress, session=session)
        _print_summary(result)
        return 1 if result.counts["failed"] else 0


def _print_summary(result) -> None:
    from rich.table import Table

    from assetmap.console import console

    table = Table(title=f"batch: {result.counts['mapped']} mapped, {result.counts['skipped']} skipped, "
                        f"{result.counts['failed']} failed in {result.wall_s:.1f} s")
    for col, justify in (("sequence", "left"), ("status", "left"), ("frames", "right"), ("objects", "right"),
                         ("time s", "right"), ("attempts", "right"), ("error", "left")):
        table.add_column(col, justify=justify)
    colours = {"mapped": "green", "skipped": "dim", "failed": "bold red"}
    for o in result.outcomes:
        table.add_row(o.name, f"[{colours[o.status]}]{o.status}[/]", _fmt(o.frames), _fmt(o.objects),
                      "" if o.wall_s is None else f"{o.wall_s:.1f}", str(o.attempts), o.error or "")
    console.print(table)
    console.print(f"  summary  {result.summary_path}")


def _fmt(value) -> str:
    return "" if value is None else str(value)


COMMANDS = {"batch": Batch}
