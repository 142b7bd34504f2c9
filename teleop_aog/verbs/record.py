"""Record zenoh streams (``teleop/**`` by default) into MCAP files, one per episode.

    teleop record                                   # sessions/<YYYYmmdd-HHMMSS>/, until Ctrl-C or q
    teleop record --out /tmp/s --duration 30        # stop by itself after 30 s
    teleop record --episodes 3 --split episode      # three episodes, one file each
    teleop record --keys 'teleop/rig0/**' --split size:200 --quiet
    teleop stream fixtures/recordings/towel         # (in another terminal) something to record

Files are ``<scene>_<episode:03d>.mcap`` (scene from SceneInfo, X if unknown). In a terminal:
a live status and keys -- space starts/stops an episode by hand, r re-records the episode in
progress, q quits. Ctrl-C, SIGTERM and SIGHUP (an SSH session that went away) also finish the
file cleanly and print a summary; a second signal stops at once, leaving a file that
``teleop recover`` salvages. Exit code 0, or 128 + the signal's number when a signal cut a
``--duration`` or ``--episodes`` recording short.
"""

from __future__ import annotations

import argparse

HELP = "record zenoh streams into MCAP files (live status, episode keys)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from teleop_aog.recorder.defaults import DEFAULT_MIN_FREE_MB
    from teleop_aog.recorder.session import add_zenoh_arguments

    parser.add_argument("--out", metavar="DIR", help="output directory (default sessions/<YYYYmmdd-HHMMSS>/)")
    parser.add_argument("--keys", action="append", metavar="KEYEXPR",
                        help="key expression to subscribe to, repeatable (default teleop/**)")
    parser.add_argument("--split", default="episode", metavar="MODE",
                        help="none | episode | size:MB | duration:S (default episode)")
    parser.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    parser.add_argument("--episodes", type=int, metavar="N", help="stop after N episodes have ended")
    parser.add_argument("--min-free", type=float, default=DEFAULT_MIN_FREE_MB, metavar="MB",
                        help=f"stop cleanly below this much free disk space (default {DEFAULT_MIN_FREE_MB:g} MB; 0: never)")
    parser.add_argument("--quiet", action="store_true", help="no status or log lines; only the summary")
    add_zenoh_arguments(parser, tls_name="recorder")


def run(args: argparse.Namespace) -> int:
    import sys
    import time
    from pathlib import Path

    from teleop_aog.recorder.record import Controls, RecordOptions, SplitPolicy, check_free_space, record
    from teleop_aog.recorder.session import ZenohOptions, describe
    from teleop_aog.recorder.status import LogControls, TerminalControls, format_summary
    from teleop_aog.utils.stopping import StopSignals

    out = Path(args.out) if args.out else Path("sessions") / time.strftime("%Y%m%d-%H%M%S")
    options = RecordOptions(
        out_dir=out,
        keys=tuple(args.keys or ("teleop/**",)),
        split=SplitPolicy.parse(args.split),
        duration_s=args.duration,
        episodes=args.episodes,
        zenoh=ZenohOptions.from_args(args),
        min_free_mb=args.min_free,
    )
    check_free_space(options)  # before the banner: a refusal is the only line
    where = describe(options.zenoh, listen_default=True)
    interactive = sys.stdin.isatty() and sys.stdout.isatty()
    if args.quiet:
        controls = Controls()
    elif interactive:
        controls = TerminalControls()
    else:
        controls = LogControls()
    if not args.quiet:
        print(f"recording {' '.join(options.keys)} ({where}) into {out}/ -- "
              f"{'q or ' if interactive else ''}Ctrl-C to stop", file=sys.stderr, flush=True)
    with StopSignals("record") as stopping:
        result = record(options, stop=stopping.event, controls=controls)
    if stopping.received is not None:
        result.stopped_by = stopping.received.name
    print(format_summary(result), flush=True)
    if result.failure:
        print(f"teleop record: {result.failure}", file=sys.stderr)
        return 1
    return stopping.exit_code(runs_until_stopped=args.duration is None and args.episodes is None)
