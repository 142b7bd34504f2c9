"""Publish a camera on zenoh as JPEG pictures, beside the rig's streams.

    teleop record --out /tmp/live &                          # a recorder (listens on 127.0.0.1:7447)
    teleop xr &                                              # the headset's streams, rig "xr"
    teleop camera                                            # /dev/video0 as teleop/xr/camera/head/image
    teleop camera /dev/video2 --name table --size 1280x720 --fps 15
    teleop camera clip.mp4 --rig rig0                        # a video file, at its own timing
    teleop camera 'testsrc2=size=640x480:rate=30' --format lavfi   # FFmpeg's generated test picture
    teleop camera /dev/video0 -o input_format=yuyv422        # any FFmpeg demuxer option

Pictures go out as foxglove.CompressedImage (JPEG) on teleop/<rig>/camera/<name>/image,
stamped on the rig's clock (the host's wall clock, as the rig's poses), so `teleop record`
records them beside the poses and Foxglove shows them. A V4L2 camera's own MJPEG is passed
through as it comes; other frames are encoded at --quality. Frames are published once a
subscriber matches. Ctrl-C, SIGTERM or SIGHUP stop it (exit 0 for a camera; 128 + the signal's
number when it cut a file short); the summary says what was published, dropped and skipped.
"""

from __future__ import annotations

import argparse

HELP = "publish a camera (V4L2, a video file, a generated source) on zenoh as JPEG foxglove.CompressedImage"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from teleop_aog.recorder.delivery import add_cache_argument
    from teleop_aog.recorder.session import add_zenoh_arguments

    parser.add_argument("source", nargs="?", default="/dev/video0", metavar="DEVICE|FILE|SOURCE",
                        help="a V4L2 device, a video file, or an FFmpeg source with --format (default /dev/video0)")
    parser.add_argument("--rig", default="xr", help="rig name, the <rig> of teleop/<rig>/... (default xr, as teleop xr)")
    parser.add_argument("--name", default="head", help="the camera's name in its key and frame <name>_optical (default head)")
    parser.add_argument("--fps", type=float, default=30.0, help="frames a second at most; asked of a V4L2 camera (default 30)")
    parser.add_argument("--size", metavar="WxH", help="picture size, e.g. 640x480 (default: the source's own)")
    parser.add_argument("--quality", type=int, default=80, metavar="Q", help="JPEG quality 1-100 of encoded frames (default 80)")
    parser.add_argument("--format", dest="input_format", metavar="FMT",
                        help="FFmpeg input format: v4l2, lavfi, ... (default: v4l2 for /dev/..., else from the file)")
    parser.add_argument("-o", "--option", dest="input_options", action="append", default=[], metavar="KEY=VALUE",
                        help="an FFmpeg demuxer option, repeatable (e.g. input_format=yuyv422 for a V4L2 camera)")
    parser.add_argument("--wait", type=float, metavar="S",
                        help="give up if no subscriber matches within S seconds (default: wait as long as it takes)")
    parser.add_argument("--quiet", action="store_true", help="print nothing but errors and the summary")
    add_cache_argument(parser)
    add_zenoh_arguments(parser, tls_name="rig")


def run(args: argparse.Namespace) -> int:
    import sys
    import time

    from teleop_aog.recorder.delivery import CacheBudget
    from teleop_aog.recorder.session import ZenohOptions
    from teleop_aog.rig.camera import CameraOptions, parse_option, parse_size
    from teleop_aog.rig.camera import run as run_camera
    from teleop_aog.utils.stopping import StopSignals

    options = CameraOptions(
        source=args.source, rig=args.rig, name=args.name, input_format=args.input_format,
        input_options=tuple(parse_option(o) for o in args.input_options),
        size=parse_size(args.size) if args.size else None, fps=args.fps, quality=args.quality,
        match_timeout_s=args.wait, cache=CacheBudget.from_args(args), zenoh=ZenohOptions.from_args(args),
    )
    terminal = sys.stderr.isatty() and not args.quiet
    shown = [0.0]

    def waiting() -> None:
        if not args.quiet:
            print(f"teleop camera: {options.source} opened; waiting for a subscriber to {options.key} ...",
                  file=sys.stderr, flush=True)

    def progress(result) -> None:
        now = time.monotonic()
        if now - shown[0] >= 1.0:
            shown[0] = now
            print(f"\r{result.published} frames, dropped {result.dropped}, skipped {result.skipped}",
                  end="", file=sys.stderr, flush=True)

    with StopSignals("camera") as stopping:
        result = run_camera(options, stop=stopping.event, on_waiting=waiting, on_frame=progress if terminal else None)
    if terminal and shown[0]:
        print(file=sys.stderr)
    print(result.summary())
    if result.error:
        print(f"teleop camera: {options.source}: the source failed after {result.published} frames ({result.error})",
              file=sys.stderr)
        return 1
    problem = result.delivery.problem()
    if problem:
        print(f"teleop camera: {problem}", file=sys.stderr)
        return 1
    return stopping.exit_code(runs_until_stopped=result.endless)
