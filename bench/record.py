"""Recorder throughput and latency over zenoh on loopback, against a counting-only ceiling.

    .venv/bin/python bench/record.py                 # 10 s per phase, ~90 s in all
    .venv/bin/python bench/record.py --seconds 3     # a quick look

Three kinds of phase, each a publisher process and a subscriber process on a free 127.0.0.1 port
(1 and 2 run alternately `--pairs` times; the figures are the medians):

1. full speed -> recorder: the publisher puts ~200-byte ``foxglove.PoseInFrame`` JSON as fast
   as zenoh takes it (BLOCK + RELIABLE) for ``--seconds``; the subscriber is the recorder
   engine (``recorder.record.record``, what ``teleop record`` runs), writing one MCAP file.
   Recorded msg/s = messages in the file / the span of their log (arrival) times; loss =
   sent - recorded.
2. full speed -> null subscriber: the same publisher; a subscriber whose callback only counts.
   Its msg/s is the ceiling of Python + zenoh on this machine.
   Both phases also print the subscriber process's CPU time a message (all its threads):
   on a shared machine msg/s follows the share of the cores a process gets, CPU a message
   much less so.
3. Oculus rates -> recorder: 5 streams at 90 Hz; each payload carries its send time, and the
   recorder's ``on_written`` hook gives publish-to-written latency (the message is in the MCAP
   writer's chunk; the writer flushes it to the file within its 0.5 s flush interval).

Targets on 2 cores (issue 2): zero loss, >= 100k msg/s, >= 0.6 x ceiling, p99 < 5 ms.

``--pure-python`` runs the recorder on the pure-Python equivalent of its C part (the chunk
buffer, see docs/ARCHITECTURE.md): what an install without a C compiler gets.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HEAD = "teleop/bench/head/pose"
EVENTS = "teleop/bench/events"
OCULUS_KEYS = [f"teleop/bench/{p}/pose" for p in ("head", "left", "right")] + [
    f"teleop/bench/{p}/input" for p in ("left", "right")]
# ~200 bytes: a pose with 7 significant digits
POSE = ('{"timestamp":{"sec":%d,"nsec":%d},"frame_id":"vr_world","pose":{"position":'
        '{"x":0.1234567,"y":1.2345678,"z":-0.3456789},"orientation":'
        '{"x":0.0123456,"y":0.7071067,"z":0.0123456,"w":0.7071067}},"seq":%d}')
INPUT = ('{"timestamp":{"sec":%d,"nsec":%d},"hand":"%s","seq":%d,"trigger":0.25,"grip":0.75,'
         '"buttons":{"a":false,"b":false,"x":false,"y":false,"thumbstick":false,"menu":false},'
         '"thumbstick":{"x":0.0,"y":0.0}}')
EVENT = '{"timestamp":{"sec":%d,"nsec":%d},"kind":"%s","episode":0,"hand":null,"data":{},"seq":%d}'
STAMP = re.compile(rb'"sec":(\d+),"nsec":(\d+)')


def percentiles(lat_ns: list[int]) -> dict:
    """p50, p99 and max of latencies in ns, as ms (None when there are none), and how many were timed."""
    lat_ns = sorted(lat_ns)
    pick = (lambda q: lat_ns[min(len(lat_ns) - 1, int(q * len(lat_ns)))] / 1e6) if lat_ns else (lambda q: None)
    return {"p50_ms": pick(0.5), "p99_ms": pick(0.99), "max_ms": pick(1.0), "timed": len(lat_ns)}


def _session(endpoint: str, listen: bool):
    from teleop_aog.recorder.session import ZenohOptions, open_session

    options = ZenohOptions(listen=(endpoint,)) if listen else ZenohOptions(connect=(endpoint,))
    return open_session(options, listen_default=listen)


def _publishers(session, keys):
    import zenoh

    pubs = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK,
                                         reliability=zenoh.Reliability.RELIABLE) for k in keys}
    deadline = time.monotonic() + 30
    while not all(p.matching_status.matching for p in pubs.values()):
        if time.monotonic() > deadline:
            raise SystemExit("bench publisher: no subscriber matched within 30 s")
        time.sleep(0.001)  # bench only: poll the matching status
    return pubs


def _event(pub, kind: str, seq: int) -> None:
    now = time.time_ns()
    pub.put((EVENT % (now // 10**9, now % 10**9, kind, seq)).encode())


def publish(endpoint: str, seconds: float, mode: str) -> None:
    """The publisher process: prints {"sent": n, "seconds": s} on stdout."""
    session = _session(endpoint, listen=False)
    keys = [HEAD] if mode == "full" else OCULUS_KEYS
    pubs = _publishers(session, keys + [EVENTS])
    _event(pubs[EVENTS], "episode_start", 0)
    sent, start = 0, time.monotonic()
    if mode == "full":
        head = pubs[HEAD].put
        base = time.time_ns()
        while time.monotonic() - start < seconds:
            for _ in range(1000):
                t = base + sent
                head((POSE % (t // 10**9, t % 10**9, sent)).encode())
                sent += 1
    else:
        tick = 0
        while time.monotonic() - start < seconds:
            for key, pub in zip(keys, pubs.values()):
                now = time.time_ns()
                sec, nsec = now // 10**9, now % 10**9
                if key.endswith("input"):
                    pub.put((INPUT % (sec, nsec, key.split("/")[2], tick)).encode())
                else:
                    pub.put((POSE % (sec, nsec, tick)).encode())
                sent += 1
            tick += 1
            delay = start + tick / 90 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    elapsed = time.monotonic() - start
    _event(pubs[EVENTS], "episode_end", 1)  # the subscriber stops when it has handled this
    # close only once the subscriber has gone (it got everything): closing with data still
    # queued for sending may drop that tail
    deadline = time.monotonic() + 120
    while pubs[EVENTS].matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)  # bench only: poll the matching status
    print(json.dumps({"sent": sent, "seconds": elapsed}), flush=True)
    session.close()


def null_subscriber(endpoint: str, advanced: bool = False) -> None:
    """Counts samples until the episode_end event; prints {"received", "seconds"}. ``advanced``:
    through zenoh-ext's advanced subscriber, the recorder's (``--ceiling advanced``)."""
    session = _session(endpoint, listen=True)
    count, first, done = [0], [0.0], threading.Event()

    def on_sample(sample):
        if str(sample.key_expr) == EVENTS:
            if b"episode_end" in sample.payload.to_bytes():
                done.set()
            return
        if count[0] == 0:
            first[0] = time.monotonic()
        count[0] += 1

    if advanced:
        from teleop_aog.recorder.delivery import subscribe

        sub, _ = subscribe(session, "teleop/**", on_sample, lambda miss: None)
    else:
        sub = session.declare_subscriber("teleop/**", on_sample)
    print("ready", flush=True)
    cpu0 = time.process_time()
    finished = done.wait(600)
    elapsed = time.monotonic() - first[0]
    cpu_s = time.process_time() - cpu0
    sub.undeclare()
    print(json.dumps({"received": count[0], "seconds": elapsed, "timed_out": not finished, "cpu_s": cpu_s}), flush=True)
    session.close()


def _use_pure_python() -> None:
    """The recorder's pure-Python chunk buffer in place of its C one (``--pure-python``)."""
    from teleop_aog.recorder import chunk_writer

    chunk_writer.ChunkBuffer = chunk_writer._PyChunkBuffer


def recorder(endpoint: str, out_dir: str, latency: bool, pure_python: bool) -> None:
    """The recorder engine until one episode ended; prints its figures as JSON."""
    from teleop_aog.recorder.record import RecordOptions, SplitPolicy, record
    from teleop_aog.recorder.session import ZenohOptions

    if pure_python:
        _use_pure_python()

    lat_ns: list[int] = []

    def on_written(sample, written_ns):
        key, data, _arrival = sample
        m = STAMP.search(data)
        if m and key != EVENTS:
            lat_ns.append(written_ns - (int(m.group(1)) * 10**9 + int(m.group(2))))

    options = RecordOptions(out_dir=Path(out_dir), split=SplitPolicy("none"), episodes=1,
                            zenoh=ZenohOptions(listen=(endpoint,)))
    print("ready", flush=True)
    cpu0 = time.process_time()
    result = record(options, on_written=on_written if latency else None)
    cpu_s = time.process_time() - cpu0
    (stats,) = result.files
    span_s = (stats.last_log_time_ns - stats.first_log_time_ns) / 1e9
    recorded = sum(n for k, n in stats.counts.items() if k != EVENTS)
    print(json.dumps({"recorded": recorded, "span_s": span_s, "drops": stats.total_drops,
                      "invalid": stats.total_invalid, **percentiles(lat_ns),
                      "bytes": stats.path.stat().st_size, "cpu_s": cpu_s}), flush=True)


def _spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, *args], stdout=subprocess.PIPE, text=True)


def _phase(subscriber_args: list[str], seconds: float, mode: str) -> tuple[dict, dict]:
    from teleop_aog.recorder.session import loopback_endpoint
    from teleop_aog.utils.ports import free_port

    endpoint = loopback_endpoint(free_port())
    sub = _spawn(*subscriber_args[:1], endpoint, *subscriber_args[1:])
    assert sub.stdout.readline().strip() == "ready"
    pub = _spawn("_publish", endpoint, str(seconds), mode)
    try:
        sub_out, _ = sub.communicate(timeout=seconds + 600)
        pub_out, _ = pub.communicate(timeout=180)
    except subprocess.TimeoutExpired:
        raise SystemExit("bench: a phase did not finish in time") from None
    finally:
        for proc in (sub, pub):
            proc.kill()
    if pub.returncode or sub.returncode:
        raise SystemExit(f"bench: a process failed (publisher {pub.returncode}, subscriber {sub.returncode})")
    return json.loads(pub_out.strip().splitlines()[-1]), json.loads(sub_out.strip().splitlines()[-1])


def _us_per(cpu_s: float, messages: int) -> str:
    """CPU microseconds a message: what the process spent, whatever share of the cores it got."""
    return f"{cpu_s / messages * 1e6:.1f}" if messages else "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="publishing time per phase (default 10)")
    parser.add_argument("--pairs", type=int, default=3,
                        help="recorder/ceiling phase pairs, run alternately (default 3): on a shared "
                             "machine one pair can be off by a fifth")
    parser.add_argument("--ceiling", choices=("plain", "advanced"), default="plain",
                        help="the null subscriber: plain zenoh (default, the issue's ceiling) or zenoh-ext's "
                             "advanced subscriber (what the recorder subscribes with), to tell its cost apart")
    parser.add_argument("--pure-python", action="store_true",
                        help="the recorder without its C parts (what an install without a compiler runs)")
    args = parser.parse_args()
    pure = "1" if args.pure_python else "0"
    import msgspec

    from teleop_aog.recorder import chunk_writer

    engines = (f"msgspec {msgspec.__version__}, chunk buffer "
               + ("pure Python (--pure-python)" if args.pure_python else chunk_writer.ChunkBuffer.__module__))
    print(f"machine: {os.cpu_count()} cores, load {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"python {sys.version.split()[0]}; recorder: {engines}")
    rates, ceilings = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.pairs):
            pub, rec = _phase(["_recorder", f"{tmp}/full{i}", "0", pure], args.seconds, "full")
            rate = rec["recorded"] / rec["span_s"]
            print(f"full speed -> recorder: sent {pub['sent']} ({pub['sent'] / pub['seconds']:,.0f}/s), "
                  f"recorded {rec['recorded']} in {rec['span_s']:.2f} s = {rate:,.0f} msg/s, "
                  f"loss {pub['sent'] - rec['recorded']}, drops {rec['drops']}, invalid {rec['invalid']}, "
                  f"file {rec['bytes'] / 1e6:.1f} MB; process CPU {_us_per(rec['cpu_s'], rec['recorded'])} us a message")
            pub2, null = _phase(["_null", "1" if args.ceiling == "advanced" else "0"], args.seconds, "full")
            ceiling = null["received"] / null["seconds"]
            print(f"full speed -> null subscriber (ceiling): sent {pub2['sent']}, received {null['received']} "
                  f"= {ceiling:,.0f} msg/s, loss {pub2['sent'] - null['received']}; "
                  f"process CPU {_us_per(null['cpu_s'], null['received'])} us a message")
            if null["timed_out"]:
                print("  (the null subscriber never saw the end marker: the tail was lost)")
            print(f"  recorded / ceiling = {rate / ceiling:.2f}")
            rates.append(rate)
            ceilings.append(ceiling)
        ratios = sorted(r / c for r, c in zip(rates, ceilings))
        print(f"recorder {statistics.median(rates):,.0f} msg/s (median of {len(rates)}; {min(rates):,.0f}-{max(rates):,.0f}), "
              f"ceiling {statistics.median(ceilings):,.0f} msg/s, recorded / ceiling median {statistics.median(ratios):.2f} "
              f"({ratios[0]:.2f}-{ratios[-1]:.2f})")
        pub3, lat = _phase(["_recorder", f"{tmp}/oculus", "1", pure], args.seconds, "oculus")
        print(f"oculus rates (5 x 90 Hz) -> recorder: sent {pub3['sent']}, recorded {lat['recorded']}, "
              f"loss {pub3['sent'] - lat['recorded']}; publish-to-written latency p50 {lat['p50_ms']:.2f} ms, "
              f"p99 {lat['p99_ms']:.2f} ms, max {lat['max_ms']:.2f} ms")
    print(f"load after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    role = sys.argv[1] if len(sys.argv) > 1 else ""
    if role == "_publish":
        publish(sys.argv[2], float(sys.argv[3]), sys.argv[4])
    elif role == "_null":
        null_subscriber(sys.argv[2], len(sys.argv) > 3 and sys.argv[3] == "1")
    elif role == "_recorder":
        recorder(sys.argv[2], sys.argv[3], sys.argv[4] == "1", sys.argv[5] == "1")
    else:
        main()
