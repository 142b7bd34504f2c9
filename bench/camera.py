"""The recorder with a 30 Hz camera beside a rig's pose streams, on loopback: throughput,
latency and the crash bound, against the plain ceiling measured in the same run.

    .venv/bin/python bench/camera.py                  # 10 s a phase, 3 pairs, 3 kills; a few minutes
    .venv/bin/python bench/camera.py --seconds 4 --pairs 1 --kills 1

The camera is the product: a ``teleop camera`` process publishing FFmpeg's generated
``testsrc2`` picture (640x480, 30 Hz, JPEG at quality 80, ~34 kB a frame) on
``teleop/bench/camera/head/image`` through its advanced publisher. Each phase runs a subscriber
process, the camera process where named, and bench/record.py's publisher process on a free
127.0.0.1 port (1-3 run in turn ``--pairs`` times; figures are medians):

1. camera + full-speed poses -> recorder: ~200-byte ``foxglove.PoseInFrame`` as fast as zenoh
   takes them (BLOCK + RELIABLE) while the camera publishes; the recorder engine
   (``recorder.record.record``) writes one MCAP file. Pose msg/s = pose messages in the file /
   the span of their log times; the camera's frames recorded, their rate and the frames the
   recorder found missing (its ``seq`` gaps); what the camera says it dropped.
2. full-speed poses -> recorder, no camera: the recorder's own figure in the same run.
3. full-speed poses -> counting subscriber, plain zenoh, no camera: the plain ceiling.
   Ratios: 1 / 3 and 2 / 3.
4. camera + a rig's rates (5 streams x 90 Hz) -> recorder: publish-to-written latency of the
   poses and stamp-to-written latency of the camera's frames (its stamp is taken before the
   JPEG is encoded), loss.
5. the crash bound, ``--kills`` times: ``teleop record`` taking three 90 Hz pose streams and the
   camera is killed (SIGKILL) after ``--seconds``; ``recorder.recover`` salvages the file; the
   lost tail of each stream (kill time - its newest salvaged message) and anything older than
   one second that is missing (the bound: the writer flushes every 0.5 s).

The camera process's memory at the end of each camera phase is printed too: its advanced
publisher caches ``--cache`` seconds at ``recorder.delivery.RATE_BOUND_HZ`` samples a second,
which a 30 Hz camera fills in four times that span; the projection to a full cache is shown.

``--encoders`` compares instead the two JPEG encoders ``teleop camera`` could use on frames
that need encoding (FFmpeg's testsrc2 in a camera's raw formats, 640x480 and 1280x720):
Pillow (``utils.jpeg.encode_jpeg`` after FFmpeg's conversion to RGB, what it uses) at quality
80 and PyAV's ``mjpeg`` encoder (after conversion to full-range 4:2:0) at the fixed quantiser
giving about the same size; CPU time a frame (the process's, median of 5 passes of 60 frames)
and bytes a frame.

On a shared machine msg/s follows the share of the cores a process gets: the CPU a message of
each subscriber process is printed as well.
"""

from __future__ import annotations

import argparse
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
CAMERA_KEY = "teleop/bench/camera/head/image"
CAMERA_SOURCE = "testsrc2=size=640x480:rate=30"
CAMERA_MARK = "camera-frame"
TIMEOUT_S = 600


sys.path.insert(0, str(ROOT / "bench"))
import record as loopback  # noqa: E402  bench/record.py: pose payloads, keys, publisher, null subscriber

HEAD, EVENTS, OCULUS_KEYS, STAMP = loopback.HEAD, loopback.EVENTS, loopback.OCULUS_KEYS, loopback.STAMP


# -- the processes -------------------------------------------------------------------------


def recorder(endpoint: str, out_dir: str, latency: bool) -> None:
    """The recorder engine until one episode ended; per-topic figures read back from its file,
    as JSON. Prints CAMERA_MARK once the first camera frame is written."""
    from mcap.reader import make_reader

    from teleop_aog.recorder.record import RecordOptions, SplitPolicy, record
    from teleop_aog.recorder.session import ZenohOptions

    pose_ns: list[int] = []
    camera_ns: list[int] = []
    marked = [False]

    def on_written(sample, written_ns):
        key, data, _arrival = sample
        if key == CAMERA_KEY:
            if not marked[0]:
                marked[0] = True
                print(CAMERA_MARK, flush=True)
            if latency:
                m = STAMP.search(data, 0, 64)
                camera_ns.append(written_ns - (int(m.group(1)) * 10**9 + int(m.group(2))))
        elif latency and key != EVENTS:
            m = STAMP.search(data)
            if m:
                pose_ns.append(written_ns - (int(m.group(1)) * 10**9 + int(m.group(2))))

    options = RecordOptions(out_dir=Path(out_dir), split=SplitPolicy("none"), episodes=1,
                            zenoh=ZenohOptions(listen=(endpoint,)))
    print("ready", flush=True)
    cpu0 = time.process_time()
    result = record(options, on_written=on_written)
    cpu_s = time.process_time() - cpu0
    (stats,) = result.files
    topics: dict[str, list] = {}
    with open(stats.path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            t = topics.setdefault(channel.topic, [0, message.log_time, message.log_time, 0])
            t[0] += 1
            t[1], t[2] = min(t[1], message.log_time), max(t[2], message.log_time)
            t[3] += len(message.data)
    figures = {topic: {"count": n, "span_s": (last - first) / 1e9, "bytes": size, "drops": stats.drops.get(topic, 0)}
               for topic, (n, first, last, size) in topics.items()}
    print(json.dumps({"topics": figures, "cpu_s": cpu_s, "messages": sum(stats.counts.values()),
                      "file_mb": stats.path.stat().st_size / 1e6,
                      "pose_latency": loopback.percentiles(pose_ns), "camera_latency": loopback.percentiles(camera_ns)}), flush=True)


def _spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, *args], stdout=subprocess.PIPE, text=True)


def _camera(endpoint: str) -> subprocess.Popen:
    """``teleop camera`` on the generated source, rig ``bench``, connecting to ``endpoint``."""
    return subprocess.Popen([sys.executable, "-m", "teleop_aog", "camera", CAMERA_SOURCE, "--format", "lavfi",
                             "--rig", "bench", "--name", "head", "--connect", endpoint, "--quiet"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _rss_mb(pid: int) -> float | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def _stop_camera(camera: subprocess.Popen, *, recorder_killed: bool = False) -> dict:
    """SIGINT the camera; its summary (frames, drops) and its memory just before. After a
    recorder was killed the camera rightly says that recorder never confirmed (exit 1)."""
    rss = _rss_mb(camera.pid)
    camera.send_signal(signal.SIGINT)
    out, err = camera.communicate(timeout=120)
    if camera.returncode != 0 and not (recorder_killed and camera.returncode == 1 and "did not confirm" in err):
        raise SystemExit(f"bench: teleop camera exited {camera.returncode}: {err[-800:]}")
    first, second = out.strip().splitlines()[:2]
    published = int(first.split(" after ")[1].split()[0]) if " after " in first else int(first.split(" published ")[1].split()[0])
    dropped = int(second.split("dropped ")[1].split(":")[0])
    return {"published": published, "dropped": dropped, "rss_mb": rss, "summary": out.strip()}


def _read_json_line(proc: subprocess.Popen) -> dict:
    out, _ = proc.communicate(timeout=TIMEOUT_S)
    return json.loads(out.strip().splitlines()[-1])


def _phase(subscriber: list[str], seconds: float, mode: str, camera: bool) -> tuple[dict, dict, dict | None]:
    """One run: the subscriber, the camera if asked (running before the poses start), the pose
    publisher; (publisher's, subscriber's, camera's) figures."""
    from teleop_aog.recorder.session import loopback_endpoint
    from teleop_aog.utils.ports import free_port

    endpoint = loopback_endpoint(free_port())
    sub = _spawn(subscriber[0], endpoint, *subscriber[1:])
    cam = pub = None
    try:
        if sub.stdout.readline().strip() != "ready":
            raise SystemExit("bench: the subscriber did not start")
        if camera:
            cam = _camera(endpoint)
            if sub.stdout.readline().strip() != CAMERA_MARK:
                raise SystemExit("bench: no camera frame reached the recorder")
        pub = _spawn("_publish", endpoint, str(seconds), mode)
        sub_figures = _read_json_line(sub)
        pub_figures = _read_json_line(pub)
        cam_figures = _stop_camera(cam) if cam is not None else None
    finally:
        for proc in (sub, pub, cam):
            if proc is not None:
                proc.kill()
    if pub.returncode or sub.returncode:
        raise SystemExit(f"bench: a process failed (publisher {pub.returncode}, subscriber {sub.returncode})")
    return pub_figures, sub_figures, cam_figures


def _crash(seconds: float, tmp: Path, run: int) -> dict:
    """Phase 5 once (module docstring): the lost tails and what older than 1 s is missing."""
    import zenoh

    from teleop_aog.recorder.reader import read_messages
    from teleop_aog.recorder.recover import recover
    from teleop_aog.recorder.session import ZenohOptions, loopback_endpoint, open_session
    from teleop_aog.utils.ports import free_port

    endpoint = loopback_endpoint(free_port())
    out = tmp / f"crash{run}"
    rec = subprocess.Popen([sys.executable, "-m", "teleop_aog", "record", "--out", str(out), "--listen", endpoint, "--quiet"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    keys = OCULUS_KEYS[:3]
    sent, stop, cam, session = [], threading.Event(), None, None
    try:
        session = open_session(ZenohOptions(connect=(endpoint,)), listen_default=False)
        pubs = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK,
                                             reliability=zenoh.Reliability.RELIABLE) for k in keys}
        deadline = time.monotonic() + 60
        while not all(p.matching_status.matching for p in pubs.values()):
            if time.monotonic() > deadline:
                raise SystemExit("bench: the recorder never subscribed")
            time.sleep(0.01)  # bench only: poll the matching status
        cam = _camera(endpoint)
        while not any(p.stat().st_size > 100_000 for p in out.glob("*.mcap")):  # the camera's first chunk
            if time.monotonic() > deadline + 60:
                raise SystemExit("bench: no camera frames recorded")
            time.sleep(0.05)

        def publish_at_90_hz():
            seq, start = 0, time.monotonic()
            while not stop.is_set():
                for key in keys:
                    now = time.time_ns()
                    pubs[key].put((loopback.POSE % (now // 10**9, now % 10**9, seq)).encode())
                    sent.append((key, seq, now))
                seq += 1
                stop.wait(max(0.0, start + seq / 90 - time.monotonic()))

        publisher = threading.Thread(target=publish_at_90_hz, daemon=True)
        publisher.start()
        time.sleep(seconds)
        kill_ns = time.time_ns()
        rec.send_signal(signal.SIGKILL)
        rec.wait(60)
        stop.set()
        publisher.join(60)
        camera = _stop_camera(cam, recorder_killed=True)
    finally:
        stop.set()
        rec.kill()
        if cam is not None:
            cam.kill()
        if session is not None:
            session.close()
    (crashed,) = out.glob("*.mcap")
    salvaged = tmp / f"salvaged{run}.mcap"
    report = recover(crashed, salvaged)
    newest: dict[str, int] = {}
    frames, poses = [], set()
    for m in read_messages(salvaged):
        newest[m.topic] = max(newest.get(m.topic, 0), m.log_time_ns)
        body = json.loads(m.data)
        if m.topic == CAMERA_KEY:
            frames.append((body["seq"], body["timestamp"]["sec"] * 10**9 + body["timestamp"]["nsec"]))
        else:
            poses.add((m.topic, body["seq"]))
    old_ns = kill_ns - 10**9
    old_poses = [(k, s) for k, s, t in sent if t < old_ns]
    old_frames = sorted(s for s, t in frames if t < old_ns)
    missing_frames = (old_frames[-1] + 1 - len(old_frames)) if old_frames else 0
    return {"complete": report.complete, "messages": report.messages, "camera_frames": len(frames),
            "tails_s": {k.rsplit("/", 2)[-2] if k != CAMERA_KEY else "camera": (kill_ns - t) / 1e9 for k, t in newest.items()},
            "old_missing": sum(1 for x in old_poses if x not in poses) + missing_frames,
            "old": len(old_poses) + len(old_frames), "camera_published": camera["published"]}


def encoders() -> None:
    """``--encoders`` (module docstring)."""
    from fractions import Fraction

    import av

    from teleop_aog.utils.jpeg import encode_jpeg

    for size in ((640, 480), (1280, 720)):
        for pix_fmt in ("yuyv422", "yuv420p"):
            w, h = size
            with av.open(f"testsrc2=size={w}x{h}:rate=30,format={pix_fmt}", format="lavfi") as source:
                frames = [f for _, f in zip(range(60), source.decode(video=0))]
            mjpeg = av.CodecContext.create("mjpeg", "w")
            mjpeg.width, mjpeg.height, mjpeg.pix_fmt, mjpeg.time_base = w, h, "yuvj420p", Fraction(1, 30)
            mjpeg.options = {"qmin": "4", "qmax": "4"}
            mjpeg.open()

            def pillow(frame):
                return encode_jpeg(frame.to_ndarray(format="rgb24"), 80)

            def pyav(frame):
                full = frame.reformat(format="yuvj420p")
                full.pts = None
                return b"".join(bytes(p) for p in mjpeg.encode(full))

            figures = []
            for name, encode in (("Pillow q80", pillow), ("PyAV mjpeg q4", pyav)):
                times, sizes = [], []
                for _ in range(5):
                    cpu0 = time.process_time()
                    sizes = [len(encode(f)) for f in frames]
                    times.append((time.process_time() - cpu0) / len(frames))
                figures.append(f"{name} {statistics.median(times) * 1e3:.2f} ms, {statistics.mean(sizes) / 1e3:.1f} kB")
            print(f"{w}x{h} from {pix_fmt}: " + "; ".join(figures), flush=True)


# -- the run -------------------------------------------------------------------------------


def _us_per(cpu_s: float, messages: int) -> str:
    return f"{cpu_s / messages * 1e6:.1f}" if messages else "-"


def _ms(value) -> str:
    return f"{value:.2f}" if value is not None else "-"


def _camera_line(topics: dict, cam: dict) -> tuple[str, float]:
    c = topics.get(CAMERA_KEY, {"count": 0, "span_s": 0.0, "bytes": 0, "drops": 0})
    rate = (c["count"] - 1) / c["span_s"] if c["span_s"] > 0 else 0.0
    size = c["bytes"] / c["count"] / 1e3 if c["count"] else 0.0
    rss = f", camera process {cam['rss_mb']:.0f} MB" if cam["rss_mb"] is not None else ""
    return (f"camera: recorded {c['count']} frames ({size:.0f} kB each) at {rate:.1f} Hz, missing in the file {c['drops']}, "
            f"dropped by the camera {cam['dropped']} of {cam['published'] + cam['dropped']}{rss}"), size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="publishing time per phase (default 10)")
    parser.add_argument("--pairs", type=int, default=3, help="rounds of phases 1-3, run in turn (default 3)")
    parser.add_argument("--kills", type=int, default=3, help="crash-bound runs (default 3)")
    parser.add_argument("--encoders", action="store_true", help="compare the JPEG encoders instead (module docstring)")
    args = parser.parse_args()
    if args.encoders:
        print(f"machine: {os.cpu_count()} cores, load {' '.join(f'{x:.2f}' for x in os.getloadavg())}; CPU time a frame")
        encoders()
        return
    from teleop_aog.recorder.delivery import DEFAULT_CACHE_S, cache_samples

    print(f"machine: {os.cpu_count()} cores, load {' '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"python {sys.version.split()[0]}; camera {CAMERA_SOURCE} as teleop camera (JPEG q80)")
    with_camera, alone, ceilings, sizes = [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.pairs):
            pub, rec, cam = _phase(["_recorder", f"{tmp}/cam{i}", "0"], args.seconds, "full", camera=True)
            head = rec["topics"][HEAD]
            rate = head["count"] / head["span_s"]
            line, size = _camera_line(rec["topics"], cam)
            sizes.append(size)
            print(f"camera + full speed -> recorder: poses sent {pub['sent']}, recorded {head['count']} = {rate:,.0f} msg/s, "
                  f"loss {pub['sent'] - head['count']}; {line}; recorder CPU {_us_per(rec['cpu_s'], rec['messages'])} us a message",
                  flush=True)
            pub2, rec2, _ = _phase(["_recorder", f"{tmp}/alone{i}", "0"], args.seconds, "full", camera=False)
            head2 = rec2["topics"][HEAD]
            rate2 = head2["count"] / head2["span_s"]
            print(f"full speed -> recorder (no camera): sent {pub2['sent']}, recorded {head2['count']} = {rate2:,.0f} msg/s, "
                  f"loss {pub2['sent'] - head2['count']}; recorder CPU {_us_per(rec2['cpu_s'], rec2['messages'])} us a message",
                  flush=True)
            pub3, null, _ = _phase(["_null", "0"], args.seconds, "full", camera=False)
            ceiling = null["received"] / null["seconds"]
            print(f"full speed -> counting subscriber, plain (ceiling): sent {pub3['sent']}, received {null['received']} "
                  f"= {ceiling:,.0f} msg/s; CPU {_us_per(null['cpu_s'], null['received'])} us a message", flush=True)
            print(f"  with camera / ceiling = {rate / ceiling:.2f}; without camera / ceiling = {rate2 / ceiling:.2f}", flush=True)
            with_camera.append(rate)
            alone.append(rate2)
            ceilings.append(ceiling)
        ratio = sorted(r / c for r, c in zip(with_camera, ceilings))
        ratio2 = sorted(r / c for r, c in zip(alone, ceilings))
        print(f"median of {args.pairs}: recorder with camera {statistics.median(with_camera):,.0f} msg/s, without "
              f"{statistics.median(alone):,.0f} msg/s, ceiling {statistics.median(ceilings):,.0f} msg/s; with camera / ceiling "
              f"{statistics.median(ratio):.2f} ({ratio[0]:.2f}-{ratio[-1]:.2f}), without / ceiling "
              f"{statistics.median(ratio2):.2f} ({ratio2[0]:.2f}-{ratio2[-1]:.2f})", flush=True)

        pub4, lat, cam4 = _phase(["_recorder", f"{tmp}/oculus", "1"], args.seconds, "oculus", camera=True)
        poses = sum(t["count"] for k, t in lat["topics"].items() if k in OCULUS_KEYS)
        line, _ = _camera_line(lat["topics"], cam4)
        p, c = lat["pose_latency"], lat["camera_latency"]
        print(f"camera + rig rates (5 x 90 Hz) -> recorder: poses sent {pub4['sent']}, recorded {poses}, loss {pub4['sent'] - poses}; "
              f"pose publish-to-written p50 {_ms(p['p50_ms'])} p99 {_ms(p['p99_ms'])} max {_ms(p['max_ms'])} ms; "
              f"camera stamp-to-written p50 {_ms(c['p50_ms'])} p99 {_ms(c['p99_ms'])} max {_ms(c['max_ms'])} ms", flush=True)
        print(f"  {line}", flush=True)

        worst_tail, missing = 0.0, 0
        for k in range(args.kills):
            crash = _crash(args.seconds, Path(tmp), k)
            tails = ", ".join(f"{name} {t:.2f} s" for name, t in sorted(crash["tails_s"].items()))
            print(f"crash {k + 1}: SIGKILL after {args.seconds:g} s; recovered {crash['messages']} messages "
                  f"({crash['camera_frames']} camera frames of {crash['camera_published']} published); lost tail {tails}; "
                  f"missing of those older than 1 s: {crash['old_missing']} of {crash['old']}", flush=True)
            worst_tail = max(worst_tail, *crash["tails_s"].values())
            missing += crash["old_missing"]
        print(f"crash bound: longest lost tail {worst_tail:.2f} s over {args.kills} kill(s); "
              f"messages older than 1 s missing: {missing}")
    full = cache_samples(DEFAULT_CACHE_S, 30)
    print(f"camera publisher cache at --cache {DEFAULT_CACHE_S:g}: {full} samples (at the camera's 30 Hz) "
          f"x {statistics.median(sizes):.0f} kB = {full * statistics.median(sizes) / 1e3:.0f} MB of frames once full "
          f"(after {full / 30:.0f} s at 30 Hz)")
    print(f"load after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    role = sys.argv[1] if len(sys.argv) > 1 else ""
    if role == "_publish":
        loopback.publish(sys.argv[2], float(sys.argv[3]), sys.argv[4])
    elif role == "_null":
        loopback.null_subscriber(sys.argv[2], sys.argv[3] == "1")
    elif role == "_recorder":
        recorder(sys.argv[2], sys.argv[3], sys.argv[4] == "1")
    else:
        main()
