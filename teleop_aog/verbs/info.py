"""Describe recordings: topics, counts, rates, duration, drops, invalid messages, episodes, scene.

    teleop info sessions/20260101-120000/F_000.mcap
    teleop info sessions/20260101-120000/            # every .mcap below it, and a total
    teleop info fixtures/recordings/ --json | python -m json.tool

A file that is empty, not MCAP, truncated or corrupt is reported on one line naming it (exit 2);
a truncated recording can be salvaged with ``teleop recover``. In a directory the readable files
are described first and each bad one gets its line after them (exit 2): a session being recorded
has its open file among them.
"""

from __future__ import annotations

import argparse
import sys

HELP = "describe recordings: topics, counts, rates, drops, episodes, scene (--json too)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", metavar="FILE|DIR", help="a recording, or a directory searched for *.mcap")
    parser.add_argument("--json", action="store_true", help='print JSON: {"files": [one object per file], "total": {...}}')


def run(args: argparse.Namespace) -> int:
    from teleop_aog.recorder.errors import RecorderError
    from teleop_aog.recorder.reader import dumps_info, find_recordings, format_infos, info

    infos, problems = [], []
    for path in find_recordings(args.path):
        try:
            infos.append(info(path))
        except RecorderError as exc:
            problems.append(str(exc))
    if infos and args.json:
        print(dumps_info(infos))
    elif infos:
        print(format_infos(infos))
    for problem in problems:
        print(f"teleop info: {problem}", file=sys.stderr)
    return 2 if problems else 0
