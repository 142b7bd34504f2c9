"""The whole pipeline on the project's own fixtures, in one command.

    teleop demo                      # writes out/demo/: session/, model.json, figures/, replay.rrd, report.md
    teleop demo --demos 10 --rate 20 --out /tmp/demo

Synthetic demonstrator live over zenoh -> recorder -> learner -> replay on the simulated
Baxter -> report. Each stage is printed as the `teleop` command that does the same on its own,
followed by what that command prints.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "run the whole pipeline (synth -> zenoh -> record -> learn -> replay on Baxter) into out/demo/"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory (default: out/demo)")
    parser.add_argument("--demos", type=int, default=6, help="demonstrations to record (default: 6)")
    parser.add_argument("--rate", type=float, default=10.0, help="publishing speed, x real time (default: 10)")
    parser.add_argument("--seed", type=int, default=0, help="demonstrator seed (default: 0)")
    parser.add_argument("--quiet", action="store_true", help="print only the report's path")


def run(args: argparse.Namespace) -> int:
    from teleop_aog.study.demo import DemoOptions, run_demo

    report = run_demo(DemoOptions(out=args.out, demos=args.demos, rate=args.rate, seed=args.seed, quiet=args.quiet))
    if args.quiet:
        print(report)
    return 0
