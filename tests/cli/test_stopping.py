"""Every long-running verb stops cleanly however it is stopped (teleop_aog.utils.stopping).

Each verb runs as a real subprocess, in a process group of its own as a shell runs a command in a
terminal, doing real work (zenoh on loopback, MCAP files, the rerun web viewer); then SIGINT,
SIGTERM or SIGHUP. It must exit within 5 s with the documented code,
leave no child process behind, leave complete files, and print our one line, not a traceback or
a library's ERROR. A second signal while finishing ends it at once, and its file is recoverable.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import own_listen, wait_until
from helpers_mcap import small_episode, write_recording

from teleop_aog.recorder.reader import find_recordings, info
from teleop_aog.recorder.recover import recover

SIGNALS = [signal.SIGINT, signal.SIGTERM, signal.SIGHUP]
EXIT_WITHIN_S = 5.0
START_TIMEOUT_S = 60


def _send(proc: subprocess.Popen, signum: int) -> None:
    """SIGINT as a terminal's Ctrl-C sends it, to the whole foreground group; the others to the
    process, as ``kill`` or a supervisor does."""
    if signum == signal.SIGINT:
        os.killpg(proc.pid, signum)
    else:
        proc.send_signal(signum)


def _descendants(pid: int) -> set[int]:
    """Every process below ``pid`` (from /proc's children lists)."""
    found, todo = set(), [pid]
    while todo:
        parent = todo.pop()
        for task in Path(f"/proc/{parent}/task").glob("*"):
            try:
                children = (task / "children").read_text().split()
            except OSError:
                continue
            for child in map(int, children):
                if child not in found:
                    found.add(child)
                    todo.append(child)
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _stop(proc: subprocess.Popen, signum: int) -> tuple[int, str, str, float]:
    """Send ``signum``; returns (exit code, stdout, stderr, seconds to exit)."""
    children = _descendants(proc.pid)
    sent = time.monotonic()
    _send(proc, signum)
    try:
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        proc.kill()
    took = time.monotonic() - sent
    wait_until(lambda: not any(_alive(c) for c in children), 5, f"children {children} of {proc.pid} to go")
    return proc.returncode, stdout, stderr, took


def _assert_clean(stderr: str, verb: str, signum: int) -> None:
    assert "Traceback" not in stderr and "ERROR" not in stderr, stderr
    assert f"teleop {verb}: {signal.Signals(signum).name}: finishing" in stderr, stderr


@pytest.fixture
def source(tmp_path) -> Path:
    path = tmp_path / "src.mcap"
    write_recording(path, small_episode(1.0))
    return path


@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_record(tmp_path, source, zenoh_endpoint, fixture_stream, signum, teleop):
    out = tmp_path / "out"
    proc = teleop.popen("record", "--out", str(out), "--connect", zenoh_endpoint, *own_listen(), start_new_session=True)
    fixture_stream(source, rate=4.0, loop=True, timeout=START_TIMEOUT_S)
    wait_until(lambda: any(p.stat().st_size > 2000 for p in out.glob("*.mcap")), START_TIMEOUT_S, "a flushed chunk")
    code, stdout, stderr, took = _stop(proc, signum)
    assert code == 0 and took < EXIT_WITHIN_S, (code, took, stderr)
    _assert_clean(stderr, "record", signum)
    assert f"stopped: {signal.Signals(signum).name}" in stdout
    files = find_recordings(out)
    assert sum(info(path).messages for path in files) > 0  # every file complete: info raises otherwise


def test_record_cut_short_by_a_signal_exits_128_plus_n(tmp_path, source, zenoh_endpoint, fixture_stream, teleop):
    out = tmp_path / "out"
    proc = teleop.popen("record", "--out", str(out), "--connect", zenoh_endpoint, *own_listen(), "--duration", "600", start_new_session=True)
    fixture_stream(source, rate=4.0, loop=True, timeout=START_TIMEOUT_S)
    wait_until(lambda: any(p.stat().st_size > 2000 for p in out.glob("*.mcap")), START_TIMEOUT_S, "a flushed chunk")
    code, _, stderr, took = _stop(proc, signal.SIGTERM)
    assert code == 128 + signal.SIGTERM and took < EXIT_WITHIN_S, (code, stderr)
    assert all(info(path).messages > 0 for path in find_recordings(out))


def test_a_second_signal_stops_at_once_and_leaves_a_recoverable_file(tmp_path, source, zenoh_endpoint, fixture_stream, teleop):
    out = tmp_path / "out"
    proc = teleop.popen("record", "--out", str(out), "--connect", zenoh_endpoint, *own_listen(), start_new_session=True)
    fixture_stream(source, rate=4.0, loop=True, timeout=START_TIMEOUT_S)
    wait_until(lambda: any(p.stat().st_size > 2000 for p in out.glob("*.mcap")), START_TIMEOUT_S, "a flushed chunk")
    os.kill(proc.pid, signal.SIGTERM)
    os.kill(proc.pid, signal.SIGINT)
    proc.communicate(timeout=30)
    assert proc.returncode in (-signal.SIGINT, -signal.SIGTERM, 0), proc.returncode
    salvaged = 0
    for path in out.glob("*.mcap"):
        report = recover(path, tmp_path / f"{path.stem}.recovered.mcap")
        salvaged += report.messages
    assert salvaged > 0


STUCK_FINISH = """
import os, signal, time
from teleop_aog.utils.stopping import StopSignals
with StopSignals("stuck", finish_limit_s=1.0) as stopping:
    os.kill(os.getpid(), signal.SIGTERM)
    stopping.event.wait(10)
    time.sleep(60)  # a finish that never returns, as a wedged library call
"""


def test_a_finish_that_hangs_ends_itself_saying_where_it_was():
    started = time.monotonic()
    done = subprocess.run([sys.executable, "-c", STUCK_FINISH], capture_output=True, text=True, timeout=30)
    took = time.monotonic() - started
    assert done.returncode == -signal.SIGTERM and took < 15, (done.returncode, took, done.stderr)
    lines = done.stderr.splitlines()
    assert lines[0] == "teleop stuck: SIGTERM: finishing (a second signal stops at once)", done.stderr
    assert lines[1].startswith("teleop stuck: still finishing 1 s after SIGTERM (a library call did not return)")
    assert any('line 7 in <module>' in line for line in lines[2:]), done.stderr  # the stuck line, from faulthandler


HELD_LOCK = """
import os, signal
from teleop_aog.utils.stopping import StopSignals
with StopSignals("held") as stopping:
    with stopping.event._cond:  # what the main thread holds inside event.wait(), between its calls
        os.kill(os.getpid(), signal.SIGINT)
        sum(range(100_000))  # the handler runs here, at the next bytecode boundary
        print("the handler returned", flush=True)
    print("set" if stopping.event.wait(5) else "not set", flush=True)
"""


def test_a_signal_while_the_main_thread_holds_the_events_lock_does_not_deadlock():
    """The handler takes no lock: a signal landing inside the engine's ``stop.wait()`` (a paced
    stream calls it ~1,800 times a second) once left ``teleop stream`` stuck after "finishing"."""
    done = subprocess.run([sys.executable, "-c", HELD_LOCK], capture_output=True, text=True, timeout=30)
    assert done.returncode == 0 and done.stdout.split("\n")[:2] == ["the handler returned", "set"], (done.stdout, done.stderr)
    assert "teleop held: SIGINT: finishing" in done.stderr


def test_a_verb_that_finishes_in_time_is_not_ended_later():
    from teleop_aog.utils.stopping import StopSignals

    with StopSignals("quick", finish_limit_s=0.2) as stopping:
        os.kill(os.getpid(), signal.SIGINT)
        assert stopping.event.wait(5)
    time.sleep(0.5)  # past the limit: this process (pytest's) is still here
    assert stopping.received == signal.SIGINT


@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_stream_loop(source, zenoh_session, zenoh_endpoint, signum, teleop):
    got = []
    sub = zenoh_session.declare_subscriber("teleop/**", lambda s: got.append(1))
    try:
        proc = teleop.popen("stream", str(source), "--loop", "--rate", "4", "--connect", zenoh_endpoint, start_new_session=True)
        wait_until(lambda: len(got) > 100, START_TIMEOUT_S, "streamed messages")
        code, stdout, stderr, took = _stop(proc, signum)
    finally:
        sub.undeclare()
    assert code == 0 and took < EXIT_WITHIN_S, (code, took, stderr)
    _assert_clean(stderr, "stream", signum)
    assert stdout.startswith(f"{source}: interrupted after ")


def test_a_single_pass_cut_short_exits_128_plus_n(tmp_path, zenoh_session, zenoh_endpoint, teleop):
    long = tmp_path / "long.mcap"
    write_recording(long, small_episode(30.0))
    got = []
    sub = zenoh_session.declare_subscriber("teleop/**", lambda s: got.append(1))
    try:
        proc = teleop.popen("stream", str(long), "--connect", zenoh_endpoint, start_new_session=True)
        wait_until(lambda: len(got) > 100, START_TIMEOUT_S, "streamed messages")
        code, _, stderr, took = _stop(proc, signal.SIGINT)
    finally:
        sub.undeclare()
    assert code == 128 + signal.SIGINT and took < EXIT_WITHIN_S, (code, stderr)


@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_synth_publish(zenoh_session, zenoh_endpoint, signum, teleop):
    got = []
    sub = zenoh_session.declare_subscriber("teleop/**", lambda s: got.append(1))
    try:
        proc = teleop.popen("synth", "--scene", "F", "--demos", "3", "--publish", "--connect", zenoh_endpoint, "--quiet", start_new_session=True)
        wait_until(lambda: len(got) > 100, START_TIMEOUT_S, "published messages")
        code, stdout, stderr, took = _stop(proc, signum)
    finally:
        sub.undeclare()
    assert code == 128 + signum and took < EXIT_WITHIN_S, (code, took, stderr)
    _assert_clean(stderr, "synth", signum)
    assert stdout.startswith("interrupted after ")


@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_camera(zenoh_session, zenoh_endpoint, signum, teleop):
    got = []
    sub = zenoh_session.declare_subscriber("teleop/**", lambda s: got.append(1))
    try:  # a generated source runs until stopped, as a camera does
        proc = teleop.popen("camera", "testsrc2=size=320x240:rate=30", "--format", "lavfi", "--connect", zenoh_endpoint,
                            "--quiet", start_new_session=True)
        wait_until(lambda: len(got) > 10, START_TIMEOUT_S, "published frames")
        code, stdout, stderr, took = _stop(proc, signum)
    finally:
        sub.undeclare()
    assert code == 0 and took < EXIT_WITHIN_S, (code, took, stderr)
    _assert_clean(stderr, "camera", signum)
    assert stdout.startswith("teleop/xr/camera/head/image: interrupted after ")


def test_a_camera_cut_short_in_a_file_exits_128_plus_n(tmp_path, zenoh_session, zenoh_endpoint, teleop):
    import av
    import numpy as np

    clip = tmp_path / "clip.mkv"
    with av.open(str(clip), "w") as container:  # 20 s of one grey picture
        stream = container.add_stream("mjpeg", rate=10)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuvj420p"
        for _ in range(200):
            for packet in stream.encode(av.VideoFrame.from_ndarray(np.full((48, 64, 3), 128, np.uint8), format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    got = []
    sub = zenoh_session.declare_subscriber("teleop/**", lambda s: got.append(1))
    try:
        proc = teleop.popen("camera", str(clip), "--connect", zenoh_endpoint, "--quiet", start_new_session=True)
        wait_until(lambda: len(got) > 5, START_TIMEOUT_S, "published frames")
        code, _, stderr, took = _stop(proc, signal.SIGTERM)
    finally:
        sub.undeclare()
    assert code == 128 + signal.SIGTERM and took < EXIT_WITHIN_S, (code, stderr)


@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_router(signum, teleop):
    from teleop_aog.utils.ports import free_port

    proc = teleop.popen("router", "--listen", f"tcp/127.0.0.1:{free_port()}", start_new_session=True)
    wait_until(lambda: _listening(proc.pid), START_TIMEOUT_S, "the router to listen")
    code, _, stderr, took = _stop(proc, signum)
    assert code == 0 and took < EXIT_WITHIN_S, (code, took, stderr)
    _assert_clean(stderr, "router", signum)


def _listening(pid: int) -> bool:
    """Whether process ``pid`` has a listening TCP socket (its inodes against /proc/net/tcp)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").glob("*"):
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    lines = Path("/proc/net/tcp").read_text().splitlines()[1:]
    return any(line.split()[3] == "0A" and line.split()[9] in inodes for line in lines)


@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_inspect_serve(tmp_path, source, signum, teleop):
    proc = teleop.popen("inspect", str(source), "--serve", "--quiet", start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    wait_until(lambda: any(line.startswith("web viewer: ") for line in lines) or proc.poll() is not None,
                START_TIMEOUT_S, "the viewer's URL")
    viewers = _descendants(proc.pid)
    assert viewers, "no viewer process was started"
    children = _descendants(proc.pid)
    sent = time.monotonic()
    _send(proc, signum)
    try:
        proc.wait(timeout=30)
    finally:
        proc.kill()
    took = time.monotonic() - sent
    reader.join(5)
    stderr = proc.stderr.read()
    assert proc.returncode == 0 and took < EXIT_WITHIN_S, (proc.returncode, took, stderr)
    wait_until(lambda: not any(_alive(c) for c in children), 5, "the viewer to go")
    _assert_clean(stderr, "inspect", signum)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_xr(tmp_path, zenoh_session, zenoh_endpoint, signum, teleop):
    from websockets.sync.client import connect

    proc = teleop.popen("xr", "--port", "0", "--connect", zenoh_endpoint, "--calibration", str(tmp_path / "calibration.json"), start_new_session=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stdout.readline, "")), daemon=True)
    reader.start()
    wait_until(lambda: any(line.startswith("http://") for line in lines) or proc.poll() is not None,
                START_TIMEOUT_S, "the page's URL")
    url = next(line.strip() for line in lines if line.startswith("http://"))
    host, token = url.split("//", 1)[1].split("/", 1)[0], url.split("token=", 1)[1]
    with connect(f"ws://{host}/ws?token={token}", open_timeout=10) as page:  # a page streaming when the signal comes
        page.send('{"type": "frame", "n": 1, "t": 1.0}')
        page.recv(timeout=10)
        sent = time.monotonic()
        _send(proc, signum)
        try:
            proc.wait(timeout=30)
        finally:
            proc.kill()
    took = time.monotonic() - sent
    reader.join(5)
    stderr = proc.stderr.read()
    assert proc.returncode == 0 and took < EXIT_WITHIN_S, (proc.returncode, took, stderr)
    _assert_clean(stderr, "xr", signum)
    assert any(line.startswith("published ") for line in lines), lines


@pytest.mark.parametrize("signum", SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_replay_live(signum, teleop):
    """The live follower and its world process (robot.sim_process) both go, the report printed."""
    import select

    from teleop_aog.recorder.session import loopback_endpoint
    from teleop_aog.utils.ports import free_port

    proc = teleop.popen("replay", "--live", "--listen", loopback_endpoint(free_port()), start_new_session=True)
    ready, _, _ = select.select([proc.stderr], [], [], START_TIMEOUT_S)
    assert ready, "teleop replay --live did not start"
    started = proc.stderr.readline()
    assert started.startswith("following the first rig heard"), started
    assert _descendants(proc.pid), "no world process"
    time.sleep(1.0)  # a second of control cycles with no rig heard
    code, stdout, stderr, took = _stop(proc, signum)
    assert code == 0 and took < EXIT_WITHIN_S, (code, took, stderr)
    _assert_clean(stderr, "replay", signum)
    assert "followed rig (none heard)" in stdout and f"; stopped by {signal.Signals(signum).name}" in stdout, stdout
    assert int(stdout.split(" control cycles")[0].rsplit(" ", 1)[1]) > 60, stdout  # it ran, at ~120 Hz
