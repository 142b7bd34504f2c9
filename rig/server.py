"""The page and its WebSocket on one origin, and the session that runs the bridge.

:class:`XRServer` (``websockets``, asyncio): ``GET /`` is the page, ``GET /<file>`` its
modules and style sheet (package data in ``static/``, read once at start; nothing else is
served), ``/ws?token=T`` the WebSocket. The page is not secret; the socket is:

- its handshake is refused (HTTP 403) without the session token, or with a wrong one
  (compared in constant time), or with an ``Origin`` other than this server's own
  (``<scheme>://<Host>``: a page from anywhere else, cross-site WebSocket hijacking), or, when
  listening on loopback, a ``Host`` that is not a loopback name (DNS rebinding);
- one page streams at a time: a new one takes over (the old one is closed with code 4000);
- a message over ``max_message_bytes`` is counted as oversize and dropped, one past
  :data:`HARD_LIMIT_BYTES` closes the socket (code 1009) and is counted too; a message that
  does not decode (:mod:`.protocol`) is counted as bad, with its reason shown in the headset;
  neither ever stops the server; the page reconnects by itself after a close.

Every response carries ``Cache-Control: no-store``, a Content-Security-Policy that allows
only this origin, and cross-origin isolation (COOP/COEP: the page's ``performance.now()``
gets its finest resolution, which the clock estimate uses).

:func:`run` is ``teleop xr``'s engine: a zenoh session, one advanced publisher per stream
(``recorder.delivery.Publishers``), the bridge, the server, until ``stop``.
"""

from __future__ import annotations

import asyncio
import hmac
import secrets
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from http import HTTPStatus
from importlib import resources
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from teleop_aog.recorder.delivery import CacheBudget, Delivery
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.session import ZenohOptions
from teleop_aog.rig import protocol
from teleop_aog.rig.bridge import Bridge, BridgeConfig, Counts, rig_keys
from teleop_aog.rig.calibration import TableCalibration
from teleop_aog.rig.defaults import DEFAULT_PORT
from teleop_aog.rig.errors import RigError
from teleop_aog.utils.ports import is_loopback

HARD_LIMIT_BYTES = 1 << 20
CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                 ".css": "text/css; charset=utf-8", ".svg": "image/svg+xml", ".png": "image/png"}
TAKEN_OVER = 4000


@dataclass(frozen=True)
class ServerOptions:
    """Where the page is served and how the socket is guarded.

    ``host`` 127.0.0.1 (the default) serves ``http://localhost:<port>`` for ``adb reverse``;
    any other address serves HTTPS with ``certificate`` (:mod:`.tls`). ``port`` 0 picks a
    free one. ``token`` None makes a random one per run.
    """

    host: str = "127.0.0.1"
    port: int = DEFAULT_PORT
    token: str | None = None
    certificate: object | None = None  # a tls.ServerCertificate, required off loopback
    max_message_bytes: int = 64 * 1024
    status_hz: float = 5.0
    ping_hz: float = 4.0

    @property
    def loopback(self) -> bool:
        return is_loopback(self.host)


def load_static() -> dict[str, tuple[bytes, str]]:
    """The page's files by URL path: ``/`` and ``/<name>`` for each file in ``static/``."""
    files = {}
    for entry in resources.files("teleop_aog.rig").joinpath("static").iterdir():
        suffix = Path(entry.name).suffix
        if entry.is_file() and suffix in CONTENT_TYPES:
            files["/" + entry.name] = (entry.read_bytes(), CONTENT_TYPES[suffix])
    files["/"] = files["/index.html"]
    return files


class XRServer:
    """The HTTP + WebSocket server in front of one :class:`Bridge` (module docstring).

    ``report(line)`` gets a line for each thing the operator at the host should know (a page
    connected or left, an episode started or ended, a refused handshake).
    """

    def __init__(self, options: ServerOptions, bridge: Bridge, *, report: Callable[[str], None] = lambda line: None):
        self.options = options
        self.token = options.token or secrets.token_urlsafe(12)
        self.bridge = bridge
        self.report = report
        self.port: int | None = None
        self.refused = 0
        self._static = load_static()
        self._scheme = "http" if options.certificate is None else "https"
        self._active = None  # the connection that streams
        self._active_done: asyncio.Event | None = None
        self._sent_geometry = -1
        self._notice = ""

    @property
    def url(self) -> str:
        """The page's address with the token, as the headset should open it."""
        host = "localhost" if self.options.loopback else self.options.host
        return f"{self._scheme}://{_host_port(host, self.port)}/?token={self.token}"

    def url_for(self, host: str) -> str:
        return f"{self._scheme}://{_host_port(host, self.port)}/?token={self.token}"

    async def serve(self, stop: threading.Event, on_ready: Callable[[XRServer], None] | None = None) -> None:
        """Serve until ``stop`` is set; ``on_ready(self)`` once listening (``port`` known)."""
        from websockets.asyncio.server import serve

        ssl_context = self.options.certificate.context() if self.options.certificate is not None else None
        try:
            server = await serve(self._connection, self.options.host, self.options.port, process_request=self._http,
                                 compression=None, max_size=HARD_LIMIT_BYTES, ping_interval=2.0, ping_timeout=4.0,
                                 close_timeout=1.0, ssl=ssl_context, server_header=None, logger=_QUIET)
        except OSError as exc:
            raise RigError(f"--listen {self.options.host} --port {self.options.port}: cannot serve the page "
                                f"({exc.strerror or exc})") from None
        self.port = server.sockets[0].getsockname()[1]
        tickers = [asyncio.create_task(self._status_loop())]
        try:
            if on_ready is not None:
                on_ready(self)
            while not stop.is_set():
                await asyncio.sleep(0.05)
        finally:
            for task in tickers:
                task.cancel()
            server.close()
            await server.wait_closed()

    # -- HTTP ------------------------------------------------------------------------------
    def _http(self, connection, request):
        path = urlsplit(request.path)
        if path.path == "/ws":
            why = self._refusal(request, path.query)
            if why is not None:
                self.refused += 1
                self.report(f"refused a WebSocket from {_peer(connection)}: {why}")
                return connection.respond(HTTPStatus.FORBIDDEN, why + "\n")
            return None  # the handshake goes on
        found = self._static.get(path.path)
        if found is None:
            return self._headers(connection.respond(HTTPStatus.NOT_FOUND, "not found\n"), "text/plain; charset=utf-8")
        body, content_type = found
        response = connection.respond(HTTPStatus.OK, "")
        response.body = body
        return self._headers(response, content_type)

    def _headers(self, response, content_type: str):
        headers = response.headers
        del headers["Content-Type"]
        del headers["Content-Length"]
        headers["Content-Type"] = content_type
        headers["Content-Length"] = str(len(response.body))
        headers["Cache-Control"] = "no-store"
        headers["X-Content-Type-Options"] = "nosniff"
        headers["Content-Security-Policy"] = ("default-src 'self'; connect-src 'self'; img-src 'self' data:; "
                                              "base-uri 'none'; frame-ancestors 'none'")
        headers["Cross-Origin-Opener-Policy"] = "same-origin"
        headers["Cross-Origin-Embedder-Policy"] = "require-corp"
        headers["Cross-Origin-Resource-Policy"] = "same-origin"
        headers["Referrer-Policy"] = "no-referrer"
        return response

    def _refusal(self, request, query: str) -> str | None:
        """Why a WebSocket handshake is refused, or None (module docstring)."""
        given = parse_qs(query).get("token", [""])[0]
        if not given:
            return "no token (open the URL teleop xr printed, with its ?token=)"
        if not hmac.compare_digest(given.encode(), self.token.encode()):
            return "wrong token"
        hosts = request.headers.get_all("Host")
        if len(hosts) != 1:
            return f"{len(hosts)} Host headers"
        host = hosts[0]
        if self.options.loopback and not is_loopback(urlsplit(f"//{host}").hostname or ""):
            return f"Host {host!r} is not a loopback name"
        origins = request.headers.get_all("Origin")
        if len(origins) > 1 or origins and origins[0] != f"{self._scheme}://{host}":
            return f"foreign Origin {', '.join(origins)!r}"
        return None

    # -- the WebSocket ---------------------------------------------------------------------
    async def _connection(self, connection) -> None:
        from websockets.exceptions import ConnectionClosed

        if self._active is not None:  # a new page takes over
            old, done = self._active, self._active_done
            await old.close(TAKEN_OVER, "another page took over")
            await done.wait()
        done = asyncio.Event()
        self._active, self._active_done = connection, done
        bridge = self.bridge
        bridge.connect()
        self.report(f"page connected from {_peer(connection)}")
        self._sent_geometry = -1
        pinger = asyncio.create_task(self._ping_loop(connection))
        why = "the page disconnected"
        try:
            await self._send_status(connection)
            async for data in connection:
                self._message(data, time.time_ns())
                if bridge.geometry_version != self._sent_geometry or bridge.notice != self._notice:
                    await self._send_status(connection)
        except ConnectionClosed as exc:
            if exc.rcvd is not None and exc.rcvd.code == 1009 or exc.sent is not None and exc.sent.code == 1009:
                bridge.on_bad(f"a message over {HARD_LIMIT_BYTES} bytes closed the socket", oversize=True)
        finally:
            pinger.cancel()
            if connection.close_code == TAKEN_OVER:
                why = "another page took over"
            bridge.disconnect(why)
            self.report(f"page left ({why})")
            self._report_notice()
            if self._active is connection:
                self._active = None
            done.set()

    def _message(self, data: str | bytes, arrival_ns: int) -> None:
        bridge = self.bridge
        if len(data) > self.options.max_message_bytes:
            bridge.on_bad(f"a message of {len(data)} bytes (at most {self.options.max_message_bytes})", oversize=True)
            return
        if isinstance(data, bytes):
            bridge.on_bad("a binary message (the page sends JSON text)")
            return
        try:
            message = protocol.decode(data)
        except protocol.BadMessage as exc:
            bridge.on_bad(str(exc))
            return
        try:
            if isinstance(message, protocol.Frame):
                bridge.on_frame(message, arrival_ns)
            elif isinstance(message, protocol.Pong):
                bridge.on_pong(message.id, message.t, arrival_ns)
            elif isinstance(message, protocol.Reset):
                bridge.on_reset(message.transform)
            else:
                bridge.on_session(message.state, arrival_ns)
        except (RecorderError, RigError) as exc:  # e.g. the calibration file could not be written
            bridge.notice = str(exc)
        self._report_notice()

    def _report_notice(self) -> None:
        if self.bridge.notice != self._notice:
            self._notice = self.bridge.notice
            if self._notice:
                self.report(self._notice)

    async def _send_status(self, connection) -> None:
        bridge = self.bridge
        if bridge.geometry_version != self._sent_geometry:
            self._sent_geometry = bridge.geometry_version
            await connection.send(protocol.geometry(bridge.geometry()))
        await connection.send(protocol.status(bridge.status(time.time_ns())))

    async def _ping_loop(self, connection) -> None:
        from websockets.exceptions import ConnectionClosed

        try:
            for _ in range(8):  # a burst for a first estimate, then the steady rate
                await connection.send(protocol.ping(self.bridge.ping()))
                await asyncio.sleep(0.03)
            while True:
                await asyncio.sleep(1.0 / self.options.ping_hz)
                await connection.send(protocol.ping(self.bridge.ping()))
        except ConnectionClosed:
            pass

    async def _status_loop(self) -> None:
        from websockets.exceptions import ConnectionClosed

        while True:
            await asyncio.sleep(1.0 / self.options.status_hz)
            connection = self._active
            if connection is not None:
                try:
                    await self._send_status(connection)
                except ConnectionClosed:
                    pass


class _Quiet:
    """websockets' logger: handshake failures and closes are ours to report (``report``)."""

    def __getattr__(self, name):
        return lambda *args, **kwargs: None

    def isEnabledFor(self, level) -> bool:  # noqa: N802 (logging's name)
        return False


_QUIET = _Quiet()


def _peer(connection) -> str:
    address = connection.remote_address
    return f"{address[0]}:{address[1]}" if address else "?"


def _host_port(host: str, port: int | None) -> str:
    host = f"[{host}]" if ":" in host else host
    return f"{host}:{port}"


# -- teleop xr -----------------------------------------------------------------------------


@dataclass(frozen=True)
class XROptions:
    """Everything ``teleop xr`` runs with."""

    bridge: BridgeConfig
    server: ServerOptions = field(default_factory=ServerOptions)
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    calibration: TableCalibration | None = None
    cache: CacheBudget = field(default_factory=CacheBudget)


@dataclass
class XRResult:
    """What a run did: the bridge's counts, the recorders' confirmation, refused handshakes."""

    counts: Counts
    delivery: Delivery
    refused: int = 0
    published: dict[str, int] = field(default_factory=dict)


def run(options: XROptions, *, stop: threading.Event, on_ready: Callable[[XRServer], None] | None = None,
        report: Callable[[str], None] | None = None, session=None) -> XRResult:
    """Serve the page and publish its frames until ``stop`` (module docstring); ``session``:
    an open zenoh session to publish on (default: one opened per ``options.zenoh``)."""
    from teleop_aog.recorder.delivery import Publishers
    from teleop_aog.recorder.session import open_session

    report = report or (lambda line: print(f"teleop xr: {line}", file=sys.stderr, flush=True))
    own = session is None
    if own:
        session = open_session(options.zenoh, listen_default=False)
    try:
        keys = list(rig_keys(options.bridge.rig).values())
        with Publishers(session, keys, cache=options.cache, name="teleop xr") as publishers:  # <= 120 Hz, small JSON: the bounds
            published = dict.fromkeys(keys, 0)

            def put(key: str, payload: bytes) -> None:
                publishers.put(key, payload)
                published[key] += 1

            bridge = Bridge(options.bridge, put, calibration=options.calibration,
                            listening=lambda: bool(publishers.matched))
            server = XRServer(options.server, bridge, report=report)
            asyncio.run(server.serve(stop, on_ready))
            delivery = publishers.finish() if any(published.values()) else publishers.delivery
        return XRResult(bridge.counts, delivery, server.refused, published)
    finally:
        if own:
            session.close()
