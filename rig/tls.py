"""The HTTPS certificate of the page off loopback (``teleop xr --listen 0.0.0.0``).

A browser allows WebXR only on a secure origin. Over USB, ``adb reverse`` makes the page
``http://localhost``, which is one; over Wi-Fi the page must be ``https://``. No public CA
signs a certificate for a LAN address, so ``teleop xr`` makes a self-signed one (EC P-256) on
first use and keeps it: ``xr/https.pem`` and ``xr/https.key`` (mode 0600) in the user's config
directory (``$XDG_CONFIG_HOME/teleop-aog``, else ``~/.config/teleop-aog``). The user accepts it
once in the headset's browser, after checking that the SHA-256 fingerprint the browser shows
is the one ``teleop xr`` printed. Its names are ``localhost``, 127.0.0.1, the host's name and
the addresses given when it was made; delete the two files to make a new one.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import socket
import ssl
from dataclasses import dataclass
from pathlib import Path

from teleop_aog.rig.errors import RigError

VALID_DAYS = 825  # the longest validity browsers accept for a leaf certificate


def default_dir() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "teleop-aog" / "xr"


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
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    directory = directory or default_dir()
    cert_path, key_path = directory / "https.pem", directory / "https.key"
    made = not (cert_path.is_file() and key_path.is_file())
    if made:
        _make(cert_path, key_path, hosts)
    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    except ValueError as exc:
        raise RigError(f"{cert_path}: not a PEM certificate ({exc}); delete it and {key_path.name} to make new ones")
    digest = cert.fingerprint(hashes.SHA256())
    return ServerCertificate(cert_path, key_path, ":".join(f"{b:02X}" for b in digest), made)


def _make(cert_path: Path, key_path: Path, hosts: tuple[str, ...]) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    key = ec.generate_private_key(ec.SECP256R1())
    names = {"localhost", "127.0.0.1", socket.gethostname(), *hosts}
    alternative = []
    for host in sorted(names):
        try:
            alternative.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            alternative.append(x509.DNSName(host))
    subject = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "teleop-aog"),
                         x509.NameAttribute(NameOID.COMMON_NAME, f"teleop xr on {socket.gethostname()}")])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=VALID_DAYS))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.SubjectAlternativeName(alternative), critical=False)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), critical=False)
            .sign(key, hashes.SHA256()))
    cert_path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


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
