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
    teleop replay fixtures/recordings/towel/ --robot-mcap out/robot --cameras head,left_wrist,right_wrist

--robot-mcap DIR writes the robot side of each episode (docs/replay.md "The robot data"):
joint states and commands, end-effector poses, tf, the cloth at a low rate, the action segments
and, with --cameras, the head and wrist cameras' JPEG frames (also logged to rerun), as
DIR/<stem>.mcap; `teleop export DIR --format lerobot|rosbag2` turns them into training data.
A directory of recordings is replayed file by file.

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

#: A stopped live replay still writes its robot data and compacts its rerun file (``rrd
#: optimize``, tens of seconds for a long session): more time than a verb's default.
REPLAY_FINISH_LIMIT_S = 120.0

HELP = "run model.json (learned knowledge), FILE.mcap (a teleop session) or --live (a rig) on the simulated Baxter"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from teleop_aog.recorder.session import add_zenoh_arguments
    from teleop_aog.replay.defaults import CLUTCHES, GRIPPERS, LIVE_NODES

    parser.add_argument("source", metavar="model.json|FILE.mcap|DIR", nargs="?",
                        help="learned knowledge, a recording, or a directory of recordings (each replayed)")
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
    parser.add_argument("--nodes", type=int, default=None, metavar="N",
                        help=f"cloth nodes to aim at (default: the simulator's; --live {LIVE_NODES}: a cloth whose step fits "
                             "the control cycle, docs/replay.md)")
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
    live.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S simulated seconds")
    live.add_argument("--serve", action="store_true", help="stream to a loopback rerun web viewer (its URL is printed)")
    data = parser.add_argument_group("robot data (--robot-mcap) and cameras")
    data.add_argument("--robot-mcap", type=Path, metavar="DIR",
                      help="write each episode's robot side (joints, commands, poses, tf, cloth, actions, cameras) "
                           "to DIR/<stem>.mcap (live: DIR/live-<UTC time>.mcap)")
    data.add_argument("--robot-hz", type=float, default=30.0, metavar="HZ",
                      help="joint states, commands, poses and tf a second of robot time (default: 30)")
    data.add_argument("--cloth-hz", type=float, default=2.0, metavar="HZ", help="cloth states a second (default: 2)")
    data.add_argument("--cameras", default="none", metavar="LIST",
                      help="cameras to render: head, left_wrist, right_wrist, comma-separated, or all (default: none; "
                           "each costs CPU, docs/replay.md)")
    data.add_argument("--camera-hz", type=float, default=5.0, metavar="HZ", help="frames a second per camera (default: 5)")
    data.add_argument("--camera-size", default="128x96", metavar="WxH", help="pixels, even numbers (default: 128x96)")
    data.add_argument("--renderer", choices=("tiny", "hardware", "auto"), default="tiny",
                      help="pybullet's TinyRenderer (CPU), the OpenGL one (EGL, a GPU), or auto: hardware where a GPU "
                           "is present (default: tiny)")
    parser.add_argument("--rrd", type=Path, help="rerun recording to write (default: out/replay/<stem>.rrd; --live: none)")
    parser.add_argument("--no-rrd", action="store_true", help="write no rerun recording")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors (and --json)")
    add_zenoh_arguments(parser, tls_name="robot")


def _robot_data(args: argparse.Namespace):
    from teleop_aog.replay.robot_data import RobotDataConfig
    from teleop_aog.robot.camera import CameraConfig, parse_cameras, parse_size

    width, height = parse_size(args.camera_size)
    cameras = CameraConfig(cameras=parse_cameras(args.cameras), hz=args.camera_hz, width=width, height=height,
                           renderer=args.renderer)
    return RobotDataConfig(hz=args.robot_hz, cloth_hz=args.cloth_hz, cameras=cameras)


def run(args: argparse.Namespace) -> int:
    if args.live:
        return _run_live(args)
    import sys

    from teleop_aog.recorder.reader import find_recordings
    from teleop_aog.replay.errors import ReplayError
    from teleop_aog.replay.run import ReplayRequest, format_replay, replay_source

    if args.source is None:
        raise ReplayError("give a model.json or a FILE.mcap to replay, or --live to follow a rig")
    robot_data = _robot_data(args)
    sources = find_recordings(args.source)
    if len(sources) > 1 and args.rrd is not None:
        raise ReplayError(f"{args.source}: holds {len(sources)} recordings; --rrd names one file (leave it out: "
                          "out/replay/<stem>.rrd each)")
    reports = []
    for i, source in enumerate(sources, 1):
        if len(sources) > 1 and not args.quiet:
            print(f"teleop replay: [{i}/{len(sources)}] {source}", file=sys.stderr, flush=True)
        rrd = None if args.no_rrd else (args.rrd or Path("out") / "replay" / f"{source.stem}.rrd")
        report = replay_source(ReplayRequest(
            source=source, garment=args.garment, sample=args.sample, seed=args.seed, rate=args.rate,
            start_offset_s=args.start_offset, rrd=rrd, closed_loop=args.closed_loop, nodes=args.nodes,
            robot_mcap=args.robot_mcap, robot_data=robot_data,
        ))
        reports.append(report)
        if args.json:
            continue
        if not args.quiet:
            print(format_replay(report))
    if args.json:
        out = [r.to_json() for r in reports]
        print(json.dumps(out[0] if len(sources) == 1 and not Path(args.source).is_dir() else out, indent=1))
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
                          duration_s=args.duration,
                          nodes=LIVE_NODES if args.nodes is None else args.nodes,
                          rrd=None if args.no_rrd else args.rrd, serve=args.serve,
                          zenoh=ZenohOptions.from_args(args))

    def started(message: str) -> None:
        if not args.quiet:
            print(message, file=sys.stderr, flush=True)

    robot_data = _robot_data(args)
    with StopSignals("replay", finish_limit_s=REPLAY_FINISH_LIMIT_S) as stopping:
        report = live_replay(options, args.garment, stopping.event, on_start=started, robot_mcap=args.robot_mcap,
                             robot_data=robot_data)
    if stopping.received is not None:
        report.stopped_by = stopping.received.name
    if args.json:
        print(json.dumps(report.to_json(), indent=1))
    elif not args.quiet:
        from teleop_aog.replay.run import format_robot_data

        print(report.summary() + format_robot_data(report.robot_mcap))
    return stopping.exit_code(runs_until_stopped=args.duration is None)
