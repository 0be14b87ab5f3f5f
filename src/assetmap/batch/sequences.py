"""Mapping many sequences, one Ray task per sequence.

Each task maps one sequence into ``DIR/<name>/`` exactly as ``assetmap run`` would
(:func:`map_sequence`: the same source, library, retriever and
:func:`assetmap.pipeline.run_sequence`), so a batch's maps are the serial runs' maps.
Workers read the sequences and the library and write the run folders on storage every
node sees at the same path (a laptop's disk for a local Ray; NFS, a ReadWriteMany volume
or a mounted bucket on a cluster), and return only a small summary per sequence.

A run folder is finished when ``map.json`` and ``report.json`` exist and
``checkpoint.npz`` does not: a rerun skips it. A task whose worker dies (killed, out of
memory, node lost) is retried by Ray and resumes from the run's checkpoint; a sequence
that still fails is reported, and the others go on. ``DIR/.batch/<name>.json`` holds
each task's attempt count and frames done (the batch progress bar reads it), and
``DIR/summary.json`` (schema ``assetmap.batch/1``) the outcome of every sequence.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import os
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from assetmap import checkpoint
from assetmap.batch.cluster import RayConfig, RaySession
from assetmap.config import MapperConfig
from assetmap.io.atomic import read_json, write_json
from assetmap.io.open import check_poses
from assetmap.stages.contracts import FrameReport

log = logging.getLogger(__name__)

SUMMARY_SCHEMA = "assetmap.batch/1"
STATUS_DIR = ".batch"

FrameHook = Callable[[str, FrameReport], None]
"""``hook(sequence_name, report)``, called in the worker after every frame."""


@dataclass
class SequenceJob:
    """One sequence of a batch and how to read it (the options of ``assetmap run``)."""

    name: str
    """Name of the run folder, ``DIR/<name>/``."""
    sequence: Path
    """The recording (absolute path, readable by every worker)."""
    assets: Path
    """The asset library folder (absolute path, readable by every worker)."""
    out: Path
    """The run folder (absolute path, writable by every worker)."""
    format: str = "auto"
    """Input format (see ``assetmap run --format``)."""
    stride: int = 1
    """Use every N-th frame."""
    max_frames: int | None = None
    """Stop after this many frames."""
    poses: str = "refined"
    """``refined`` (the recorded poses refined against the map, as ``assetmap run`` does by
    default), ``recorded``, or ``ground_truth`` (sequence folders only)."""
    resume: bool = True
    """Continue from a checkpoint left in the run folder (by a killed task or batch)."""


def make_jobs(sequences: Sequence[str | Path], assets: str | Path, out_dir: str | Path, format: str = "auto",
              stride: int = 1, max_frames: int | None = None, poses: str = "refined") -> list[SequenceJob]:
    """One job per sequence, named after its folder (or file stem).

    Raises:
        ValueError: no sequences, a missing sequence or library, two sequences with the same name.
    """
    if not sequences:
        raise ValueError("batch: no sequences given")
    check_poses(poses, "batch: ")
    assets = Path(assets).resolve()
    if not (assets / "catalog.json").is_file():
        raise ValueError(f"{assets}: asset catalog not found (build one with `assetmap assets build --out {assets}`)")
    out_dir = Path(out_dir).resolve()
    jobs: list[SequenceJob] = []
    seen: dict[str, Path] = {}
    for seq in sequences:
        seq = Path(seq).resolve()
        if not seq.exists():
            raise ValueError(f"{seq}: no such sequence")
        name = seq.name if seq.is_dir() else seq.stem
        if name in (STATUS_DIR, "summary.json") or name.startswith("."):
            raise ValueError(f"{seq}: a sequence may not be named {name!r}")
        if name in seen:
            raise ValueError(f"{seq} and {seen[name]} would both write {out_dir / name}; rename one")
        seen[name] = seq
        jobs.append(SequenceJob(name, seq, assets, out_dir / name, format, stride, max_frames, poses))
    return jobs


def to_map(jobs: Sequence[SequenceJob], force: bool = False) -> list[SequenceJob]:
    """The jobs a batch maps: all with ``force``, else those whose run folder is not finished."""
    return [j for j in jobs if force or not is_finished(j.out)]


def is_finished(run_dir: str | Path) -> bool:
    """A run folder that a rerun skips: ``map.json`` and ``report.json`` written, no checkpoint left."""
    run_dir = Path(run_dir)
    return (run_dir / "map.json").is_file() and (run_dir / "report.json").is_file() \
        and not (run_dir / checkpoint.NAME).exists()


def refuse_growth(config: MapperConfig) -> None:
    """A batch does not grow its library: its tasks would write one library at once."""
    if config.growth.enabled:
        raise ValueError("batch: library growth is not supported (the tasks would write one library at once); "
                         "grow it with `assetmap run --grow`, then batch with the grown library")


def map_sequence(job: SequenceJob, config: MapperConfig,
                 on_frame: Callable[[FrameReport], None] | None = None,
                 on_open: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Map one sequence into ``job.out`` as ``assetmap run`` does, without the progress bar.

    Mirrors ``commands.pipeline.run_with_progress``: open the source
    (``io.open.open_posed_source``), load the library and its cached retrieval
    index (with the config's embedder backend), build the ``Mapper``,
    :func:`~assetmap.pipeline.run_sequence`. A run folder
    holding a checkpoint is resumed from it when ``job.resume`` (the checkpoint must
    belong to this run: same source, config and library). ``on_open(n)`` is
    told the source's frame count, ``on_frame(report)`` is called after every frame.

    Returns:
        ``{"frames", "objects", "wall_s", "resumed"}``.
    """
    from assetmap import backends
    from assetmap.assets.library import AssetLibrary
    from assetmap.io.open import open_posed_source
    from assetmap.mapper import Mapper
    from assetmap.pipeline import run_sequence
    from assetmap.retrieval.index import Retriever

    t0 = time.perf_counter()
    refuse_growth(config)
    source = open_posed_source(job.sequence, job.poses, job.format, job.stride, job.max_frames)
    config = copy.deepcopy(config)
    config.localization.enabled = job.poses == "refined"
    if on_open is not None:
        on_open(len(source))
    library = AssetLibrary.load(job.assets)
    context = backends.BuildContext(library=library, sequence_dir=job.sequence,
                                    run={"sequence": str(job.sequence), "out": str(job.out)})
    embedder = backends.build("embedder", config.retrieval.embedder, config, context)
    retriever = Retriever.for_library(library, embedder, config=config.retrieval.index)
    mapper = Mapper(config, library, context, retriever=retriever)
    resume = job.resume and (job.out / checkpoint.NAME).is_file()
    result = run_sequence(source, library, config, job.out, resume=resume, on_frame=on_frame, mapper=mapper)
    return {"frames": int(result.timings["frames"]), "objects": len(result.scene.objects),
            "wall_s": time.perf_counter() - t0, "resumed": resume}


def _status_path(job: SequenceJob) -> Path:
    return job.out.parent / STATUS_DIR / f"{job.name}.json"


def _read_or_empty(path: Path) -> dict[str, Any]:
    """A JSON object file's content, or {} when it is missing or unreadable (mid-write on NFS)."""
    try:
        data = read_json(path)
    except ValueError:
        return {}
    return data if isinstance(data, dict) else {}


def run_task(job: SequenceJob, config: MapperConfig, hook: FrameHook | None = None) -> dict[str, Any]:
    """The body of one Ray task: count the attempt, map, keep the status file current."""
    status_path = _status_path(job)
    status = _read_or_empty(status_path)
    status.update(attempt=int(status.get("attempt", 0)) + 1, frames_done=0, frames_total=None,
                  host=socket.gethostname(), pid=os.getpid(), state="running")
    write_json(status_path, status)

    def on_open(n_frames: int) -> None:
        status["frames_total"] = n_frames
        write_json(status_path, status)

    def on_frame(report: FrameReport) -> None:
        status["frames_done"] += 1
        write_json(status_path, status)
        if hook is not None:
            hook(job.name, report)

    out = map_sequence(job, config, on_frame, on_open)
    write_json(status_path, status | {"state": "done"})
    return out | {"attempts": status["attempt"]}


@dataclass
class SequenceOutcome:
    """How one sequence of a batch ended."""

    name: str
    sequence: str
    out: str
    status: Literal["mapped", "skipped", "failed"]
    """``mapped`` now, ``skipped`` (finished by an earlier run), or ``failed`` (after retries)."""
    frames: int | None = None
    objects: int | None = None
    wall_s: float | None = None
    """Time of the task that mapped it (for ``skipped``, the earlier run's mapping wall time), s."""
    attempts: int = 0
    """Tasks started for it (1 + retries; 0 when skipped)."""
    resumed: bool = False
    """The successful attempt continued from a checkpoint."""
    error: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class BatchProgress:
    """A snapshot of a running batch, for a progress bar."""

    total: int
    """Sequences in the batch (skipped ones included)."""
    finished: int = 0
    """Sequences mapped, skipped or failed."""
    fraction: float = 0.0
    """Sequences done, counting the running ones by their share of frames done."""
    frames_done: int = 0
    """Frames mapped by the running and finished tasks of this batch."""
    failed: int = 0


@dataclass
class BatchResult:
    outcomes: list[SequenceOutcome]
    wall_s: float
    summary_path: Path
    counts: dict[str, int] = field(default_factory=dict)


def run_batch(jobs: Sequence[SequenceJob], config: MapperConfig, ray_config: RayConfig | None = None,
              force: bool = False, on_progress: Callable[[BatchProgress], None] | None = None,
              hook: FrameHook | None = None, poll_s: float = 0.5, session: RaySession | None = None) -> BatchResult:
    """Map ``jobs`` in Ray tasks and write ``summary.json`` next to their run folders.

    Needs a running Ray (:func:`~assetmap.batch.cluster.ray_session`) when a sequence is
    left to map, or a ``session`` still starting: it is waited for once the library and
    its index have been checked, so that work overlaps Ray's start-up. Finished run
    folders are skipped, and unfinished ones with a checkpoint resumed, unless ``force``
    (every sequence mapped from its first frame). The library's retrieval index is brought up to
    date first, in Ray tasks over shards of the library, so no two tasks build it.
    ``on_progress`` is called every ``poll_s`` seconds in this process; ``hook`` runs in
    the workers after every frame (it must be picklable).
    """
    from assetmap import backends
    from assetmap.assets.library import AssetLibrary
    from assetmap.batch.cluster import import_ray
    from assetmap.batch.index import ray_embed_assets
    from assetmap.retrieval.index import AssetIndex

    refuse_growth(config)

    ray_config = ray_config or RayConfig()
    if not jobs:
        raise ValueError("run_batch: no sequences")
    out_dirs = {j.out.parent for j in jobs}
    libraries = {j.assets for j in jobs}
    if len(out_dirs) != 1 or len(libraries) != 1:
        raise ValueError("run_batch: all jobs must share one output folder and one library")
    out_dir, assets = out_dirs.pop(), libraries.pop()
    t0 = time.perf_counter()

    outcomes: dict[str, SequenceOutcome] = {}
    todo: list[SequenceJob] = []
    for job in jobs:
        if not force and is_finished(job.out):
            outcomes[job.name] = _skipped(job)
        else:
            todo.append(dataclasses.replace(job, resume=False) if force else job)
    ray = import_ray() if todo else None
    if ray is not None and session is None and not ray.is_initialized():
        raise ValueError("run_batch: Ray is not running (use assetmap.batch.cluster.ray_session)")
    if todo:
        library = AssetLibrary.load(assets)
        embedder = backends.build("embedder", config.retrieval.embedder, config, backends.BuildContext(library=library))
        stale = AssetIndex.stale_reason(library, embedder, config.retrieval.index) is not None  # fresh: not even loaded
        if session is not None:
            session.wait()
        if stale:
            AssetIndex.update_cache(library, embedder, config.retrieval.index, embed_many=ray_embed_assets(ray_config))
    pending: dict[Any, SequenceJob] = {}
    if todo:
        task = ray.remote(run_task).options(**ray_config.task_options())
        config_ref = ray.put(config)
        for job in todo:
            write_json(_status_path(job), {"attempt": 0, "frames_done": 0, "state": "queued"})
            pending[task.remote(job, config_ref, hook)] = job
    log.info("batch: %d sequences to map, %d finished before", len(todo), len(jobs) - len(todo))

    finished_frames = 0

    def report_progress() -> None:
        running = [_read_or_empty(_status_path(j)) for j in pending.values()]
        on_progress(BatchProgress(
            total=len(jobs), finished=len(outcomes),
            fraction=len(outcomes) + sum(_share(s) for s in running),
            frames_done=finished_frames + sum(int(s.get("frames_done", 0)) for s in running),
            failed=sum(o.status == "failed" for o in outcomes.values())))

    while pending:
        done, _ = ray.wait(list(pending), num_returns=1, timeout=poll_s)
        for ref in done:
            job = pending.pop(ref)
            outcomes[job.name] = _collect(ray, ref, job)
            finished_frames += outcomes[job.name].frames or 0
        if on_progress is not None and pending:
            report_progress()
    if on_progress is not None:
        report_progress()

    ordered = [outcomes[j.name] for j in jobs]
    wall = time.perf_counter() - t0
    counts = {k: sum(o.status == k for o in ordered) for k in ("mapped", "skipped", "failed")}
    summary_path = write_json(out_dir / "summary.json", {
        "schema": SUMMARY_SCHEMA,
        "assets": str(assets),
        "ray": {"address": ray_config.address, "cpus_per_task": ray_config.cpus_per_task,
                "memory_gb_per_task": ray_config.memory_gb_per_task, "max_retries": ray_config.max_retries,
                "cluster_cpus": None if ray is None else ray.cluster_resources().get("CPU")},
        "wall_s": wall,
        "counts": counts,
        "sequences": [o.to_dict() for o in ordered],
    })
    return BatchResult(ordered, wall, summary_path, counts)


def _share(status: dict[str, Any]) -> float:
    """Fraction of a running task's frames done (0 until its source is open)."""
    total = status.get("frames_total")
    return min(1.0, int(status.get("frames_done", 0)) / total) if total else 0.0


def _skipped(job: SequenceJob) -> SequenceOutcome:
    report = _read_or_empty(job.out / "report.json")
    timings = _read_or_empty(job.out / "timings.json")
    return SequenceOutcome(job.name, str(job.sequence), str(job.out), "skipped", frames=report.get("frames"),
                           objects=report.get("objects"), wall_s=timings.get("wall_s"))


def _collect(ray, ref, job: SequenceJob) -> SequenceOutcome:
    """The outcome of a finished task: its summary, or its error after Ray's retries."""
    base = {"name": job.name, "sequence": str(job.sequence), "out": str(job.out)}
    try:
        out = ray.get(ref)
    except ray.exceptions.RayError as e:
        cause = getattr(e, "cause", None)
        message = f"{type(cause).__name__}: {cause}" if isinstance(cause, Exception) \
            else f"{type(e).__name__}: {str(e).strip().splitlines()[0] if str(e).strip() else ''}"
        attempts = int(_read_or_empty(_status_path(job)).get("attempt", 0))
        log.warning("batch: %s failed after %d attempts: %s", job.name, attempts, message)
        write_json(_status_path(job), _read_or_empty(_status_path(job)) | {"state": "failed", "error": message})
        return SequenceOutcome(**base, status="failed", attempts=attempts, error=message)
    return SequenceOutcome(**base, status="mapped", frames=out["frames"], objects=out["objects"],
                           wall_s=out["wall_s"], attempts=out["attempts"], resumed=out["resumed"])
