"""Serve the WebXR page a headset's own browser opens, and publish what it tracks on zenoh.

    teleop record --out /tmp/live &                       # a recorder (listens on 127.0.0.1:7447)
    teleop xr                                             # prints the page's URL and the adb line
    adb reverse tcp:8443 tcp:8443                         # USB: the Quest's http://localhost is this host
    teleop xr --listen 0.0.0.0                            # Wi-Fi: HTTPS, self-signed, fingerprint printed
    teleop xr --scene F --garment towel --garment-pose 0.4,0.3,90 --subject alice

In the headset: Enter VR; click the right thumbstick and touch three table corners with the
right controller's tip (trigger at each) to calibrate (kept in --calibration and reused); A
starts and ends an episode, B records it again; squeeze grasps. Streams: teleop/<rig>/head,
left, right pose and input, events, scene and tf, as docs/design.md documents them; docs/xr.md has
the details. Ctrl-C, SIGTERM or SIGHUP stop it (exit 0); an episode in progress then ends as
incomplete.
"""

from __future__ import annotations

import argparse

HELP = "serve the WebXR page for a headset's browser; publish head, controllers, events and calibration on zenoh"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from teleop_aog.recorder.delivery import add_cache_argument
    from teleop_aog.recorder.session import add_zenoh_arguments
    from teleop_aog.rig.defaults import DEFAULT_PORT

    parser.add_argument("--rig", default="xr", help="rig name, the <rig> of teleop/<rig>/... (default xr)")
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"the page's port (default {DEFAULT_PORT}; 0: any free one)")
    parser.add_argument("--listen", dest="page_listen", default="127.0.0.1", metavar="ADDR",
                        help="the page's address (default 127.0.0.1, for adb reverse); any other serves HTTPS")
    parser.add_argument("--token", help="the session token in the page's URL (default: a new random one)")
    parser.add_argument("--scene", default="F", help="the scene of Table I the session records, A-F (default F)")
    parser.add_argument("--garment", default="t-shirt", help="t-shirt, towel, trousers, shorts or dress (default t-shirt)")
    parser.add_argument("--garment-pose", metavar="X,Y[,YAW]|FILE",
                        help="the garment's centre on the table (m, m, degrees) or a JSON file (default: the table's middle)")
    parser.add_argument("--subject", default="operator", help="SceneInfo's subject (default operator)")
    parser.add_argument("--episode", type=int, default=0, metavar="N", help="number of the first episode (default 0)")
    parser.add_argument("--calibration", metavar="FILE",
                        help="where the table calibration is kept and read from (default ~/.config/teleop-aog/xr/calibration.json)")
    parser.add_argument("--recalibrate", action="store_true", help="ignore a kept calibration: touch the corners again")
    parser.add_argument("--quiet", action="store_true", help="only the URL lines and the summary")
    add_cache_argument(parser)
    add_zenoh_arguments(parser, tls_name="rig", listen_flag="--zenoh-listen")


def scene_spec(args: argparse.Namespace):
    """The SceneInfo template of ``--scene``, ``--garment``, ``--garment-pose``, ``--subject``."""
    from teleop_aog.fixtures.fidelity import SCENES
    from teleop_aog.recorder.messages import Features, GarmentInfo, Pose
    from teleop_aog.rig.bridge import SceneSpec
    from teleop_aog.rig.calibration import parse_garment_pose
    from teleop_aog.rig.errors import RigError
    from teleop_aog.robot.errors import RobotError
    from teleop_aog.robot.garments import garment

    scene = SCENES.get(args.scene.strip().upper())
    if scene is None:
        raise RigError(f"--scene {args.scene}: expected one of {', '.join(SCENES)}")
    try:
        g = garment(args.garment)
    except RobotError as exc:
        raise RigError(f"--garment {args.garment}: {exc}") from None
    w, length = g.size
    info = GarmentInfo(type=g.name, size=(round(w, 6), round(length, 6)), pose=Pose.from_transform(_identity(), 6),
                       keypoints=dict(g.keypoints), roles=dict(g.roles), outline=list(g.outline))
    pose = parse_garment_pose(args.garment_pose) if args.garment_pose else None
    return SceneSpec(scene=scene.name, physics=scene.physics, interaction=scene.interaction, alpha=scene.alpha,
                     beta=scene.beta, features=Features(**scene.features), garment=info, subject=args.subject,
                     table_from_garment=pose)


def _identity():
    from scipy.spatial.transform import RigidTransform

    return RigidTransform.identity()


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from teleop_aog.recorder.delivery import CacheBudget
    from teleop_aog.recorder.session import ZenohOptions
    from teleop_aog.rig import calibration as cal
    from teleop_aog.rig import tls
    from teleop_aog.rig.bridge import BridgeConfig
    from teleop_aog.rig.errors import RigError
    from teleop_aog.rig.server import ServerOptions, XROptions, run
    from teleop_aog.utils.ports import is_loopback
    from teleop_aog.utils.stopping import StopSignals

    if not 0 <= args.port <= 65535:
        raise RigError(f"--port {args.port}: expected 0-65535")
    if args.episode < 0:
        raise RigError(f"--episode {args.episode}: must be >= 0")
    if args.token is not None and (len(args.token) < 8 or not args.token.isascii() or not args.token.isprintable()):
        raise RigError("--token: expected at least 8 printable ASCII characters")
    calibration_path = Path(args.calibration) if args.calibration else cal.default_path()
    calibration = None
    if calibration_path.exists() and not args.recalibrate:
        calibration = cal.load(calibration_path)
    elif args.calibration and not args.recalibrate and not calibration_path.parent.is_dir():
        raise RigError(f"--calibration {calibration_path}: its directory does not exist")
    certificate = None
    addresses: list[str] = []
    if not is_loopback(args.page_listen):
        addresses = tls.local_addresses() if args.page_listen in ("0.0.0.0", "::") else [args.page_listen]
        certificate = tls.server_certificate(hosts=tuple(addresses))
    options = XROptions(
        bridge=BridgeConfig(rig=args.rig, scene=scene_spec(args), first_episode=args.episode, calibration_path=calibration_path),
        server=ServerOptions(host=args.page_listen, port=args.port, token=args.token, certificate=certificate),
        zenoh=ZenohOptions.from_args(args),
        calibration=calibration,
        cache=CacheBudget.from_args(args),
    )

    def ready(server) -> None:
        if certificate is None:
            urls = [server.url]
        else:
            urls = [server.url_for(a) for a in addresses or [args.page_listen]]
        print(f"teleop xr: rig {args.rig}: open this in the headset's browser:", flush=True)
        for url in urls:
            print(url, flush=True)
        if certificate is None:
            print(f"USB: adb reverse tcp:{server.port} tcp:{server.port}", flush=True)
        else:
            made = "made now, " if certificate.made else ""
            print(f"HTTPS certificate ({made}{certificate.certificate}) SHA-256 {certificate.fingerprint}", flush=True)
        where = f"calibration {calibration_path}" if calibration is not None else "not calibrated yet (right thumbstick click)"
        if not args.quiet:
            print(f"teleop xr: {where}; Ctrl-C to stop", file=sys.stderr, flush=True)

    report = (lambda line: None) if args.quiet else None
    with StopSignals("xr") as stopping:
        result = run(options, stop=stopping.event, on_ready=ready, report=report)
    c = result.counts
    print(f"published {c.published} frames on teleop/{args.rig}/** ({c.late} late, {c.skipped} skipped by the page, "
          f"{c.unsynced} before the clock was synced, {c.bad} bad, {c.oversize} oversize); {c.episodes} episode(s), "
          f"{c.incomplete} incomplete; {result.refused} refused handshake(s)", flush=True)
    problem = result.delivery.problem()
    if problem:
        print(f"teleop xr: {problem}", file=sys.stderr)
        return 1
    return stopping.exit_code(runs_until_stopped=True)
