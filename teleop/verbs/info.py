"""Describe recordings: topics, counts, rates, duration, drops, invalid messages, episodes, scene.

    teleop info sessions/20260101-120000/F_000.mcap
    teleop info sessions/20260101-120000/            # every .mcap below it, and a total
    teleop info fixtures/recordings/ --json | python -m json.tool

A file that is empty, not MCAP, truncated or corrupt is reported on one line naming it (exit 2);
a truncated recording can be salvaged with ``teleop recover``.
"""

from __future__ import annotations

import argparse

HELP = "describe recordings: topics, counts, rates, drops, episodes, scene (--json too)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", metavar="FILE|DIR", help="a recording, or a directory searched for *.mcap")
    parser.add_argument("--json", action="store_true", help='print JSON: {"files": [one object per file], "total": {...}}')


def run(args: argparse.Namespace) -> int:
    from recorder.reader import dumps_info, find_recordings, format_info, format_total, info

    infos = [info(path) for path in find_recordings(args.path)]
    if args.json:
        print(dumps_info(infos))
        return 0
    print("\n\n".join(format_info(i) for i in infos))
    if len(infos) > 1:
        print("\n" + format_total(infos))
    return 0
