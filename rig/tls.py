"""The HTTPS certificate of the page off loopback (``teleop xr --listen 0.0.0.0``).

A browser allows WebXR only on a secure origin. Over USB, ``adb reverse`` makes the page
``http://localhost``, which is one; over Wi-Fi the page must be ``https://``. No public CA
signs a certificate for a LAN address, so ``teleop xr`` makes a self-signed one (EC P-256) on
first use and keeps it: ``xr/https.pem`` and ``xr/https.key`` (mode 0600) in the user's config
directory (``$XDG_CONFIG_HOME/teleop-aog``, else ``~/.config/teleop-aog``). The user accepts it
once in the headset's browser, after checking that the SHA-256 fingerprint the browser shows
is the one ``teleop xr`` printed. Its names are ``localhost``, 127.0.0.1, the host's name and
the addresses given when it was made; delete the two files to make a new one. The certificate
itself is made, written and read by ``recorder/certs.py``, as every certificate of the project.
"""

from __future__ import annotations

import ipaddress
import socket
import ssl
from dataclasses import dataclass
from pathlib import Path

from teleop_aog.recorder import certs
from teleop_aog.rig.errors import RigError


def default_dir() -> Path:
    return certs.config_dir("xr")


@dataclass(frozen=True)
class ServerCertificate:
    certificate: Path
    key: Path
    fingerprint: str  # SHA-256, AA:BB:... as browsers show it
    made: bool  # made now (else kept from before)

    def context(self) -> ssl.SSLContext:
        context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
        try:
            context.load_cert_chain(self.certificate, self.key)
        except (ssl.SSLError, OSError) as exc:
            raise RigError(f"{self.certificate}: cannot load the certificate and key ({exc}); delete both to make new ones")
        return context


def server_certificate(directory: Path | None = None, hosts: tuple[str, ...] = ()) -> ServerCertificate:
    """The kept certificate in ``directory`` (default :func:`default_dir`), made now if absent."""
    directory = directory or default_dir()
    cert_path, key_path = directory / "https.pem", directory / "https.key"
    made = not (cert_path.is_file() and key_path.is_file())
    if made:
        names = {"localhost", "127.0.0.1", socket.gethostname(), *hosts}
        cert, key = certs.self_signed_server(f"teleop xr on {socket.gethostname()}", sorted(names))
        certs.write_pair(cert_path, key_path, cert, key)
    try:
        fingerprint = certs.fingerprint(cert_path)
    except ValueError as exc:
        raise RigError(f"{cert_path}: not a PEM certificate ({exc}); delete it and {key_path.name} to make new ones")
    return ServerCertificate(cert_path, key_path, fingerprint, made)


def local_addresses() -> list[str]:
    """This host's IPv4 addresses other than loopback (where a headset on the LAN finds it)."""
    import fcntl
    import struct

    found = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for _, name in socket.if_nameindex():
            try:
                packed = fcntl.ioctl(sock.fileno(), 0x8915, struct.pack("256s", name.encode()[:15]))  # SIOCGIFADDR
            except OSError:
                continue  # no IPv4 address on it
            address = socket.inet_ntoa(packed[20:24])
            if not ipaddress.ip_address(address).is_loopback:
                found.append(address)
    return found
