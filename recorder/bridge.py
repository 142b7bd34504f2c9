"""The zenoh bridge: how the recorder's sessions are configured and opened.

Defaults (DESIGN.md "Zenoh defaults"): peer mode, multicast and gossip scouting off, loopback
only. The subscriber side (``teleop record``) listens on ``tcp/127.0.0.1:7447``; publishers
(``teleop stream``, ``teleop synth --publish``) connect to it and listen nowhere. Anything
wider (a router, other hosts, TLS) is opt-in: ``--connect`` / ``--listen`` (repeatable) replace
the default endpoints, and ``--zenoh-config FILE`` loads a json5 zenoh configuration instead of
the defaults (``--connect`` / ``--listen`` still apply on top of it).

A bad endpoint, a port already in use or an unreadable config file raise ``RecorderError``
with one line naming the endpoint or the file.
"""

from __future__ import annotations

import json
import re
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from teleop_aog.recorder.errors import RecorderError

if TYPE_CHECKING:  # zenoh is imported where a session is opened
    import argparse

    import zenoh

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"


@dataclass(frozen=True)
class ZenohOptions:
    """Where a session listens and connects.

    Empty ``connect`` / ``listen`` mean "the loopback defaults for this side"; ``config_file``
    replaces the defaults by a json5 zenoh configuration.
    """

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ZenohOptions:
        return cls(
            connect=tuple(args.connect or ()),
            listen=tuple(args.listen or ()),
            config_file=Path(args.zenoh_config) if args.zenoh_config else None,
        )


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--connect``, ``--listen`` and ``--zenoh-config`` to a verb's parser."""
    group = parser.add_argument_group("zenoh (default: peer mode, loopback only, no scouting)")
    group.add_argument(
        "--connect", action="append", metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (publishers default to {DEFAULT_ENDPOINT})",
    )
    group.add_argument(
        "--listen", action="append", metavar="ENDPOINT",
        help=f"endpoint to listen on, repeatable (subscribers default to {DEFAULT_ENDPOINT})",
    )
    group.add_argument(
        "--zenoh-config", metavar="FILE",
        help="a json5 zenoh configuration used instead of the loopback defaults",
    )


def build_config(options: ZenohOptions, *, listen_default: bool) -> zenoh.Config:
    """The zenoh configuration for one side (``listen_default``: the subscriber side)."""
    import zenoh

    if options.config_file is not None:
        config = _load_config_file(options.config_file)
    else:
        config = zenoh.Config()
        _insert(config, "mode", "peer", "mode")
        _insert(config, "scouting/multicast/enabled", False, "scouting")
        _insert(config, "scouting/gossip/enabled", False, "scouting")
        default = [DEFAULT_ENDPOINT]
        _insert(config, "listen/endpoints", default if listen_default else [], "--listen")
        _insert(config, "connect/endpoints", [] if listen_default else default, "--connect")
    # Sample timestamps: the advanced publishers and subscribers (recorder.delivery) need them.
    _insert(config, "timestamping/enabled", True, "timestamping")
    for flag, endpoints in (("--connect", options.connect), ("--listen", options.listen)):
        for endpoint in endpoints:
            check_endpoint(endpoint, flag)
    if options.listen:
        _insert(config, "listen/endpoints", list(options.listen), "--listen " + " ".join(options.listen))
    if options.connect:
        _insert(config, "connect/endpoints", list(options.connect), "--connect " + " ".join(options.connect))
    return config


def open_session(options: ZenohOptions, *, listen_default: bool) -> zenoh.Session:
    """Open a zenoh session per ``options``; ``RecorderError`` if it cannot be opened."""
    import zenoh

    config = build_config(options, listen_default=listen_default)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        where = _describe(options, listen_default)
        raise RecorderError(f"{where}: cannot open zenoh session: {zenoh_reason(exc)}") from None


_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")


def check_endpoint(endpoint: str, flag: str) -> None:
    """Refuse an IP endpoint without a numeric port (zenoh accepts a bad ``connect`` endpoint
    at open and then never connects, silently)."""
    protocol, _, rest = endpoint.partition("/")
    if protocol not in _IP_PROTOCOLS or not rest:
        return  # zenoh's own parser judges other forms
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or int(port) > 65535:
        raise RecorderError(f"{flag} {endpoint}: expected {protocol}/<host>:<port> with a port 0-65535")


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that nothing listens on right now (for tests, benches, child servers)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def loopback_endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


def zenoh_reason(exc: BaseException) -> str:
    """zenoh's error text made one short line (its messages carry Rust source locations)."""
    text = str(exc)
    quoted = re.search(r'msg: "((?:[^"\\]|\\.)*)"', text)
    if quoted:
        text = quoted.group(1)
    text = re.split(r" at /\S+\.rs:\d+", text)[0]
    located = re.search(r"-->\s*(\d+:\d+).*=\s*(.+)$", text, re.S)  # a json5 syntax error
    if located:
        text = f"line:column {located.group(1)}: {located.group(2)}"
    text = " ".join(text.split()).rstrip(" [:")
    text += "]" * (text.count("[") - text.count("]"))
    return text[:200] or type(exc).__name__


def _insert(config: zenoh.Config, key: str, value: object, what: str) -> None:
    import zenoh

    try:
        config.insert_json5(key, json.dumps(value))
    except zenoh.ZError as exc:
        raise RecorderError(f"{what}: {zenoh_reason(exc)}") from None


def _load_config_file(path: Path) -> zenoh.Config:
    import zenoh

    if not path.is_file():
        raise RecorderError(f"{path}: zenoh config file not found")
    try:
        return zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise RecorderError(f"{path}: not a valid zenoh config: {zenoh_reason(exc)}") from None


def _describe(options: ZenohOptions, listen_default: bool) -> str:
    if options.config_file is not None and not (options.listen or options.connect):
        return str(options.config_file)
    listen = options.listen or ((DEFAULT_ENDPOINT,) if listen_default and options.config_file is None else ())
    connect = options.connect or ((DEFAULT_ENDPOINT,) if not listen_default and options.config_file is None else ())
    parts = [f"listen {' '.join(listen)}"] if listen else []
    parts += [f"connect {' '.join(connect)}"] if connect else []
    return ", ".join(parts) or "zenoh"
