"""Synthetic Oculus-style cloth-folding demonstrations for the paper's scenes A-F.

    teleop synth --scene all --demos 30 --out /tmp/synth          # 6 x 30 episode files
    teleop synth --scene F --demos 5 --subjects 3 --seed 7 --out /tmp/f
    teleop synth --scene A --garment trousers --demos 2 --out /tmp/tr
    teleop synth --scene F --task my_task.json --out /tmp/custom   # your own task grammar
    teleop record --out /tmp/live --episodes 2 &                   # then, live over zenoh:
    teleop synth --scene F --demos 2 --publish --rig rig0

Files are ``<out>/<scene>_<episode:03d>.mcap``, written through the recorder's writer exactly
as ``teleop record`` writes them; the same seed gives byte-identical files. ``--publish``
streams the same messages in real time (``--rate`` to speed up), stamped with the wall clock
unless ``--start-ns`` fixes the clock; Ctrl-C, SIGTERM or SIGHUP end it early (exit code 128 +
the signal's number).
"""

from __future__ import annotations

import argparse

HELP = "synthetic VR demonstrations (scenes A-F): write MCAP episodes or publish live"

SCENE_CHOICES = "A, B, C, D, E, F or all"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from teleop_aog.recorder.delivery import add_cache_argument
    from teleop_aog.recorder.session import add_zenoh_arguments

    parser.add_argument("--scene", default="all", help=f"scene(s), comma-separated: {SCENE_CHOICES} (default all)")
    parser.add_argument("--demos", type=int, default=30, metavar="N", help="demonstrations per scene (default 30)")
    parser.add_argument("--subjects", type=int, default=5, metavar="K", help="distinct subjects, round robin (default 5)")
    parser.add_argument("--garment", default="t-shirt", help="t-shirt, towel, trousers, shorts or dress (default t-shirt)")
    parser.add_argument("--task", metavar="FILE", help="task grammar JSON (default: fixtures/task.json, or derived)")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.add_argument("--out", metavar="DIR", default="synth", help="output directory (default ./synth)")
    parser.add_argument("--publish", action="store_true", help="stream live over zenoh instead of writing files")
    parser.add_argument("--rig", default="synth", help="rig name, the <rig> of teleop/<rig>/... (default synth)")
    parser.add_argument("--rate", type=float, default=1.0, help="--publish speed, x real time (default 1)")
    parser.add_argument("--start-ns", type=int, metavar="NS",
                        help="clock of the first message, ns since the epoch (default: seeded for files, wall clock live)")
    parser.add_argument("--quiet", action="store_true", help="no per-episode lines")
    add_cache_argument(parser)
    add_zenoh_arguments(parser, tls_name="rig")


def parse_scenes(text: str) -> tuple[str, ...]:
    from teleop_aog.fixtures.errors import FixturesError
    from teleop_aog.fixtures.synth import SCENE_ORDER

    if text.strip().lower() == "all":
        return SCENE_ORDER
    scenes = tuple(s.strip().upper() for s in text.split(",") if s.strip())
    bad = [s for s in scenes if s not in SCENE_ORDER]
    if bad or not scenes:
        raise FixturesError(f"--scene {text}: unknown scene; expected {SCENE_CHOICES}")
    return scenes


def run(args: argparse.Namespace) -> int:
    import sys
    import time
    from pathlib import Path

    from teleop_aog.fixtures.synth import SynthConfig, check_config, publish, write_episodes
    from teleop_aog.recorder.session import ZenohOptions

    cfg = SynthConfig(
        scenes=parse_scenes(args.scene),
        demos=args.demos,
        subjects=args.subjects,
        garment=args.garment,
        seed=args.seed,
        out=Path(args.out),
        rig=args.rig,
        task=Path(args.task) if args.task else None,
        start_ns=args.start_ns,
        rate=args.rate,
        quiet=args.quiet,
    )
    check_config(cfg)
    t0 = time.monotonic()
    if args.publish:
        from teleop_aog.recorder.delivery import CacheBudget

        cache = CacheBudget.from_args(args)
        from teleop_aog.utils.stopping import StopSignals

        with StopSignals("synth") as stopping:
            delivered = publish(cfg, ZenohOptions.from_args(args), stop=stopping.event, cache=cache)
        print(delivered.summary(cfg.rig, time.monotonic() - t0))
        problem = delivered.delivery.problem()
        if problem:
            print(f"teleop synth: {problem}", file=sys.stderr)
            return 1
        return stopping.exit_code(runs_until_stopped=False)
    paths = write_episodes(cfg)
    size = sum(p.stat().st_size for p in paths)
    print(f"wrote {len(paths)} episode(s) to {cfg.out} ({size / 1e6:.1f} MB) in {time.monotonic() - t0:.1f} s", file=sys.stdout)
    return 0
