"""Salvage a crashed or truncated recording into a valid, indexed MCAP file.

    teleop recover sessions/20260101-120000/F_000.mcap          # -> F_000.recovered.mcap beside it
    teleop recover crashed.mcap -o salvaged.mcap && teleop info salvaged.mcap

Reads every complete chunk up to the end of the data or the first damaged record and writes
them, with schemas, channels and metadata, into a new file. Exit codes (as the mcap CLI's):
0 the input was complete (nothing lost), 3 it was truncated or damaged (the rest is kept),
1 nothing could be read; 2 the input does not exist.
"""

from __future__ import annotations

import argparse

HELP = "salvage a truncated recording into a valid, indexed file"

EXIT_COMPLETE, EXIT_NOTHING, EXIT_PARTIAL = 0, 1, 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", metavar="FILE", help="the recording to salvage")
    parser.add_argument("-o", "--output", metavar="OUT",
                        help="where to write the salvaged file (default: <stem>.recovered.mcap beside FILE)")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")


def run(args: argparse.Namespace) -> int:
    import sys

    from teleop_aog.recorder.recover import recover

    report = recover(args.path, args.output)
    if not report.readable or (report.messages == 0 and not report.complete):
        if report.readable:
            report.output.unlink(missing_ok=True)
        print(f"teleop recover: {report.source}: nothing could be read ({report.problem})", file=sys.stderr)
        return EXIT_NOTHING
    if not args.quiet:
        state = "complete, nothing lost" if report.complete else f"{report.problem}: the rest is lost"
        print(f"{report.source}: {state}")
        print(f"kept {report.messages} messages over {report.span_s:.3f} s "
              f"({report.first_log_time_ns} .. {report.last_log_time_ns} ns) -> {report.output}")
        for topic, n in sorted(report.counts.items()):
            print(f"  {topic}: {n}")
        if report.metadata:
            print(f"  metadata: {', '.join(report.metadata)}")
    return EXIT_COMPLETE if report.complete else EXIT_PARTIAL
