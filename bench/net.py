"""Recording across a link between two test hosts, plain TCP and TLS, advanced and plain pub/sub.

    .venv/bin/python bench/net.py                    # as root (network namespaces); a few minutes
    .venv/bin/python bench/net.py --seconds 3 --pairs 1

Two network namespaces joined by a veth pair (tests/netns.py), a publisher process on one and a
subscriber process on the other, peer to peer: the subscriber listens on its link address
(``tls/`` with mutual TLS under a CA made for the run, or ``tcp/`` with ``--insecure``), the
publisher connects. Payloads are bench/record.py's ~200-byte poses and controller inputs, each
stamped with its send time. For each link (tcp, then tls):

1. full speed -> recorder: the product's path, an advanced publisher with a 60 s cache
   (``recorder.delivery.Publishers``, what ``teleop stream`` uses) into the recorder engine
   (``recorder.record``, advanced subscriber, one MCAP file). Recorded msg/s = messages in the
   file / the span of their arrival times; latency = publish stamp -> the message in the
   writer's chunk (every 16th message, at full speed the queue between the two dominates).
2. full speed -> counting subscriber, plain publisher and subscriber: the plain-zenoh ceiling
   of the link on this machine.
3. full speed -> counting subscriber, advanced publisher and subscriber: the ceiling with the
   advanced pub/sub; 2 vs 3 is what the advanced pub/sub costs.
   1-3 run alternately ``--pairs`` times; figures are medians.
4. Oculus rates (5 streams x 90 Hz) into the recorder, a plain and an advanced counting
   subscriber: publish-to-written (recorder) and publish-to-callback (counting) latency.

Then the publisher cache's memory (``--cache-only``: only that): one process, RSS with a 60 s
cache empty and then full, against the same puts with no cache (one sample a key), for 5 keys
of poses at 120 Hz (7,200 samples a key, 36,000 in all) and one key of 100 kB frames at 30 Hz
(1,800 samples): bytes a cached sample, and what zenoh keeps besides the payload
(``recorder.delivery.SAMPLE_OVERHEAD_BYTES``).

Each phase also reports trouble: a put that blocked for a second or more (zenoh closes a link
once a blocking put has waited 5 s), and a subscriber that never saw the end of the data
(stopped after END_GRACE_S). Both hosts run with net.ipv4.tcp_retries2 = 5, as
docs/hosts.md recommends.

Goals (issue 14): over TLS the recorder at >= 0.6 x the plain-zenoh ceiling of the same link,
p99 < 5 ms at Oculus rates.

``--modes`` measures instead every combination of miss detection (the publishers' periodic
heartbeat, sporadic heartbeat, none) and recovery (on heartbeats, periodic queries) of
``recorder.delivery`` (``MISS_DETECTION``, ``RECOVERY``, set in both processes): for each link
(loopback inside one host, tcp, tls) the plain ceiling, then per combination the full-speed
recorder phase (msg/s, x ceiling, loss, the longest 1000 puts, stalls) and the Oculus-rate
recorder phase (p50 / p99 publish-to-written).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PORT = 7447
LATENCY_EVERY = 16  # at full speed one message in this many is timed
TIMEOUT_S = 600
#: How long after the publisher's end the subscriber may take to see episode_end before it is stopped
#: (a phase whose link zenoh closed under load never sees it: the phase is reported as stalled).
END_GRACE_S = 30


def _load(name: str, path: Path):
    """A module from a file of the repository that is not a package (bench/record.py, tests/netns.py)."""
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module


loopback = _load("bench_record", ROOT / "bench" / "record.py")  # payloads, keys, stamps, CPU per message
netns = _load("netns", ROOT / "tests" / "netns.py")

HEAD, EVENTS, OCULUS_KEYS, STAMP = loopback.HEAD, loopback.EVENTS, loopback.OCULUS_KEYS, loopback.STAMP


# -- the processes -------------------------------------------------------------------------


def _options(endpoint: str, tls: bool, certs: str, listen: bool):
    from teleop_aog.recorder.session import ZenohOptions

    side = {"listen": (endpoint,)} if listen else {"connect": (endpoint,)}
    return ZenohOptions(**side, certs_dir=Path(certs), tls_name="recorder" if listen else "rig", insecure=not tls)


def _payload(key: str, seq: int) -> bytes:
    now = time.time_ns()
    sec, nsec = now // 10**9, now % 10**9
    if key.endswith("input"):
        return (loopback.INPUT % (sec, nsec, key.split("/")[2], seq)).encode()
    return (loopback.POSE % (sec, nsec, seq)).encode()


def _event(kind: str, seq: int) -> bytes:
    now = time.time_ns()
    return (loopback.EVENT % (now // 10**9, now % 10**9, kind, seq)).encode()


def publish(endpoint: str, tls: bool, certs: str, seconds: float, mode: str, kind: str) -> None:
    """The publisher process (``kind`` plain or advanced); prints {"sent", "seconds"}."""
    import zenoh

    from teleop_aog.recorder.delivery import Publishers
    from teleop_aog.recorder.session import open_session

    session = open_session(_options(endpoint, tls, certs, listen=False), listen_default=False)
    keys = [HEAD] if mode == "full" else OCULUS_KEYS
    watch = session.declare_publisher(EVENTS)  # its matching status: the subscriber is still there
    if kind == "advanced":
        publishers = Publishers(session, keys + [EVENTS]).__enter__()
        publishers.wait_matched(60, threading.Event())
        puts = {k: (lambda payload, k=k: publishers.put(k, payload)) for k in keys + [EVENTS]}
    else:
        plain = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK,
                                              reliability=zenoh.Reliability.RELIABLE) for k in keys + [EVENTS]}
        puts = {k: p.put for k, p in plain.items()}
    deadline = time.monotonic() + 60
    while not watch.matching_status.matching:
        if time.monotonic() > deadline:
            raise SystemExit("bench publisher: no subscriber matched within 60 s")
        time.sleep(0.001)  # bench only: poll the matching status
    puts[EVENTS](_event("episode_start", 0))
    sent, start, slowest = 0, time.monotonic(), 0.0  # slowest: the longest 1000 puts (full) or 5 puts (oculus), s
    if mode == "full":
        head, pose, clock = puts[HEAD], loopback.POSE, time.time_ns
        while time.monotonic() - start < seconds:
            batch = time.monotonic()
            for _ in range(1000):
                t = clock()
                head((pose % (t // 10**9, t % 10**9, sent)).encode())
                sent += 1
            slowest = max(slowest, time.monotonic() - batch)
    else:
        tick = 0
        while time.monotonic() - start < seconds:
            batch = time.monotonic()
            for key in keys:
                puts[key](_payload(key, tick))
                sent += 1
            slowest = max(slowest, time.monotonic() - batch)
            tick += 1
            delay = start + tick / 90 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
    elapsed = time.monotonic() - start
    puts[EVENTS](_event("episode_end", 1))  # the subscriber stops once it has handled this
    if kind == "advanced":
        publishers.finish()  # the recorder's end-of-data confirmation (none from a counting subscriber)
    deadline = time.monotonic() + END_GRACE_S
    while watch.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)  # bench only: close once the subscriber went (it got everything)
    print(json.dumps({"sent": sent, "seconds": elapsed, "slowest_s": slowest}), flush=True)
    if kind == "advanced":
        publishers.__exit__()
    session.close()


def _latency_ns(data: bytes, now_ns: int) -> int | None:
    m = STAMP.search(data)
    return now_ns - (int(m.group(1)) * 10**9 + int(m.group(2))) if m else None


def counting(endpoint: str, tls: bool, certs: str, kind: str, every: int) -> None:
    """A subscriber that counts (``kind`` plain or advanced) and times one sample in ``every``
    (0: none) until episode_end; prints {"received", "seconds", "cpu_s", latency}."""
    from teleop_aog.recorder.delivery import subscribe
    from teleop_aog.recorder.session import open_session

    session = open_session(_options(endpoint, tls, certs, listen=True), listen_default=True)
    count, first, done, lat_ns = [0], [0.0], threading.Event(), []

    def on_sample(sample):
        key = str(sample.key_expr)
        if key == EVENTS:
            if b"episode_end" in sample.payload.to_bytes():
                done.set()
            return
        if count[0] == 0:
            first[0] = time.monotonic()
        count[0] += 1
        if every and count[0] % every == 0:
            lat_ns.append(_latency_ns(sample.payload.to_bytes(), time.time_ns()))

    if kind == "advanced":
        declared = subscribe(session, "teleop/**", on_sample, lambda miss: None)
    else:
        declared = (session.declare_subscriber("teleop/**", on_sample),)
    stopped = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: (stopped.set(), done.set()))  # the parent gave up waiting for episode_end
    print("ready", flush=True)
    cpu0 = time.process_time()
    done.wait(TIMEOUT_S)
    elapsed = time.monotonic() - first[0]
    cpu_s = time.process_time() - cpu0
    for entity in declared:
        entity.undeclare()
    print(json.dumps({"received": count[0], "seconds": elapsed, "stalled": stopped.is_set(), "cpu_s": cpu_s,
                      **loopback.percentiles([x for x in lat_ns if x is not None])}), flush=True)
    session.close()


def recorder(endpoint: str, tls: bool, certs: str, out_dir: str, every: int) -> None:
    """The recorder engine until one episode ended, timing one message in ``every``; its figures."""
    from teleop_aog.recorder.record import BackgroundRecorder, RecordOptions, SplitPolicy

    lat_ns: list[int] = []
    seen = [0]

    def on_written(sample, written_ns):
        key, data, _arrival = sample
        seen[0] += 1
        if key != EVENTS and seen[0] % every == 0:
            lat = _latency_ns(data, written_ns)
            if lat is not None:
                lat_ns.append(lat)

    options = RecordOptions(out_dir=Path(out_dir), split=SplitPolicy("none"), episodes=1,
                            zenoh=_options(endpoint, tls, certs, listen=True))
    cpu0 = time.process_time()
    with BackgroundRecorder(options, on_written=on_written) as running:
        signal.signal(signal.SIGTERM, lambda *_: running.stop.set())  # the parent gave up waiting for episode_end
        print("ready", flush=True)
        result = running.finish(TIMEOUT_S, wait=True)
    stalled = result.episodes_done < 1
    cpu_s = time.process_time() - cpu0
    (stats,) = result.files
    recorded = sum(n for k, n in stats.counts.items() if k != EVENTS)
    print(json.dumps({"recorded": recorded, "span_s": (stats.last_log_time_ns - stats.first_log_time_ns) / 1e9,
                      "drops": stats.total_drops, "gaps": len(stats.gaps), "stalled": stalled, "cpu_s": cpu_s,
                      **loopback.percentiles(lat_ns)}), flush=True)


def _rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def cache_memory(cache_s: float, seconds_of_samples: float, payload_bytes: int, rate_hz: float, keys: int) -> None:
    """RSS of one publisher with a ``cache_s`` cache on ``keys`` keys (the Oculus keys first)
    before and after ``seconds_of_samples`` x ``rate_hz`` puts a key (no subscriber: the puts
    only fill the cache). ``payload_bytes`` 0: bench/record.py's ~200-byte poses and inputs,
    else payloads of that size (a camera's frames)."""
    from teleop_aog.recorder.delivery import CacheBudget, Publishers, StreamSize
    from teleop_aog.recorder.session import ZenohOptions, loopback_endpoint, open_session
    from teleop_aog.utils.ports import free_port

    names = (OCULUS_KEYS + [f"teleop/bench/camera/{i}" for i in range(keys)])[:keys]
    n = int(seconds_of_samples * rate_hz)
    if payload_bytes:
        base = {k: bytes(range(256)) * (payload_bytes // 256 + 1) for k in names}
        make = lambda k, i: base[k][: payload_bytes - 8] + i.to_bytes(8, "little")  # noqa: E731
    else:
        payloads = {k: [_payload(k, i) for i in range(n)] for k in names}
        make = lambda k, i: payloads[k][i]  # noqa: E731
    streams = [StreamSize(k, rate_hz, payload_bytes or 256) for k in names]
    session = open_session(ZenohOptions(listen=(loopback_endpoint(free_port()),)), listen_default=True)
    sent = 0
    with Publishers(session, streams, cache=CacheBudget(cache_s, 1e6)) as publishers:
        empty = _rss_mb()
        for i in range(n):
            for key in names:
                payload = make(key, i)
                sent += len(payload)
                publishers.put(key, payload)
        full = _rss_mb()
        cached = sum(min(p.samples, n) for p in publishers.plans.values())
    print(json.dumps({"empty_mb": empty, "full_mb": full, "cached": cached, "payload_mb": sent / 2**20,
                      "mean_payload": sent / (n * len(names))}), flush=True)
    session.close()


# -- the run -------------------------------------------------------------------------------


class Bench:
    """The two hosts, the link and the certificates; runs one phase at a time."""

    def __init__(self, lab, certs: Path, out: Path, seconds: float) -> None:
        self.pub_host, self.sub_host = lab.host("pub"), lab.host("sub")
        self.link = lab.link(self.pub_host, self.sub_host)
        for host in (self.pub_host, self.sub_host):
            host.sysctl("net.ipv4.tcp_retries2", "5")
        self.certs, self.out, self.seconds = certs, out, seconds
        self.runs = 0
        self.loopback = False
        self.delivery = ""  # "DETECTION/RECOVERY" for recorder.delivery in both processes, "" the default

    def phase(self, tls: bool, subscriber: list[str], mode: str, kind: str) -> tuple[dict, dict]:
        """One publisher -> subscriber run across the link (``self.loopback``: both in one host,
        over its loopback); both processes' JSON figures."""
        self.runs += 1
        address = "127.0.0.1" if self.loopback else self.link.address(self.sub_host)
        endpoint = f"{'tls' if tls else 'tcp'}/{address}:{PORT}"
        common = [endpoint, "1" if tls else "0", str(self.certs)]
        env = {**os.environ, DELIVERY_ENV: self.delivery} if self.delivery else None
        sub = self.sub_host.python(__file__, subscriber[0], *common, *subscriber[1:], name=f"sub{self.runs}", env=env)
        netns.wait_for(lambda: "ready" in sub.stdout() or sub.poll() is not None, 120, "the subscriber")
        pub_host = self.sub_host if self.loopback else self.pub_host
        pub = pub_host.python(__file__, "_publish", *common, str(self.seconds), mode, kind, name=f"pub{self.runs}", env=env)
        try:
            pub_rc = pub.wait(self.seconds + TIMEOUT_S)
            try:
                sub_rc = sub.wait(END_GRACE_S)
            except TimeoutError:
                sub_rc = sub.stop(60)  # SIGTERM: it reports what it got, marked stalled
        finally:
            sub.kill()
            pub.kill()
        if sub_rc or pub_rc:
            raise SystemExit(f"bench: a process failed (publisher {pub_rc}: {pub.stderr()[-800:]}; "
                             f"subscriber {sub_rc}: {sub.stderr()[-800:]})")
        return json.loads(pub.stdout().strip().splitlines()[-1]), json.loads(sub.stdout().strip().splitlines()[-1])

    def recorder(self, tls: bool, mode: str, every: int) -> tuple[dict, dict]:
        return self.phase(tls, ["_recorder", str(self.out / f"rec{self.runs + 1}"), str(every)], mode, "advanced")

    def counting(self, tls: bool, mode: str, kind: str, every: int) -> tuple[dict, dict]:
        return self.phase(tls, ["_counting", kind, str(every)], mode, kind)


def _ms(value) -> str:
    return f"{value:.2f}" if value is not None else "-"


def _stall(pub: dict, sub: dict) -> str:
    """What went wrong in a phase (the table's "trouble"), or ''."""
    notes = ["subscriber never saw the end (stalled)"] if sub.get("stalled") else []
    if pub["slowest_s"] >= 1:
        notes.append(f"a put blocked {pub['slowest_s']:.1f} s")
    return "; ".join(notes)


def _link(bench: Bench, tls: bool, pairs: int, rows: list[list[str]]) -> dict:
    """Every phase over one link (tcp or tls); prints as it goes, appends table rows."""
    name = "tls" if tls else "tcp"
    runs = {"recorder": [], "plain": [], "advanced": []}  # (msg/s, loss, phase figures, note)
    for i in range(pairs):
        pub, rec = bench.recorder(tls, "full", LATENCY_EVERY)
        rate, note = rec["recorded"] / rec["span_s"], _stall(pub, rec)
        runs["recorder"].append((rate, pub["sent"] - rec["recorded"], rec, note))
        print(f"{name} full speed -> recorder: sent {pub['sent']}, recorded {rec['recorded']} = {rate:,.0f} msg/s, "
              f"loss {pub['sent'] - rec['recorded']}, gaps {rec['gaps']}; latency p50 {_ms(rec['p50_ms'])} p99 {_ms(rec['p99_ms'])} ms; "
              f"CPU {loopback._us_per(rec['cpu_s'], rec['recorded'])} us a message{'; ' + note if note else ''}", flush=True)
        for kind in ("plain", "advanced"):
            pub, got = bench.counting(tls, "full", kind, 0)
            rate, note = got["received"] / got["seconds"], _stall(pub, got)
            runs[kind].append((rate, pub["sent"] - got["received"], got, note))
            print(f"{name} full speed -> counting, {kind}{' (ceiling)' if kind == 'plain' else ''}: sent {pub['sent']}, "
                  f"received {got['received']} = {rate:,.0f} msg/s, loss {pub['sent'] - got['received']}; "
                  f"CPU {loopback._us_per(got['cpu_s'], got['received'])} us a message{'; ' + note if note else ''}", flush=True)
        print(f"  recorded / ceiling = {runs['recorder'][-1][0] / runs['plain'][-1][0]:.2f}; "
              f"advanced / plain = {runs['advanced'][-1][0] / runs['plain'][-1][0]:.2f}", flush=True)
    ceiling = statistics.median(r[0] for r in runs["plain"])
    ratios = sorted(r[0] / c[0] for r, c in zip(runs["recorder"], runs["plain"]))
    for kind, label in (("recorder", "full speed -> recorder (advanced pub/sub)"), ("plain", "full speed -> counting, plain (ceiling)"),
                        ("advanced", "full speed -> counting, advanced")):
        rate = statistics.median(r[0] for r in runs[kind])
        loss = ", ".join(str(r[1]) for r in runs[kind])
        stalls = sum(bool(r[3]) for r in runs[kind])
        p50 = p99 = ""
        if kind == "recorder":
            p50 = _ms(statistics.median(r[2]["p50_ms"] for r in runs[kind]))
            p99 = _ms(statistics.median(r[2]["p99_ms"] for r in runs[kind]))
        share = f"{statistics.median(ratios):.2f} ({ratios[0]:.2f}-{ratios[-1]:.2f})" if kind == "recorder" else f"{rate / ceiling:.2f}"
        rows.append([name, label, f"{rate:,.0f}", share, loss, f"{stalls}/{len(runs[kind])}", p50, p99])
    pub, rec = bench.recorder(tls, "oculus", 1)
    note = _stall(pub, rec)
    print(f"{name} oculus rates -> recorder: sent {pub['sent']}, recorded {rec['recorded']}, loss {pub['sent'] - rec['recorded']}; "
          f"publish-to-written p50 {_ms(rec['p50_ms'])} p99 {_ms(rec['p99_ms'])} max {_ms(rec['max_ms'])} ms{'; ' + note if note else ''}",
          flush=True)
    rows.append([name, "oculus 5 x 90 Hz -> recorder", "", "", str(pub["sent"] - rec["recorded"]), f"{int(bool(note))}/1",
                 _ms(rec["p50_ms"]), _ms(rec["p99_ms"])])
    oculus_p99 = rec["p99_ms"]
    for kind in ("plain", "advanced"):
        pub, got = bench.counting(tls, "oculus", kind, 1)
        note = _stall(pub, got)
        print(f"{name} oculus rates -> counting, {kind}: sent {pub['sent']}, received {got['received']}; "
              f"publish-to-callback p50 {_ms(got['p50_ms'])} p99 {_ms(got['p99_ms'])} max {_ms(got['max_ms'])} ms"
              f"{'; ' + note if note else ''}", flush=True)
        rows.append([name, f"oculus 5 x 90 Hz -> counting, {kind}", "", "", str(pub["sent"] - got["received"]), f"{int(bool(note))}/1",
                     _ms(got["p50_ms"]), _ms(got["p99_ms"])])
    return {"ratio": statistics.median(ratios), "oculus_p99": oculus_p99, "ceiling": ceiling}


#: Miss detection x recovery, as ``--modes`` runs them ("none/heartbeat" cannot work: no heartbeat to recover on).
MODES = ("heartbeat/heartbeat", "sporadic/heartbeat", "none/periodic", "heartbeat/periodic", "sporadic/periodic")
DELIVERY_ENV = "TELEOP_BENCH_DELIVERY"


def _modes(bench: Bench, pairs: int, modes_run: list[str]) -> None:
    """``--modes`` (module docstring): prints each run, then one table."""
    rows = []
    for link, tls, loopback in (("loopback", False, True), ("tcp", False, False), ("tls", True, False)):
        bench.loopback, bench.delivery = loopback, ""
        ceilings = []
        for _ in range(pairs):
            pub, got = bench.counting(tls, "full", "plain", 0)
            ceilings.append(got["received"] / got["seconds"])
        ceiling = statistics.median(ceilings)
        print(f"{link} plain ceiling: {ceiling:,.0f} msg/s ({', '.join(f'{c:,.0f}' for c in ceilings)})", flush=True)
        for modes in modes_run:
            bench.delivery = modes
            full = []
            for _ in range(pairs):
                pub, rec = bench.recorder(tls, "full", LATENCY_EVERY)
                full.append((rec["recorded"] / rec["span_s"], pub["sent"] - rec["recorded"], pub["slowest_s"], _stall(pub, rec)))
                print(f"{link} {modes} full speed -> recorder: sent {pub['sent']}, recorded {rec['recorded']} "
                      f"= {full[-1][0]:,.0f} msg/s, loss {full[-1][1]}, gaps {rec['gaps']}, longest 1000 puts "
                      f"{pub['slowest_s']:.3f} s{'; ' + full[-1][3] if full[-1][3] else ''}", flush=True)
            pub, rec = bench.recorder(tls, "oculus", 1)
            print(f"{link} {modes} oculus -> recorder: loss {pub['sent'] - rec['recorded']}, p50 {_ms(rec['p50_ms'])} "
                  f"p99 {_ms(rec['p99_ms'])} ms{'; ' + _stall(pub, rec) if _stall(pub, rec) else ''}", flush=True)
            rate = statistics.median(f[0] for f in full)
            rows.append([link, modes, f"{rate:,.0f}", f"{rate / ceiling:.2f}", ", ".join(str(f[1]) for f in full),
                         f"{max(f[2] for f in full):.3f}", f"{sum(bool(f[3]) for f in full)}/{len(full)}",
                         str(pub["sent"] - rec["recorded"]), f"{_ms(rec['p50_ms'])} / {_ms(rec['p99_ms'])}"])
    header = ["link", "detection/recovery", "msg/s", "x ceiling", "loss", "longest 1000 puts s", "trouble",
              "oculus loss", "oculus p50 / p99 ms"]
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header))]
    print()
    for row in [header, ["-" * w for w in widths], *rows]:
        print("  ".join(cell.ljust(w) if i < 2 else cell.rjust(w) for i, (cell, w) in enumerate(zip(row, widths))))


#: The cache measurements: (what, payload bytes (0: poses), Hz, keys).
CACHE_CASES = (("5 Oculus keys, ~200-byte poses at 120 Hz", 0, 120.0, 5),
               ("1 camera key, 100 kB frames at 30 Hz", 100_000, 30.0, 1))


def _cache_rows(rows: list[list[str]]) -> list[str]:
    """Each of CACHE_CASES, 60 s of puts with a 60 s cache against the same puts with none (one
    sample a key), in processes of their own: the cache's memory a sample, and what zenoh keeps
    besides the payload."""
    lines = []
    for what, payload_bytes, rate_hz, keys in CACHE_CASES:
        figures = {}
        for cache_s in (60.0, 0.0):
            done = subprocess.run([sys.executable, __file__, "_cache", str(cache_s), "60", str(payload_bytes), str(rate_hz),
                                   str(keys)], capture_output=True, text=True, timeout=TIMEOUT_S)
            if done.returncode:
                raise SystemExit(f"bench: the cache measurement failed: {done.stderr[-800:]}")
            figures[cache_s] = json.loads(done.stdout.strip().splitlines()[-1])
        full, none = figures[60.0], figures[0.0]
        grown = (full["full_mb"] - full["empty_mb"]) - (none["full_mb"] - none["empty_mb"])
        per_sample = grown * 2**20 / full["cached"]
        lines.append(f"publisher cache, {what}, 60 s ({full['cached']:,} samples, {full['payload_mb']:.1f} MB of payload): "
                     f"RSS {full['empty_mb']:.1f} MB empty -> {full['full_mb']:.1f} MB full; the same puts without a cache "
                     f"{none['empty_mb']:.1f} -> {none['full_mb']:.1f} MB; the cache: {grown:.1f} MB, {per_sample:.0f} bytes "
                     f"a sample, {per_sample - full['mean_payload']:.0f} besides the payload")
        rows.append(["-", f"publisher cache 60 s full vs empty (RSS), {what}", "", f"{grown:.1f} MB", "", "", "", ""])
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0, help="publishing time per phase (default 8)")
    parser.add_argument("--pairs", type=int, default=2, help="full-speed recorder/ceiling rounds per link (default 2)")
    parser.add_argument("--modes", nargs="?", const=",".join(MODES), metavar="D/R,...",
                        help="measure every miss detection x recovery combination instead (module docstring), "
                             "or those given")
    parser.add_argument("--cache-only", action="store_true", help="only the publisher cache's memory (no namespaces)")
    args = parser.parse_args()
    if args.cache_only:
        print(f"machine: {os.cpu_count()} cores, load {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
        print("\n".join(_cache_rows([])))
        print(f"load after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        return
    why = netns.unavailable()
    if why is not None:
        raise SystemExit(f"bench/net.py needs two network namespaces: {why}")
    from teleop_aog.recorder.certs import make_certificates

    load0 = os.getloadavg()
    print(f"machine: {os.cpu_count()} cores, load {' '.join(f'{x:.2f}' for x in load0)}; python {sys.version.split()[0]}; "
          f"{args.seconds:g} s a phase, {args.pairs} full-speed round(s) per link", flush=True)
    rows: list[list[str]] = []
    with tempfile.TemporaryDirectory() as tmp, netns.Lab(Path(tmp) / "logs") as lab:
        certs = Path(tmp) / "certs"
        make_certificates(certs, ("rig", "recorder"))
        bench = Bench(lab, certs, Path(tmp), args.seconds)
        if args.modes:
            _modes(bench, args.pairs, args.modes.split(","))
            print(f"load before: {' '.join(f'{x:.2f}' for x in load0)}, after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
            return
        results = {tls: _link(bench, tls, args.pairs, rows) for tls in (False, True)}
    cache_lines = _cache_rows(rows)
    print()
    print("\n".join(cache_lines))
    header = ["link", "phase", "msg/s", "x plain ceiling", "loss", "trouble", "p50 ms", "p99 ms"]
    widths = [max(len(r[i]) for r in rows + [header]) for i in range(len(header))]
    for row in [header, ["-" * w for w in widths], *rows]:
        print("  ".join(cell.ljust(w) if i < 2 else cell.rjust(w) for i, (cell, w) in enumerate(zip(row, widths))))
    tls = results[True]
    print(f"goal: over TLS the recorder >= 0.6 x the plain ceiling of the link: {tls['ratio']:.2f} "
          f"({'met' if tls['ratio'] >= 0.6 else 'missed'})")
    print(f"goal: p99 < 5 ms at Oculus rates over TLS: {_ms(tls['oculus_p99'])} ms "
          f"({'met' if tls['oculus_p99'] is not None and tls['oculus_p99'] < 5 else 'missed'})")
    print(f"TLS / TCP plain ceiling: {results[True]['ceiling'] / results[False]['ceiling']:.2f}")
    print(f"load before: {' '.join(f'{x:.2f}' for x in load0)}, after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    role = sys.argv[1] if len(sys.argv) > 1 else ""
    if os.environ.get(DELIVERY_ENV):  # the combination --modes measures, in this process
        from teleop_aog.recorder import delivery

        delivery.MISS_DETECTION, delivery.RECOVERY = os.environ[DELIVERY_ENV].split("/")
    if role == "_publish":
        publish(sys.argv[2], sys.argv[3] == "1", sys.argv[4], float(sys.argv[5]), sys.argv[6], sys.argv[7])
    elif role == "_counting":
        counting(sys.argv[2], sys.argv[3] == "1", sys.argv[4], sys.argv[5], int(sys.argv[6]))
    elif role == "_recorder":
        recorder(sys.argv[2], sys.argv[3] == "1", sys.argv[4], sys.argv[5], int(sys.argv[6]))
    elif role == "_cache":
        cache_memory(float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]), int(sys.argv[6]))
    else:
        main()
