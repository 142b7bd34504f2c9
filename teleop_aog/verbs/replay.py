"""Replay learned knowledge, a recorded teleop session, or a live rig on the simulated Baxter.

    teleop replay out/model.json                       # the learned task, closed-loop
    teleop replay out/model.json --open-loop           # the most probable parse graph, as planned
    teleop replay out/model.json --sample --seed 3     # a parse graph sampled from the AOG
    teleop replay out/model.json --garment trousers    # generalization to another garment
    teleop replay out/model.json --json > result.json
    teleop replay fixtures/recordings/t-shirt/F_000.mcap --rate 2
    teleop replay --live                               # follow a rig: hold grip to move, trigger to grasp
    teleop replay --live --clutch off --rrd live.rrd   # a calibrated rig (or teleop stream), absolutely
    teleop stream fixtures/recordings/towel/F_000.mcap # ... in another terminal

A model prints a table per action (label, the predicted next-action distribution, the effect
observed, retries, area before/after, R) and the overall R, fold error and P(sequence | AOG); a
recording prints what the arms did and where Baxter's limits slowed the person's pace; a live
run prints the latencies and stalls when it stops (Ctrl-C, SIGTERM, SIGHUP or --duration).
Models and recordings write a rerun recording (--rrd, default out/replay/<stem>.rrd; --no-rrd
to skip it); a live run writes one with --rrd, or streams to a web viewer with --serve.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

HELP = "run model.json (learned knowledge), FILE.mcap (a teleop session) or --live (a rig) on the simulated Baxter"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from teleop_aog.recorder.session import add_zenoh_arguments
    from teleop_aog.replay.defaults import CLUTCHES, GRIPPERS, LIVE_NODES

    parser.add_argument("source", metavar="model.json|FILE.mcap", nargs="?", help="learned knowledge or a recording")
    parser.add_argument("--garment", help="physical garment to fold (default: the demonstrated one; --live: towel)")
    loop = parser.add_mutually_exclusive_group()
    loop.add_argument("--closed-loop", dest="closed_loop", action="store_true", default=None,
                      help="a model: perceive the cloth after each action, check its C-AOG effect, retry or re-plan, "
                           "choose the next action by Earley prediction among those whose preconditions hold (default)")
    loop.add_argument("--open-loop", dest="closed_loop", action="store_false",
                      help="a model: execute the chosen parse graph as planned, without looking")
    parser.add_argument("--sample", action="store_true", help="sample the parse graph instead of the most probable (open loop)")
    parser.add_argument("--seed", type=int, default=None, help="seed for --sample (default: none)")
    parser.add_argument("--rate", type=float, default=1.0, help="recording playback speed (default: 1.0)")
    parser.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                        help="skip the first S seconds of a recording (default: 0)")
    live = parser.add_argument_group("live teleoperation (--live)")
    live.add_argument("--live", action="store_true", help="follow a live rig's hands (teleop xr, teleop stream, teleop synth --publish)")
    live.add_argument("--rig", help="the rig to follow (default: the first one heard)")
    live.add_argument("--clutch", choices=CLUTCHES, default="grip",
                      help="what engages an arm: grip held, button (A/X) toggles, or off: absolute through the rig's "
                           "calibration (default: grip)")
    live.add_argument("--gripper", choices=GRIPPERS, default=None,
                      help="what closes the gripper (default: the trigger with --clutch grip, else the grip)")
    live.add_argument("--stall", type=float, default=0.1, metavar="S",
                      help="stop an arm (decelerate to rest) when its stream is silent this long (default: 0.1)")
    parser.add_argument("--nodes", type=int, default=None, metavar="N",
                        help=f"cloth mesh nodes to aim at (a model or a recording: default the simulator's; --live: default "
                             f"{LIVE_NODES}, a cloth whose step fits the control cycle, docs/replay.md)")
    live.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S simulated seconds")
    live.add_argument("--serve", action="store_true", help="stream to a loopback rerun web viewer (its URL is printed)")
    parser.add_argument("--rrd", type=Path, help="rerun recording to write (default: out/replay/<stem>.rrd; --live: none)")
    parser.add_argument("--no-rrd", action="store_true", help="write no rerun recording")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors (and --json)")
    add_zenoh_arguments(parser, tls_name="robot")


def run(args: argparse.Namespace) -> int:
    if args.live:
        return _run_live(args)
    from teleop_aog.recorder.reader import find_recording
    from teleop_aog.replay.errors import ReplayError
    from teleop_aog.replay.run import ReplayRequest, format_replay, replay_source

    if args.source is None:
        raise ReplayError("give a model.json or a FILE.mcap to replay, or --live to follow a rig")
    source = find_recording(args.source)
    rrd = None if args.no_rrd else (args.rrd or Path("out") / "replay" / f"{source.stem}.rrd")
    report = replay_source(ReplayRequest(
        source=source, garment=args.garment, sample=args.sample, seed=args.seed, rate=args.rate,
        start_offset_s=args.start_offset, rrd=rrd, closed_loop=args.closed_loop, nodes=args.nodes,
    ))
    if args.json:
        print(json.dumps(report.to_json(), indent=1))
    elif not args.quiet:
        print(format_replay(report))
    return 0


def _run_live(args: argparse.Namespace) -> int:
    import sys

    from teleop_aog.recorder.session import ZenohOptions
    from teleop_aog.replay.defaults import LIVE_NODES
    from teleop_aog.replay.errors import ReplayError
    from teleop_aog.replay.live import LiveOptions
    from teleop_aog.replay.run import live_replay
    from teleop_aog.utils.stopping import StopSignals

    if args.source is not None:
        raise ReplayError(f"--live follows a rig: it takes no {args.source!r} (stream a recording with teleop stream)")
    options = LiveOptions(rig=args.rig, clutch=args.clutch, gripper=args.gripper, stall_s=args.stall,
                          duration_s=args.duration, nodes=LIVE_NODES if args.nodes is None else args.nodes, rrd=None if args.no_rrd else args.rrd, serve=args.serve,
                          zenoh=ZenohOptions.from_args(args))

    def started(message: str) -> None:
        if not args.quiet:
            print(message, file=sys.stderr, flush=True)

    with StopSignals("replay") as stopping:
        report = live_replay(options, args.garment, stopping.event, on_start=started)
    if stopping.received is not None:
        report.stopped_by = stopping.received.name
    if args.json:
        print(json.dumps(report.to_json(), indent=1))
    elif not args.quiet:
        print(report.summary())
    return stopping.exit_code(runs_until_stopped=args.duration is None)
