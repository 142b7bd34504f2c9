"""Replay learned knowledge, or a recorded teleop session, on the simulated Baxter.

    teleop replay out/model.json                       # the most probable parse graph
    teleop replay out/model.json --sample --seed 3     # a parse graph sampled from the AOG
    teleop replay out/model.json --garment trousers    # generalization to another garment
    teleop replay out/model.json --json > result.json
    teleop replay fixtures/recordings/t-shirt/F_000.mcap --rate 2

A model prints a table per action (label, IK ok, duration, area before/after, R) and the
overall R, fold error and P(sequence | AOG); a recording prints what the arms did. Both write a
rerun recording (--rrd, default out/replay/<stem>.rrd; --no-rrd to skip it).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "run model.json (learned knowledge) or FILE.mcap (a teleop session) on the simulated Baxter"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", metavar="model.json|FILE.mcap", help="learned knowledge or a recording")
    parser.add_argument("--garment", help="physical garment to fold (default: the demonstrated one)")
    parser.add_argument("--sample", action="store_true", help="sample the parse graph instead of the most probable")
    parser.add_argument("--seed", type=int, default=None, help="seed for --sample (default: none)")
    parser.add_argument("--rate", type=float, default=1.0, help="recording playback speed (default: 1.0)")
    parser.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                        help="skip the first S seconds of a recording (default: 0)")
    parser.add_argument("--rrd", type=Path, help="rerun recording to write (default: out/replay/<stem>.rrd)")
    parser.add_argument("--no-rrd", action="store_true", help="write no rerun recording")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors (and --json)")


def run(args: argparse.Namespace) -> int:
    from teleop_aog.recorder.reader import find_recording
    from teleop_aog.replay.run import ReplayRequest, format_replay, replay_source

    source = find_recording(args.source)
    rrd = None if args.no_rrd else (args.rrd or Path("out") / "replay" / f"{source.stem}.rrd")
    report = replay_source(ReplayRequest(
        source=source, garment=args.garment, sample=args.sample, seed=args.seed, rate=args.rate,
        start_offset_s=args.start_offset, rrd=rrd,
    ))
    if args.json:
        print(json.dumps(report.to_json(), indent=1))
    elif not args.quiet:
        print(format_replay(report))
    return 0
