"""A whole run: a frame source and a library in, the map and its artefacts on disk.

``run_sequence`` drives a ``Mapper`` over a ``FrameSource``, checkpoints every few
frames (so ``resume=True`` continues a killed run and produces the same map), and
writes the outputs documented in ``docs/formats.md``:

    OUT/map.json  map.usda  map.glb  topdown.png  slots.npz  timings.json  report.json  config.json
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from assetmap.config import MapperConfig
from assetmap.io.atomic import write_json, write_npz
from assetmap.mapper import STAGES, FrameReport, Mapper
from assetmap.types import SceneMap

log = logging.getLogger(__name__)

CHECKPOINT_NAME = "checkpoint"


@dataclass
class RunResult:
    scene: SceneMap
    out_dir: Path
    outputs: dict[str, Path]
    timings: dict[str, Any]


def run_sequence(
    source,
    library,
    config: MapperConfig,
    out_dir: str | Path,
    resume: bool = False,
    on_frame: Callable[[FrameReport], None] | None = None,
    mapper: Mapper | None = None,
) -> RunResult:
    """Map ``source`` with ``library`` and write everything into ``out_dir``.

    ``on_frame`` is called after every frame (a CLI progress bar hooks in here).
    A frame that cannot be read is reported by the source as a ``ValueError`` naming
    the file: the run stops there, but the checkpoint holds all the work done so far.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "config.json", config.to_dict())
    mapper = mapper or Mapper(config, library)
    ckpt = out_dir / CHECKPOINT_NAME
    start = 0
    if resume and ckpt.with_suffix(".json").exists():
        start = mapper.load_checkpoint(ckpt)
        log.info("resuming at frame %d from %s", start, ckpt.with_suffix(".json"))
    t_run = time.perf_counter()
    position = -1
    try:
        for position, frame in enumerate(source):
            if position < start:
                if on_frame is not None:
                    on_frame(FrameReport(frame.index, skipped="done before resume"))
                continue
            report = mapper.add(frame)
            if on_frame is not None:
                on_frame(report)
            if config.checkpoint_every and (position + 1) % config.checkpoint_every == 0:
                mapper.save_checkpoint(ckpt, position + 1)
    except ValueError as e:
        # A frame the source cannot read: keep everything mapped so far.
        done = max(start, position + 1)
        mapper.save_checkpoint(ckpt, done)
        raise ValueError(f"{e}\n  the {done} frames before it are saved in {ckpt.with_suffix('.json')}; "
                         f"fix or drop that frame, then rerun with --resume") from e
    scene = mapper.finish()
    wall = time.perf_counter() - t_run
    scene.metadata["source"] = str(getattr(source, "root", getattr(source, "path", "")))
    outputs = write_outputs(scene, library, out_dir)
    outputs["slots"] = write_npz(out_dir / "slots.npz", mapper.slot_arrays())
    timings = timing_summary(mapper, wall)
    outputs["timings"] = write_json(out_dir / "timings.json", timings)
    outputs["report"] = write_json(out_dir / "report.json", {
        "frames": position + 1,
        "frames_processed": mapper.frames_seen,
        "frames_skipped": {k: v for k, v in mapper.skipped.items()},
        "slots": len(mapper.tracker.slots),
        "objects": len(scene.objects),
        "objects_by_category": _count_by(scene),
        "settling": scene.metadata.get("settling", {}),
    })
    for suffix in (".json", ".npz"):
        ckpt.with_suffix(suffix).unlink(missing_ok=True)
    return RunResult(scene, out_dir, outputs, timings)


def write_outputs(scene: SceneMap, library, out_dir: Path) -> dict[str, Path]:
    """map.json, map.usda, map.glb and topdown.png of a map."""
    from assetmap.export.glb import write_map_glb
    from assetmap.export.topdown import write_map_topdown
    from assetmap.export.usd import write_map_usd

    outputs = {"map": scene.save(out_dir / "map.json")}
    outputs["usd"] = write_map_usd(scene, out_dir / "map.usda", library.root, mesh_for=library.mesh)
    outputs["glb"] = write_map_glb(scene, library.mesh, out_dir / "map.glb")
    outputs["topdown"] = write_map_topdown(scene, out_dir / "topdown.png")
    return outputs


def timing_summary(mapper: Mapper, wall_s: float) -> dict[str, Any]:
    """Per-stage time per frame (mean, std) and per object, plus every frame's timings."""
    frames = [r for r in mapper.reports if r.skipped is None]
    per_stage: dict[str, dict[str, float]] = {}
    for stage in (*STAGES, "fit_total"):
        values = np.array([r.timings.get(stage, 0.0) for r in frames]) if frames else np.zeros(1)
        per_stage[stage] = {"mean_s": float(values.mean()), "std_s": float(values.std()),
                            "total_s": float(values.sum())}
    finish = getattr(mapper, "finish_timings", {})
    n_obj = max(1, len(mapper.kept))
    total_frame = np.array([sum(r.timings.values()) - r.timings.get("fit_total", 0.0) for r in frames]) \
        if frames else np.zeros(1)
    return {
        "schema": "assetmap.timings/1",
        "frames": len(frames),
        "wall_s": wall_s,
        "end_to_end_per_frame": {"mean_s": wall_s / max(1, len(frames)),
                                 "std_s": float(total_frame.std())},
        "end_to_end_per_object_s": wall_s / n_obj,
        "stages_per_frame": per_stage,
        "finish": finish,
        "per_frame": [r.to_dict() for r in mapper.reports],
    }


def _count_by(scene: SceneMap) -> dict[str, int]:
    counts: dict[str, int] = {}
    for o in scene.objects:
        counts[o.category] = counts.get(o.category, 0) + 1
    return dict(sorted(counts.items()))
