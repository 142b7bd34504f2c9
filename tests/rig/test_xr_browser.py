"""``teleop xr`` in a real browser: Debian's chromium, headless, with Meta's iwer emulating a
Quest 3 and its Touch Plus controllers (docs/xr.md "Testing without a headset").

The emulator is installed from outside, by a DevTools script that runs before the page loads
(tests/xr/emulate.js after iwer's build); the test clicks the page's real "Enter VR" button
through DevTools input (a user activation). It then calibrates by touching three table
corners, runs episodes with A, B and the squeeze along a known path, and leaves mid-episode;
``teleop record`` (its engine, in this process) writes the files, and the test checks them:
rates, positions to the millimetre, frames, events and episode boundaries. Wrong tokens and a
foreign Origin are refused, and the page reconnects by itself when the server comes back.

Skipped, saying why, without chromium or npm (CI installs both: .ci/run).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_until
from helpers_xr import Chromium, chromium_path, emulator_script, ensure_iwer
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.recorder.reader import find_recordings, info, read_messages
from teleop_aog.recorder.record import BackgroundRecorder, RecordOptions
from teleop_aog.recorder.session import ZenohOptions
from teleop_aog.utils.ports import free_port

RIG = "quest"
TOKEN = "test-token-0123456789"
MM = 1e-3
#: The table: origin corner, the corner along its x edge (1.2 m), the one along y (0.8 m, forward).
CORNERS = [(-0.6, 0.75, -0.3), (0.6, 0.75, -0.3), (-0.6, 0.75, -1.1)]
HEAD = ((0.0, 1.6, 0.1), (0.0, 0.0, 0.0, 1.0))
LEFT = ((-0.3, 1.0, -0.35), (0.0, 0.0, 0.0, 1.0))
TURNED = tuple(Rotation.from_euler("y", 90, degrees=True).as_quat().tolist())
#: The right controller's path (its pose in local-floor), held a few frames at each point.
PATH = [((0.0, 0.9, -0.5), (0.0, 0.0, 0.0, 1.0)), ((0.1, 0.9, -0.6), (0.0, 0.0, 0.0, 1.0)),
        ((0.2, 0.85, -0.6), TURNED), ((0.2, 0.8, -0.7), TURNED), ((0.0, 0.8, -0.7), (0.0, 0.0, 0.0, 1.0))]
HOLD_FRAMES = 12
GRASP_AT, RELEASE_AT = 1, 3


@pytest.fixture(scope="module")
def chromium():
    path = chromium_path()
    if path is None:
        pytest.skip("chromium not found on PATH (apt-get install chromium)")
    why = ensure_iwer()
    if why is not None:
        pytest.skip(why)
    return path


class XRProcess:
    """``teleop xr`` as a subprocess; its stdout's URL line, its stderr collected."""

    def __init__(self, tmp_path: Path, endpoint: str, port: int = 0) -> None:
        env = dict(os.environ, XDG_CONFIG_HOME=str(tmp_path / "config"))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "teleop_aog", "xr", "--rig", RIG, "--port", str(port), "--token", TOKEN,
             "--connect", endpoint, "--calibration", str(tmp_path / "calibration.json")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, start_new_session=True)
        self.stdout: list[str] = []
        self.stderr: list[str] = []
        self._readers = [threading.Thread(target=self._read, args=(self.proc.stdout, self.stdout), daemon=True),
                         threading.Thread(target=self._read, args=(self.proc.stderr, self.stderr), daemon=True)]
        for reader in self._readers:
            reader.start()
        self.url = self._wait(lambda: next((line for line in self.stdout if line.startswith("http")), None), "the URL")

    @staticmethod
    def _read(stream, lines: list[str]) -> None:
        for line in iter(stream.readline, ""):
            lines.append(line.rstrip("\n"))

    def _wait(self, find, what: str, timeout: float = 60.0):
        def found():
            assert self.proc.poll() is None, f"teleop xr exited {self.proc.returncode}: {self.stderr}"
            return find()

        return wait_until(found, timeout, lambda: f"{what}: {self.stderr}", interval=0.05)

    @property
    def port(self) -> int:
        return int(self.url.split("//", 1)[1].split("/", 1)[0].rsplit(":", 1)[1])

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGINT)
        code = self.proc.wait(30)
        for reader in self._readers:
            reader.join(5)
        return code


def _press(page, hand: str, button: str, frames: int = 4) -> None:
    page.evaluate(f"__emulator.press('{hand}', '{button}', 1)")
    page.wait_frames(frames)
    page.evaluate(f"__emulator.press('{hand}', '{button}', 0)")
    page.wait_frames(frames)


def _pose(page, part: str, pose) -> None:
    p, q = pose
    page.evaluate(f"__emulator.pose('{part}', {json.dumps(list(p))}, {json.dumps(list(q))})")


def _status(page, field: str) -> str:
    return page.evaluate(f"document.getElementById('{field}').textContent")


def _enter_vr(page, url: str) -> None:
    page.open(url, before_load=emulator_script())
    page.wait_for("!document.getElementById('enter').disabled", what="the Enter VR button to be enabled")
    page.click("#enter")
    page.wait_for("document.getElementById('enter').textContent === 'Exit VR'", what="the immersive session")
    _pose(page, "head", HEAD)
    _pose(page, "left", LEFT)
    page.wait_for("document.getElementById('clock').textContent.startsWith('synced')", what="the clock estimate")


def _session(chromium, tmp_path, endpoint):
    """Drive the whole session; returns what the test checks afterwards."""
    seen = {}
    xr = XRProcess(tmp_path, endpoint)
    try:
        with Chromium(chromium) as browser:
            page = browser.page()
            _enter_vr(page, xr.url)
            seen["grip_offset"] = {h: page.evaluate(f"__emulator.gripOffset('{h}')") for h in ("left", "right")}
            # A wrong token from a page of the same origin: the socket never opens.
            seen["wrong_token_in_browser"] = page.evaluate(
                "new Promise((done) => { const ws = new WebSocket(`ws://${location.host}/ws?token=wrong`);"
                " ws.onopen = () => done('opened'); ws.onclose = (e) => done(`closed ${e.code}`); })", await_promise=True)
            _press(page, "right", "thumbstick")  # (re)start the calibration
            for corner in CORNERS:
                _pose(page, "right", (corner, (0.0, 0.0, 0.0, 1.0)))
                page.wait_frames(3)
                _press(page, "right", "trigger")
            page.wait_for("document.getElementById('table').textContent.startsWith('table 120 x 80 cm')", what="calibrated")
            _pose(page, "right", PATH[0])
            page.wait_frames(3)
            _press(page, "right", "a-button")  # episode 0
            t0, f0 = time.monotonic(), page.evaluate("__emulator.frames")
            for i, pose in enumerate(PATH):
                _pose(page, "right", pose)
                if i == GRASP_AT:
                    page.evaluate("__emulator.press('right', 'squeeze', 1)")
                if i == RELEASE_AT:
                    page.evaluate("__emulator.press('right', 'squeeze', 0)")
                page.wait_frames(HOLD_FRAMES)
            seen["page_hz"] = (page.evaluate("__emulator.frames") - f0) / (time.monotonic() - t0)
            _press(page, "right", "a-button")  # end of episode 0
            _press(page, "right", "a-button")  # episode 1 ...
            page.wait_frames(10)
            _press(page, "right", "b-button")  # ... recorded again
            page.wait_frames(10)
            _press(page, "right", "a-button")
            _press(page, "right", "a-button")  # episode 2, cut short by leaving the page
            page.wait_frames(10)
            seen["exceptions"] = list(page.exceptions)
            page.open("about:blank")
            wait_until(lambda: any("page left" in line for line in xr.stderr), 20, "the bridge to see the page go")
            seen["refusals"] = _refusals(xr.port)
    finally:
        seen["xr_code"] = xr.stop()
    seen["stdout"], seen["stderr"] = xr.stdout, xr.stderr
    return seen


def _refusals(port: int) -> dict[str, int]:
    """The HTTP status a handshake gets, per way of getting it wrong (raw requests of our own)."""
    base = {"Upgrade": "websocket", "Connection": "Upgrade", "Sec-WebSocket-Key": "dGhlIHNhbXBsZSBub25jZQ==",
            "Sec-WebSocket-Version": "13"}
    here = f"localhost:{port}"
    cases = {"no token": ("/ws", [("Host", here)]), "wrong token": ("/ws?token=x", [("Host", here)]),
             "foreign origin": (f"/ws?token={TOKEN}", [("Host", here), ("Origin", "http://evil.example")]),
             "rebinding host": (f"/ws?token={TOKEN}", [("Host", f"attacker.example:{port}"),
                                                       ("Origin", f"http://attacker.example:{port}")]),
             "two hosts": (f"/ws?token={TOKEN}", [("Host", here), ("Host", here)]),
             "right": (f"/ws?token={TOKEN}", [("Host", here), ("Origin", f"http://{here}")])}
    out = {}
    for name, (path, headers) in cases.items():
        lines = [f"GET {path} HTTP/1.1", *(f"{k}: {v}" for k, v in [*headers, *base.items()])]
        with socket.create_connection(("127.0.0.1", port), timeout=5) as sock:
            sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
            out[name] = int(sock.recv(4096).split(b" ", 2)[1])
    return out


def _messages(out: Path) -> dict[str, list]:
    """Every message of the session's files, decoded, by topic, in log-time order."""
    by_topic: dict[str, list] = {}
    for path in find_recordings(out):
        for m in read_messages(path):
            by_topic.setdefault(m.topic, []).append((path.name, m.log_time_ns, m.decode()))
    return {topic: sorted(rows, key=lambda row: row[1]) for topic, rows in by_topic.items()}


def _expected_grip(pose, grip_offset) -> np.ndarray:
    """The grip position iwer reports for a controller pose: the pose x the grip offset (a
    column-major 4x4, tests/xr/node_modules/iwer's Touch Plus layout)."""
    (p, q) = pose
    controller = RigidTransform.from_components(p, Rotation.from_quat(q))
    offset = RigidTransform.from_matrix(np.array(grip_offset).reshape(4, 4).T)
    return (controller * offset).as_components()[0]


def test_a_quest_session_in_chromium_is_recorded_as_documented(chromium, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "out"
    options = RecordOptions(out_dir=out, zenoh=ZenohOptions(listen=(endpoint,)), min_free_mb=0)
    with BackgroundRecorder(options) as recorder:
        seen = _session(chromium, tmp_path, endpoint)
        recorder.finish(30)
    assert seen["xr_code"] == 0, seen["stderr"]
    assert not seen["exceptions"], seen["exceptions"]
    assert "Traceback" not in "\n".join(seen["stderr"]), seen["stderr"]
    k = {name: f"teleop/{RIG}/{name}" for name in ("head/pose", "left/pose", "right/pose", "left/input", "right/input",
                                                  "events", "scene", "tf")}

    # -- refusals: the browser's socket never opened; our client got 403 each time
    assert seen["wrong_token_in_browser"].startswith("closed"), seen["wrong_token_in_browser"]
    assert seen["refusals"] == {"no token": 403, "wrong token": 403, "foreign origin": 403, "rebinding host": 403,
                                "two hosts": 403, "right": 101}
    assert any("wrong token" in line for line in seen["stderr"])

    # -- files and episodes: 0; 1 (its first attempt ended as re-recorded, then its retake); 2 cut short
    files = find_recordings(out)
    infos = [info(p) for p in files]
    assert all(i.drops == 0 and i.total_invalid == 0 and not i.gaps for i in infos), [i.to_json() for i in infos]
    by_topic = _messages(out)
    events = [(name, e) for name, _, e in by_topic[k["events"]]]
    bounds = [(e.kind, e.episode, e.data.get("complete"), e.data.get("reason")) for _, e in events
              if e.kind in ("episode_start", "episode_end")]
    assert bounds == [("episode_start", 0, None, None), ("episode_end", 0, True, None),
                      ("episode_start", 1, None, None), ("episode_end", 1, False, "re-recorded"),
                      ("episode_start", 1, None, None), ("episode_end", 1, True, None),
                      ("episode_start", 2, None, None), ("episode_end", 2, False, "the page disconnected")]
    assert sorted(p.name for p in files) == ["F_000.mcap", "F_001-2.mcap", "F_001.mcap", "F_002.mcap"]
    assert [e.data["attempt"] for _, e in events if e.kind == "episode_start"] == [0, 0, 1, 0]

    # -- seq: one counter per stream over the whole session, nothing lost on the way
    for key in k.values():
        seqs = [m.seq for _, _, m in by_topic[key]]
        assert seqs == list(range(len(seqs))), key

    # -- stamps: the XR frame time on the host clock, increasing, close to the arrival time
    for key in ("head/pose", "right/pose", "right/input"):
        stamps = [(m.timestamp.ns, log) for _, log, m in by_topic[k[key]]]
        assert all(a[0] < b[0] for a, b in zip(stamps, stamps[1:])), key
        lags_ms = [(log - t) / 1e6 for t, log in stamps]
        assert -20 < min(lags_ms) and np.median(lags_ms) < 50, (key, min(lags_ms), np.median(lags_ms))

    # -- rates: every frame gives one sample per stream, at the page's own frame rate
    start0 = next(e for _, e in events if e.kind == "episode_start" and e.episode == 0)
    end0 = next(e for _, e in events if e.kind == "episode_end" and e.episode == 0)
    t0, t1 = start0.timestamp.ns, end0.timestamp.ns
    inside = {name: [m for _, _, m in by_topic[k[name]] if t0 <= _stamp(m) <= t1]
              for name in ("head/pose", "left/pose", "right/pose", "left/input", "right/input")}
    counts = {name: len(v) for name, v in inside.items()}
    assert set(counts.values()) == {end0.data["frames"]}, counts
    rate = (end0.data["frames"] - 1) / ((t1 - t0) / 1e9)
    # the recorded rate is the page's own, whatever the renderer gives it (software rendering
    # under load was seen at 7 Hz; bench/xr.py measures it): a stream, not a trickle
    assert rate > 1 and abs(rate - seen["page_hz"]) / seen["page_hz"] < 0.15, (rate, seen["page_hz"])
    assert end0.data["late"] == 0 and end0.data["skipped"] == 0

    # -- positions and frames: every pose where the emulator put it, to the millimetre
    for m in inside["head/pose"]:
        assert m.frame_id == "vr_world"
        assert np.allclose(m.pose.position.array(), HEAD[0], atol=MM)
    for m in inside["left/pose"]:
        assert np.allclose(m.pose.position.array(), _expected_grip(LEFT, seen["grip_offset"]["left"]), atol=MM)
    expected = [_expected_grip(pose, seen["grip_offset"]["right"]) for pose in PATH]
    visited = []
    for m in inside["right/pose"]:
        errors = [np.linalg.norm(m.pose.position.array() - e) for e in expected]
        assert min(errors) < MM, (m.pose.position, errors)
        visited.append(int(np.argmin(errors)))
    assert visited == sorted(visited) and set(visited) == set(range(len(PATH))), visited
    turned = [m for m, i in zip(inside["right/pose"], visited) if i == 2]
    expected_q = (Rotation.from_quat(TURNED) * Rotation.from_matrix(
        np.array(seen["grip_offset"]["right"]).reshape(4, 4).T[:3, :3]))
    assert all((Rotation.from_quat(m.pose.orientation.array()).inv() * expected_q).magnitude() < 1e-3 for m in turned)

    # -- calibration: SceneInfo and tf carry the touched table; SceneInfo at each start, then 1 Hz
    # table x along the first edge (+x in local-floor), y along the second (forward: -z), z up (+y)
    axes_in_vr = [[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]
    for _, _, scene in by_topic[k["scene"]]:
        vr_from_table = scene.calibration.table_in_vr_world.transform()
        assert np.allclose(vr_from_table.apply([0, 0, 0]), CORNERS[0], atol=MM)
        assert np.allclose(vr_from_table.as_components()[1].apply(np.eye(3)), axes_in_vr, atol=1e-4)
        assert scene.rig == RIG and scene.scene == "F" and scene.garment.type == "t-shirt"
        assert np.allclose(scene.garment.pose.transform().apply([0, 0, 0]), [0.6, 0.4, 0], atol=MM)  # the table's middle
    for _, _, tf in by_topic[k["tf"]]:
        assert (tf.parent_frame_id, tf.child_frame_id) == ("vr_world", "table")
        assert np.allclose(tf.transform().apply([1.2, 0.8, 0]), [0.6, 0.75, -1.1], atol=MM)
    for name in ("F_000.mcap", "F_001.mcap", "F_002.mcap"):
        messages = list(read_messages(out / name))
        start = next(i for i, m in enumerate(messages) if m.topic == k["events"] and m.decode().kind == "episode_start")
        assert {m.topic for m in messages[start + 1:start + 3]} == {k["scene"], k["tf"]}, name
    scene_times = np.array([m.timestamp.ns for _, _, m in by_topic[k["scene"]] if t0 <= m.timestamp.ns <= t1]) / 1e9
    # the bridge sends SceneInfo at the first frame a second after the last: a gap is a second plus
    # at most the frame interval that crossed it (a renderer under load stalls single frames)
    frame_times = np.array([m.timestamp.ns for _, _, m in by_topic[k["head/pose"]] if t0 <= m.timestamp.ns <= t1]) / 1e9
    longest_frame = float(np.max(np.diff(frame_times)))
    assert len(scene_times) >= 2 and np.all(np.diff(scene_times) <= 1.0 + longest_frame + 1e-3), (np.diff(scene_times), longest_frame)
    assert (Path(tmp_path) / "calibration.json").is_file()

    # -- grasp and release from the squeeze, where the path says
    hand_events = [e for _, e in events if e.kind in ("grasp", "release") and e.episode == 0]
    assert [(e.kind, e.hand) for e in hand_events] == [("grasp", "right"), ("release", "right")]
    grasp_ns, release_ns = (e.timestamp.ns for e in hand_events)
    at = {i: [m.timestamp.ns for m, v in zip(inside["right/pose"], visited) if v == i] for i in range(len(PATH))}
    assert at[GRASP_AT][0] <= grasp_ns <= at[GRASP_AT][-1] and at[RELEASE_AT][0] <= release_ns <= at[RELEASE_AT][-1]
    grips = [(m.timestamp.ns, m.grip) for m in inside["right/input"]]
    assert all(g == 1.0 for t, g in grips if grasp_ns <= t < release_ns) and all(g == 0.0 for t, g in grips if t < grasp_ns)
    a_presses = [m for _, _, m in by_topic[k["right/input"]] if m.buttons.a]
    assert a_presses and not any(m.buttons.x for _, _, m in by_topic[k["left/input"]])

    # -- the summary
    summary = next(line for line in seen["stdout"] if line.startswith("published "))
    assert "4 episode(s), 2 incomplete" in summary and "0 late" in summary, summary


def _stamp(m) -> int:
    return m.timestamp.ns


def test_the_page_reconnects_by_itself_when_the_server_comes_back(chromium, tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    xr = XRProcess(tmp_path, endpoint)
    port = xr.port
    try:
        with Chromium(chromium) as browser:
            page = browser.page()
            _enter_vr(page, xr.url)
            assert xr.stop() == 0
            page.wait_for("document.getElementById('link').textContent.startsWith('disconnected')", what="the link to drop")
            xr = XRProcess(tmp_path, endpoint, port=port)
            page.wait_for("document.getElementById('link').textContent === 'connected'", timeout=20, what="reconnection")
            page.wait_for("/^[1-9][0-9]* frames/.test(document.getElementById('counts').textContent)", what="frames again")
            assert page.evaluate("document.getElementById('enter').textContent") == "Exit VR"  # the same session
    finally:
        if xr.proc.poll() is None:
            xr.stop()


def test_tracked_hands_send_the_wrist_and_pinch_as_the_grip(chromium, tmp_path, zenoh_session, zenoh_endpoint):
    got: dict[str, list] = {"pose": [], "input": []}

    def on_sample(sample) -> None:
        kind = str(sample.key_expr).rsplit("/", 1)[1]
        got[kind].append(json.loads(sample.payload.to_bytes()))

    sub = zenoh_session.declare_subscriber(f"teleop/{RIG}/right/*", on_sample)
    xr = XRProcess(tmp_path, zenoh_endpoint)
    try:
        with Chromium(chromium) as browser:
            page = browser.page()
            _enter_vr(page, xr.url)
            page.evaluate("__emulator.device.primaryInputMode = 'hand'")
            page.evaluate("__emulator.device.hands.right.position.set(0.1, 1.0, -0.4)")
            page.wait_frames(10)
            got["pose"].clear()
            page.wait_frames(5)
            before = np.array([[p["pose"]["position"][a] for a in "xyz"] for p in got["pose"]])
            page.evaluate("__emulator.device.hands.right.position.set(0.2, 1.0, -0.4)")
            page.wait_frames(5)
            after = np.array([[p["pose"]["position"][a] for a in "xyz"] for p in got["pose"][-3:]])
            page.evaluate("__emulator.device.hands.right.updatePinchValue(1)")
            page.wait_frames(10)
            pinched = [m["grip"] for m in got["input"][-3:]]
            page.evaluate("__emulator.device.hands.right.updatePinchValue(0)")
            page.wait_frames(10)
            opened = [m["grip"] for m in got["input"][-3:]]
    finally:
        sub.undeclare()
        xr.stop()
    assert len(before) and np.allclose(before, before[0], atol=1e-6)
    assert len(after) == 3 and np.allclose(after - before[0], [0.1, 0, 0], atol=MM)  # the wrist follows the hand
    assert len(pinched) == len(opened) == 3, (pinched, opened)  # inputs were heard after each change
    assert all(g > 0.9 for g in pinched) and all(g == 0.0 for g in opened), (pinched, opened)
    assert got["input"] and not any(m["buttons"]["a"] for m in got["input"])
