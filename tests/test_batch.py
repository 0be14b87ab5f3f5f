"""Scale-out on Ray: a batch of sequences maps exactly what serial runs map; a killed task
is retried and resumes; a rerun skips finished runs; the sharded index is the serial one."""

from __future__ import annotations

import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest

from assetmap.batch.cluster import THREAD_VARIABLES, RayConfig
from assetmap.batch.sequences import is_finished, make_jobs

FRAMES = 12
SEEDS = (0, 1, 2)
DRIVER_THREADS = {name: os.environ.get(name) for name in THREAD_VARIABLES}  # before any Ray starts


# -- without Ray ----------------------------------------------------------------------------


def test_jobs_are_named_after_their_sequences_and_clashes_are_refused(tmp_path, library_dir):
    a, b = tmp_path / "x" / "office", tmp_path / "y" / "office"
    a.mkdir(parents=True)
    b.mkdir(parents=True)
    jobs = make_jobs([a], library_dir, tmp_path / "out", stride=2)
    assert [(j.name, j.out, j.stride) for j in jobs] == [("office", (tmp_path / "out" / "office").resolve(), 2)]
    assert jobs[0].sequence.is_absolute() and jobs[0].assets.is_absolute()
    with pytest.raises(ValueError, match="both write"):
        make_jobs([a, b], library_dir, tmp_path / "out")
    with pytest.raises(ValueError, match="no such sequence"):
        make_jobs([tmp_path / "missing"], library_dir, tmp_path / "out")
    with pytest.raises(ValueError, match="catalog not found"):
        make_jobs([a], tmp_path, tmp_path / "out")
    with pytest.raises(ValueError, match="no sequences"):
        make_jobs([], library_dir, tmp_path / "out")
    assert jobs[0].poses == "refined"  # as `assetmap run`
    from assetmap.batch.sequences import run_batch
    from assetmap.config import MapperConfig

    grow = MapperConfig()
    grow.growth.enabled = True
    with pytest.raises(ValueError, match="growth is not supported"):
        run_batch(jobs, grow)
    with pytest.raises(ValueError, match="--poses"):
        make_jobs([a], library_dir, tmp_path / "out", poses="odometry")


def test_a_run_is_finished_with_its_map_and_report_and_no_checkpoint(tmp_path):
    assert not is_finished(tmp_path)
    (tmp_path / "map.json").write_text("{}")
    assert not is_finished(tmp_path)
    (tmp_path / "report.json").write_text("{}")
    assert is_finished(tmp_path)
    (tmp_path / "checkpoint.npz").write_bytes(b"")
    assert not is_finished(tmp_path)  # a killed run: resumed, not skipped


def test_task_options_carry_resources_retries_and_threads(monkeypatch):
    from assetmap.batch import cluster

    monkeypatch.setattr(cluster, "_local_worker_env", None)  # a cluster: workers need the variables
    opts = RayConfig(cpus_per_task=2, memory_gb_per_task=1.5, max_retries=3).task_options()
    assert opts["num_cpus"] == 2 and opts["memory"] == int(1.5 * 2**30) and opts["max_retries"] == 3
    assert opts["retry_exceptions"] == [OSError]  # bad input (ValueError) is not retried
    assert opts["runtime_env"]["env_vars"] == {name: "2" for name in THREAD_VARIABLES}
    assert RayConfig(cpus_per_task=0.5).task_options()["runtime_env"]["env_vars"]["OMP_NUM_THREADS"] == "1"
    # A local Ray started with one thread per worker: no runtime environment for 1-CPU tasks.
    monkeypatch.setattr(cluster, "_local_worker_env", RayConfig().thread_env())
    assert "runtime_env" not in RayConfig().task_options()
    assert RayConfig(cpus_per_task=2).task_options()["runtime_env"]["env_vars"]["MKL_NUM_THREADS"] == "2"
    with pytest.raises(ValueError, match="cpus_per_task"):
        RayConfig(cpus_per_task=0).validate()


def test_a_dead_cluster_address_is_a_clear_error_at_once():
    """Ray retries an address nothing listens at for minutes; the session refuses it at
    once (ValueError in ``wait``, from this ConnectionError) and never calls ``ray.init``."""
    import socket
    import time
    from types import SimpleNamespace

    from assetmap.batch import cluster

    calls = []
    fake = SimpleNamespace(init=lambda **kw: calls.append(kw))
    t = time.perf_counter()
    with pytest.raises(ConnectionError, match="nothing accepts connections"):
        cluster._connect(fake, RayConfig(address="127.0.0.1:1"), "127.0.0.1:1")
    assert calls == [] and time.perf_counter() - t < 5.0
    with socket.socket() as server:  # something listening: the address goes on to Ray
        server.bind(("127.0.0.1", 0))
        server.listen(1)
        address = f"ray://127.0.0.1:{server.getsockname()[1]}"
        cluster._connect(fake, RayConfig(address=address), address)
    assert [c["address"] for c in calls] == [address]
    cluster._check_reachable("auto")  # not HOST:PORT: left to Ray


SESSION_CHECK = """
import os, psutil
from assetmap.batch.cluster import THREAD_VARIABLES, RayConfig, RaySession
session = RaySession(RayConfig(local_cpus=2, memory_gb_per_task=0.5))
ready_at_once = session.ready
ray = session.wait()
env = {n: os.environ.get(n) for n in THREAD_VARIABLES}
worker_env = ray.get(ray.remote(lambda: os.environ.get("OPENBLAS_NUM_THREADS")).remote())
children = [" ".join(p.cmdline()) for p in psutil.Process().children(recursive=True)]
session.close()
print(repr(dict(ready_at_once=ready_at_once, env=env, worker_env=worker_env,
                monitor=any("monitor.py" in c for c in children),
                raylet=any("raylet" in c for c in children), initialized=ray.is_initialized(),
                left=[p.pid for p in psutil.Process().children(recursive=True) if p.is_running()])))
"""


@pytest.mark.slow
def test_a_local_ray_starts_in_the_background_without_monitors_and_stops_cleanly():
    """`RaySession` returns before Ray is up (the caller's set-up overlaps the start); the
    local head node runs no autoscaler or log monitor; close() stops every process."""
    import ast
    import subprocess
    import sys

    pytest.importorskip("ray")
    env = {k: v for k, v in os.environ.items() if k not in THREAD_VARIABLES and k != "RAY_ADDRESS"}
    out = subprocess.run([sys.executable, "-c", SESSION_CHECK], capture_output=True, text=True, env=env,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    r = ast.literal_eval(out.stdout.strip().splitlines()[-1])
    assert not r["ready_at_once"]  # RaySession returned before Ray was up
    assert r["raylet"] and not r["monitor"]  # the log monitor is log_monitor.py: also matched
    assert r["worker_env"] == "1"  # workers get one BLAS thread per CPU of a task
    assert r["env"] == {n: None for n in THREAD_VARIABLES}  # the driver's environment is restored
    assert not r["initialized"] and r["left"] == []
    assert "SIGTERM handler is not set" not in out.stderr


def _library_of(library, n: int, root: Path):
    """An on-disk library of the first ``n`` assets of ``library`` (added to what ``root`` holds)."""
    from assetmap.assets.library import AssetLibrary

    lib = AssetLibrary.create(root)
    for a in list(library)[:n]:
        lib.add_mesh(a.asset_id, library.mesh(a.asset_id), a.category, a.label, library.entry(a.asset_id)["params"],
                     source="test", save=False)
    lib.save()
    return AssetLibrary.load(root)


# -- on a local Ray with 2 CPUs -------------------------------------------------------------


@pytest.fixture(scope="module")
def ray_cluster():
    pytest.importorskip("ray")
    from assetmap.batch.cluster import ray_session

    with ray_session(RayConfig(local_cpus=2, memory_gb_per_task=1.0)) as ray:
        yield ray


@pytest.fixture(scope="module")
def sequences(synth_sequence):
    return [synth_sequence("small_office", seed=s, frames=FRAMES) for s in SEEDS]


@pytest.fixture(scope="module")
def serial_runs(sequences, library_dir, tmp_path_factory):
    """Each sequence mapped by `assetmap run` (absolute paths, as the batch passes them)."""
    from assetmap.cli import main

    out = tmp_path_factory.mktemp("serial")
    for seq in sequences:
        assert main(["run", str(seq.resolve()), "--assets", str(library_dir.resolve()),
                     "--out", str(out / seq.name)]) == 0
    return out


@pytest.fixture(scope="module")
def batch_run(ray_cluster, sequences, library_dir, serial_runs, tmp_path_factory):
    from assetmap.batch.sequences import run_batch
    from assetmap.config import preset

    out = tmp_path_factory.mktemp("batch")
    progress = []
    result = run_batch(make_jobs(sequences, library_dir, out), preset("default"),
                       RayConfig(memory_gb_per_task=1.0), on_progress=progress.append, poll_s=0.2)
    return out, result, progress


@pytest.mark.slow
def test_workers_run_with_one_thread_per_cpu(ray_cluster):
    def threads() -> dict:  # nested: Ray pickles it by value (workers cannot import this module)
        return {name: os.environ.get(name) for name in THREAD_VARIABLES}

    ray = ray_cluster
    for cpus in (1, 2):
        options = RayConfig(cpus_per_task=cpus, memory_gb_per_task=0.5).task_options()
        assert ray.get(ray.remote(threads).options(**options).remote()) == {n: str(cpus) for n in THREAD_VARIABLES}
    assert threads() == DRIVER_THREADS  # the driver's own environment is left as it was


@pytest.mark.slow
def test_batch_maps_exactly_what_serial_runs_map(batch_run, sequences, serial_runs):
    out, result, progress = batch_run
    assert result.counts == {"mapped": 3, "skipped": 0, "failed": 0}
    objects = 0
    for seq, outcome in zip(sequences, result.outcomes, strict=True):
        assert outcome.name == seq.name and outcome.status == "mapped" and outcome.attempts == 1
        serial, batch = serial_runs / seq.name, out / seq.name
        for name in ("map.json", "report.json", "config.json", "map.usda", "slots.npz"):
            assert (batch / name).read_bytes() == (serial / name).read_bytes(), name
        assert outcome.objects == json.loads((serial / "report.json").read_text())["objects"]
        objects += outcome.objects
    assert objects > 0  # the maps compared are not empty
    summary = json.loads((out / "summary.json").read_text())
    assert summary["schema"] == "assetmap.batch/1" and summary["counts"]["mapped"] == 3
    assert [s["name"] for s in summary["sequences"]] == [s.name for s in sequences]
    assert summary["ray"]["cluster_cpus"] == 2
    # The progress bar moved through the batch and ended complete.
    fractions = [p.fraction for p in progress]
    assert fractions == sorted(fractions) and len(set(fractions)) > 2
    assert progress[-1].finished == 3 and progress[-1].fraction == 3.0
    assert max(p.frames_done for p in progress) == 3 * FRAMES


@pytest.mark.slow
def test_a_killed_task_is_retried_and_resumes_to_the_same_map(ray_cluster, sequences, library_dir, serial_runs,
                                                               tmp_path):
    from assetmap.batch.sequences import run_batch
    from assetmap.config import preset

    marker = tmp_path / "killed-once"
    victim = sequences[1].name

    def kill_worker_once(name, report):
        # The first attempt dies mid-run, after a checkpoint (every 4 frames) was written.
        if name == victim and report.index >= 6 and not marker.exists():
            marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)

    cfg = preset("default")
    cfg.checkpoint_every = 4
    result = run_batch(make_jobs([sequences[1]], library_dir, tmp_path / "out"), cfg,
                       RayConfig(memory_gb_per_task=1.0, max_retries=1), hook=kill_worker_once)
    (outcome,) = result.outcomes
    assert marker.exists()
    assert outcome.status == "mapped", outcome.error
    assert outcome.attempts == 2 and outcome.resumed
    run = tmp_path / "out" / victim
    assert is_finished(run)
    assert (run / "map.json").read_bytes() == (serial_runs / victim / "map.json").read_bytes()


@pytest.mark.slow
def test_rerun_skips_finished_runs_and_reports_a_bad_sequence(batch_run, sequences, library_dir, tmp_path):
    from assetmap.cli import main

    out = tmp_path / "rerun"
    shutil.copytree(batch_run[0], out)  # keeps the mtimes; the other tests keep their copy
    stamps = {s.name: (out / s.name / "map.json").stat().st_mtime_ns for s in sequences}
    # Every run finished: nothing is submitted, Ray is not even asked.
    from assetmap.batch.sequences import run_batch
    from assetmap.config import preset

    again = run_batch(make_jobs(sequences, library_dir, out), preset("default"))
    assert again.counts == {"mapped": 0, "skipped": 3, "failed": 0}
    assert json.loads((out / "summary.json").read_text())["ray"]["cluster_cpus"] is None
    broken = tmp_path / "seqs" / "broken"
    broken.mkdir(parents=True)
    (broken / "sequence.json").write_text("{not json")
    args = ["batch", *map(str, sequences), str(broken), "--assets", str(library_dir), "--out", str(out),
            "--memory-gb-per-task", "1"]
    assert main(args) == 1  # one sequence failed
    summary = json.loads((out / "summary.json").read_text())
    by_name = {s["name"]: s for s in summary["sequences"]}
    assert summary["counts"] == {"mapped": 0, "skipped": 3, "failed": 1}
    for s in sequences:
        assert by_name[s.name]["status"] == "skipped" and by_name[s.name]["objects"] is not None
        assert (out / s.name / "map.json").stat().st_mtime_ns == stamps[s.name]  # not rewritten
    bad = by_name["broken"]
    assert bad["status"] == "failed" and bad["attempts"] == 1  # bad input is not retried
    assert "ValueError" in bad["error"] and "broken" in bad["error"]


@pytest.mark.slow
def test_sharded_index_equals_the_serial_one_and_refreshes_only_changes(ray_cluster, library, tmp_path):
    from assetmap.batch.index import ray_embed_assets
    from assetmap.retrieval import AssetIndex, IndexConfig, make_embedder

    subset = _library_of(library, 7, tmp_path / "lib")
    emb, cfg = make_embedder("geometric"), IndexConfig()
    serial = AssetIndex.build(subset, emb, cfg)
    seen: list[str] = []
    sharded = AssetIndex.build(subset, emb, cfg, on_asset=seen.append,
                               embed_many=ray_embed_assets(RayConfig(memory_gb_per_task=1.0), shard_size=2))
    assert sorted(seen) == sorted(serial.asset_ids)
    assert sharded.asset_ids == serial.asset_ids and sharded.categories == serial.categories
    assert np.array_equal(sharded.row_asset, serial.row_asset)
    assert sharded.vectors.tobytes() == serial.vectors.tobytes()  # bit for bit
    assert sharded.mesh_hashes == serial.mesh_hashes and sharded.meta == serial.meta

    # Refreshing through Ray embeds only the asset that is new to the index.
    bigger = _library_of(library, 8, tmp_path / "lib")
    update = serial.refresh(bigger, emb, embed_many=ray_embed_assets(RayConfig(memory_gb_per_task=1.0)))
    assert update.embedded == [list(library)[7].asset_id] and len(update.reused) == 7
    full = AssetIndex.build(bigger, emb, cfg)
    assert update.index.vectors.tobytes() == full.vectors.tobytes() and update.index.asset_ids == full.asset_ids


@pytest.mark.slow
def test_index_cli_with_ray_writes_the_serial_index(ray_cluster, library, tmp_path):
    from assetmap.cli import main
    from assetmap.retrieval import AssetIndex, make_embedder

    lib = _library_of(library, 5, tmp_path / "lib")
    assert main(["index", "build", str(lib.root), "--ray", "--shard-size", "2", "--memory-gb-per-task", "1"]) == 0
    cached = AssetIndex.load(lib.root, "geometric")
    serial = AssetIndex.build(lib, make_embedder("geometric"))
    assert cached.asset_ids == serial.asset_ids and cached.vectors.tobytes() == serial.vectors.tobytes()
