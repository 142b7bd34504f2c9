"""Turn a recording (poses, paths, inputs, events, scene) or a model (AOG, Gaussians, mean
trajectories) into a rerun recording.

    teleop inspect sessions/20260101-120000/F_000.mcap          # -> out/inspect/F_000.rrd
    rerun out/inspect/F_000.rrd                                  # look at it (desktop)
    teleop inspect F_000.mcap --out /tmp/f.rrd
    teleop inspect F_000.mcap --serve                            # web viewer on 127.0.0.1 until stopped
    teleop inspect F_000.mcap --connect rerun+http://127.0.0.1:9876/proxy   # a running viewer
    teleop inspect model.json                                    # -> out/inspect/model.rrd

Head and hand poses are shown in the table frame (+z up) using the recording's calibration;
a model's points and trajectories in the garment frame. ``--serve`` runs until Ctrl-C, SIGTERM
or SIGHUP: the viewer process is then stopped and reaped, and the exit code is 0.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "recording or model.json -> rerun recording (.rrd file, web viewer or running viewer)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", metavar="FILE.mcap|model.json", type=Path, help="a recording or a learned model")
    parser.add_argument("--out", type=Path, default=None, metavar="PATH.rrd",
                        help="rerun file to write (default: out/inspect/<stem>.rrd; none with --serve/--connect "
                             "unless given)")
    parser.add_argument("--serve", action="store_true",
                        help="start the rerun web viewer on 127.0.0.1, print its URL, stay up until Ctrl-C")
    parser.add_argument("--connect", metavar="ADDR", default=None,
                        help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors (and the --serve URL)")


def run(args: argparse.Namespace) -> int:
    from teleop_aog.recorder.reader import find_recording
    from teleop_aog.viewer.inspect import InspectOptions, default_out, inspect_file, open_log, source_kind

    args.source = find_recording(args.source)
    source_kind(args.source)  # a bad file fails here, before any output exists

    out = args.out
    if out is None and not args.serve and args.connect is None:
        out = default_out(args.source)
    options = InspectOptions(source=args.source, out=out, serve=args.serve, connect=args.connect)
    log = open_log(options)
    try:
        summary = inspect_file(options.source, log)
        log.close()
        if not args.quiet:
            for line in summary.lines():
                print(line)
            if out is not None:
                print(f"wrote {out}")
        if args.serve:
            return _serve_until_stopped(log)
    finally:
        log.close()
        log.stop_viewer()
    return 0


def _serve_until_stopped(log) -> int:
    """0 when a signal stopped it; 1 if the viewer process ended by itself."""
    import sys

    from teleop_aog.utils.stopping import StopSignals

    with StopSignals("inspect") as stopping:  # from before the URL is printed: a signal right after it is a clean stop
        print(f"web viewer: {log.url}  (Ctrl-C to stop)", flush=True)
        while log.viewer.running and not stopping.event.wait(0.2):
            pass
    if stopping.received is None:
        print("teleop inspect: the rerun web viewer exited by itself", file=sys.stderr)
        return 1
    return 0
