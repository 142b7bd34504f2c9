"""utils.pool: one start method for every worker pool, the initializer run in each worker."""

from __future__ import annotations

import multiprocessing
import os

from conftest import wait_until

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


_OWNER = """
import os, sys, time
from teleop_aog.utils.pool import worker_pool

def job(_):
    os.write(1, f"{os.getpid()}\\n".encode())  # one write: the two workers' lines never interleave
    time.sleep(60)

if __name__ == "__main__":
    with worker_pool(2) as pool:
        list(pool.map(job, range(2)))
"""


def test_workers_die_with_the_process_that_started_the_pool(tmp_path):
    import signal
    import subprocess
    import sys

    script = tmp_path / "owner.py"
    script.write_text(_OWNER)
    owner = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    workers = [int(owner.stdout.readline()) for _ in range(2)]  # both jobs running
    owner.send_signal(signal.SIGKILL)
    owner.wait(10)
    wait_until(lambda: not any(_running(pid) for pid in workers), 10,
               lambda: f"workers {[pid for pid in workers if _running(pid)]} to die with their pool's owner", interval=0.05)


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"  # a zombie has ended (its reaper is init)
    except FileNotFoundError:
        return False
