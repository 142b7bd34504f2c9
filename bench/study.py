"""The study's cost per stage, measured on one replication at the given sizes, and the whole
study's wall time extrapolated from it (docs/study.md "Runtime"). Note the machine's load with it.

    python bench/study.py --out /tmp/bench-study                    # the defaults: 30 demos, 2 trials, 1 ablation trial
    python bench/study.py --demos 5 --trials 1 --ablation-trials 0 --workers 2 --out /tmp/b
    python bench/study.py --quick --out /tmp/b                      # the sizes of teleop study --quick

It runs replication 0 of ``teleop study`` exactly as the study does (``study.experiment``'s
``synthesize``, ``learn_all`` and ``run_trials`` with one replication; the study itself
refuses fewer than 2), records each job's own wall time, and extrapolates: K replications cost
K times the demonstrations, learning and trials of one (each replication draws its own, of
the same sizes), plus the generalization runs (one trial each), spread over the workers.
CPU seconds (user + system, this process and its workers) are printed beside the wall times,
so that a measurement on a shared machine can be read for an idle one.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import time
from pathlib import Path


def _cpu_s() -> float:
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--demos", type=int, default=None, help="full demonstrations per physics level (default: the study's, 30)")
    ap.add_argument("--trials", type=int, default=None, help="robot trials per scene (default: the study's, 2)")
    ap.add_argument("--ablation-trials", type=int, default=None, help="of them also with the uninformed default alone (default: the study's, every trial)")
    ap.add_argument("--quick", action="store_true", help="start from the sizes of teleop study --quick (StudyConfig.quick_preset)")
    ap.add_argument("--replications", type=int, default=10, help="the study size to extrapolate to (default 10)")
    ap.add_argument("--garments", type=int, default=5, help="generalization runs of the extrapolated study (default 5)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    from teleop_aog.fixtures.fidelity import SCENES
    from teleop_aog.study.experiment import JobPool, learn_all, run_trials, synthesize, trial_specs
    from teleop_aog.study.results import StudyConfig

    base = StudyConfig.quick_preset(args.out) if args.quick else StudyConfig(out=args.out)
    sizes = {k: v for k in ("demos", "trials", "ablation_trials") if (v := getattr(args, k)) is not None}
    cfg = dataclasses.replace(base, **sizes, replications=1, seed=args.seed, workers=args.workers, garments=(),
                              generalize_scene="", quiet=True)
    load0 = os.getloadavg()
    stages, cpu0 = {}, _cpu_s()
    with JobPool(args.workers) as pool:
        t0 = time.perf_counter()
        synthesize(cfg, pool)
        stages["demonstrations"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        summaries = learn_all(cfg, pool)
        stages["learning"] = time.perf_counter() - t0
    model_paths = {(m.replication, m.scene): args.out / "models" / "rep0" / f"model_{m.scene}.json" for m in summaries}
    specs = trial_specs(cfg, model_paths)
    t0 = time.perf_counter()
    trials = run_trials(specs, args.workers, quiet=True)
    stages["trials"] = time.perf_counter() - t0
    cpu = _cpu_s() - cpu0
    per_trial = [t.wall_s for t in trials]
    by_scene = {s: round(sum(t.wall_s for t in trials if t.scene == s) / max(1, sum(t.scene == s for t in trials)), 1)
                for s in SCENES}
    one = sum(stages.values())
    mean_trial = sum(per_trial) / len(per_trial)
    estimate = args.replications * one + args.garments * mean_trial / args.workers
    doc = {
        "sizes": {"demos": cfg.demos, "trials": cfg.trials, "ablation_trials": cfg.ablation_trials, "workers": args.workers},
        "one_replication_s": {k: round(v, 1) for k, v in stages.items()}, "robot_executions": len(trials),
        "trial_wall_s_mean": round(mean_trial, 1), "trial_wall_s_by_scene": by_scene,
        "cpu_s": round(cpu, 1), "load_average": [round(load0[0], 2), round(os.getloadavg()[0], 2)],
        # on an idle machine the workers would get whole cores: the same CPU seconds over ``workers``
        "extrapolated": {"replications": args.replications, "generalization_runs": args.garments, "wall_s": round(estimate, 0),
                         "idle_machine_wall_s": round(estimate * min(1.0, cpu / args.workers / one), 0)},
    }
    (args.out / "bench_study.json").write_text(json.dumps(doc, indent=1) + "\n")
    print(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
