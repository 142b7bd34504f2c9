"""Worker pools: :func:`worker_pool`, a :class:`concurrent.futures.ProcessPoolExecutor` whose
workers start the same way for every pool of the project (learning's file reads in
:func:`learner.learn.load_episodes`, ``bench/faults.py``'s trials, ``bench/executor.py``'s
baseline; the study's own jobs run on Dask, :mod:`study.executor`).

The start method is :data:`START_METHOD`, chosen once here: ``fork`` where the platform has
it, else ``spawn``. A forked worker starts from the parent's memory, its modules already
imported, so a pool is ready at once; a spawned one first imports its job's modules (numpy,
scipy, mcap), a start-up cost of the order of the learner's whole read of a study's
recordings, which ``bench/learn.py`` holds to a bar. Fork copies the parent's state mid-flight, so a pool must be
started, as every pool here is, by a process that has not started threads or opened a
pybullet client or zenoh session of its own (``teleop learn``, ``teleop study``,
``bench/faults.py``): the workers open their own. Jobs, their arguments and their results
cross as pickles, as with any start method.

Every worker dies with the process that started the pool (:func:`utils.child_process.die_with_parent`),
so a killed ``teleop study`` leaves no trial running; leaving the pool's ``with`` joins them.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

from teleop_aog.utils.child_process import die_with_parent

#: How every worker pool starts its processes (module docstring).
START_METHOD = "fork" if "fork" in multiprocessing.get_all_start_methods() else "spawn"


def worker_pool(workers: int, initializer: Callable[..., object] | None = None, initargs: tuple = ()) -> ProcessPoolExecutor:
    """A pool of ``workers`` processes started with :data:`START_METHOD`; ``initializer(*initargs)``
    runs once in each before its first job. Use it as a context manager (it joins its workers)."""
    return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(START_METHOD),
                               initializer=_start_worker, initargs=(os.getpid(), initializer, initargs))


def _start_worker(parent_pid: int, initializer: Callable[..., object] | None, initargs: tuple) -> None:
    """A worker's first act: die with the pool's owner, then the caller's ``initializer``."""
    die_with_parent(parent_pid)
    if initializer is not None:
        initializer(*initargs)
