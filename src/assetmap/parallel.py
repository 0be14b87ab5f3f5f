"""Work shared among processes forked from this one, for CPU-bound Python that holds the GIL.

The slot fits are numpy on arrays of a few thousand elements: interpreter-bound, so
threads gain nothing (measured: 8 % with two threads on two cores). A forked child
inherits the whole mapper (library, models, world volume) for free, computes its share
and sends the results back through a pipe. Each item's result must not depend on the
process that computes it (fits are seeded per slot), so the results are the serial ones.

A child that fails in any way (an exception, a crash, a hang past the deadline) costs
time, never results: its share is computed again here, where an exception reaches the
caller as it would in a serial run.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import pickle
import select
import signal
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")

MAX_AUTO_WORKERS = 4
"""Processes ``workers=0`` (auto) uses at most."""
WORKERS_ENV = "ASSETMAP_FIT_WORKERS"
"""Where set, what ``workers=0`` (auto) means: a Ray batch task's worker has it set to the
CPUs the task reserved."""
DEADLINE_FACTOR = 4.0
"""A child gets this many times the parent's own share time (at least ``MIN_DEADLINE_S``)."""
MIN_DEADLINE_S = 30.0


def can_fork() -> bool:
    """Forking is used on Linux only (macOS' system libraries are not fork-safe)."""
    return hasattr(os, "fork") and sys.platform.startswith("linux")


def resolve_workers(workers: int) -> int:
    """Processes for ``workers`` (0: ``$ASSETMAP_FIT_WORKERS`` where set, else the CPUs
    this process may use, at most ``MAX_AUTO_WORKERS``); 1 where forking is unavailable."""
    if workers < 0:
        raise ValueError(f"workers must be >= 0 (0: auto), got {workers}")
    if not can_fork():
        return 1
    if workers == 0:
        env = os.environ.get(WORKERS_ENV, "")
        if env.strip().isdigit() and int(env) >= 1:
            return int(env)
        return max(1, min(MAX_AUTO_WORKERS, len(os.sched_getaffinity(0))))
    return workers


def fork_map(fn: Callable[[T], R], items: Sequence[T], workers: int,
             cost: Callable[[T], float] | None = None) -> list[R]:
    """``[fn(x) for x in items]``, shared among ``workers`` processes (this one included).

    The processes take the items one at a time from a shared queue, the largest ``cost``
    first, so none idles while another has a backlog. Serial for one worker, one item,
    or no fork.
    """
    items = list(items)
    n = min(resolve_workers(workers), len(items))
    if n <= 1:
        return [fn(x) for x in items]
    queue = _Queue(sorted(range(len(items)), key=lambda i: (-cost(items[i]), i)) if cost is not None
                   else range(len(items)))
    children = []
    try:
        for _ in range(n - 1):
            children.append(_spawn(fn, items, queue))
        t = time.perf_counter()
        results: dict[int, R] = dict(_drain(fn, items, queue))
        deadline = time.monotonic() + max(MIN_DEADLINE_S, DEADLINE_FACTOR * (time.perf_counter() - t))
        for child in children:
            got = _collect(child, deadline)
            if got is None:
                log.warning("a fitting worker failed: the items it took are computed here")
            else:
                results.update(got)
    finally:
        for child in children:
            _reap(child)
    for i in range(len(items)):  # a failed child's items
        if i not in results:
            results[i] = fn(items[i])
    return [results[i] for i in range(len(items))]


class _Queue:
    """Item indices in the order they are to be taken, and the next one's position in
    memory the forked processes share."""

    def __init__(self, order) -> None:
        ctx = multiprocessing.get_context("fork")
        self.order = list(order)
        self._next = ctx.RawValue("q", 0)
        self._lock = ctx.Lock()

    def take(self) -> int | None:
        """The next item's index, or None when none is left (or the queue is stuck: a
        process died holding it; whatever is left is computed by the caller)."""
        if not self._lock.acquire(timeout=MIN_DEADLINE_S):
            return None
        try:
            k = self._next.value
            if k >= len(self.order):
                return None
            self._next.value = k + 1
        finally:
            self._lock.release()
        return self.order[k]


def _drain(fn: Callable[[T], R], items: Sequence[T], queue: _Queue):
    """(index, result) for each item index taken from the queue until it is empty."""
    while (i := queue.take()) is not None:
        yield i, fn(items[i])


@dataclass
class _Child:
    pid: int
    fd: int  # the read end of its results pipe
    reaped: bool = False  # waited for: its pid may name another process now


def _spawn(fn: Callable[[T], R], items: Sequence[T], queue: _Queue) -> _Child:
    """Fork a child that takes items from the queue and sends ``pickle({index: fn(item)})``
    through a pipe."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never returns
        code = 1
        try:
            os.close(r)
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            data = pickle.dumps(dict(_drain(fn, items, queue)), protocol=pickle.HIGHEST_PROTOCOL)
            view = memoryview(data)
            while view:
                view = view[os.write(w, view):]
            code = 0
        except BaseException:  # noqa: BLE001 - the parent recomputes what is missing and raises there
            pass
        finally:
            os._exit(code)
    os.close(w)
    return _Child(pid, r)


def _collect(child: _Child, deadline: float) -> dict | None:
    """A child's results, or None when it failed or missed the deadline."""
    chunks = []
    while True:
        left = deadline - time.monotonic()
        if left <= 0 or not select.select([child.fd], [], [], left)[0]:
            return None
        chunk = os.read(child.fd, 1 << 20)
        if not chunk:
            break
        chunks.append(chunk)
    _, status = os.waitpid(child.pid, 0)
    child.reaped = True
    if status != 0 or not chunks:
        return None
    try:
        return pickle.loads(b"".join(chunks))
    except Exception:  # noqa: BLE001 - a truncated stream: recompute
        return None


def _reap(child: _Child) -> None:
    """Close the pipe and make sure the child is gone (killed if still running)."""
    try:
        os.close(child.fd)
    except OSError:
        pass
    if child.reaped:
        return
    try:
        done, _ = os.waitpid(child.pid, os.WNOHANG)
        if done == 0:
            os.kill(child.pid, signal.SIGKILL)
            os.waitpid(child.pid, 0)
    except ChildProcessError:
        pass
    child.reaped = True
