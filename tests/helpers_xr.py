"""Debian's chromium, headless, driven over the DevTools protocol (docs/xr.md "Testing
without a headset"), for the browser test of ``teleop xr`` and ``bench/xr.py``.

:class:`Chromium` starts the browser on a private profile with remote debugging on a free
loopback port, and opens one page target; :class:`Page` sends DevTools commands over its
WebSocket (the ``websockets`` client), injects scripts before a document loads, evaluates
JavaScript and clicks like a person (``Input.dispatchMouseEvent``: a real user activation,
which ``navigator.xr.requestSession`` requires). The emulator is Meta's iwer, installed from
npm into ``tests/xr/node_modules``.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
import time
import urllib.request
from pathlib import Path

XR_DIR = Path(__file__).parent / "xr"
IWER = XR_DIR / "node_modules" / "iwer" / "build" / "iwer.min.js"
CHROMIUM_FLAGS = (
    "--headless=new", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run",
    "--no-default-browser-check", "--disable-extensions", "--mute-audio", "--window-size=1000,800",
)


def chromium_path() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser")


def emulator_script() -> str:
    """iwer's UMD build and tests/xr/emulate.js, to run before the page's own scripts."""
    return IWER.read_text() + "\n" + (XR_DIR / "emulate.js").read_text()


def ensure_iwer() -> str | None:
    """None when iwer is installed (``npm install`` in tests/xr if needed), else why not."""
    if IWER.exists():
        return None
    npm = shutil.which("npm")
    if npm is None:
        return "npm not found: cannot install iwer (the WebXR emulator)"
    res = subprocess.run([npm, "install", "--no-audit", "--no-fund"], cwd=XR_DIR, capture_output=True, text=True, timeout=300)
    if res.returncode != 0 or not IWER.exists():
        return f"npm install in {XR_DIR} failed: {res.stderr[-500:]}"
    return None


class DevToolsError(RuntimeError):
    pass


class Page:
    """One page target's DevTools session."""

    def __init__(self, ws_url: str) -> None:
        from websockets.sync.client import connect

        self._connection = connect(ws_url, max_size=None, open_timeout=10)
        self._ws = self._connection.__enter__()
        self._next = 0
        self.console: list[str] = []
        self.exceptions: list[str] = []
        self.loaded = 0

    def send(self, method: str, timeout: float = 30.0, **params) -> dict:
        self._next += 1
        my_id = self._next
        self._ws.send(json.dumps({"id": my_id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            message = json.loads(self._ws.recv(timeout=max(0.01, deadline - time.monotonic())))
            if message.get("id") == my_id:
                if "error" in message:
                    raise DevToolsError(f"{method}: {message['error']}")
                return message.get("result", {})
            self._event(message)

    def _event(self, message: dict) -> None:
        method, params = message.get("method"), message.get("params", {})
        if method == "Runtime.consoleAPICalled":
            self.console.append(" ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", [])))
        elif method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            self.exceptions.append(details.get("exception", {}).get("description") or details.get("text", "?"))
        elif method == "Page.loadEventFired":
            self.loaded += 1

    def evaluate(self, expression: str, *, await_promise: bool = False):
        result = self.send("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=await_promise)
        if "exceptionDetails" in result:
            raise DevToolsError(f"{expression[:80]}: {result['exceptionDetails'].get('exception', {}).get('description')}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout: float = 20.0, what: str | None = None):
        """Poll ``expression`` until it is truthy; its value."""
        deadline = time.monotonic() + timeout
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.monotonic() > deadline:
                raise TimeoutError(f"timed out waiting for {what or expression}; console: {self.console[-5:]} "
                                   f"exceptions: {self.exceptions[-3:]}")
            time.sleep(0.05)

    def wait_frames(self, n: int, timeout: float = 20.0) -> None:
        """Wait until the window has drawn ``n`` more animation frames (the XR frame loop runs on them)."""
        start = self.evaluate("window.__emulator.frames")
        self.wait_for(f"window.__emulator.frames >= {start + n}", timeout, f"{n} frames")

    def click(self, selector: str) -> None:
        """A real mouse click at the middle of the element (DevTools input: a user activation)."""
        box = self.evaluate(f"(() => {{ const r = document.querySelector({json.dumps(selector)}).getBoundingClientRect();"
                            " return [r.x + r.width / 2, r.y + r.height / 2]; })()")
        for kind in ("mousePressed", "mouseReleased"):
            self.send("Input.dispatchMouseEvent", type=kind, x=box[0], y=box[1], button="left", clickCount=1)

    def open(self, url: str, *, before_load: str | None = None) -> None:
        """Navigate to ``url``, ``before_load`` injected into every new document first."""
        self.send("Page.enable")
        self.send("Runtime.enable")
        if before_load is not None:
            self.send("Page.addScriptToEvaluateOnNewDocument", source=before_load)
        loaded = self.loaded
        self.send("Page.navigate", url=url)
        deadline = time.monotonic() + 20
        while self.loaded == loaded:
            if time.monotonic() > deadline:
                raise TimeoutError(f"{url} did not load")
            try:
                self._event(json.loads(self._ws.recv(timeout=0.2)))
            except TimeoutError:
                pass

    def close(self) -> None:
        self._connection.__exit__(None, None, None)


class Chromium:
    """Headless chromium on a throwaway profile; a context manager that always ends it."""

    def __init__(self, executable: str, extra_flags: tuple[str, ...] = ()) -> None:
        self._profile = tempfile.mkdtemp(prefix="teleop-xr-chromium-")
        self._proc = subprocess.Popen([executable, *CHROMIUM_FLAGS, *extra_flags, "--remote-debugging-port=0",
                                       "--remote-debugging-address=127.0.0.1", f"--user-data-dir={self._profile}",
                                       "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.pages: list[Page] = []

    def __enter__(self) -> Chromium:
        return self

    def _port(self, timeout: float = 30.0) -> int:
        marker = Path(self._profile) / "DevToolsActivePort"
        deadline = time.monotonic() + timeout
        while not marker.exists() or not marker.read_text().strip():
            if self._proc.poll() is not None:
                raise RuntimeError(f"chromium exited with {self._proc.returncode}")
            if time.monotonic() > deadline:
                raise TimeoutError("chromium did not open its DevTools port")
            time.sleep(0.05)
        return int(marker.read_text().split()[0])

    def page(self) -> Page:
        """The first page target (about:blank)."""
        port = self._port()
        deadline = time.monotonic() + 30
        while True:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as reply:
                targets = [t for t in json.load(reply) if t.get("type") == "page"]
            if targets:
                break
            if time.monotonic() > deadline:
                raise TimeoutError("no page target")
            time.sleep(0.05)
        page = Page(targets[0]["webSocketDebuggerUrl"])
        self.pages.append(page)
        return page

    def __exit__(self, *exc) -> None:
        for page in self.pages:
            try:
                page.close()
            except Exception:
                pass
        self._proc.terminate()
        try:
            self._proc.wait(10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        shutil.rmtree(self._profile, ignore_errors=True)
