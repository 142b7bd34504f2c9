"""Learner benchmark: reading vs learning time for 30, 300 and 3000 episodes; prediction latency.

    .venv/bin/python bench/learn.py                       # synthesises its data once
    .venv/bin/python bench/learn.py --sizes 30,300 --data /tmp/bench-learn

Episodes are real files from the synthetic demonstrator (``teleop synth``, scene F: the
largest recordings, with full hand paths), made once into ``--data``. For N larger than the
files made (3000), the files are read repeatedly (same bytes, same cost per file). Also timed:
the paper's whole study (6 scenes x 30 demos = 180 episodes, one model per scene; target
< 5 s on 2 cores) and next-action prediction (target < 1 ms per call).
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path


def synth(scene: str, demos: int, out: Path) -> list[Path]:
    files = sorted(out.glob(f"{scene}_*.mcap")) if out.exists() else []
    if len(files) < demos:
        subprocess.run(
            [sys.executable, "-m", "teleop_aog", "synth", "--scene", scene, "--demos", str(demos), "--seed", "1", "--out", str(out), "--quiet"],
            check=True,
        )
        files = sorted(out.glob(f"{scene}_*.mcap"))
    return files[:demos]


def timed(fn, *args, **kw):
    t = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t


def distinct_paths(pool: list[Path], n: int, where: Path) -> list[Path]:
    """``n`` paths to the pool's files, repeated under other names (hard links) past the pool's
    size: recordings are found by path once each, so a repeated path would be read once."""
    where.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(n):
        source = pool[i % len(pool)]
        if i < len(pool):
            out.append(source)
            continue
        link = where / f"{i:05d}_{source.name}"
        if not link.exists():
            os.link(source, link)
        out.append(link)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="30,300,3000", help="episode counts (default 30,300,3000)")
    parser.add_argument("--data", default="/tmp/teleop-bench-learn", help="where synthetic episodes are kept")
    parser.add_argument("--workers", type=int, default=None, help="reading processes (default: CPUs, at most 4)")
    args = parser.parse_args()

    from teleop_aog.learner.learn import LearnOptions, learn_from_episodes, load_episodes
    from teleop_aog.learner.pcfg import predict_next, to_pcfg

    data = Path(args.data)
    sizes = [int(s) for s in args.sizes.split(",")]
    pool = synth("F", min(300, max(sizes)), data / "F")
    print(f"{'episodes':>8} {'read s':>8} {'learn s':>8} {'total s':>8} {'ms/episode':>10}")
    model = None
    for n in sizes:
        files = distinct_paths(pool, n, data / "links")
        episodes, t_read = timed(load_episodes, files, workers=args.workers)
        model, t_learn = timed(learn_from_episodes, episodes, LearnOptions())
        total = t_read + t_learn
        print(f"{n:>8} {t_read:>8.2f} {t_learn:>8.2f} {total:>8.2f} {1e3 * total / n:>10.1f}")
        del episodes

    study = [synth(scene, 30, data / scene) for scene in "ABCDEF"]
    files = [f for group in study for f in group]
    episodes, t_read = timed(load_episodes, files, workers=args.workers)
    by_scene: dict[str, list] = {}
    for ep in episodes:
        by_scene.setdefault(ep.scene.scene, []).append(ep)
    _, t_learn = timed(lambda: [learn_from_episodes(eps) for eps in by_scene.values()])
    print(f"study: 180 episodes (6 scenes x 30), read {t_read:.2f} s + learn {t_learn:.2f} s = {t_read + t_learn:.2f} s (target < 5 s)")

    grammar = to_pcfg(model.aog)
    prefixes = [seq[:k] for demo in model.demos for seq in [demo.labels] for k in range(len(seq) + 1)]
    for p in prefixes[:20]:
        predict_next(model.aog, p, grammar)  # warm up
    times = []
    for _ in range(5):
        for p in prefixes:
            t = time.perf_counter()
            predict_next(model.aog, p, grammar)
            times.append(time.perf_counter() - t)
    times.sort()
    p99 = times[int(0.99 * (len(times) - 1))]
    print(
        f"prediction: {len(times)} calls over prefixes of length 0-{max(len(p) for p in prefixes)}: "
        f"median {1e3 * statistics.median(times):.3f} ms, p99 {1e3 * p99:.3f} ms (target < 1 ms)"
    )
    _, t_pcfg = timed(to_pcfg, model.aog)
    print(f"nltk.PCFG build (once per model): {1e3 * t_pcfg:.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
