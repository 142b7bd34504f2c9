"""The paper's experiment in simulation, replicated: scenes A-F, robot trials, statistics, figures, report.md.

    teleop study --out /tmp/study                     # defaults: 10 replications x 30 demos x 1 trial, A-F
    teleop study --quick --out /tmp/quick             # 2 replications x 5 demos x 1 trial, no generalization
    teleop study --scenes A,F --replications 2 --demos 4 --trials 1 --out /tmp/small
    teleop study --from /tmp/study/demos --replications 6 --out /tmp/study2   # reuse rep0..rep5 of a run
    teleop study --report-only --out /tmp/study       # rebuild report.md and the figures from results.json
    teleop study --cluster tls://10.0.0.1:8786 --out /shared/study   # on a Dask cluster's workers (docs/study.md)

Per replication (its own seed: subjects, virtual garment, demonstrations, learning) and physics
level: one set of full demonstrations by virtual humans folding the level's virtual cloth, the
same subjects, garment draws and random numbers at every level; each scene's knowledge is
learned from its level's set with the information its interaction level lacks deleted. Then
--trials executions on the simulated Baxter per scene, each trial with the garment's pose and
size and one parse graph of the task fixed for every scene (sequence correctness is scored
apart); the uninformed default alone, each learned part of F alone (the mechanism), the
scripted fold (the oracle, a bound) and a positive control (a diagonal towel fold whose landing
is not the mirror) beside them. The paper's Wilcoxon and Friedman tests run on the
replications' mean utilities, with effect sizes, bootstrap 95 % CIs and each claim's minimum
detectable effect; replication 0's scene-F knowledge is also tried on trousers, shorts, dress
and towel. Writes OUT/report.md, OUT/results.json, OUT/stats.json, OUT/figures/, OUT/models/,
OUT/demos/ (docs/study.md).
"""

from __future__ import annotations

import argparse

HELP = "the paper's six-scene experiment in simulation, replicated (Wilcoxon/Friedman, effect sizes, figures, report.md)"

def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--replications", type=int, default=None, metavar="K",
                        help="independent replications (default 10; the tests run on their K paired scores)")
    parser.add_argument("--demos", type=int, default=30, metavar="N",
                        help="full demonstrations per physics level and replication (default 30)")
    parser.add_argument("--trials", type=int, default=1, metavar="N", help="robot trials per scene and replication (default 1)")
    parser.add_argument("--quick", action="store_true",
                        help="2 replications x 5 demos x 1 trial, no generalization (too few replications for the "
                             "tests: a check that everything runs)")
    parser.add_argument("--seed", type=int, default=0, help="the study's seed; replication r derives its own (default 0)")
    parser.add_argument("--scenes", default="A,B,C,D,E,F", help="comma-separated scenes (default A,B,C,D,E,F)")
    parser.add_argument("--from", dest="from_dir", metavar="DIR",
                        help="take demonstrations from DIR/rep0, DIR/rep1, ... (.mcap) instead of synthesizing")
    parser.add_argument("--workers", type=int, default=2, help="parallel processes (default 2)")
    parser.add_argument("--ablation-trials", type=int, default=None, metavar="N",
                        help="how many of each replication's trials also run with the uninformed default alone "
                             "(default: every trial; 0: none)")
    parser.add_argument("--no-mechanism", action="store_true", help="skip the mechanism swaps (each learned part of F alone)")
    parser.add_argument("--no-oracle", action="store_true", help="skip the oracle (the scripted fold of teleop fold)")
    parser.add_argument("--no-control", action="store_true", help="skip the positive control (the towel's diagonal fold)")
    parser.add_argument("--control-demos", type=int, default=None, metavar="N",
                        help="demonstrations of the positive control per replication (default 5)")
    parser.add_argument("--nodes", type=int, default=None,
                        help="robot cloth mesh nodes (default: the high-fidelity virtual cloth's, 120; 0: the robot's default)")
    parser.add_argument("--sim-hz", type=float, default=None,
                        help="robot simulation rate, Hz (default: the high-fidelity virtual cloth's, 120; 0: the robot's default)")
    parser.add_argument("--garments", default="trousers,shorts,dress,towel",
                        help="unseen garments for the generalization runs (default trousers,shorts,dress,towel)")
    parser.add_argument("--no-generalization", action="store_true", help="skip the generalization runs")
    parser.add_argument("--report-only", action="store_true", help="rebuild OUT/report.md and figures from OUT/results.json")
    parser.add_argument("--out", required=True, metavar="DIR", help="where to write report.md and the rest")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    group = parser.add_argument_group("where the jobs run (default: a local Dask cluster of --workers processes; "
                                      "--workers 1: in this process)")
    group.add_argument("--cluster", metavar="ADDRESS",
                       help="run the jobs on the workers of the Dask cluster whose scheduler is at ADDRESS "
                            "(tls://HOST:PORT; tcp:// on loopback); --out (and --from) must be at the same path on every worker")
    group.add_argument("--certs", metavar="DIR",
                       help="certificates for a tls:// cluster (default ~/.config/teleop-aog/certs; `teleop certs` makes them)")
    group.add_argument("--tls-name", default="study", metavar="NAME", help="this client's certificate in --certs (default study)")
    group.add_argument("--insecure", action="store_true",
                       help="allow a plain tcp:// cluster beyond loopback (neither encrypted nor authenticated)")
    group.add_argument("--cluster-timeout", type=float, default=30.0, metavar="S",
                       help="how long to wait for the --cluster scheduler and its first worker (default 30 s)")


def config_from_args(args: argparse.Namespace):
    """The :class:`study.results.StudyConfig` the options ask for (pure): ``--quick`` takes the
    sizes of :meth:`StudyConfig.quick_preset <study.results.StudyConfig.quick_preset>`."""
    import dataclasses
    from pathlib import Path

    from teleop_aog.study.results import SimSettings, StudyConfig

    out = Path(args.out)
    if args.quick:
        base = StudyConfig.quick_preset(out)
    else:
        base = StudyConfig(out=out, demos=args.demos, trials=args.trials)
        base = dataclasses.replace(base, replications=base.replications if args.replications is None else args.replications,
                                   ablation_trials=base.trials if args.ablation_trials is None else args.ablation_trials)
        if args.control_demos is not None:
            base = dataclasses.replace(base, control_demos=args.control_demos)
    base = dataclasses.replace(base, mechanism=base.mechanism and not args.no_mechanism,
                               oracle=base.oracle and not args.no_oracle, control=base.control and not args.no_control)
    generalize = bool(base.generalize_scene) and not args.no_generalization
    default = SimSettings()
    nodes = default.nodes if args.nodes is None else (args.nodes or None)
    hz = default.hz if args.sim_hz is None else (args.sim_hz or None)
    return dataclasses.replace(
        base, seed=args.seed, scenes=tuple(s.strip().upper() for s in args.scenes.split(",") if s.strip()),
        from_dir=Path(args.from_dir) if args.from_dir else None, workers=args.workers,
        garments=tuple(g.strip() for g in args.garments.split(",") if g.strip()) if generalize else (),
        generalize_scene=base.generalize_scene if generalize else "", quiet=args.quiet, sim=SimSettings(nodes=nodes, hz=hz),
    )


def executor_from_args(args: argparse.Namespace):
    """The :class:`study.executor.ExecutorConfig` the options ask for (pure)."""
    from pathlib import Path

    from teleop_aog.study.executor import ExecutorConfig

    return ExecutorConfig(cluster=args.cluster, certs_dir=Path(args.certs) if args.certs else None, tls_name=args.tls_name,
                          insecure=args.insecure, timeout_s=args.cluster_timeout)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from teleop_aog.study import stats
    from teleop_aog.study.experiment import load_results, run_study
    from teleop_aog.study.report import scene_scores, write_report

    if args.report_only:
        results = load_results(Path(args.out) / "results.json")
        print(write_report(results, args.out))
        return 0
    results = run_study(config_from_args(args), executor_from_args(args))
    for row in stats.paper_tests(scene_scores(results), seed=results.config.seed):
        res = row.result
        print(f"{res.test:<8} {'-'.join(res.groups):<6} {res.text():<30} {row.effect.kind} {row.effect.text():<22} "
              f"paper: {stats.PAPER[(res.test, res.groups)]:<34} ({row.question})")
    print(f"wall time {results.timing.total_s:.0f} s, load average {results.timing.load[0]:.2f} -> {results.timing.load[1]:.2f}")
    print(Path(args.out) / "report.md")
    return 0
