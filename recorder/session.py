"""The zenoh bridge: how every session of the project is configured and opened.

Defaults (docs/design.md "Zenoh defaults and security"): peer mode, multicast and gossip scouting off, loopback
only. The subscriber side (``teleop record``) listens on ``tcp/127.0.0.1:7447``; publishers
(``teleop stream``, ``teleop synth --publish``) connect to it and listen nowhere; ``teleop
router`` is a session in router mode that peers on several hosts connect to. Anything wider is
opt-in: ``--connect`` / ``--listen`` (repeatable) replace the default endpoints, and
``--zenoh-config FILE`` loads a json5 zenoh configuration instead of the defaults
(``--connect`` / ``--listen`` still apply on top of it; what the file itself sets is the user's
own business).

Secure by default: an endpoint beyond loopback must be ``tls/...``, with mutual TLS under the
lab's own CA (``recorder.certs``; the identity ``--tls-name`` in ``--certs DIR``), so traffic
is encrypted and every party authenticated. ``--insecure`` allows plain TCP off loopback, with
a warning.

A bad endpoint, a port already in use, a missing certificate or an unreadable config file
raise ``RecorderError`` with one line naming the endpoint or the file.
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from teleop_aog.recorder.errors import RecorderError
from teleop_aog.utils.ports import is_loopback

if TYPE_CHECKING:  # zenoh is imported where a session is opened
    import argparse

    import zenoh

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"


@dataclass(frozen=True)
class ZenohOptions:
    """Where a session listens and connects, and how it proves who it is off loopback.

    Empty ``connect`` / ``listen`` mean "the loopback defaults for this side"; ``config_file``
    replaces the defaults by a json5 zenoh configuration. ``tls_name`` names this party's
    certificate in ``certs_dir`` (default ``recorder.certs.default_certs_dir()``), used for
    ``tls/...`` endpoints; ``insecure`` allows plain endpoints beyond loopback.
    """

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    tls_name: str = "recorder"
    certs_dir: Path | None = None
    insecure: bool = False
    mode: str = "peer"  # or "client", to reach the others through a `teleop router`

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> ZenohOptions:
        return cls(
            connect=tuple(args.connect or ()),
            listen=tuple(args.listen or ()),
            config_file=Path(args.zenoh_config) if args.zenoh_config else None,
            tls_name=args.tls_name,
            certs_dir=Path(args.certs) if args.certs else None,
            insecure=args.insecure,
            mode=args.mode,
        )


def add_zenoh_arguments(parser: argparse.ArgumentParser, *, tls_name: str = "recorder", listen_flag: str = "--listen") -> None:
    """Add ``--connect``, ``--listen``, ``--zenoh-config`` and the TLS flags to a verb's parser
    (``tls_name``: the certificate this verb uses by default; ``listen_flag``: another name for
    ``--listen``, for a verb whose ``--listen`` is its own, such as ``teleop xr``'s page; the
    value still lands in ``args.listen``)."""
    group = parser.add_argument_group("zenoh (default: peer mode, loopback only, no scouting)")
    group.add_argument(
        "--connect", action="append", metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (publishers default to {DEFAULT_ENDPOINT})",
    )
    group.add_argument(
        listen_flag, action="append", metavar="ENDPOINT", dest="listen",
        help=f"endpoint to listen on, repeatable (subscribers default to {DEFAULT_ENDPOINT})",
    )
    group.add_argument(
        "--zenoh-config", metavar="FILE",
        help="a json5 zenoh configuration used instead of the loopback defaults",
    )
    group.add_argument("--mode", choices=("peer", "client"), default="peer",
                       help="peer (default), or client to reach the others through a `teleop router` you --connect to")
    group.add_argument("--certs", metavar="DIR",
                       help="certificates for tls/ endpoints (default ~/.config/teleop-aog/certs; `teleop certs` makes them)")
    group.add_argument("--tls-name", default=tls_name, metavar="NAME",
                       help=f"this party's certificate in --certs (default {tls_name})")
    group.add_argument("--insecure", action="store_true",
                       help="allow plain tcp endpoints beyond loopback (neither encrypted nor authenticated)")


def build_config(options: ZenohOptions, *, listen_default: bool, mode: str | None = None) -> zenoh.Config:
    """The zenoh configuration for one side (``listen_default``: the subscriber side). ``mode``
    overrides ``options.mode`` (``router`` for ``teleop router``); a client listens nowhere and
    connects to the loopback default unless told otherwise.

    Zenoh peers reach each other directly (with scouting off, only over the links they open);
    a router relays between clients. So the parties of a router topology run as clients.
    """
    import zenoh

    mode = mode or options.mode
    if options.config_file is not None:
        config = _load_config_file(options.config_file)
    else:
        config = zenoh.Config()
        _insert(config, "mode", mode, "mode")
        _insert(config, "scouting/multicast/enabled", False, "scouting")
        _insert(config, "scouting/gossip/enabled", False, "scouting")
        default = [DEFAULT_ENDPOINT]
        listens = listen_default and mode != "client"
        _insert(config, "listen/endpoints", default if listens else [], "--listen")
        _insert(config, "connect/endpoints", [] if listens else default, "--connect")
    # Sample timestamps: the advanced publishers and subscribers (recorder.delivery) need them.
    _insert(config, "timestamping/enabled", True, "timestamping")
    for flag, endpoints in (("--connect", options.connect), ("--listen", options.listen)):
        for endpoint in endpoints:
            check_endpoint(endpoint, flag)
    if options.listen:
        _insert(config, "listen/endpoints", list(options.listen), "--listen " + " ".join(options.listen))
    if options.connect:
        _insert(config, "connect/endpoints", list(options.connect), "--connect " + " ".join(options.connect))
    check_security(options)
    if any(e.startswith("tls/") for e in (*options.listen, *options.connect)):
        _insert_tls(config, options)
    return config


def check_security(options: ZenohOptions) -> None:
    """Refuse a plain endpoint beyond loopback unless ``insecure`` (module docstring)."""
    if options.insecure:
        return
    for flag, endpoints in (("--listen", options.listen), ("--connect", options.connect)):
        for endpoint in endpoints:
            protocol, _, rest = endpoint.partition("/")
            if protocol in ("tls", "unixsock-stream", "unixpipe", "vsock") or _is_loopback(rest):
                continue
            address = re.split(r"[?#]", rest, maxsplit=1)[0]
            raise RecorderError(
                f"{flag} {endpoint}: beyond loopback zenoh must be encrypted and authenticated: use tls/{address} "
                "with certificates from `teleop certs` (or --insecure to allow plain traffic)")


def insecure_warning(options: ZenohOptions) -> str | None:
    """The warning to print when ``insecure`` let a plain endpoint beyond loopback through."""
    plain = [e for e in (*options.listen, *options.connect)
             if not e.startswith("tls/") and not _is_loopback(e.partition("/")[2])]
    if options.insecure and plain:
        return f"--insecure: zenoh traffic on {' '.join(plain)} is neither encrypted nor authenticated"
    return None


def _is_loopback(address: str) -> bool:
    """Whether a zenoh locator's ``host:port[?...]`` is on loopback."""
    return is_loopback(re.split(r"[?#]", address, maxsplit=1)[0].rpartition(":")[0])


def _insert_tls(config: zenoh.Config, options: ZenohOptions) -> None:
    """Mutual TLS under the lab's CA for ``tls/`` endpoints (recorder.certs)."""
    from teleop_aog.recorder.certs import Identity, default_certs_dir

    identity = Identity.load(options.certs_dir or default_certs_dir(), options.tls_name)
    for key, value in (("root_ca_certificate", identity.ca), ("listen_private_key", identity.key),
                       ("listen_certificate", identity.certificate), ("connect_private_key", identity.key),
                       ("connect_certificate", identity.certificate), ("enable_mtls", True),
                       ("verify_name_on_connect", False)):
        _insert(config, f"transport/link/tls/{key}", str(value) if isinstance(value, Path) else value, "--certs")


def open_session(options: ZenohOptions, *, listen_default: bool, mode: str | None = None) -> zenoh.Session:
    """Open a zenoh session per ``options``; ``RecorderError`` if it cannot be opened."""
    import zenoh

    config = build_config(options, listen_default=listen_default, mode=mode)
    warning = insecure_warning(options)
    if warning:
        print(f"teleop: warning: {warning}", file=sys.stderr, flush=True)
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        where = describe(options, listen_default=listen_default, mode=mode)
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


def describe(options: ZenohOptions, *, listen_default: bool, mode: str | None = None) -> str:
    """Where a session of ``options`` listens and connects, for messages ("listen tcp/...,
    connect tcp/..."); a client's default connect included. Raises ``RecorderError`` for
    options :func:`build_config` refuses, so a verb can check them before its banner."""
    config = build_config(options, listen_default=listen_default, mode=mode)
    if options.config_file is not None and not (options.listen or options.connect):
        return f"zenoh config {options.config_file}"
    parts = [f"{side} {' '.join(endpoints)}" for side in ("listen", "connect")
             if (endpoints := json.loads(config.get_json(f"{side}/endpoints")))]
    return ", ".join(parts) or "zenoh"


def run_router(options: ZenohOptions, stop) -> None:
    """A zenoh router (``teleop router``) until ``stop`` is set: rigs, recorders and the robot
    on several hosts connect to it, and it routes between them. Listens on the loopback default
    unless ``options.listen`` says otherwise."""
    session = open_session(options, listen_default=True, mode="router")
    try:
        stop.wait()
    finally:
        session.close()


def listen_endpoints(options: ZenohOptions, *, listen_default: bool, mode: str | None = None) -> list[str]:
    """Where a session of ``options`` listens."""
    return json.loads(build_config(options, listen_default=listen_default, mode=mode).get_json("listen/endpoints"))

