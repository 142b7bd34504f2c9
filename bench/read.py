"""Reading a long recording in log-time order: the peak memory and speed of
``recorder.reader.read_messages`` (a merge chunk by chunk) against the whole-file sort it
replaced, with the file-order read as the ceiling, each in a process of its own.

    .venv/bin/python bench/read.py --out /tmp/bench-read                   # 10 min of a rig and a 30 kB camera
    .venv/bin/python bench/read.py --minutes 2 --camera-kb 0 --out /tmp/b  # poses only

The recording is written once into ``--out`` through the recorder's own writer
(``recorder.writer.EpisodeWriter``, default chunking): the committed t-shirt fixture F_000's
messages (head, hands, inputs, events, scene, tf at its rates) repeated end to end for
``--minutes``, and, with ``--camera-kb``, a camera stream of pictures of that size at 30 Hz
beside them. Each mode then reads it whole in a fresh interpreter; the figures are its wall
time and its peak resident memory (``ru_maxrss``), minus what the same interpreter holds after
importing the reader.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CAMERA_HZ = 30
MODES = ("file order", "log-time merge", "whole-file sort")

_READ = """
import resource, sys, time
from teleop_aog.recorder.chunk_reader import read_file_messages
from teleop_aog.recorder.reader import _LOG_TIME, Message, read_messages
mode, path = sys.argv[1], sys.argv[2]
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t = time.perf_counter()
if mode == "file order":
    n = sum(1 for _ in read_file_messages(path, Message))
elif mode == "log-time merge":
    n = sum(1 for _ in read_messages(path))
else:
    n = sum(1 for _ in sorted(read_file_messages(path, Message), key=_LOG_TIME))
wall = time.perf_counter() - t
print(n, wall, (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) * 1024)
"""


def write(path: Path, minutes: float, camera_kb: float) -> int:
    """The recording (module docstring); the messages written."""
    from teleop_aog.fixtures import recordings
    from teleop_aog.recorder.reader import read_messages
    from teleop_aog.recorder.writer import EpisodeWriter

    source = next(p for p in recordings("t-shirt") if p.name == "F_000.mcap")
    messages = [(m.topic, m.data, m.log_time_ns) for m in read_messages(source)]
    t0, span = messages[0][2], messages[-1][2] - messages[0][2] + 10**7
    picture = base64.b64encode(os.urandom(int(camera_kb * 1000 * 3 / 4))).decode() if camera_kb else ""
    total_ns, n, seq = int(minutes * 60e9), 0, 0
    with EpisodeWriter(path, metadata={"rig": "rig0"}) as writer:
        for rep in range(int(total_ns // span) + 1):
            shift = rep * span
            batch = [(topic, data, t - t0 + shift) for topic, data, t in messages if t - t0 + shift < total_ns]
            if picture:
                for k in range(int(span * CAMERA_HZ // 10**9)):
                    t = shift + k * 10**9 // CAMERA_HZ
                    if t < total_ns:
                        stamp = {"sec": t // 10**9, "nsec": t % 10**9}
                        body = {"timestamp": stamp, "frame_id": "head", "format": "jpeg", "seq": seq, "data": picture}
                        batch.append(("teleop/rig0/camera/head/image", json.dumps(body).encode(), t))
                        seq += 1
            for topic, data, t in sorted(batch, key=lambda m: m[2]):
                writer.write(topic, data, t)
                n += 1
    return n


def read(mode: str, path: Path) -> tuple[int, float, int]:
    done = subprocess.run([sys.executable, "-c", _READ, mode, str(path)], capture_output=True, text=True, check=True)
    n, wall, rss = done.stdout.split()
    return int(n), float(wall), int(rss)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the recording (default 10)")
    ap.add_argument("--camera-kb", type=float, default=30.0, help="a camera's picture size at 30 Hz, kB (0: none; default 30)")
    ap.add_argument("--runs", type=int, default=3, help="reads per mode; the fastest is printed (default 3)")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / f"session_{args.minutes:g}min_{args.camera_kb:g}kB.mcap"
    if not path.exists():
        t = time.perf_counter()
        n = write(path, args.minutes, args.camera_kb)
        print(f"wrote {path}: {n} messages, {path.stat().st_size / 1e6:.0f} MB in {time.perf_counter() - t:.0f} s")
    print(f"reading {path} ({path.stat().st_size / 1e6:.0f} MB), load {os.getloadavg()[0]:.1f}")
    rows = {}
    for mode in MODES:
        runs = [read(mode, path) for _ in range(args.runs)]
        n, wall, _ = min(runs, key=lambda r: r[1])
        rows[mode] = (n, wall, max(r[2] for r in runs))
    ceiling = rows["file order"][1]
    print(f"{'mode':<16} {'messages':>9} {'wall s':>7} {'k msg/s':>8} {'x ceiling':>9} {'peak MB':>8}")
    for mode, (n, wall, rss) in rows.items():
        print(f"{mode:<16} {n:>9} {wall:>7.2f} {n / wall / 1e3:>8.0f} {ceiling / wall:>9.2f} {rss / 1e6:>8.0f}")
    print(f"load {os.getloadavg()[0]:.1f}; memory of the merge / the sort: "
          f"{rows['log-time merge'][2] / max(rows['whole-file sort'][2], 1):.3f}")


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
