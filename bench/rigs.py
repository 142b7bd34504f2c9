"""One recorder, N rigs: where latency passes 5 ms or anything is lost (issue 25, item 6).

    .venv/bin/python bench/rigs.py                       # N = 1, 2, 4, 8, ... until a goal fails
    .venv/bin/python bench/rigs.py --rigs 1 4 --seconds 5

Each rig is a publisher process of its own, as a headset's bridge is: the product's publishers
(``recorder.delivery.Publishers``, advanced, with their cache) on its five pose and input
streams at 90 Hz (bench/record.py's ~200-byte payloads), and the first rig also a camera
(``teleop/rig0/camera/head/image``, a ``foxglove.CompressedImage`` of ``--camera-kb`` kB of JPEG
bytes, base64 in JSON, at 30 Hz). Every payload carries its send time. The recorder is the
product's engine (``recorder.record.BackgroundRecorder``, one MCAP file) listening on a free
loopback port; every rig connects to it. A rig publishes for ``--seconds``, then asks the
recorder to confirm it has everything (``Publishers.finish``); then the recorder stops.

Per N: messages a second into the file, publish-to-written latency of the pose messages and of
the camera's (p50, p99, max: the message is in the writer's chunk), what was lost (sent -
recorded, per rig), the gaps the recorder recorded, the longest put, and the recorder's CPU
time a message (over the whole run, idle time included). Every N given runs, unless one loses
anything or its pose p99 passes four times ``--p99-ms`` (5); the last line names the N that met
both goals. All processes share this machine's cores, the rigs' with the recorder's: a
real rig's bridge runs on its own host, so these figures are a lower bound of N.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RATE_HZ = 90
CAMERA_HZ = 30
TIMEOUT_S = 300
IMAGE = ('{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"head_camera","format":"jpeg","seq":%d,"data":"%s"}')


sys.path.insert(0, str(ROOT / "bench"))
import record as loopback  # noqa: E402  bench/record.py: payload templates and the stamp pattern


def _keys(rig: int) -> list[str]:
    return [f"teleop/rig{rig}/{p}/pose" for p in ("head", "left", "right")] + [
        f"teleop/rig{rig}/{h}/input" for h in ("left", "right")]


def _camera_key(rig: int) -> str:
    return f"teleop/rig{rig}/camera/head/image"


def publish(endpoint: str, rig: int, seconds: float, camera_kb: float) -> None:
    """A rig's process: its streams at their rates for ``seconds``; prints what it sent."""
    from teleop_aog.recorder.delivery import Publishers
    from teleop_aog.recorder.session import ZenohOptions, open_session

    session = open_session(ZenohOptions(connect=(endpoint,)), listen_default=False)
    keys = _keys(rig)
    camera = _camera_key(rig) if camera_kb > 0 else None
    jpeg = base64.b64encode(os.urandom(int(camera_kb * 1000))).decode() if camera else ""
    sent = dict.fromkeys(keys + ([camera] if camera else []), 0)
    slowest = 0.0
    with Publishers(session, list(sent)) as publishers:
        publishers.wait_matched(60, threading.Event())
        start, tick = time.monotonic(), 0
        while time.monotonic() - start < seconds:
            batch = time.monotonic()
            now = time.time_ns()
            sec, nsec = now // 10**9, now % 10**9
            for key in keys:
                if key.endswith("input"):
                    payload = loopback.INPUT % (sec, nsec, key.split("/")[2], tick)
                else:
                    payload = loopback.POSE % (sec, nsec, tick)
                publishers.put(key, payload.encode())
                sent[key] += 1
            if camera and tick % (RATE_HZ // CAMERA_HZ) == 0:
                publishers.put(camera, (IMAGE % (sec, nsec, sent[camera], jpeg)).encode())
                sent[camera] += 1
            slowest = max(slowest, time.monotonic() - batch)
            tick += 1
            delay = start + tick / RATE_HZ - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        delivery = publishers.finish()
    session.close()
    print(json.dumps({"sent": sent, "slowest_s": slowest, "confirmed": len(delivery.confirmed)}), flush=True)


def recorder(endpoint: str, out_dir: str) -> None:
    """The recorder engine until SIGTERM; prints its counts and latencies as JSON."""
    from teleop_aog.recorder.record import BackgroundRecorder, RecordOptions, SplitPolicy
    from teleop_aog.recorder.session import ZenohOptions

    pose_ns: list[int] = []
    camera_ns: list[int] = []

    def on_written(sample, written_ns):
        key, data, _arrival = sample
        m = loopback.STAMP.search(data)
        if m:
            (camera_ns if "/camera/" in key else pose_ns).append(
                written_ns - (int(m.group(1)) * 10**9 + int(m.group(2))))

    options = RecordOptions(out_dir=Path(out_dir), split=SplitPolicy("none"), zenoh=ZenohOptions(listen=(endpoint,)))
    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())
    cpu0 = time.process_time()
    with BackgroundRecorder(options, on_written=on_written) as running:
        print("ready", flush=True)
        done.wait(TIMEOUT_S)
        result = running.finish(60)
    cpu_s = time.process_time() - cpu0
    (stats,) = result.files
    print(json.dumps({"counts": dict(stats.counts), "drops": stats.total_drops, "gaps": len(stats.gaps),
                      "span_s": (stats.last_log_time_ns - stats.first_log_time_ns) / 1e9, "cpu_s": cpu_s,
                      "bytes": stats.path.stat().st_size,
                      "pose": loopback.percentiles(pose_ns), "camera": loopback.percentiles(camera_ns)}), flush=True)


def _spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, *args], stdout=subprocess.PIPE, text=True)


def run(n: int, seconds: float, camera_kb: float, tmp: str) -> dict:
    """One recorder and ``n`` rigs; the figures of the run."""
    from teleop_aog.recorder.session import loopback_endpoint
    from teleop_aog.utils.ports import free_port

    endpoint = loopback_endpoint(free_port())
    rec = _spawn("_recorder", endpoint, f"{tmp}/n{n}")
    if rec.stdout.readline().strip() != "ready":
        raise SystemExit("bench: the recorder did not start")
    rigs = [_spawn("_publish", endpoint, str(i), str(seconds), str(camera_kb if i == 0 else 0)) for i in range(n)]
    try:
        outs = [json.loads(p.communicate(timeout=seconds + TIMEOUT_S)[0].strip().splitlines()[-1]) for p in rigs]
        rec.send_signal(signal.SIGTERM)
        rec_out, _ = rec.communicate(timeout=120)
    except (subprocess.TimeoutExpired, IndexError, json.JSONDecodeError):
        raise SystemExit(f"bench: N={n} did not finish (a rig or the recorder failed)") from None
    finally:
        for proc in (rec, *rigs):
            proc.kill()
    got = json.loads(rec_out.strip().splitlines()[-1])
    sent = {k: v for out in outs for k, v in out["sent"].items()}
    lost = sum(max(0, v - got["counts"].get(k, 0)) for k, v in sent.items())
    recorded = sum(got["counts"].get(k, 0) for k in sent)
    return {"n": n, "sent": sum(sent.values()), "recorded": recorded, "lost": lost, "drops": got["drops"],
            "gaps": got["gaps"], "rate": recorded / got["span_s"] if got["span_s"] else 0.0,
            "pose": got["pose"], "camera": got["camera"], "slowest_put_ms": max(o["slowest_s"] for o in outs) * 1e3,
            "unconfirmed": sum(1 for o in outs if o["confirmed"] < 1),
            "cpu_us": got["cpu_s"] / recorded * 1e6 if recorded else None}


def _ms(value) -> str:
    return "-" if value is None else f"{value:.2f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rigs", type=int, nargs="+", default=[1, 2, 4, 8, 16, 32],
                        help="the N to try, in order (default 1 2 4 8 16 32)")
    parser.add_argument("--seconds", type=float, default=10.0, help="publishing time a run (default 10)")
    parser.add_argument("--camera-kb", type=float, default=100.0, help="the first rig's camera image size, kB (0: none)")
    parser.add_argument("--p99-ms", type=float, default=5.0, help="the pose latency goal (default 5 ms)")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, load {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"python {sys.version.split()[0]}; {args.seconds:g} s a run; rig0 camera {args.camera_kb:g} kB at {CAMERA_HZ} Hz")
    print("| rigs | msg/s | pose p50 / p99 / max ms | camera p50 / p99 ms | lost | gaps | longest put ms | recorder CPU us/msg |")
    print("|---|---|---|---|---|---|---|---|")
    met, failed = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.rigs:
            r = run(n, args.seconds, args.camera_kb, tmp)
            p, c = r["pose"], r["camera"]
            print(f"| {n} | {r['rate']:,.0f} | {_ms(p['p50_ms'])} / {_ms(p['p99_ms'])} / {_ms(p['max_ms'])} | "
                  f"{_ms(c['p50_ms'])} / {_ms(c['p99_ms'])} | {r['lost']} of {r['sent']} | {r['gaps']} | "
                  f"{r['slowest_put_ms']:.1f} | {_ms(r['cpu_us'])} |", flush=True)
            ok = not r["lost"] and (p["p99_ms"] or 0) <= args.p99_ms
            (met if ok else failed).append(n)
            if r["lost"] or (p["p99_ms"] or 0) > 4 * args.p99_ms:  # more rigs will not do better
                break
    print(f"met both goals (nothing lost, pose p99 <= {args.p99_ms:g} ms): N = {', '.join(map(str, met)) or 'none'}; "
          f"failed: N = {', '.join(map(str, failed)) or 'none'}")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "_publish":
        publish(sys.argv[2], int(sys.argv[3]), float(sys.argv[4]), float(sys.argv[5]))
    elif len(sys.argv) > 1 and sys.argv[1] == "_recorder":
        recorder(sys.argv[2], sys.argv[3])
    else:
        main()
