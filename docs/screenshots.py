"""Screenshots of the real rerun web viewer, for the docs (``docs/images/*.png``).

    apt-get install -y chromium                          # Debian's Chromium (any with --remote-debugging-pipe)
    .venv/bin/python docs/screenshots.py                 # runs `teleop demo` in a temporary directory first (~70 s)
    .venv/bin/python docs/screenshots.py --demo out/demo # or use what `teleop demo --out out/demo` wrote
    .venv/bin/python docs/screenshots.py --demo out/demo --out /tmp/shots --size 1920x1080
    .venv/bin/python docs/screenshots.py --rrd out/replay/model.rrd --at 5 20 --out /tmp/shots  # any recording

What it does, with the project's own code and rerun's own viewer:

1. takes the demo's replay (``replay.rrd``), and writes two more recordings with the library
   ``teleop inspect`` calls: the learned ``model.json`` and the first recorded episode;
2. serves each on loopback with the rerun CLI (:class:`teleop_aog.viewer.rerun_log.WebViewer`);
3. opens the web viewer in headless Chromium (no GPU: WebGL on SwiftShader, the viewer's
   ``renderer=webgl``), driven over the DevTools protocol on a pipe
   (``--remote-debugging-pipe``: no port, no extra Python package);
4. waits until the viewer reports the recording loaded, moves its time cursor through the
   viewer's own control API (``ViewerControlService.SetTimeCursor``, which the wasm viewer
   takes as an encoded protobuf request), waits for the picture to settle, and captures it.

The replay is shot at three points of its timeline, read from the recording's ``actions``
log: during the first action, during the last one, and at the end; the recording halfway
through; the model (no timeline) as it opens. The browser reaches
nothing but loopback: host names do not resolve and every other address goes to a closed local
port as its proxy.

5. checks each picture as a person would look at it (:func:`look`, printed beside its name):
   every panel has data (panels found by their 1 px separators), and in a replay the cloth is
   drawn in its part colours over its area from above (its triangles, mapped into the picture
   by the unlit table top, filled as a mask).

``tests/viewer/test_pictures.py`` runs this same code on each kind of rerun file (a model
replayed closed and open loop, a teleop recording replayed, ``inspect`` of a recording and
of a model) and asserts the checks, so the README's pictures and the test cannot drift;
``tests/viewer/test_rerun_log.py`` checks the layout by reading the ``.rrd`` back.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

IMAGES = Path(__file__).resolve().parent / "images"


# ---- the viewer's control API, as protobuf (rerun 0.41's rerun/v1alpha1/viewer_control.proto) ----


def _varint(n: int) -> bytes:
    n &= (1 << 64) - 1  # int64 as two's complement
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _bytes_field(number: int, payload: bytes) -> bytes:
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _int_field(number: int, value: int) -> bytes:
    return _varint(number << 3) + _varint(value)


#: ViewerControlRequest.set_time_cursor = 6; SetTimeCursorRequest: timeline = 2 (Timeline.name = 1),
#: time = 3 (TimelineTime.time = 1, ns for a duration timeline), play_state = 5 (PLAY_STATE_PAUSED = 1).
def set_time_cursor_request(timeline: str, time_ns: int) -> bytes:
    """An encoded ``ViewerControlRequest`` moving the cursor to ``time_ns`` on ``timeline``, paused."""
    body = _bytes_field(2, _bytes_field(1, timeline.encode())) + _bytes_field(3, _int_field(1, time_ns)) + _int_field(5, 1)
    return _bytes_field(6, body)


def decode(data: bytes) -> dict[int, list]:
    """One protobuf message's fields: ``{number: [int or bytes, ...]}`` (varints and
    length-delimited values; fixed-width ones as raw bytes)."""
    fields: dict[int, list] = {}
    i = 0
    while i < len(data):
        key, i = _read_varint(data, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _read_varint(data, i)
        elif wire == 2:
            n, i = _read_varint(data, i)
            value, i = data[i:i + n], i + n
        elif wire in (1, 5):
            n = 8 if wire == 1 else 4
            value, i = data[i:i + n], i + n
        else:
            raise ValueError(f"protobuf wire type {wire} not expected")
        fields.setdefault(number, []).append(value)
    return fields


def _read_varint(data: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        byte = data[i]
        i += 1
        value |= (byte & 0x7F) << shift
        shift += 7
        if byte < 0x80:
            return value, i


@dataclass(frozen=True)
class ViewerState:
    """What ``GetStateResponse`` says: ``timelines`` of the first recording (name -> (start,
    end), or None while empty), still ``loading`` sources, and the ``views`` (class, name,
    reports)."""

    timelines: dict[str, tuple[int, int] | None]
    loading: list[str]
    views: list[tuple[str, str, list[str]]]

    @classmethod
    def parse(cls, data: bytes) -> ViewerState:
        # GetStateResponse: recordings = 3, views = 5, loading = 7.
        state = decode(data)
        timelines: dict[str, tuple[int, int] | None] = {}
        for recording in state.get(3, [])[:1]:
            for timeline in decode(recording).get(2, []):  # ViewerRecording.timelines = 2
                t = decode(timeline)  # ViewerTimeline: timeline = 1 (name = 1), time_range = 3 (start = 1, end = 2)
                name = decode(t[1][0])[1][0].decode()
                bounds = decode(t[3][0]) if 3 in t else None
                timelines[name] = (bounds.get(1, [0])[0], bounds.get(2, [0])[0]) if bounds else None
        views = []
        for view in state.get(5, []):  # ViewerView: class = 2, name = 3, reports = 6 (severity = 1, summary = 2)
            v = decode(view)
            reports = [" ".join(decode(r).get(k, [b""])[0].decode() for k in (1, 2)) for r in v.get(6, [])]
            views.append((v.get(2, [b""])[0].decode(), v.get(3, [b""])[0].decode(), reports))
        loading = [decode(s).get(1, [b""])[0].decode() for s in state.get(7, [])]
        return cls(timelines, loading, views)


# ---- Chromium over the DevTools protocol, on a pipe ----------------------------------------


class Browser:
    """Headless Chromium driven over ``--remote-debugging-pipe`` (fd 3 in, fd 4 out, one JSON
    message per NUL-terminated frame). Use as a context manager: leaving closes the browser
    and reaps it (SIGKILL to its process group, which it leads, after 5 s)."""

    def __init__(self, size: tuple[int, int], *, executable: str = "chromium") -> None:
        from teleop_aog.utils.ports import free_port

        self.size = size
        self.profile = tempfile.mkdtemp(prefix="teleop-shots-")
        to_browser, self._in = os.pipe()
        self._out, from_browser = os.pipe()
        dead_proxy = f"127.0.0.1:{free_port('127.0.0.1')}"  # nothing listens there
        argv = [executable, "--headless=new", "--no-sandbox", "--disable-gpu-sandbox", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run", "--no-default-browser-check",
                f"--user-data-dir={self.profile}", "--remote-debugging-pipe", f"--window-size={size[0]},{size[1]}",
                "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
                "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1", f"--proxy-server={dead_proxy}",
                "--proxy-bypass-list=127.0.0.1", "about:blank"]

        def pipes_at_3_and_4() -> None:  # in the child: the DevTools pipe's fixed descriptors, inheritable
            r, w = os.dup(to_browser), os.dup(from_browser)  # first away from 3 and 4, which either may be
            os.dup2(r, 3)
            os.dup2(w, 4)

        self._process = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                         stderr=subprocess.DEVNULL, preexec_fn=pipes_at_3_and_4, close_fds=False,
                                         start_new_session=True)
        os.close(to_browser)
        os.close(from_browser)
        self._buffer = b""
        self._next_id = 0

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.call("Browser.close", timeout_s=5)
        except (OSError, RuntimeError, TimeoutError):
            pass
        try:
            self._process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(self._process.pid, signal.SIGKILL)
            self._process.wait()
        for fd in (self._in, self._out):
            os.close(fd)
        shutil.rmtree(self.profile, ignore_errors=True)

    def call(self, method: str, params: dict | None = None, session: str | None = None, *, timeout_s: float = 60) -> dict:
        """Send one command and return its result (events in between are dropped)."""
        self._next_id += 1
        message = {"id": self._next_id, "method": method, "params": params or {}}
        if session is not None:
            message["sessionId"] = session
        os.write(self._in, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout_s
        while True:
            reply = self._receive(deadline)
            if reply.get("id") == self._next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error'].get('message')}")
                return reply["result"]

    def _receive(self, deadline: float) -> dict:
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._out], [], [], left)[0]:
                raise TimeoutError("Chromium did not answer")
            chunk = os.read(self._out, 1 << 20)
            if not chunk:
                raise RuntimeError("Chromium closed the DevTools pipe")
            self._buffer += chunk
        frame, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(frame)

    def page(self, url: str) -> Page:
        """A new tab at ``url``, at the browser's size."""
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        self.call("Emulation.setDeviceMetricsOverride", {"width": self.size[0], "height": self.size[1],
                                                         "deviceScaleFactor": 1, "mobile": False}, session)
        self.call("Page.navigate", {"url": url}, session)
        return Page(self, session)


class Page:
    """One tab with the rerun web viewer in it."""

    def __init__(self, browser: Browser, session: str) -> None:
        self.browser = browser
        self.session = session

    def evaluate(self, expression: str, *, timeout_s: float = 60):
        """The value of a JavaScript expression (promises awaited)."""
        result = self.browser.call("Runtime.evaluate", {"expression": expression, "awaitPromise": True,
                                                        "returnByValue": True}, self.session, timeout_s=timeout_s)
        if "exceptionDetails" in result:
            raise RuntimeError(f"page: {result['exceptionDetails'].get('text')} "
                               f"{result['exceptionDetails'].get('exception', {}).get('description', '')}")
        return result["result"].get("value")

    def state(self) -> ViewerState | None:
        """The viewer's state, or None before the app has started."""
        data = self.evaluate("window._handle ? Array.from(window._handle.viewer_state()) : null")
        return None if data is None else ViewerState.parse(bytes(data))

    def wait_loaded(self, timeline: str, *, end_ns: int | None = None, timeout_s: float = 240) -> ViewerState:
        """Wait until the recording has ``timeline`` with data (or, for ``""``, any view), up
        to ``end_ns`` if given (the file's last time: everything has arrived; or the timeline
        has stopped growing for 15 s), and nothing is loading; the last state."""
        deadline = time.monotonic() + timeout_s
        state, last, since = None, None, time.monotonic()
        while time.monotonic() < deadline:
            state = self.state()
            bounds = state.timelines.get(timeline) if state is not None and timeline else None
            if bounds != last:
                last, since = bounds, time.monotonic()
            steady = bounds is not None and time.monotonic() - since > 15  # no longer growing (a live run's last time may be
            if state is not None and not state.loading and state.views and (  # one the timeline does not show)
                    not timeline or (bounds and (end_ns is None or bounds[1] >= end_ns or steady))):
                return state
            time.sleep(0.5)
        raise TimeoutError(f"the viewer did not load the recording in {timeout_s:.0f} s (last state {state})")

    def set_time(self, timeline: str, time_ns: int) -> None:
        """Move the time cursor (paused) through the viewer's control API."""
        request = list(set_time_cursor_request(timeline, time_ns))
        self.evaluate(f"window._handle.viewer_control(new Uint8Array({request})).then(r => r.length)")

    def _capture(self) -> bytes:
        # a software-rendered frame of a busy viewer on a loaded machine was seen to take over
        # 60 s to come back: the bound is for a dead browser, not a slow one
        return base64.b64decode(self.browser.call("Page.captureScreenshot", {"format": "png"}, self.session,
                                                  timeout_s=240)["data"])

    def screenshot(self, path: Path, *, settle_s: float = 60, catch_up_s: float = 300) -> None:
        """Capture the page once the viewer has caught up with its data (no "N s latency"
        in its top bar: :func:`catching_up`, for up to ``catch_up_s``) and two captures a
        second apart are identical (the picture has settled), or after ``settle_s`` more."""
        previous, deadline = None, time.monotonic() + catch_up_s
        while True:
            png = self._capture()
            if not catching_up(png) or time.monotonic() > deadline:
                break
            time.sleep(1.0)
        deadline = time.monotonic() + settle_s
        while True:
            if png == previous or time.monotonic() > deadline:
                break
            previous = png
            time.sleep(1.0)
            png = self._capture()
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(png)


def catching_up(png: bytes) -> bool:
    """Whether the viewer's top bar says it is still ingesting (its "N s latency" note, drawn
    right of the "Software rasterizer" warning, x 210-520 px and y 4-30 px of the page): a
    recording still streaming in is drawn half loaded."""
    import io

    import numpy as np
    from PIL import Image

    bar = np.asarray(Image.open(io.BytesIO(png)).convert("L"))[4:30, 210:520]
    return bool((bar < 170).sum() > 20)


# ---- what to shoot ------------------------------------------------------------------------


@dataclass(frozen=True)
class Shot:
    """One picture: ``rrd`` opened at ``time_s`` on ``sim_time`` (None: as it opens) into ``name``.png."""

    name: str
    rrd: Path
    time_s: float | None
    caption: str


def action_times(rrd: Path) -> list[float]:
    """Start times (s) of the replay's actions, from its ``actions`` text log: its lines but a
    closed loop's choices (``chose ...``) and fluent changes (``fluents: ...``), once each."""
    import rerun as rr

    starts = []
    for chunk in rr.chunk.RrdReader(rrd).stream():
        if str(chunk.entity_path) == "/actions":
            batch = chunk.to_record_batch()
            texts = [t[0] if isinstance(t, list) and t else t for t in batch.column("TextLog:text").to_pylist()]
            starts += [t for t, body in zip(_seconds(batch.column("sim_time")), texts)
                       if not str(body).startswith(("chose ", "fluents: "))]
    return sorted(set(starts))


def replay_shots(rrd: Path) -> list[Shot]:
    """The replay during its first action, during its last, and at the end."""
    import rerun as rr

    starts = action_times(rrd)
    end = max(t for t in (_last_time(c) for c in rr.chunk.RrdReader(rrd).stream() if not c.is_static) if t is not None)
    if not starts:
        raise SystemExit(f"{rrd}: no actions logged")
    mids = [0.5 * (a + b) for a, b in zip(starts, starts[1:] + [end])]
    return [Shot("replay_first_action", rrd, mids[0], "during the first action"),
            Shot("replay_last_action", rrd, mids[-1], "during the last action"),
            Shot("replay_end", rrd, end, "at the end")]


def recording_shot(rrd: Path, name: str) -> Shot:
    """A recording halfway through."""
    import rerun as rr

    end = max(t for t in (_last_time(c) for c in rr.chunk.RrdReader(rrd).stream() if not c.is_static) if t is not None)
    return Shot("inspect_recording", rrd, end / 2, f"the recording {name}, halfway")


def _last_time(chunk) -> float | None:
    batch = chunk.to_record_batch()
    if "sim_time" not in batch.schema.names:
        return None
    values = _seconds(batch.column("sim_time"))
    return max(values) if values else None


def _seconds(column) -> list[float]:
    """A ``sim_time`` (duration, ns) column in seconds."""
    import pyarrow as pa

    return [ns / 1e9 for ns in column.cast(pa.int64()).to_pylist() if ns is not None]


def inspect_rrd(source: Path, out: Path) -> Path:
    """``teleop inspect SOURCE --out OUT``, through the library function it calls."""
    from teleop_aog.viewer.inspect import InspectOptions, inspect_file, open_log

    with open_log(InspectOptions(source=source, out=out)) as log:
        inspect_file(source, log)
    return out


def demo_outputs(demo: Path | None, work: Path) -> Path:
    """The demo's directory: ``demo`` as given, or a fresh ``teleop demo`` run in ``work``."""
    if demo is not None:
        if not (demo / "replay.rrd").is_file():
            raise SystemExit(f"{demo}: no replay.rrd (run `teleop demo --out {demo}` first)")
        return demo
    from teleop_aog.study.demo import DemoOptions, run_demo

    print("running teleop demo (synth -> record -> learn -> replay), about a minute ...", flush=True)
    run_demo(DemoOptions(out=work / "demo", quiet=True))
    return work / "demo"


def shoot(shots: list[Shot], out: Path, size: tuple[int, int], chromium: str, *, settle_s: float = 60) -> list[Path]:
    """Serve each recording, open it in the browser, wait until all of it has arrived, move
    the cursor, capture and check it (:func:`look`, printed); the files written."""
    import rerun as rr

    from teleop_aog.viewer.rerun_log import SIM_TIME, WebViewer

    written = []
    with Browser(size, executable=chromium) as browser:
        for rrd in dict.fromkeys(s.rrd for s in shots):
            viewer = WebViewer(sources=[rrd])
            try:
                page = browser.page(viewer.url + "&renderer=webgl")
                timed = [s for s in shots if s.rrd == rrd and s.time_s is not None]
                end = max((t for t in (_last_time(c) for c in rr.chunk.RrdReader(rrd).stream()
                                       if not c.is_static) if t is not None), default=None)
                state = page.wait_loaded(SIM_TIME if timed else "",  # all of it arrived (1 us slack)
                                         end_ns=None if end is None or not timed else int(end * 1e9) - 1000)
                print(f"{rrd.name}: views " + ", ".join(f"{c} '{n}'" + (f" {r}" if r else "") for c, n, r in state.views))
                for shot in (s for s in shots if s.rrd == rrd):
                    if shot.time_s is not None:
                        page.set_time(SIM_TIME, int(round(shot.time_s * 1e9)))
                    path = out / f"{shot.name}.png"
                    page.screenshot(path, settle_s=settle_s)
                    written.append(path)
                    at = "" if shot.time_s is None else f" at {shot.time_s:.1f} s"
                    print(f"  {path} ({shot.caption}{at}): {look(path, rrd, shot.time_s)}", flush=True)
            finally:
                viewer.close()
    return written


# ---- what a person sees: checks on a screenshot ----------------------------------------------

#: The viewer's panel separators (1 px lines) and its 3D and text views' background.
SEPARATOR = (223, 223, 223)
#: Rows of a panel's title bar (or tab bar) below its top separator, px.
HEADER_PX = 28
#: The table's colour (``ReplayLog.log_box``'s default), drawn unlit from above.
TABLE_RGB = (180, 160, 130)


def load_png(path: Path):
    """A screenshot as an (H, W, 3) int array."""
    import numpy as np
    from PIL import Image

    return np.asarray(Image.open(path).convert("RGB")).astype(int)


def panels(image) -> list[tuple[int, int, int, int]]:
    """The viewer's panels in a screenshot, ``(x0, y0, x1, y1)`` each (title bars included),
    found by the separator lines: the columns that are a separator top to bottom, then in each
    column the rows that are one across its whole width (and the page's bottom, for a
    recording without a time panel)."""
    import numpy as np

    sep = np.abs(image - np.array(SEPARATOR)).sum(axis=2) <= 3
    h, w = sep.shape
    cols = [x for x in np.where(sep[h // 8: 7 * h // 8].mean(axis=0) > 0.98)[0]]
    edges = [-1] + [int(x) for x in cols] + [w]
    out = []
    for x0, x1 in zip(edges, edges[1:]):
        if x1 - x0 < 50:
            continue
        rows = [int(y) for y in np.where(sep[:, x0 + 2: x1 - 1].mean(axis=1) > 0.985)[0]] + [h]  # no time panel: the page's end
        for y0, y1 in zip(rows, rows[1:]):
            if y1 - y0 > HEADER_PX + 20:
                out.append((x0 + 1, int(y0) + 1, x1, int(y1)))
    return sorted(out)


def has_data(image, box: tuple[int, int, int, int], *, share: float = 0.002) -> bool:
    """Whether a panel shows something: below its title bar, at least ``share`` of its
    pixels coloured (a mesh, a line, a node) or dark (text)."""
    x0, y0, x1, y1 = box
    body = image[y0 + HEADER_PX: y1, x0: x1]
    coloured = (body.max(axis=2) - body.min(axis=2) > 30) | (body.max(axis=2) < 120)
    return bool(coloured.mean() >= share)


def read_entities(rrd: Path, entities: set[str]) -> dict[str, dict[str, list]]:
    """``{entity: {column: [values of every row]}}`` of ``entities`` in ``rrd``."""
    import rerun as rr

    out: dict[str, dict[str, list]] = {}
    for chunk in rr.chunk.RrdReader(rrd).stream():
        if str(chunk.entity_path) not in entities:
            continue
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name or name == "sim_time":
                col = batch.column(name)
                if name == "sim_time":
                    col = col.cast(__import__("pyarrow").int64())
                out.setdefault(str(chunk.entity_path), {}).setdefault(name, []).extend(col.to_pylist())
    return out


def cloth_frames(rrd: Path) -> tuple[list[float], list, object, object]:
    """A replay's cloth, as drawn: frame times (s), every frame's vertices (N, 3) and the
    triangles (M, 3); and its table box (centre, half extents)."""
    import numpy as np

    data = read_entities(rrd, {"/world/cloth", "/world/table"})
    cloth, table = data["/world/cloth"], data["/world/table"]
    times = [t / 1e9 for t in cloth["sim_time"] if t is not None]
    frames = [np.array(v, dtype=np.float64) for v in cloth["Mesh3D:vertex_positions"] if v]
    triangles = np.array([t for t in cloth["Mesh3D:triangle_indices"] if t][0], dtype=np.int64).reshape(-1, 3)
    box = (np.array(table["Boxes3D:centers"][0][0]), np.array(table["Boxes3D:half_sizes"][0][0]))
    return times, frames, triangles, box


def aog_positions(rrd: Path):
    """The AOG's node positions (N, 2), graph-view units (``ReplayLog.log_aog``), or None
    without an AOG; the first drawing's (the positions never change, only the colours)."""
    import numpy as np

    data = read_entities(rrd, {"/aog"}).get("/aog", {})
    rows = [r for r in data.get("GraphNodes:positions", []) if r]
    return np.array(rows[0], dtype=np.float64).reshape(-1, 2) if rows else None


def node_boxes(image, box: tuple[int, int, int, int]) -> list[tuple[int, int, int, int]]:
    """The label boxes a graph view draws in panel ``box``: white regions enclosed by an
    outline (not connected to the panel's edge), at least a text line high, filling most of
    their extent (text inside leaves small holes). Two overlapping labels cut each other into
    L-shapes and a sliver, which are not boxes. Returns ``(x0, y0, x1, y1)`` each, px."""
    import numpy as np
    from scipy import ndimage

    x0, y0, x1, y1 = box
    top = y0 + HEADER_PX
    white = image[top: y1, x0: x1].min(axis=2) >= 245
    labels, _ = ndimage.label(white)
    edge = set(np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]])).tolist())
    out = []
    for i, sl in enumerate(ndimage.find_objects(labels), start=1):
        h, w = sl[0].stop - sl[0].start, sl[1].stop - sl[1].start
        if i in edge or h < 10 or w < 20 or (labels[sl] == i).sum() < 0.5 * h * w:
            continue
        out.append((sl[1].start + x0, sl[0].start + top, sl[1].stop + x0, sl[0].stop + top))
    return out


def aog_seen(image, boxes: list, positions) -> int:
    """How many of the AOG's nodes (``positions`` (N, 2), graph-view units, y down as on the
    screen) a person can read
    in the picture: the most, over ``boxes`` (panels), of label boxes (:func:`node_boxes`)
    that sit where the layout puts them. A panel counts only if its boxes are exactly the
    layout's, row for row, and one scale and offset per axis maps the layout onto their
    centres to 3 px: labels that overlap, run out of the view or are missing fail that."""
    import numpy as np

    def rows(points, tol: float) -> list[list]:
        order = sorted(range(len(points)), key=lambda i: (points[i][1], points[i][0]))
        out: list[list] = []
        for i in order:
            if out and abs(points[out[-1][0]][1] - points[i][1]) <= tol:
                out[-1].append(i)
            else:
                out.append([i])
        return [sorted(r, key=lambda i: points[i][0]) for r in out]

    layout = rows([tuple(p) for p in positions], 1e-6)
    best = 0
    for panel in boxes:
        found = node_boxes(image, panel)
        centres = [((a + c) / 2, (b + d) / 2) for a, b, c, d in found]
        drawn = rows(centres, 4.0)
        if [len(r) for r in drawn] != [len(r) for r in layout]:
            continue
        pairs = [(positions[i], centres[j]) for lr, dr in zip(layout, drawn) for i, j in zip(lr, dr)]
        ok = True
        for axis in (0, 1):
            x = np.array([p[axis] for p, _ in pairs])
            y = np.array([c[axis] for _, c in pairs])
            if np.ptp(x) == 0:
                ok &= bool(np.ptp(y) <= 3)
                continue
            fit = np.polyfit(x, y, 1)
            ok &= bool(fit[0] > 0 and np.abs(np.polyval(fit, x) - y).max() <= 3)
        if ok:
            best = max(best, len(found))
    return best


@dataclass(frozen=True)
class Seen:
    """What a screenshot shows: its ``panels`` (boxes), which of them ``empty`` (no data),
    for a replay the share of the cloth's area in part colours from above (``coverage``,
    None without a cloth), and with an AOG how many of its nodes are readable where the
    layout puts them (``aog``: seen, expected; None without one)."""

    panels: list
    empty: list
    coverage: float | None
    aog: tuple[int, int] | None = None

    def __str__(self) -> str:
        cov = "" if self.coverage is None else f", cloth in part colours {self.coverage:.0%} of its area from above"
        aog = "" if self.aog is None else f", AOG nodes readable {self.aog[0]} of {self.aog[1]}"
        return f"{len(self.panels)} panels, {len(self.empty)} empty{cov}{aog}"


def look(png: Path, rrd: Path, time_s: float | None) -> Seen:
    """Check a screenshot of ``rrd`` at ``time_s`` as a person would: every panel has data;
    a replay's cloth (its frame at ``time_s``) is in its part colours from above (the first
    panel of the right column); the AOG's nodes are all readable where the layout puts them."""
    import bisect

    image = load_png(png)
    boxes = panels(image)
    empty = [b for b in boxes if not has_data(image, b)]
    coverage = None
    if time_s is not None and "/world/cloth" in {str(c.entity_path) for c in __import__("rerun").chunk.RrdReader(rrd).stream()}:
        times, frames, triangles, table = cloth_frames(rrd)
        k = max(0, bisect.bisect_right(times, time_s + 1e-9) - 1)
        right = [b for b in boxes if b[0] > 0]
        coverage, _ = cloth_coverage(image, min(right, key=lambda b: b[1]), frames[k], triangles, table)
    positions = aog_positions(rrd)
    aog = None if positions is None else (aog_seen(image, boxes, positions), len(positions))
    return Seen(boxes, empty, coverage, aog)


def cloth_coverage(image, box: tuple[int, int, int, int], vertices, triangles, table) -> tuple[float, object]:
    """The share of the cloth's area in the view from above (panel ``box``) drawn in a part
    colour (not the table's, not background, not grey), and the mask of that area.

    The table top, unlit and straight below, maps the world to the picture: its tan pixels'
    extent is its corners' (the operator's side, +x here, at the bottom: world y across,
    world x down). The cloth's triangles, mapped so and filled, make the mask (eroded by
    2 px, so an edge pixel counts for neither)."""
    import numpy as np
    from PIL import Image, ImageDraw
    from scipy.ndimage import binary_erosion

    x0, y0, x1, y1 = box
    body = image[y0 + HEADER_PX: y1, x0: x1]
    tan = np.abs(body - np.array(TABLE_RGB)).sum(axis=2) <= 12
    ys, xs = np.where(tan)
    if not len(xs):
        raise AssertionError("the view from above shows no table")
    (cx, cy, cz), (hx, hy, hz) = table
    # world y -> column, world x -> row (the operator, across the table from the robot, below)
    col = lambda y: xs.min() + (y - (cy - hy)) / (2 * hy) * (xs.max() - xs.min())  # noqa: E731
    row = lambda x: ys.min() + (x - (cx - hx)) / (2 * hx) * (ys.max() - ys.min())  # noqa: E731
    px = np.stack([col(vertices[:, 1]), row(vertices[:, 0])], axis=1)
    mask_img = Image.new("L", (body.shape[1], body.shape[0]), 0)
    draw = ImageDraw.Draw(mask_img)
    for tri in triangles:
        draw.polygon([tuple(px[i]) for i in tri], fill=255)
    mask = binary_erosion(np.asarray(mask_img) > 0, iterations=2)
    if not mask.any():
        raise AssertionError("the cloth falls outside the view from above")
    coloured = (body.max(axis=2) - body.min(axis=2) > 30) & ~tan
    return float(coloured[mask].mean()), mask


def parse_size(text: str) -> tuple[int, int]:
    w, _, h = text.partition("x")
    if not (w.isdigit() and h.isdigit()):
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}")
    return int(w), int(h)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--demo", type=Path, help="a `teleop demo --out` directory to use (default: run the demo)")
    parser.add_argument("--out", type=Path, default=IMAGES, help=f"where the PNGs go (default {IMAGES})")
    parser.add_argument("--size", type=parse_size, default=(1600, 900), help="viewer size in CSS pixels (default 1600x900)")
    parser.add_argument("--chromium", default="chromium", help="the Chromium executable (default: chromium)")
    parser.add_argument("--rrd", type=Path, help="shoot this recording instead of the demo's (OUT/<stem>[_<s>s].png)")
    parser.add_argument("--at", type=float, nargs="+", metavar="SECONDS", help="with --rrd: sim_time of each picture")
    args = parser.parse_args(argv)
    if shutil.which(args.chromium) is None:
        print(f"{args.chromium}: not found (apt-get install -y chromium)", file=sys.stderr)
        return 2
    if args.rrd is not None:
        times = args.at or [None]
        shoot([Shot(args.rrd.stem + ("" if t is None else f"_{t:g}s"), args.rrd, t, args.rrd.name) for t in times],
              args.out, args.size, args.chromium)
        return 0
    with tempfile.TemporaryDirectory(prefix="teleop-shots-") as tmp:
        work = Path(tmp)
        demo = demo_outputs(args.demo, work)
        episode = sorted((demo / "session").glob("*.mcap"))[0]
        shots = replay_shots(demo / "replay.rrd") + [
            Shot("inspect_model", inspect_rrd(demo / "model.json", work / "model.rrd"), None, "the learned model"),
            recording_shot(inspect_rrd(episode, work / "recording.rrd"), episode.name),
        ]
        shoot(shots, args.out, args.size, args.chromium)
    return 0


if __name__ == "__main__":
    sys.exit(main())
