"""The paper's experiment in simulation: scenes A-F, robot trials, statistics, figures, report.md.

    teleop study --out /tmp/study                     # defaults: 30 demos, the paper's 14 trials, A-F
    teleop study --trials 5 --out /tmp/quick          # 5 trials: the fewest for p < .05 (~6 min)
    teleop study --scenes A,F --demos 4 --trials 3 --out /tmp/small
    teleop study --from /tmp/synth --trials 14 --workers 2 --out /tmp/study2

Per scene: demonstrations (synthesized, or the .mcap files under --from), the learned knowledge,
then --trials executions on the simulated Baxter with the garment's pose and size perturbed
between trials (trial i alike in every scene). The paper's Wilcoxon and Friedman tests run on a
per-trial utility score; the t-shirt knowledge of scene F is also tried on trousers, shorts,
dress and towel. Writes OUT/report.md, OUT/results.json, OUT/stats.json, OUT/figures/, OUT/models/.
"""

from __future__ import annotations

import argparse

HELP = "the paper's six-scene experiment in simulation (trials, Wilcoxon/Friedman, figures, report.md)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--demos", type=int, default=30, metavar="N", help="demonstrations per scene (default 30)")
    parser.add_argument("--trials", type=int, default=14, metavar="N",
                        help="robot trials per scene (default 14, the paper's N: ~15 min on 2 cores; 5 is the "
                             "fewest with which a Wilcoxon test can reach p < .05)")
    parser.add_argument("--seed", type=int, default=0, help="seed of demonstrations and perturbations (default 0)")
    parser.add_argument("--scenes", default="A,B,C,D,E,F", help="comma-separated scenes (default A,B,C,D,E,F)")
    parser.add_argument("--from", dest="from_dir", metavar="DIR", help="take demonstrations (.mcap) from DIR instead of synthesizing")
    parser.add_argument("--workers", type=int, default=2, help="parallel robot processes (default 2)")
    parser.add_argument("--nodes", type=int, default=120, help="cloth mesh nodes per garment (default 120; 0: the robot's default)")
    parser.add_argument("--sim-hz", type=float, default=120.0, help="simulation rate, Hz (default 120; 0: the robot's default)")
    parser.add_argument("--garments", default="trousers,shorts,dress,towel",
                        help="unseen garments for the generalization runs (default trousers,shorts,dress,towel)")
    parser.add_argument("--no-generalization", action="store_true", help="skip the generalization runs")
    parser.add_argument("--report-only", action="store_true", help="rebuild OUT/report.md and figures from OUT/results.json")
    parser.add_argument("--out", required=True, metavar="DIR", help="where to write report.md and the rest")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from teleop_aog.replay import stats
    from teleop_aog.replay.study import SimSettings, StudyConfig, load_results, run_study
    from teleop_aog.replay.study_report import utilities, write_report

    if args.report_only:
        results = load_results(Path(args.out) / "results.json")
        print(write_report(results, args.out))
        return 0
    config = StudyConfig(
        out=Path(args.out), demos=args.demos, trials=args.trials, seed=args.seed,
        scenes=tuple(s.strip().upper() for s in args.scenes.split(",") if s.strip()),
        from_dir=Path(args.from_dir) if args.from_dir else None, workers=args.workers,
        garments=() if args.no_generalization else tuple(g.strip() for g in args.garments.split(",") if g.strip()),
        generalize_scene="" if args.no_generalization else "F", quiet=args.quiet,
        sim=SimSettings(nodes=args.nodes or None, hz=args.sim_hz or None),
    )
    results = run_study(config)
    for res, question in stats.paper_tests(utilities(results)):
        print(f"{res.test:<8} {'-'.join(res.groups):<6} {res.text():<32} paper: {stats.PAPER[(res.test, res.groups)]:<34} ({question})")
    print(Path(args.out) / "report.md")
    return 0
