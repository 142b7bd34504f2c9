"""Fault evaluation: open-loop against closed-loop execution of learned knowledge under injected
faults (replay.faults), over seeded trials. Prints the table docs/benchmarks.md quotes and writes every
trial to a JSON file; note the machine's load with it.

    python bench/faults.py                                 # t-shirt scene F, 20 trials per fault
    python bench/faults.py --garment towel --trials 5 --faults slip,landing --after 1
    python bench/faults.py --workers 2 --out out/faults.json

The model is learned from the committed fixtures of the garment (scene ``--scene``). Each
trial is a fresh simulated garment; trial ``k`` of a fault uses seed ``k`` in both modes, so the
two modes meet the same draws as long as they make the same calls (a closed loop that retries
draws more).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path


def _load() -> str:
    try:
        return "load average %.2f %.2f %.2f" % os.getloadavg()
    except OSError:
        return "load average n/a"


def _trial(args: tuple) -> dict:
    model_path, kind, seed, mode, slip_p, after = args
    from teleop_aog.learner.model import load_model
    from teleop_aog.replay.faults import FaultConfig, run_trial

    try:
        return run_trial(load_model(model_path), FaultConfig(kind=kind, seed=seed, slip_p=slip_p, after=after), mode).to_json()
    except Exception as exc:  # a bug in one trial is a figure of the table (its errors column), not the end of the run
        from teleop_aog.replay.faults import TrialResult

        return TrialResult(kind, seed, mode, error=f"{type(exc).__name__}: {exc}").to_json()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--garment", default="t-shirt")
    parser.add_argument("--scene", default="F")
    parser.add_argument("--trials", type=int, default=20)
    parser.add_argument("--faults", default="none,slip,nudge,landing", help="comma-separated (default all)")
    parser.add_argument("--slip-p", type=float, default=0.5, help="slip probability per grasp (default 0.5)")
    parser.add_argument("--after", default="1,2", help="which execution (nudge) or carry (landing) the fault follows, "
                        "drawn per trial (default 1,2; a one-action garment such as the towel: 1)")
    parser.add_argument("--workers", type=int, default=1, help="trials run in parallel (default 1)")
    parser.add_argument("--out", type=Path, default=Path("out/faults.json"))
    args = parser.parse_args()

    from teleop_aog.fixtures import recordings
    from teleop_aog.learner.learn import learn
    from teleop_aog.learner.model import save_model
    from teleop_aog.replay.faults import TrialResult, fault_table

    files = [p for p in recordings(args.garment) if p.name.startswith(f"{args.scene}_")]
    model_path = args.out.with_suffix(".model.json")
    save_model(learn(files), model_path)
    after = tuple(int(k) for k in args.after.split(","))
    jobs = [(str(model_path), kind, seed, mode, args.slip_p, after) for kind in args.faults.split(",")
            for seed in range(args.trials) for mode in ("open", "closed")]
    load0, t0 = _load(), time.perf_counter()
    results = []
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        for done in pool.map(_trial, jobs):
            results.append(done)
            args.out.write_text(json.dumps({"garment": args.garment, "scene": args.scene, "trials": results}, indent=1))
            print(f"{done['fault']:<8} seed {done['seed']:>2} {done['mode']:<6} R {done['reduction']:.3f} "
                  f"complete {done['completed']!s:<5} retries {done['retries']} ({done['wall_seconds']:.0f} s)", flush=True)
    print(f"\n{args.garment} scene {args.scene}, {len(files)} demos; {args.trials} trials per fault and mode, "
          f"slip p {args.slip_p:g}, after {args.after}; {time.perf_counter() - t0:.0f} s wall; {load0} before, {_load()} after")
    print(fault_table([TrialResult(**r) for r in results]))


if __name__ == "__main__":
    main()
