"""What the end-of-data confirmation proves (recorder/delivery.py, docs/hosts.md "Known limits"):
frames put at once on loopback, then the publisher's end-of-data query, then the recorder
stopped at once; how many frames it had written when it confirmed, and how many its file holds.

    .venv/bin/python bench/end_of_data.py                        # 100 kB and 1 kB frames, 40 runs each
    .venv/bin/python bench/end_of_data.py --sizes 30000 --runs 10 --settle 2

For each frame size, each run does both queries, in turn over the runs: ``with seq``, the
publishers' own (:meth:`recorder.delivery.Publishers.finish`: it names the last frame's seq),
and ``without``, a query without a payload (:func:`recorder.delivery.sync_with_recorders` with
no ``last_seq``: the handshake of older publishers, confirmed by the reply alone). One
recorder, one publisher session, a fresh pair a run; the frames are put as soon as the
recorder matched, or ``--settle`` seconds later. The figures are counts, not timings, but
the machine's load changes them: it is printed.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

KEY = "teleop/rig0/camera/head"
T0_NS = 1_700_000_000 * 10**9


def frame(seq: int, size: int) -> bytes:
    """A camera frame of about ``size`` bytes with its ``seq`` (a schemaless key: kept verbatim)."""
    stamp = T0_NS + seq * 10**9 // 30
    head = {"timestamp": {"sec": stamp // 10**9, "nsec": stamp % 10**9}, "frame_id": "head", "format": "jpeg", "seq": seq}
    return json.dumps({**head, "data": "A" * max(0, size - 120)}).encode()


def run(size: int, frames: int, with_seq: bool, settle_s: float = 0.0) -> tuple[bool, int, int, float]:
    """One run: (confirmed, frames written at the confirmation, frames in the file, s to confirm)."""
    from teleop_aog.recorder.delivery import CacheBudget, Publishers, StreamSize, sync_with_recorders
    from teleop_aog.recorder.reader import read_messages
    from teleop_aog.recorder.record import BackgroundRecorder, RecordOptions, SplitPolicy
    from teleop_aog.recorder.session import ZenohOptions, loopback_endpoint, open_session
    from teleop_aog.utils.ports import free_port

    payloads = [frame(i, size) for i in range(frames)]
    endpoint = loopback_endpoint(free_port())
    written = []
    with tempfile.TemporaryDirectory() as tmp:
        options = RecordOptions(out_dir=Path(tmp), split=SplitPolicy("none"),
                                zenoh=ZenohOptions(connect=(endpoint,), listen=(loopback_endpoint(free_port()),)))
        session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=False)
        try:
            with Publishers(session, [StreamSize(KEY, 30, len(payloads[0]))], cache=CacheBudget(10)) as publishers:
                with BackgroundRecorder(options, on_written=lambda s, _: written.append(s)) as recorder:
                    publishers.wait_matched(30, threading.Event())
                    time.sleep(settle_s)
                    for payload in payloads:
                        publishers.put(KEY, payload)
                    asked = time.monotonic()
                    if with_seq:
                        delivery = publishers.finish()
                        confirmed = delivery.confirmed == delivery.seen != set()
                    else:
                        confirmed = bool(sync_with_recorders(session))
                    took, at_confirmation = time.monotonic() - asked, len(written)
                    result = recorder.finish(30)
        finally:
            session.close()
        (file,) = result.files
        in_file = sum(1 for m in read_messages(file.path) if m.topic == KEY)
    return confirmed, at_confirmation, in_file, took


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="100000,1000", help="frame sizes, bytes, comma-separated")
    parser.add_argument("--frames", type=int, default=150)
    parser.add_argument("--runs", type=int, default=40, help="runs of each query a size")
    parser.add_argument("--settle", type=float, default=0.0, metavar="S", help="seconds between matching and the puts")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} at the start, {os.cpu_count()} cores")
    for size in (int(s) for s in args.sizes.split(",")):
        figures: dict[bool, list] = {True: [], False: []}
        for i in range(2 * args.runs):
            with_seq = i % 2 == 0
            figures[with_seq].append(run(size, args.frames, with_seq, args.settle))
        for with_seq, runs in figures.items():
            at = [r[1] for r in runs]
            print(f"{size} B x {args.frames}, settle {args.settle:g} s, query {'with seq' if with_seq else 'without'}: confirmed in "
                  f"{sum(r[0] for r in runs)}/{len(runs)} runs, {min(at)}-{max(at)} written at the confirmation, "
                  f"the file whole in {sum(r[2] == args.frames for r in runs)}/{len(runs)}, confirmed after "
                  f"{statistics.median(r[3] for r in runs) * 1e3:.0f} ms (median)")
    print(f"load average {os.getloadavg()[0]:.1f} at the end")


if __name__ == "__main__":
    main()
