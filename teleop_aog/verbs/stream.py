"""Publish a recording over zenoh at its original timing.

    teleop record --out /tmp/session &                 # a subscriber (listens on 127.0.0.1:7447)
    teleop stream fixtures/recordings/towel/F_000.mcap # waits for it, then plays the file
    teleop stream sessions/20260101-120000/ --rate 0   # a directory, as fast as possible
    teleop stream fixtures/recordings/t-shirt --loop --topics 'head|right' --start-offset 2.5

Each message goes out on its MCAP topic (the zenoh key), payload bytes unchanged (a SceneInfo
without ``episode_start``, of a file written offline, gets the one a live rig sends). Nothing is
sent until a subscriber matches (``--wait`` seconds at most). Ctrl-C, SIGTERM or SIGHUP stop
it (a ``--loop`` runs until then): exit code 0, or 128 + the signal's number when a signal cut a
single pass short.
"""

from __future__ import annotations

import argparse

HELP = "publish a recording over zenoh at its original timing"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from teleop_aog.recorder.delivery import add_cache_argument
    from teleop_aog.recorder.session import add_zenoh_arguments

    parser.add_argument("path", metavar="FILE.mcap|DIR", help="a recording, or a directory of them")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="time scale: 2 = twice as fast, 0 = as fast as possible (default 1)")
    parser.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    parser.add_argument("--topics", metavar="REGEX", help="only topics matching this regex (re.search)")
    parser.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                        help="skip the first S seconds of each file (default 0)")
    parser.add_argument("--wait", type=float, default=10.0, metavar="S",
                        help="give up if no subscriber matches within S seconds (default 10)")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")
    add_cache_argument(parser)
    add_zenoh_arguments(parser, tls_name="rig")


def run(args: argparse.Namespace) -> int:
    import sys

    from teleop_aog.recorder.delivery import CacheBudget
    from teleop_aog.recorder.reader import find_recordings
    from teleop_aog.recorder.session import ZenohOptions
    from teleop_aog.recorder.stream import StreamOptions, stream
    from teleop_aog.utils.stopping import StopSignals

    options = StreamOptions(
        paths=tuple(find_recordings(args.path)),
        rate=args.rate,
        loop=args.loop,
        topics=args.topics,
        start_offset_s=args.start_offset,
        match_timeout_s=args.wait,
        cache=CacheBudget.from_args(args),
        zenoh=ZenohOptions.from_args(args),
    )
    if not args.quiet:
        print(f"waiting for a subscriber (up to {args.wait:g} s) ...", file=sys.stderr, flush=True)
    with StopSignals("stream") as stopping:
        result = stream(options, stop=stopping.event)
    if not args.quiet:
        _report(args.path, result)
    problem = result.delivery.problem()
    if problem:
        print(f"teleop stream: {problem}", file=sys.stderr)
        return 1
    return stopping.exit_code(runs_until_stopped=args.loop)


def _report(path: str, result) -> None:
    how = "interrupted after" if result.interrupted else "sent"
    confirmed = f", all received by {result.synced} recorder(s)" if result.synced else ""
    print(f"{path}: {how} {result.total} messages on {len(result.sent)} topics "
          f"in {result.duration_s:.2f} s ({result.passes} full pass{'es' if result.passes != 1 else ''}){confirmed}")
    width = max(len(t) for t in result.sent)
    for topic, count in result.sent.items():
        note = "  (no subscriber matched)" if topic in result.unmatched else ""
        print(f"  {topic:<{width}}  {count:>8}{note}")
