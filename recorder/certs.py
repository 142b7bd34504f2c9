"""Every certificate the project makes or loads (the ``cryptography`` library): for zenoh's TLS
off loopback, a certificate authority of the lab's own and one certificate each for the rig, the
router, the recorders and the robot (``teleop certs``); for the headset page over Wi-Fi, the
self-signed HTTPS certificate :mod:`rig.tls` keeps (:func:`self_signed_server`,
:func:`write_pair`, :func:`fingerprint`).

Every party proves it holds a certificate of that CA (mutual TLS, zenoh's ``enable_mtls``), so
nobody without one can publish into a recording or subscribe to it, and the traffic is
encrypted. Names are not checked on connect (``verify_name_on_connect`` off): the CA is the
lab's alone and any of its certificates is a member; the hosts given are still written into
each certificate's subject alternative names.

Files, in the certificates directory (default ``$XDG_CONFIG_HOME/teleop-aog/certs``, else
``~/.config/teleop-aog/certs``): ``ca.pem`` and ``ca.key``, then ``<name>.pem`` and
``<name>.key`` per party; keys are EC P-256, written with mode 0600. Existing files are kept:
making certificates again only adds the missing names, so a CA once handed out stays valid.
"""

from __future__ import annotations

import datetime
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

from teleop_aog.recorder.errors import RecorderError

#: The parties of a lab, by the name a verb uses by default (``--tls-name``).
DEFAULT_NAMES = ("rig", "router", "recorder", "robot")
VALID_DAYS = 825  # the longest validity browsers and TLS stacks accept for a leaf certificate


def config_dir(name: str) -> Path:
    """``$XDG_CONFIG_HOME/teleop-aog/<name>``, else ``~/.config/teleop-aog/<name>`` (not created)."""
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "teleop-aog" / name


def default_certs_dir() -> Path:
    return config_dir("certs")


@dataclass(frozen=True)
class Identity:
    """One party's files: the CA certificate it trusts, its own certificate and key."""

    ca: Path
    certificate: Path
    key: Path

    @classmethod
    def load(cls, certs_dir: Path, name: str) -> Identity:
        """The identity ``name`` in ``certs_dir``; RecorderError saying how to make it if absent."""
        identity = cls(certs_dir / "ca.pem", certs_dir / f"{name}.pem", certs_dir / f"{name}.key")
        missing = [p for p in (identity.ca, identity.certificate, identity.key) if not p.is_file()]
        if missing:
            raise RecorderError(f"{missing[0]}: no such file (make the certificates with `teleop certs --dir {certs_dir} "
                                f"--names {name}`)")
        return identity


@dataclass
class MadeCertificates:
    """What :func:`make_certificates` did: files written now and files that were already there."""

    written: list[Path]
    kept: list[Path]


def make_certificates(certs_dir: Path, names: tuple[str, ...] = DEFAULT_NAMES, hosts: tuple[str, ...] = (),
                      days: int = VALID_DAYS) -> MadeCertificates:
    """A CA (unless ``certs_dir`` has one) and a certificate for each of ``names`` that lacks one.

    ``hosts`` (IP addresses or DNS names) go into every new certificate's subject alternative
    names beside ``localhost`` and ``127.0.0.1``.
    """
    for name in names:
        if not name or "/" in name or name.startswith(".") or name == "ca":
            raise RecorderError(f"--names {name!r}: expected a plain file name other than 'ca'")
    certs_dir.mkdir(parents=True, exist_ok=True)
    made = MadeCertificates([], [])
    ca_cert, ca_key = certs_dir / "ca.pem", certs_dir / "ca.key"
    if ca_cert.exists() and ca_key.exists():
        authority = _load(ca_cert, ca_key)
        made.kept += [ca_cert, ca_key]
    else:
        authority = _new_authority(days)
        write_pair(ca_cert, ca_key, *authority)
        made.written += [ca_cert, ca_key]
    for name in names:
        cert, key = certs_dir / f"{name}.pem", certs_dir / f"{name}.key"
        if cert.exists() and key.exists():
            made.kept += [cert, key]
            continue
        write_pair(cert, key, *_new_leaf(name, hosts, authority, days))
        made.written += [cert, key]
    return made


def self_signed_server(common_name: str, hosts: list[str], days: int = VALID_DAYS):
    """A new self-signed server certificate and its EC P-256 key, ``(certificate, key)``: not a
    CA, for server authentication, its subject alternative names ``hosts`` in that order (IP
    addresses or DNS names), valid from five minutes ago for ``days``."""
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    key = ec.generate_private_key(ec.SECP256R1())
    subject = _name(common_name)
    cert = _sign(subject, subject, key.public_key(), key, days, [
        (x509.BasicConstraints(ca=False, path_length=None), True),
        (x509.SubjectAlternativeName(_alternative_names(hosts)), False),
        (x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH]), False),
    ])
    return cert, key


def write_pair(cert_path: Path, key_path: Path, cert, key) -> None:
    """``cert`` and ``key`` as PEM (the key PKCS#8, unencrypted, mode 0600), the directory made
    if missing."""
    from cryptography.hazmat.primitives import serialization

    cert_path.parent.mkdir(parents=True, exist_ok=True)
    key_bytes = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                  serialization.NoEncryption())
    fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(key_bytes)
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def fingerprint(path: Path) -> str:
    """SHA-256 fingerprint of a PEM certificate, as browsers show it (AA:BB:...); ValueError if
    the file is not one."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    digest = x509.load_pem_x509_certificate(path.read_bytes()).fingerprint(hashes.SHA256())
    return ":".join(f"{b:02X}" for b in digest)


# -- internals -----------------------------------------------------------------------------


def _name(common_name: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "teleop-aog"),
                      x509.NameAttribute(NameOID.COMMON_NAME, common_name)])


def _alternative_names(hosts):
    """Each of ``hosts`` as an IP address if it parses as one, else as a DNS name."""
    from cryptography import x509

    names = []
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return names


def _sign(subject, issuer, public_key, signing_key, days: int, extensions):
    """A certificate of ``public_key`` for ``subject`` by ``issuer``, signed (SHA-256) with
    ``signing_key``, valid from five minutes ago for ``days``; ``extensions`` as
    ``(extension, critical)``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes

    now = datetime.datetime.now(datetime.timezone.utc)
    builder = (x509.CertificateBuilder().subject_name(subject).issuer_name(issuer).public_key(public_key)
               .serial_number(x509.random_serial_number())
               .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=days)))
    for extension, critical in extensions:
        builder = builder.add_extension(extension, critical=critical)
    return builder.sign(signing_key, hashes.SHA256())


def _new_authority(days: int):
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec

    key = ec.generate_private_key(ec.SECP256R1())
    cert = _sign(_name("teleop-aog CA"), _name("teleop-aog CA"), key.public_key(), key, days, [
        (x509.BasicConstraints(ca=True, path_length=0), True),
        (x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                       key_encipherment=False, data_encipherment=False, key_agreement=False,
                       encipher_only=False, decipher_only=False), True),
    ])
    return cert, key


def _new_leaf(name: str, hosts: tuple[str, ...], authority, days: int):
    from cryptography import x509
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    ca_cert, ca_key = authority
    key = ec.generate_private_key(ec.SECP256R1())
    # the party's name is always a DNS name, even one that reads as an address
    alternative = [x509.DNSName(name), *_alternative_names(("localhost", "127.0.0.1", *hosts))]
    cert = _sign(_name(name), ca_cert.subject, key.public_key(), ca_key, days, [
        (x509.BasicConstraints(ca=False, path_length=None), True),
        (x509.SubjectAlternativeName(alternative), False),
        (x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), False),
    ])
    return cert, key


def _load(cert_path: Path, key_path: Path):
    from cryptography import x509
    from cryptography.hazmat.primitives import serialization

    try:
        cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except ValueError as exc:
        raise RecorderError(f"{cert_path}: not a PEM certificate and key pair ({exc})") from None
    return cert, key
