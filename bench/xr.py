"""Latency from a page's frame to the zenoh sample, and the frame rate ``teleop xr`` sustains.

    .venv/bin/python bench/xr.py                    # 90 and 120 Hz, 10 s each, then the browser
    .venv/bin/python bench/xr.py --seconds 3 --no-browser

``teleop xr`` runs as its own process (what a user runs), publishing to a zenoh subscriber in
this process on a free loopback port. Two kinds of page:

1. emulated frames (a WebSocket client of ours, the page protocol of docs/xr.md) at 90 and
   120 Hz: head and both controllers every frame, pings answered as the page answers them.
   Each frame's head x carries its number, so latency = the head sample's arrival here - the
   frame's send time, both on this host's clock (no clock estimate involved). Rate = head
   samples received / the span between the first and last; loss = frames sent - received.
2. the real page in Debian's chromium (headless, iwer emulating a Quest 3, as the browser test
   runs it): latency = arrival - the sample's stamp, the XR frame's time mapped to the host
   clock by the bridge's ping-pong estimate (its uncertainty is printed; the frame time is the
   start of the page's frame, so this includes the page's own work). Headless chromium draws
   at its own rate, so this phase reports the rate it got.

Goal (issue 15): p99 under 5 ms on loopback. The machine's load is printed before and after.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from teleop_aog.recorder.session import ZenohOptions, open_session
from teleop_aog.utils.ports import free_port

RIG = "bench"
TOKEN = "bench-token-0123456789"


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


class Arrivals:
    """The zenoh side: arrival time of every head sample, by its x (frame number) and stamp."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(ZenohOptions(listen=(endpoint,)), listen_default=True)
        self.heads: list[tuple[int, float, int]] = []  # (arrival ns, x, stamp ns)
        self.samples = 0
        self._sub = self.session.declare_subscriber(f"teleop/{RIG}/**", self._on)

    def _on(self, sample) -> None:
        arrival = time.time_ns()
        self.samples += 1
        if str(sample.key_expr).endswith("head/pose"):
            m = json.loads(sample.payload.to_bytes())
            stamp = m["timestamp"]["sec"] * 1_000_000_000 + m["timestamp"]["nsec"]
            self.heads.append((arrival, m["pose"]["position"]["x"], stamp))

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def start_xr(endpoint: str, workdir: Path) -> tuple[subprocess.Popen, int]:
    env = dict(os.environ, XDG_CONFIG_HOME=str(workdir / "config"))
    proc = subprocess.Popen([sys.executable, "-m", "teleop_aog", "xr", "--rig", RIG, "--port", "0", "--token", TOKEN,
                             "--connect", endpoint, "--calibration", str(workdir / "calibration.json"), "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    for line in iter(proc.stdout.readline, ""):
        found = re.match(r"http://localhost:(\d+)/", line)
        if found:
            return proc, int(found.group(1))
    raise RuntimeError(f"teleop xr did not start: {proc.stderr.read()}")


def stop_xr(proc: subprocess.Popen) -> str:
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    return next((line for line in out.splitlines() if line.startswith("published ")), "")


async def emulated_page(port: int, hz: float, seconds: float) -> dict[int, int]:
    """Frames at ``hz`` for ``seconds``; the send time (ns) of each frame number."""
    from websockets.asyncio.client import connect

    sent: dict[int, int] = {}
    grip = [0.2, 0.9, -0.4, 0.0, 0.0, 0.0, 1.0]
    hand = {"kind": "controller", "grip": grip, "aim": grip, "buttons": [0, 0, 0, 0, 0, 0, 0], "axes": [0, 0, 0, 0]}
    async with connect(f"ws://localhost:{port}/ws?token={TOKEN}", origin=f"http://localhost:{port}", compression=None) as ws:
        async def answer() -> None:
            async for text in ws:
                message = json.loads(text)
                if message["type"] == "ping":
                    await ws.send(json.dumps({"type": "pong", "id": message["id"], "t": time.time_ns() / 1e6}))

        answering = asyncio.create_task(answer())
        await asyncio.sleep(0.5)  # the first pings: the clock estimate
        period = 1e9 / hz
        start = time.monotonic_ns()
        n = 0
        while (due := start + n * period) < start + seconds * 1e9:
            await asyncio.sleep(max(0.0, (due - time.monotonic_ns()) / 1e9))
            n += 1
            now = time.time_ns()
            frame = {"type": "frame", "n": n, "t": now / 1e6, "head": [n * 1e-5, 1.6, 0.0, 0.0, 0.0, 0.0, 1.0],
                     "left": hand, "right": hand}
            await ws.send(json.dumps(frame))
            sent[n] = now
        await asyncio.sleep(0.5)  # the last samples' way
        answering.cancel()
    return sent


def emulated_phase(hz: float, seconds: float) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    arrivals = Arrivals(endpoint)
    with tempfile.TemporaryDirectory() as tmp:
        proc, port = start_xr(endpoint, Path(tmp))
        try:
            sent = asyncio.run(emulated_page(port, hz, seconds))
        finally:
            summary = stop_xr(proc)
    arrivals.close()
    latencies, got = [], set()
    for arrival, x, _ in arrivals.heads:
        n = round(x * 1e5)
        if n in sent:
            latencies.append((arrival - sent[n]) / 1e6)
            got.add(n)
    times = [a for a, _, _ in arrivals.heads]
    rate = (len(times) - 1) / ((times[-1] - times[0]) / 1e9) if len(times) > 1 else 0.0
    print(f"emulated {hz:.0f} Hz, {seconds:g} s: {len(sent)} frames sent, {len(got)} received as head samples "
          f"({len(sent) - len(got)} lost), {arrivals.samples} samples on all streams; sustained {rate:.1f} Hz")
    print(f"  frame -> zenoh sample: p50 {statistics.median(latencies):.2f} ms, p99 {_percentile(latencies, 0.99):.2f} ms, "
          f"max {max(latencies):.2f} ms")
    print(f"  teleop xr: {summary}")


def browser_phase(seconds: float) -> None:
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
    from helpers_xr import Chromium, chromium_path, emulator_script, ensure_iwer

    if chromium_path() is None or ensure_iwer() is not None:
        print("browser: skipped (chromium or iwer missing)")
        return
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    arrivals = Arrivals(endpoint)
    with tempfile.TemporaryDirectory() as tmp:
        proc, port = start_xr(endpoint, Path(tmp))
        try:
            with Chromium(chromium_path()) as browser:
                page = browser.page()
                page.open(f"http://localhost:{port}/?token={TOKEN}", before_load=emulator_script())
                page.wait_for("!document.getElementById('enter').disabled")
                page.click("#enter")
                page.wait_for("document.getElementById('clock').textContent.startsWith('synced')")
                first = len(arrivals.heads)
                time.sleep(seconds)
                clock = page.evaluate("document.getElementById('clock').textContent")
                heads = arrivals.heads[first:]
        finally:
            summary = stop_xr(proc)
    arrivals.close()
    latencies = [(arrival - stamp) / 1e6 for arrival, _, stamp in heads]
    rate = (len(heads) - 1) / ((heads[-1][0] - heads[0][0]) / 1e9)
    print(f"browser (chromium headless + iwer Quest 3), {seconds:g} s: {len(heads)} frames at {rate:.1f} Hz; clock {clock}")
    print(f"  XR frame time -> zenoh sample: p50 {statistics.median(latencies):.2f} ms, "
          f"p99 {_percentile(latencies, 0.99):.2f} ms, max {max(latencies):.2f} ms")
    print(f"  teleop xr: {summary}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each phase (default 10)")
    parser.add_argument("--no-browser", action="store_true", help="only the emulated frames")
    args = parser.parse_args()
    print(f"machine: {os.cpu_count()} cores, load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    for hz in (90.0, 120.0):
        emulated_phase(hz, args.seconds)
    if not args.no_browser:
        browser_phase(args.seconds)
    print(f"load after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
