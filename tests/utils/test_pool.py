"""utils.pool: one start method for every worker pool, the initializer run in each worker."""

from __future__ import annotations

import multiprocessing
import os

from teleop_aog.utils.pool import START_METHOD, worker_pool

_READY: list[int] = []


def _init(tag: int) -> None:
    _READY.append(tag)


def _job(x: int) -> tuple[int, int, list[int]]:
    return x * x, os.getpid(), list(_READY)


def test_a_pool_runs_jobs_in_workers_started_one_way():
    assert START_METHOD in multiprocessing.get_all_start_methods()
    with worker_pool(2, initializer=_init, initargs=(7,)) as pool:
        assert pool._mp_context.get_start_method() == START_METHOD
        out = list(pool.map(_job, range(6)))
    assert [sq for sq, _, _ in out] == [x * x for x in range(6)]
    assert all(pid != os.getpid() for _, pid, _ in out)
    assert all(ready == [7] for _, _, ready in out)  # once per worker, before its jobs
