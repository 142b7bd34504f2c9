"""The front of replay for the CLI and the demo: open the right input (model or recording),
bring up the simulated Baxter with the right garment, run, return the report.

    report = replay_source(ReplayRequest(source=Path("out/model.json"), rrd=Path("out/replay.rrd")))
    print(format_replay(report))

    report = live_replay(LiveOptions(clutch="off"), "towel", stop_event)   # until stop_event is set
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from teleop_aog.replay.errors import ReplayError


@dataclass(frozen=True)
class ReplayRequest:
    """A replay as the user asked for it (see ``teleop replay --help``)."""

    source: Path
    garment: str | None = None
    sample: bool = False
    seed: int | None = None
    rate: float = 1.0
    start_offset_s: float = 0.0
    rrd: Path | None = None
    #: A model: closed-loop execution (None: the default, closed loop), or open loop as planned.
    closed_loop: bool | None = None
    #: The cloth mesh's node target (None: ``robot.sim.SimConfig``'s).
    nodes: int | None = None


def _nodes(request: ReplayRequest) -> dict:
    """``SimConfig``'s ``nodes`` when the request names one."""
    return {} if request.nodes is None else {"nodes": request.nodes}


def _check(request: ReplayRequest) -> str:
    """Validate the request (pure); returns the source kind, ``model`` or ``recording``."""
    if not request.source.exists():
        raise ReplayError(f"{request.source}: no such file")
    if not request.rate > 0:
        raise ReplayError(f"--rate must be positive, got {request.rate}")
    if request.start_offset_s < 0:
        raise ReplayError(f"--start-offset must be >= 0, got {request.start_offset_s}")
    if request.nodes is not None and not 20 <= request.nodes <= 2000:
        raise ReplayError(f"--nodes {request.nodes}: expected 20..2000 cloth nodes")
    suffix = request.source.suffix.lower()
    if suffix == ".json":
        if request.sample and request.closed_loop:
            raise ReplayError("--sample draws a parse graph to execute as planned: it goes with --open-loop")
        return "model"
    if suffix == ".mcap":
        if request.closed_loop is not None:
            raise ReplayError("--closed-loop/--open-loop execute knowledge: they go with a model.json, not a recording")
        if request.sample or request.seed is not None:
            raise ReplayError("--sample/--seed choose a parse graph: they go with a model.json, not a recording")
        return "recording"
    raise ReplayError(f"{request.source}: expected a model.json or a .mcap recording")


def _garment_name(name: str | None, fallback: str) -> str:
    from teleop_aog.robot.garments import GARMENTS

    chosen = name or fallback
    if chosen not in GARMENTS:
        raise ReplayError(f"unknown garment {chosen!r}; expected one of {', '.join(sorted(GARMENTS))}")
    return chosen


def model_garment(virtual):
    """The physical garment for a demonstrated garment the robot library does not define: a
    :class:`robot.garments.Garment` of the recording's own ``virtual`` garment (its type,
    outline, else its size rectangle, keypoints and roles; a ``learner.model.VirtualGarment``
    or a recording's SceneInfo garment) with no folds: nothing but what was demonstrated
    says how it folds. ReplayError if it is not a garment the robot can mesh."""
    from teleop_aog.robot.garments import Garment

    outline = getattr(virtual, "outline", None)
    if not outline:
        w, h = virtual.size
        outline = ((-w / 2, -h / 2), (w / 2, -h / 2), (w / 2, h / 2), (-w / 2, h / 2))
    pts = [(float(x), float(y)) for x, y in outline]
    if sum(x0 * y1 - x1 * y0 for (x0, y0), (x1, y1) in zip(pts, pts[1:] + pts[:1])) < 0:
        pts.reverse()  # robot.garments.Garment outlines are counter-clockwise
    try:
        return Garment(name=str(virtual.type), outline=tuple(pts),
                       keypoints={k: (float(v[0]), float(v[1])) for k, v in virtual.keypoints.items()},
                       roles=dict(virtual.roles), folds=())
    except ValueError as exc:
        raise ReplayError(f"the demonstrated garment {virtual.type!r} cannot be replayed: {exc}") from None


def physical_garment(name: str | None, virtual):
    """The garment to put on the simulated table: ``--garment NAME`` from the library (for
    generalization), else the library's garment of the demonstrated type, else the
    demonstrated garment itself (:func:`model_garment`)."""
    from teleop_aog.robot.garments import GARMENTS

    if name is not None:
        return _garment_name(name, name)
    if virtual.type in GARMENTS:
        return virtual.type
    return model_garment(virtual)


def replay_source(request: ReplayRequest):
    """Run ``request`` on a simulated Baxter of its own.

    Returns
    -------
    ReplayReport or TeleopReplayReport
        :class:`replay.execute.ReplayReport` for a model, :class:`replay.teleop_replay.TeleopReplayReport`
        for a recording. ReplayError for a bad request, before anything is started.
    """
    from teleop_aog.robot.sim import PybulletBaxter, SimConfig

    kind = _check(request)
    if kind == "model":
        from teleop_aog.learner.model import load_model
        from teleop_aog.replay.execute import ReplayOptions, replay_model

        model = load_model(request.source)
        garment = physical_garment(request.garment, model.garment)
        closed = request.closed_loop if request.closed_loop is not None else not request.sample
        with PybulletBaxter(SimConfig(garment=garment, **_nodes(request))) as driver:
            if closed:
                from teleop_aog.replay.closed_loop import ClosedLoopOptions, run_closed_loop

                return run_closed_loop(model, driver, ClosedLoopOptions(rrd=request.rrd))
            options = ReplayOptions(sample=request.sample, seed=request.seed, rrd=request.rrd)
            return replay_model(model, driver, options)
    from teleop_aog.learner.episode import load_episode
    from teleop_aog.replay.teleop_replay import TeleopReplayOptions, replay_recording

    episode = load_episode(request.source)
    garment = physical_garment(request.garment, episode.scene.garment)
    options = TeleopReplayOptions(rate=request.rate, start_offset_s=request.start_offset_s, rrd=request.rrd)
    with PybulletBaxter(SimConfig(garment=garment, **_nodes(request))) as driver:
        return replay_recording(episode, driver, options)


def live_replay(options, garment: str | None, stop, on_start=None):
    """``teleop replay --live``: the simulated Baxter (holding ``garment``, default the towel)
    follows a live rig until ``stop`` (a ``threading.Event``) is set or ``options.duration_s``
    passed (:func:`replay.live.run_live`); rerun goes to ``options.rrd`` and/or a served web
    viewer. ``on_start(message)`` is told where the session listens and the viewer's URL.
    Returns the :class:`replay.live.LiveReport`."""
    from teleop_aog.recorder.session import listen_endpoints, open_session
    from teleop_aog.replay.live import check_options, run_live
    from teleop_aog.robot.sim import SimConfig
    from teleop_aog.robot.sim_process import ProcessBaxter

    check_options(options)
    name = _garment_name(garment, "towel")
    session = open_session(options.zenoh, listen_default=True)
    log = None
    try:
        if options.rrd is not None or options.serve:
            from teleop_aog.viewer.rerun_log import ReplayLog

            log = ReplayLog(options.rrd, app_id="teleop-aog live", serve=options.serve)
        with ProcessBaxter(SimConfig(garment=name, dt=options.dt, nodes=options.nodes)) as driver:
            if on_start is not None:
                where = ", ".join(listen_endpoints(options.zenoh, listen_default=True)) or "its --connect endpoints"
                viewer = f"; rerun web viewer: {log.url}" if log is not None and log.url else ""
                on_start(f"following {options.rig or 'the first rig heard'} on {where} "
                         f"({options.clutch} clutch){viewer}; Ctrl-C stops")
            report = run_live(options, driver, stop, session=session, log=log)
    finally:
        session.close()
        if log is not None:
            log.close()
    if log is not None:
        report.rrd = None if options.rrd is None else str(options.rrd)
        report.viewer = log.url
    return report


def format_replay(report) -> str:
    """What ``teleop replay`` prints for a report of :func:`replay_source`: a model's per-action
    table or a recording's summary, then the rerun recording's path if one was written."""
    text = report.table() if hasattr(report, "table") else report.summary()
    return text + (f"\nrerun recording: {report.rrd}" if report.rrd else "")
