"""Make the lab's certificates for zenoh over TLS: a CA and one certificate per party.

    teleop certs                                        # ~/.config/teleop-aog/certs: ca, rig, router, recorder, robot
    teleop certs --hosts 10.0.0.5,router.lab            # also name those hosts in the certificates
    teleop certs --names recorder2 --dir /etc/teleop    # add a party (the CA there is kept)

Existing files are kept: running it again only adds missing parties, so certificates handed out
stay valid. Copy ca.pem plus a party's <name>.pem and <name>.key to each host, and point the
verbs at them with --certs DIR --tls-name NAME. Prints each certificate's SHA-256 fingerprint.
"""

from __future__ import annotations

import argparse

HELP = "make a CA and certificates for the rig, router, recorders and robot (zenoh TLS)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from teleop_aog.recorder.certs import DEFAULT_NAMES, VALID_DAYS

    parser.add_argument("--dir", metavar="DIR", help="where the files go (default ~/.config/teleop-aog/certs)")
    parser.add_argument("--names", default=",".join(DEFAULT_NAMES),
                        help=f"parties, comma-separated (default {','.join(DEFAULT_NAMES)})")
    parser.add_argument("--hosts", default="", help="IP addresses or DNS names to put in the certificates, comma-separated")
    parser.add_argument("--days", type=int, default=VALID_DAYS, help=f"validity (default {VALID_DAYS} days)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from teleop_aog.recorder.certs import default_certs_dir, fingerprint, make_certificates
    from teleop_aog.recorder.errors import RecorderError

    if args.days < 1:
        raise RecorderError(f"--days {args.days}: must be at least 1")
    directory = Path(args.dir) if args.dir else default_certs_dir()
    names = tuple(n.strip() for n in args.names.split(",") if n.strip())
    hosts = tuple(h.strip() for h in args.hosts.split(",") if h.strip())
    made = make_certificates(directory, names, hosts, args.days)
    for path in sorted(made.written + made.kept):
        if path.suffix == ".pem":
            state = "new " if path in made.written else "kept"
            print(f"{state} {path}  SHA-256 {fingerprint(path)}")
    return 0
