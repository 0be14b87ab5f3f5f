"""A whole run: a frame source and a library in, the map and its artefacts on disk.

``run_sequence`` drives a ``Mapper`` over a ``FrameSource``, checkpoints every few
frames (so ``resume=True`` continues a killed run and produces the same map), and
writes the outputs documented in ``docs/formats.md``:

    OUT/map.json  map.usda  map.glb  topdown.png  slots.npz  floor_grid.npz  timings.json
        report.json  config.json  [trajectory_refined.txt: with pose refinement]

``map.json`` and ``report.json`` hold no wall-clock times, so identical runs write
identical files; every timing is in ``timings.json``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from assetmap import checkpoint
from assetmap.backends import BuildContext
from assetmap.config import MapperConfig
from assetmap.io.atomic import remove_stale_tmp, write_json, write_npz
from assetmap.live import LivePacer
from assetmap.mapper import Mapper
from assetmap.stages.contracts import TIMED_STAGES, FrameReport
from assetmap.stages.perception import slot_arrays
from assetmap.types import Frame, SceneMap

log = logging.getLogger(__name__)

LIVE_DROPPED = "live: dropped, the mapper was behind"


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
    live: LivePacer | None = None,
) -> RunResult:
    """Map ``source`` with ``library`` and write everything into ``out_dir``.

    ``on_frame`` is called after every frame (a CLI progress bar hooks in here).
    Checkpoints are written every ``config.checkpoint_every`` frames and every
    ``config.checkpoint_every_s`` seconds (on a background thread: :class:`checkpoint.Writer`);
    ``resume=True`` continues from one, after
    checking it belongs to this run (same source, config and library). A frame that
    cannot be read is reported by the source as a ``ValueError`` naming the file: the
    run stops there, but the checkpoint holds all the work done so far.

    ``live`` replays the frames on the wall clock and drops those the mapper is too slow
    for (``assetmap.live``; a resumed run replays from its checkpoint's frame); its drops
    and latencies go to ``timings.json`` ``live``.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for stale in remove_stale_tmp(out_dir):
        log.info("removed %s (left by an interrupted write)", stale)
    write_json(out_dir / "config.json", config.to_dict())
    ckpt_path = out_dir / checkpoint.NAME
    fingerprint = checkpoint.RunFingerprint.of(source, config, library)
    resumed = checkpoint.load(ckpt_path, fingerprint) if resume and ckpt_path.exists() else None
    mapper = mapper or Mapper(config, library, BuildContext(library=library, sequence_dir=_folder_of(source)))
    if resumed is not None:
        mapper.restore(resumed.state, resumed.arrays)
        log.info("resuming at frame %d from %s", resumed.next_frame, ckpt_path)
    start = resumed.next_frame if resumed else 0
    digest = checkpoint.FrameDigest()

    writer = checkpoint.Writer(ckpt_path, fingerprint)

    def save(next_frame: int, wait: bool = False) -> None:
        state, arrays = mapper.checkpoint()
        writer.save(next_frame, digest, state, arrays, wait=wait)

    def check_resumed_frames() -> None:
        if resumed is not None and digest.count == start and digest.hexdigest != resumed.frames_digest:
            raise ValueError(f"{ckpt_path}: the first {start} frames of this source differ from those the "
                             "checkpoint was made from; delete it to start afresh")

    t_run = last_save = time.perf_counter()
    frames = _stream(iter(source), start, live)
    position = -1
    try:
        while True:
            try:
                frame, take = next(frames)
            except StopIteration:
                break
            except ValueError as e:
                # A frame the source cannot read: keep everything mapped so far.
                done = position + 1
                if done > start:  # else the checkpoint on disk already holds all the work
                    save(done, wait=True)
                raise ValueError(f"{e}\n  the {max(done, start)} frames before it are saved in {ckpt_path}; "
                                 f"fix or drop that frame, then rerun with --resume") from e
            position += 1
            if take is None:
                digest.add(frame)
                if on_frame is not None:
                    on_frame(FrameReport(frame.index, skipped="done before resume"))
                continue
            check_resumed_frames()
            digest.add(frame)
            if take:
                report = mapper.add(frame)
                if live is not None:
                    live.mapped()
            else:
                report = FrameReport(frame.index, skipped=LIVE_DROPPED)
            if on_frame is not None:
                on_frame(report)
            now = time.perf_counter()
            if (config.checkpoint_every and (position + 1) % config.checkpoint_every == 0) or \
                    (config.checkpoint_every_s and now - last_save >= config.checkpoint_every_s):
                save(position + 1)  # written on the checkpoint thread while the next frames map
                last_save = now
    except BaseException:
        writer.close(quiet=True)  # the last checkpoint whole on disk before the error goes up
        raise
    writer.close()
    check_resumed_frames()
    scene = mapper.finish()
    wall = time.perf_counter() - t_run
    scene.metadata["source"] = str(getattr(source, "root", getattr(source, "path", "")))
    if scene.metadata.get("floor_z") is not None:
        from assetmap.export.structure import build_structure

        scene.structure = build_structure(scene.metadata["floor_z"], scene.metadata.get("walls", []),
                                          mapper.fusion.floor, scene.objects)
    if not scene.objects:
        log.warning("the map is empty: no object was placed (%d frames mapped, %d slots)",
                    mapper.frames_seen, len(mapper.slots))
    outputs = write_outputs(scene, library, out_dir)
    outputs["slots"] = write_npz(out_dir / "slots.npz", slot_arrays(mapper.slots))
    outputs["floor_grid"] = mapper.fusion.floor.save(out_dir / "floor_grid.npz")
    localization = getattr(mapper, "localization", None)
    if localization is not None and localization.enabled:
        outputs["trajectory"] = localization.write_trajectory(out_dir / "trajectory_refined.txt")
    timings = timing_summary(mapper, wall)
    if live is not None:
        timings["live"] = live.summary()
    outputs["timings"] = write_json(out_dir / "timings.json", timings)
    outputs["report"] = write_json(out_dir / "report.json", {
        "frames": position + 1,
        "frames_processed": mapper.frames_seen,
        "frames_skipped": {k: v for k, v in mapper.skipped.items()},
        "slots": len(mapper.slots),
        "objects": len(scene.objects),
        "objects_by_category": _count_by(scene),
        "settling": scene.metadata.get("settling", {}),
        **({"growth": scene.metadata["growth"]} if "growth" in scene.metadata else {}),
        **({"frames_unrefined": localization.unrefined, "localization": localization.summary()}
           if localization is not None and localization.enabled else {}),
    })
    ckpt_path.unlink(missing_ok=True)
    return RunResult(scene, out_dir, outputs, timings)


def _stream(frames: Iterator[Frame], start: int, live: LivePacer | None) -> Iterator[tuple[Frame, bool | None]]:
    """``(frame, take)``: the first ``start`` frames (done before a resume) with ``None``,
    then every frame with True, or, live, with whether the pacer lets the mapper take it."""
    for _ in range(start):
        frame = next(frames, None)
        if frame is None:
            return
        yield frame, None
    if live is None:
        for frame in frames:
            yield frame, True
    else:
        for _, frame, take in live.pace(frames):
            yield frame, take


def _folder_of(source) -> Path | None:
    root = getattr(source, "root", None) or getattr(source, "path", None)
    return Path(root) if root is not None else None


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
    for stage in (*TIMED_STAGES, "fit_total"):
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
        "stages_per_frame": per_stage | _localization_timing(mapper),
        "finish": finish,
        "per_frame": [r.to_dict() for r in mapper.reports],
    }


def _localization_timing(mapper: Mapper) -> dict[str, dict[str, float]]:
    """Pose refinement's seconds per mapped frame (kept by its stage, loop closures included)."""
    loc = getattr(mapper, "localization", None)
    if loc is None or not loc.enabled or not len(loc.seconds_per_frame()):
        return {}
    s = loc.seconds_per_frame()
    return {"localization": {"mean_s": float(s.mean()), "std_s": float(s.std()), "total_s": float(s.sum()),
                             "median_s": float(np.median(s))}}


def _count_by(scene: SceneMap) -> dict[str, int]:
    counts: dict[str, int] = {}
    for o in scene.objects:
        counts[o.category] = counts.get(o.category, 0) + 1
    return dict(sorted(counts.items()))
