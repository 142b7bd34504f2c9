"""What running the study's jobs on a local Dask cluster costs against a fork pool
(docs/study.md "Running on a cluster"): start-up, a tiny job's round trip, and the same real
study jobs (demonstrations and learning of a small replicated study) on each, with the ratio.

    python bench/executor.py --out /tmp/bench-executor              # 2 workers, scenes A,D,B x 2 replications x 4 demos
    python bench/executor.py --scenes A,B,C,D,E,F --demos 5 --out /tmp/b
    python bench/executor.py --order local_cluster,fork_pool --out /tmp/b

The fork pool is the raw ceiling: ``utils.pool.worker_pool`` (forked workers, the parent's
modules already imported), which ran the study's jobs before the local cluster. The local
cluster is :class:`study.executor.JobPool` as ``teleop study`` starts it (spawned workers of one
thread, TLS on loopback). Both run ``study.experiment``'s ``synthesize`` and ``learn_all`` on
the same jobs, whose results must agree. Note the machine's load with the figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import statistics
import time
from pathlib import Path


def _square(x: int) -> int:
    return x * x


class ForkPool:
    """The fork pool the study used before the local cluster, with JobPool's ``map``."""

    def __init__(self, workers: int):
        from teleop_aog.study.executor import _init_worker
        from teleop_aog.utils.pool import worker_pool

        self.pool = worker_pool(workers, initializer=_init_worker)

    def map(self, fn, jobs, progress, describe):
        from concurrent.futures import as_completed

        done = [None] * len(jobs)
        futures = {self.pool.submit(fn, job): i for i, job in enumerate(jobs)}
        for fut in as_completed(futures):
            done[futures[fut]] = fut.result()
            progress.update(describe(done[futures[fut]]))
        return done

    def close(self):
        self.pool.shutdown()


def _round_trips(map_one, n: int = 30) -> float:
    times = []
    for i in range(n):
        t0 = time.perf_counter()
        assert map_one(i) == i * i
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _stages(cfg, pool) -> tuple[dict, list]:
    from teleop_aog.study.experiment import learn_all, synthesize

    t0 = time.perf_counter()
    virtual = synthesize(cfg, pool)
    t1 = time.perf_counter()
    models = learn_all(cfg, pool)
    t2 = time.perf_counter()
    return {"demonstrations_s": round(t1 - t0, 2), "learning_s": round(t2 - t1, 2)}, [virtual, models]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default="A,D,B")
    ap.add_argument("--replications", type=int, default=2)
    ap.add_argument("--demos", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--order", default="fork_pool,local_cluster", help="which runs first (the load drifts: run both orders)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    from teleop_aog.study.executor import JobPool, Progress
    from teleop_aog.study.results import StudyConfig

    load0 = os.getloadavg()[0]
    doc: dict = {"workers": args.workers, "jobs": {"scenes": args.scenes, "replications": args.replications, "demos": args.demos}}
    results = {}
    for name in args.order.split(","):
        out = args.out / name
        shutil.rmtree(out, ignore_errors=True)
        cfg = StudyConfig(out=out, scenes=tuple(args.scenes.split(",")), replications=args.replications, demos=args.demos,
                          workers=args.workers, quiet=True)
        t0 = time.perf_counter()
        if name == "fork_pool":
            pool = ForkPool(args.workers)
            pool.pool.submit(_square, 1).result()
            started = time.perf_counter() - t0
            trip = _round_trips(lambda i: pool.pool.submit(_square, i).result())
        else:
            pool = JobPool(args.workers).__enter__()
            pool.client.submit(_square, 1, pure=False).result()
            started = time.perf_counter() - t0
            trip = _round_trips(lambda i: pool.map(_square, [i], Progress(1, quiet=True), str)[0])
        try:
            stages, results[name] = _stages(cfg, pool)
        finally:
            t = time.perf_counter()
            pool.close() if name == "fork_pool" else pool.__exit__()
            stop = time.perf_counter() - t
        total = time.perf_counter() - t0
        doc[name] = {"start_s": round(started, 2), "round_trip_ms": round(1e3 * trip, 2), **stages, "stop_s": round(stop, 2),
                     "total_s": round(total, 2)}
    virtual = [{k: dataclasses.asdict(v) for k, v in results[n][0].items()} for n in ("fork_pool", "local_cluster")]
    models = [[dataclasses.replace(m, figures=()) for m in results[n][1]] for n in ("fork_pool", "local_cluster")]
    doc["same_results"] = virtual[0] == virtual[1] and models[0] == models[1]
    doc["ratio_local_cluster_to_fork_pool"] = round(doc["local_cluster"]["total_s"] / doc["fork_pool"]["total_s"], 3)
    doc["load_average"] = [round(load0, 2), round(os.getloadavg()[0], 2)]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_executor.json").write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
