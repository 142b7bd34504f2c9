"""A zenoh router for a lab of several hosts: the rig, the recorders and the robot connect to it.

    teleop certs --hosts 10.0.0.5                                     # once: a CA and certificates
    teleop router --listen tls/0.0.0.0:7447                           # on 10.0.0.5, until stopped
    teleop record --connect tls/10.0.0.5:7447 --out sessions/a        # a recorder on another host
    teleop synth --publish --connect tls/10.0.0.5:7447 --tls-name rig # a rig

Without --listen it listens on loopback (tcp/127.0.0.1:7447). Beyond loopback an endpoint must
be tls/ with certificates from `teleop certs` (mutual TLS: nobody without one of the lab's
certificates can publish or subscribe), unless --insecure. Ctrl-C, SIGTERM or SIGHUP stop it
(exit 0). docs/hosts.md shows topologies.
"""

from __future__ import annotations

import argparse

HELP = "a zenoh router for several hosts (rig, recorders, robot)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from teleop_aog.recorder.session import add_zenoh_arguments

    parser.add_argument("--quiet", action="store_true", help="print nothing but errors")
    add_zenoh_arguments(parser, tls_name="router")


def run(args: argparse.Namespace) -> int:
    import sys

    from teleop_aog.recorder.session import ZenohOptions, listen_endpoints, run_router
    from teleop_aog.utils.stopping import StopSignals

    options = ZenohOptions.from_args(args)
    listening = listen_endpoints(options, listen_default=True, mode="router")
    with StopSignals("router") as stopping:
        if not args.quiet:
            print(f"zenoh router listening on {' '.join(listening)} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        run_router(options, stopping.event)
    return 0
