"""Connecting to Ray and the resources every assetmap task asks for.

Without an address a local Ray starts in this process (quiet, no dashboard) and stops
when the work is done; ``"auto"`` joins the cluster of a ``ray start`` on this machine,
``"ray://head:10001"`` a remote one through Ray Client. Ray is imported only here and
in the modules that submit tasks: it is the optional ``scale`` extra.
"""

from __future__ import annotations

import importlib.util
import inspect
import logging
import os
import signal
import socket
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from assetmap.parallel import WORKERS_ENV

log = logging.getLogger(__name__)

#: Environment variables that size the thread pools of OpenMP (Open3D, FAISS) and BLAS,
#: and the processes a task's slot fits are shared among.
THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", WORKERS_ENV)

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


class RaySession:
    """Ray connected as ``config`` says, started in a background thread.

    Starting a local Ray takes seconds (its processes start and register with each
    other), so the caller goes on with its own set-up meanwhile and calls :meth:`wait`
    when it needs Ray; :meth:`close` stops what was started. A Ray already initialised in
    this process (a test fixture, a notebook) is used as it is and left running.

        session = RaySession(RayConfig())   # returns at once
        ...                                  # load the library, check the index
        ray = session.wait()
        ...
        session.close()

    A local Ray is a head node for this process alone: no autoscaler monitor (it has
    nothing to scale) and no log monitor (worker output is not streamed to the driver);
    those two processes cost about 1.8 CPU-seconds to start, and the monitor takes a
    second to stop. Ray's processes are started from the session's thread, which lives
    until :meth:`close`: Linux ties a child's parent-death signal to the thread that
    started it. Until :meth:`wait`, this process's environment holds the tasks'
    thread-pool sizes (the raylet inherits them), so a library this process loads in the
    meantime sizes its own pools from them: harmless for a driver that only reads the
    library and assembles index rows.
    """

    def __init__(self, config: RayConfig) -> None:
        config.validate()
        self.config = config
        if importlib.util.find_spec("ray") is None:
            raise ValueError(INSTALL_HINT)
        self.ray = sys.modules.get("ray")  # imported (0.6 s) on the session's thread unless it is already
        self._ready = threading.Event()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._node = None
        self._thread: threading.Thread | None = None
        self._saved_env: dict[str, str | None] = {}
        self.address = None
        if self.ray is not None and self.ray.is_initialized():
            self._ready.set()
            return
        # Inside a Ray job (`ray job submit`, a KubeRay RayJob) RAY_ADDRESS names the job's cluster.
        self.address = config.address or os.environ.get("RAY_ADDRESS") or None
        # A local Ray's workers are started by its raylet, which inherits this environment.
        # The calling thread restores it in wait(): the environment is never written while
        # the session's thread starts processes.
        worker_env = config.thread_env() if self.address is None else {}
        self._saved_env = {name: os.environ.get(name) for name in worker_env}
        os.environ.update(worker_env)
        self._worker_env = worker_env
        _install_sigterm_exit()
        self._thread = threading.Thread(target=self._run, name="ray-start", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            ray = self.ray = import_ray()
            self._node = _connect(ray, self.config, self.address)
        except BaseException as e:  # handed to wait()
            self._error = e
            self._ready.set()
            return
        self._ready.set()
        self._stop.wait()
        ray.shutdown()
        if self._node is not None:
            self._node.kill_all_processes(check_alive=False, allow_graceful=True)

    @property
    def ready(self) -> bool:
        """Whether Ray is up (or failed to start): :meth:`wait` returns at once."""
        return self._ready.is_set()

    def wait(self):
        """The ``ray`` module once Ray is up; ValueError when it could not start or no node
        can hold a task."""
        global _local_worker_env
        self._ready.wait()
        self._restore_env()
        if self._error is not None:
            error, self._error = self._error, None
            self.close()
            if isinstance(error, ConnectionError):
                raise ValueError(f"cannot connect to the Ray cluster at {self.address!r}: {error}") from None
            raise error
        if self._thread is not None:
            _local_worker_env = self._worker_env or None
        check_fits(self.config, self.ray)
        return self.ray

    def close(self) -> None:
        """Stop the Ray this session started (after it finished starting); idempotent."""
        global _local_worker_env
        if self._thread is None:
            return
        self._ready.wait()
        self._restore_env()
        self._stop.set()
        self._thread.join()
        self._thread = None
        _local_worker_env = None

    def _restore_env(self) -> None:
        """Put back the thread variables set for the raylet (once)."""
        for name, value in self._saved_env.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        self._saved_env = {}

    def __enter__(self) -> RaySession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@contextmanager
def ray_session(config: RayConfig) -> Iterator[Any]:
    """Ray connected as ``config`` says, for the duration of the ``with`` block.

    A Ray already initialised in this process is used as it is and left running; one
    started here (see :class:`RaySession`) is shut down at the end. The tasks' resource
    requests are checked against the nodes, so a task that no node can hold is a clear
    ValueError instead of a batch that waits forever.
    """
    with RaySession(config) as session:
        yield session.wait()


def _connect(ray, config: RayConfig, address: str | None):
    """Connect this process to Ray: the local head node it started (to stop later), or None."""
    common: dict[str, Any] = {"logging_level": logging.WARNING, "log_to_driver": False}
    with _quiet_thread_warning():
        if address is not None:
            _check_reachable(address)
            ray.init(address=address, include_dashboard=False, **common)
            log.info("joined Ray at %s", address)
            return None
        cpus = config.local_cpus or os.cpu_count() or 1
        store = config.local_object_store_mb * 2**20
        node = _start_local_node(cpus, store)
        if node is None:  # a Ray without the node API used here: a plain local ray.init
            ray.init(num_cpus=cpus, object_store_memory=store, include_dashboard=False, **common)
        else:
            try:
                ray.init(address=node.address, **common)
            except BaseException:
                node.kill_all_processes(check_alive=False, allow_graceful=False)
                raise
    log.info("started a local Ray (%d CPUs)", cpus)
    return node


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """ConnectionError unless something accepts connections at a ``HOST:PORT`` address
    (``ray://HOST:PORT`` too): Ray retries a dead cluster address for minutes. ``auto``
    and other forms are left to Ray."""
    target = address.split("://", 1)[-1].rstrip("/")
    host, sep, port = target.rpartition(":")
    if not sep or not port.isdigit():
        return
    try:
        with socket.create_connection((host.strip("[]") or "127.0.0.1", int(port)), timeout=timeout_s):
            pass
    except OSError as e:
        raise ConnectionError(f"nothing accepts connections there ({e})") from None


def _start_local_node(cpus: int, object_store_bytes: int):
    """A head node without autoscaler monitor and log monitor, or None when this Ray's
    internal node API is not the one this was written against (Ray 2.61)."""
    try:
        from ray._private.node import Node
        from ray._private.parameter import RayParams
    except ImportError as e:
        log.debug("ray.init starts the local Ray: %s", e)
        return None
    params_ok = {"no_monitor", "include_log_monitor"} <= set(inspect.signature(RayParams).parameters)
    node_ok = {"head", "shutdown_at_exit", "spawn_reaper", "ray_init_cluster"} <= set(inspect.signature(Node).parameters)
    if not (params_ok and node_ok):
        log.debug("ray.init starts the local Ray: this Ray's RayParams/Node differ from Ray 2.61's")
        return None
    params = RayParams(num_cpus=cpus, object_store_memory=object_store_bytes, include_dashboard=False,
                       no_monitor=True, include_log_monitor=False)
    # spawn_reaper: on Linux the processes die with this thread (the kernel's parent-death
    # signal); elsewhere a reaper process stops them if this process dies.
    return Node(params, head=True, shutdown_at_exit=False, spawn_reaper=True, ray_init_cluster=True)


def _install_sigterm_exit() -> None:
    """SIGTERM exits through the interpreter (so Ray is shut down at exit), as ``ray.init``
    arranges when called from the main thread; a handler already set is kept."""
    if threading.current_thread() is threading.main_thread() \
            and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))


@contextmanager
def _quiet_thread_warning() -> Iterator[None]:
    """Drop ``ray.init``'s warning that a non-main thread sets no SIGTERM handler (the
    session installed one on the main thread)."""
    logger = logging.getLogger("ray._private.worker")

    def dropped(record: logging.LogRecord) -> bool:
        return "SIGTERM handler is not set" not in record.getMessage()

    logger.addFilter(dropped)
    try:
        yield
    finally:
        logger.removeFilter(dropped)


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
