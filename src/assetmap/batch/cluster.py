"""Connecting to Ray and the resources every assetmap task asks for.

Without an address a local Ray starts in this process (quiet, no dashboard) and stops
when the work is done; ``"auto"`` joins the cluster of a ``ray start`` on this machine,
``"ray://head:10001"`` a remote one through Ray Client. Ray is imported only here and
in the modules that submit tasks: it is the optional ``scale`` extra.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

log = logging.getLogger(__name__)

#: Environment variables that size the thread pools of OpenMP (Open3D, FAISS) and BLAS.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")

INSTALL_HINT = "Ray is not installed: pip install 'assetmap[scale]'"


@dataclass
class RayConfig:
    """Where the tasks run and what each one reserves."""

    address: str | None = None
    """Ray cluster: None starts a local Ray in this process (or joins $RAY_ADDRESS when set, as
    inside a Ray job); ``auto`` joins the ``ray start`` cluster of this machine;
    ``ray://HOST:10001`` a remote cluster (Ray Client)."""
    local_cpus: int | None = None
    """CPUs of the local Ray (None: all of this machine's); ignored with an address."""
    local_object_store_mb: int = 512
    """Object store of the local Ray, MiB (results are small: per-run summaries, index rows)."""
    cpus_per_task: float = 1.0
    """CPUs each task reserves; its OpenMP/BLAS thread pools get as many threads (at least 1)."""
    memory_gb_per_task: float = 2.0
    """Memory each task reserves, GiB (`assetmap run` of a 40-frame synthetic sequence peaks
    near 0.55 GB; long real recordings need more). Ray starts no more tasks on a node than
    its memory holds."""
    max_retries: int = 2
    """Retries of a task whose worker died (killed, out of memory, node lost) or that raised
    an OSError (shared storage); bad input (ValueError) is reported at once, not retried."""

    def validate(self) -> None:
        """ValueError on a request no scheduler can meet."""
        if self.cpus_per_task <= 0:
            raise ValueError(f"RayConfig.cpus_per_task must be positive, got {self.cpus_per_task}")
        if self.memory_gb_per_task <= 0:
            raise ValueError(f"RayConfig.memory_gb_per_task must be positive, got {self.memory_gb_per_task}")
        if self.max_retries < 0:
            raise ValueError(f"RayConfig.max_retries must be >= 0, got {self.max_retries}")

    @property
    def threads_per_task(self) -> int:
        return max(1, int(self.cpus_per_task))

    def thread_env(self) -> dict[str, str]:
        """The thread-pool variables of a task's worker process."""
        return {name: str(self.threads_per_task) for name in THREAD_VARIABLES}

    def task_options(self) -> dict[str, Any]:
        """``.options(...)`` of every assetmap task: resources, retries, thread pools.

        A worker process sizes its thread pools once, at start, from its environment: the
        task's runtime environment sets it, except on a local Ray that
        :func:`ray_session` started with these variables already in every worker's
        environment (a runtime environment would start new workers, about 1.5 s).
        """
        options: dict[str, Any] = {
            "num_cpus": self.cpus_per_task,
            "memory": int(self.memory_gb_per_task * 2**30),
            "max_retries": self.max_retries,
            "retry_exceptions": [OSError],
        }
        if _local_worker_env != self.thread_env():
            options["runtime_env"] = {"env_vars": self.thread_env()}
        return options


# The thread variables every worker of the local Ray started by ray_session inherits (None:
# no such Ray). Ray itself is process-wide state; this records how it was started.
_local_worker_env: dict[str, str] | None = None


def import_ray():
    """The ``ray`` module, or a ValueError with the install hint."""
    try:
        import ray
    except ImportError:
        raise ValueError(INSTALL_HINT) from None
    return ray


@contextmanager
def ray_session(config: RayConfig) -> Iterator[Any]:
    """Ray connected as ``config`` says, for the duration of the ``with`` block.

    A Ray already initialised in this process (a test fixture, a notebook) is used as it
    is and left running; one started here is shut down at the end. The tasks' resource
    requests are checked against the nodes, so a task that no node can hold is a clear
    ValueError instead of a batch that waits forever.
    """
    global _local_worker_env
    config.validate()
    ray = import_ray()
    started = False
    if not ray.is_initialized():
        # Inside a Ray job (`ray job submit`, a KubeRay RayJob) RAY_ADDRESS names the job's cluster.
        address = config.address or os.environ.get("RAY_ADDRESS") or None
        kwargs: dict[str, Any] = {"include_dashboard": False, "logging_level": logging.WARNING,
                                  "log_to_driver": False}
        if address is None:
            kwargs.update(num_cpus=config.local_cpus or os.cpu_count() or 1,
                          object_store_memory=config.local_object_store_mb * 2**20)
        else:
            kwargs["address"] = address
        # A local Ray's workers are forked from its raylet, which inherits this environment.
        worker_env = config.thread_env() if address is None else {}
        saved = {name: os.environ.get(name) for name in worker_env}
        os.environ.update(worker_env)
        try:
            ray.init(**kwargs)
        except ConnectionError as e:
            raise ValueError(f"cannot connect to the Ray cluster at {address!r}: {e}") from None
        finally:
            for name, value in saved.items():
                if value is None:
                    os.environ.pop(name, None)
                else:
                    os.environ[name] = value
        started = True
        _local_worker_env = worker_env or None
        log.info("started Ray %s", "locally" if address is None else f"at {address}")
    try:
        check_fits(config, ray)
        yield ray
    finally:
        if started:
            ray.shutdown()
            _local_worker_env = None


def check_fits(config: RayConfig, ray) -> None:
    """ValueError when no alive node has the CPUs and memory one task asks for."""
    nodes = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive", False)]
    need_mem = config.memory_gb_per_task * 2**30
    if not any(r.get("CPU", 0) >= config.cpus_per_task and r.get("memory", 0) >= need_mem for r in nodes):
        best = max(nodes, key=lambda r: r.get("CPU", 0), default={})
        raise ValueError(
            f"no Ray node can hold a task of {config.cpus_per_task:g} CPUs and {config.memory_gb_per_task:g} GiB "
            f"(largest node: {best.get('CPU', 0):g} CPUs, {best.get('memory', 0) / 2**30:.1f} GiB); "
            "lower --cpus-per-task / --memory-gb-per-task")
