"""Work shared among forked processes: the serial results, in order, whatever a child does."""

from __future__ import annotations

import os

import numpy as np
import pytest

from assetmap import parallel
from assetmap.parallel import fork_map, resolve_workers

needs_fork = pytest.mark.skipif(not parallel.can_fork(), reason="forking is used on Linux only")


def _work(x: int) -> tuple[int, int, float]:
    """A result that depends on the item only, with uneven cost (long enough that a
    process forked late still finds items left: forking a large process takes a while)."""
    import time

    time.sleep(0.01 * (1 + x % 3))
    v = np.random.default_rng(x).normal(size=2000 * (1 + x % 7))
    return x, os.getpid(), float(np.sort(v)[len(v) // 2])


@needs_fork
def test_shared_work_gives_the_serial_results_in_order_and_uses_the_children():
    items = list(range(40))
    serial = [_work(x) for x in items]
    shared = fork_map(_work, items, workers=3, cost=lambda x: 1 + x % 7)
    assert [(x, m) for x, _, m in shared] == [(x, m) for x, _, m in serial]
    assert len({pid for _, pid, _ in shared}) >= 2  # shared: more than one process did some of it


@needs_fork
def test_any_number_of_items_is_shared():
    n = 40_000  # more indices than a pipe buffers
    assert fork_map(lambda x: x * 3, range(n), workers=2) == [x * 3 for x in range(n)]


@needs_fork
def test_a_child_that_dies_costs_time_not_results():
    parent = os.getpid()

    def dies_in_a_child(x: int) -> int:
        if os.getpid() != parent:
            os._exit(3)  # a crash: no results, no exception
        return x * x

    assert fork_map(dies_in_a_child, range(12), workers=2) == [x * x for x in range(12)]


@needs_fork
def test_a_child_that_hangs_is_killed_at_the_deadline_and_its_items_computed_here(monkeypatch):
    import time

    monkeypatch.setattr(parallel, "MIN_DEADLINE_S", 1.0)
    parent = os.getpid()

    def hangs_in_a_child(x: int) -> int:
        time.sleep(120 if os.getpid() != parent else 0.1)  # the child takes one while this one works
        return -x

    t = time.monotonic()
    assert fork_map(hangs_in_a_child, range(6), workers=2) == [-x for x in range(6)]
    assert 1.0 <= time.monotonic() - t < 10  # waited for the deadline, not for the child


@needs_fork
def test_an_error_in_a_child_reaches_the_caller_as_in_a_serial_run():
    def fails_on_seven(x: int) -> int:
        if x == 7:
            raise ValueError("item 7 is bad")
        return x

    with pytest.raises(ValueError, match="item 7 is bad"):
        fork_map(fails_on_seven, range(12), workers=2)


def test_one_worker_or_one_item_runs_here():
    assert fork_map(lambda x: (x, os.getpid()), [5], workers=4) == [(5, os.getpid())]
    assert [p for _, p in fork_map(lambda x: (x, os.getpid()), range(5), workers=1)] == [os.getpid()] * 5


def test_worker_counts(monkeypatch):
    monkeypatch.delenv(parallel.WORKERS_ENV, raising=False)
    assert 1 <= resolve_workers(0) <= parallel.MAX_AUTO_WORKERS
    assert resolve_workers(1) == 1
    with pytest.raises(ValueError, match="workers"):
        resolve_workers(-1)


@needs_fork
def test_a_batch_task_environment_sets_what_auto_means(monkeypatch):
    monkeypatch.setenv(parallel.WORKERS_ENV, "3")
    assert resolve_workers(0) == 3 and resolve_workers(2) == 2
    monkeypatch.setenv(parallel.WORKERS_ENV, "many")  # not a count: ignored
    assert 1 <= resolve_workers(0) <= parallel.MAX_AUTO_WORKERS
