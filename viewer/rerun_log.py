"""Everything replay and inspection log to rerun, through one object: :class:`ReplayLog`.

A :class:`ReplayLog` wraps one ``rr.RecordingStream`` (no global rerun state) and sends it to a
``.rrd`` file, a loopback web viewer it starts (:class:`WebViewer`), a running viewer, or
several of these at once. Bulk data (joint trajectories, cloth meshes, poses, series) goes
through ``send_columns``: one call per entity, never one ``log`` per sample.

Timelines: ``sim_time`` (duration, seconds of simulated or recorded time; the viewer opens on
it) and ``step`` (sequence: the simulation step, ``round(sim_time * step_hz)``, so every
stream agrees on it).

Entity layout (``world`` is the pybullet world, or the table or garment frame of a recording
or a model; +z up):

=============================== ==========================================================
``world/robot/baxter/...``      Baxter's links with their real meshes (URDF, static)
``world/robot/joints/<joint>``  the joint's transform (named frames parent -> child link)
``world/cloth``                 the garment's mesh over time, coloured by part
``world/...``                   paths, points, poses, Gaussian ellipses (caller-chosen names)
``plots/joints/{position,velocity}/<joint>``  joint angles (rad) and velocities (rad/s)
``plots/<name>``                any other series (metrics such as R)
``aog``                         the And-Or-Graph as a tree with fixed positions
``actions``                     the current action, as text log lines
=============================== ==========================================================

Every recording carries a blueprint (:meth:`ReplayLog.layout`) built from what was logged:
the world from the operator's side (:data:`VIEW_OPERATOR`) and from above
(:data:`VIEW_ABOVE`), the AOG (:data:`VIEW_AOG`), one time-series view per plot group, and
the text logs and documents. Text labels of points, ellipses and arrows are logged hidden
(``LogConfig.show_labels``); the viewer's selection panel switches them on per entity.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import rerun as rr

from teleop_aog.utils.child_process import ChildProcess
from teleop_aog.utils.ports import free_port
from teleop_aog.viewer.errors import ViewerError

#: Baxter's links the operator view keeps in sight (names ending so, both arms), with the
#: robot's column: the shoulders and elbows, as at zero joints.
ARM_LINKS = ("_upper_shoulder", "_lower_shoulder", "_upper_elbow", "_lower_elbow")
SIM_TIME = "sim_time"
STEP = "step"
ROBOT_PREFIX = "world/robot"
JOINTS = "world/robot/joints"

#: Names of the blueprint's views (what a user sees in each view's title bar).
VIEW_OPERATOR = "operator view"
VIEW_ABOVE = "from above"
VIEW_AOG = "AOG"

#: The window the layout's 3D eyes are fitted for, CSS px: 1600 x 900 less the viewer's top bar
#: and its collapsed time panel. The eye's vertical field of view is fixed, so a window of
#: another shape shows more (taller) or less (narrower) around the work.
VIEWPORT = (1600.0, 770.0)
#: Vertical field of view of rerun's 3D eye, rad: the eye distance is chosen so what is framed fits it.
FOV_Y = np.radians(55.0)
#: Graph-view units between tree levels of a drawn AOG, and the least between neighbouring leaves.
AOG_SPACING = (60.0, 80.0)
#: Width of one character of a graph node's label, graph-view units (rerun 0.41 draws 18
#: characters about 137 units wide); with :data:`LABEL_PAD` it sets the leaf spacing.
LABEL_CHAR = 7.8
LABEL_PAD = 18.0

_KIND_COLORS = {"and": (25, 103, 210), "or": (194, 110, 0), "terminal": (50, 50, 50)}
_CURRENT_COLOR = (217, 48, 37)
_DONE_COLOR = (24, 128, 56)
_OFF_PATH_COLOR = (160, 160, 160)


@dataclass(frozen=True)
class LogConfig:
    """How :class:`ReplayLog` stamps and draws things.

    Attributes
    ----------
    step_hz
        Simulation steps per second: ``step = round(sim_time * step_hz)``.
    cloth_color
        RGBA of a garment mesh logged without vertex colours.
    path_radius
        Line radius of paths, m.
    line_width
        Width of ellipse outlines and arrows, UI points (the same on screen at any zoom).
    show_labels
        Whether text labels of points, ellipses and arrows show when the recording opens.
    """

    step_hz: float = 240.0
    cloth_color: tuple[int, int, int, int] = (70, 130, 200, 255)
    path_radius: float = 0.003
    line_width: float = 2.0
    show_labels: bool = False


@dataclass(frozen=True)
class Framing:
    """What the 3D views look at, in the ``world`` entity's frame (+z up), m.

    Attributes
    ----------
    center
        (3,) the middle of the work: the garment on the table.
    size
        (2,) the work's extent along world x and y; the view from above fits it.
    toward_operator
        (2,) horizontal direction from ``center`` to the operator: across the table from the
        robot, or where the demonstrator stood.
    include
        (K, 3) further points the operator view keeps in sight (the robot, the hands).
    floor_z
        Height of the floor grid in the operator view; None draws no grid.
    above
        (K, 3) further points the view from above keeps in sight with its margin (the table
        top's corners, the garment's outline as it lies).
    """

    center: tuple[float, float, float]
    size: tuple[float, float]
    toward_operator: tuple[float, float]
    include: tuple[tuple[float, float, float], ...] = ()
    floor_z: float | None = None
    above: tuple[tuple[float, float, float], ...] = ()


@dataclass(frozen=True)
class Eye:
    """A 3D view's camera: ``position`` and ``look_target`` (3,) m, ``up`` (3,) unit."""

    position: tuple[float, float, float]
    look_target: tuple[float, float, float]
    up: tuple[float, float, float]


def _unit_xy(v) -> np.ndarray:
    d = np.asarray(v, dtype=np.float64)[:2]
    n = np.linalg.norm(d)
    if not n > 0:
        raise ViewerError(f"rerun log: framing: toward_operator must be a non-zero direction, got {tuple(v)}")
    return d / n


def _corners(framing: Framing) -> np.ndarray:
    cx, cy, cz = framing.center
    hx, hy = np.asarray(framing.size, dtype=np.float64) / 2
    return np.array([[cx + sx * hx, cy + sy * hy, cz] for sx in (-1, 1) for sy in (-1, 1)])


def fit_eye(points, direction, up, *, aspect: float = 16 / 9, margin: float = 1.08) -> Eye:
    """The nearest eye looking along ``-direction`` that sees every point.

    The look target is moved so the points' extents across and up the picture are centred;
    then, with ``t_y = tan(FOV_Y / 2) / margin`` and ``t_x = aspect * t_y``, a point at ``q``
    from the target (``q_r``, ``q_u``, ``q_f`` along the eye's right, up and forward axes)
    needs the distance ``d >= |q_r| / t_x - q_f`` and ``d >= |q_u| / t_y - q_f``; the eye
    sits at the largest such ``d``.

    Parameters
    ----------
    points
        (K, 3) what must be in the picture, m.
    direction
        (3,) from the target toward the eye.
    up
        (3,) the picture's up, not parallel to ``direction``.
    aspect
        The view's width over its height.
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    back = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
    forward = -back
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    right /= np.linalg.norm(right)
    up_axis = np.cross(right, forward)
    target = 0.5 * (points.min(axis=0) + points.max(axis=0))
    q = points - target
    for axis in (right, up_axis):  # centre the extents across and up the picture
        target = target + axis * 0.5 * (np.min(q @ axis) + np.max(q @ axis))
    q = points - target
    ty = np.tan(FOV_Y / 2) / margin
    tx = aspect * ty
    d = float(np.max(np.maximum(np.abs(q @ right) / tx, np.abs(q @ up_axis) / ty) - q @ forward))
    d = max(d, 1e-3)
    return Eye(tuple((target + back * d).tolist()), tuple(target.tolist()), tuple(up_axis.tolist()))


def operator_eye(framing: Framing, *, elevation_deg: float = 35.0, aspect: float = 16 / 9, margin: float = 1.15) -> Eye:
    """The operator view: from the operator's side, ``elevation_deg`` above the horizontal,
    the nearest eye that sees the work's corners and ``include`` with ``margin`` (:func:`fit_eye`)."""
    points = np.vstack([_corners(framing)] + ([np.asarray(framing.include, dtype=np.float64)] if framing.include else []))
    el = np.radians(elevation_deg)
    d = _unit_xy(framing.toward_operator)
    back = [d[0] * np.cos(el), d[1] * np.cos(el), np.sin(el)]
    eye = fit_eye(points, back, [0.0, 0.0, 1.0], aspect=aspect, margin=margin)
    return Eye(eye.position, eye.look_target, (0.0, 0.0, 1.0))


def above_eye(framing: Framing, *, aspect: float = 16 / 10, margin: float = 1.35) -> Eye:
    """The view from above: straight down on the work, the operator's side at the bottom of the
    picture, the nearest eye that sees the work's corners and ``above`` with ``margin`` (room
    for what is lifted off the table, which the perspective enlarges) (:func:`fit_eye`)."""
    away = -_unit_xy(framing.toward_operator)
    points = np.vstack([_corners(framing)] + ([np.asarray(framing.above, dtype=np.float64).reshape(-1, 3)]
                                              if framing.above else []))
    return fit_eye(points, [0.0, 0.0, 1.0], [away[0], away[1], 0.0], aspect=aspect, margin=margin)


def in_view(eye: Eye, points, *, aspect: float) -> np.ndarray:
    """Where ``points`` (K, 3) fall in ``eye``'s picture of width over height ``aspect``:
    (K, 2) across and up, -1..1 from edge to edge (beyond: outside); points behind the eye
    get inf. The inverse of :func:`fit_eye` (margin 1 puts the farthest point on an edge)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    position, target = np.asarray(eye.position), np.asarray(eye.look_target)
    forward = (target - position) / np.linalg.norm(target - position)
    right = np.cross(forward, np.asarray(eye.up, dtype=np.float64))
    right /= np.linalg.norm(right)
    up_axis = np.cross(right, forward)
    q = points - position
    depth = q @ forward
    ty = np.tan(FOV_Y / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.stack([(q @ right) / (depth * aspect * ty), (q @ up_axis) / (depth * ty)], axis=1)
    out[depth <= 0] = np.inf
    return out


@dataclass(frozen=True)
class TreeNode:
    """One node of a tree drawn in the graph view (:meth:`ReplayLog.log_aog`).

    ``x``, ``y`` in layout units: one unit per leaf across, one per level down (the root at
    y = 0). ``kind`` is ``and``, ``or`` or ``terminal``; ``parent`` the parent's id (None for
    the root).
    """

    id: str
    label: str
    kind: str
    x: float
    y: float
    parent: str | None = None


class WebViewer:
    """The rerun web viewer and its gRPC proxy, served on loopback by the rerun CLI.

    The SDK's own ``serve_grpc``/``serve_web_viewer`` listen on every interface; the CLI takes
    ``--bind``, so the server runs as a child process (:class:`utils.child_process.ChildProcess`)
    bound to 127.0.0.1.

    Parameters
    ----------
    sources
        ``.rrd`` files the server serves to every viewer that connects (none: it waits for a
        logging SDK on :attr:`grpc_url`).

    Attributes
    ----------
    grpc_url
        Where logging SDKs connect (``rerun+http://127.0.0.1:PORT/proxy``).
    url
        What a browser opens.
    """

    def __init__(self, *, bind: str = "127.0.0.1", timeout_s: float = 20.0, sources: Sequence[Path] = ()) -> None:
        import rerun_cli

        grpc_port, web_port = free_port(bind), free_port(bind)
        binary = Path(rerun_cli.__file__).parent / "rerun"
        self._child = ChildProcess([binary, "--serve-web", "--bind", bind, "--port", str(grpc_port),
                                    "--web-viewer-port", str(web_port), "--hide-welcome-screen", *map(str, sources)])
        self.grpc_url = f"rerun+http://{bind}:{grpc_port}/proxy"
        self.url = f"http://{bind}:{web_port}/?url=rerun%2Bhttp%3A%2F%2F{bind}%3A{grpc_port}%2Fproxy"
        try:
            _wait_listening(bind, grpc_port, self._child, timeout_s)
            _wait_listening(bind, web_port, self._child, timeout_s)
        except BaseException:
            self.close()
            raise

    @property
    def pid(self) -> int:
        return self._child.pid

    @property
    def running(self) -> bool:
        """Whether the server process is still up."""
        return self._child.running

    def close(self) -> None:
        """Stop the server and reap it (idempotent)."""
        self._child.stop()


def _wait_listening(host: str, port: int, child: ChildProcess, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not child.running:
            raise ViewerError(f"rerun web viewer exited at start (code {child.returncode})")
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise ViewerError(f"rerun web viewer: nothing listening on {host}:{port} after {timeout_s:.0f} s")


@dataclass
class _Logged:
    """What has been logged, for the layout: top-level entities, plot groups (parent of each
    scalar series, with its series count), text entities by view kind, graph extents."""

    roots: set[str] = field(default_factory=set)
    series: dict[str, int] = field(default_factory=dict)
    texts: dict[str, set[str]] = field(default_factory=lambda: {"log": set(), "document": set()})
    graphs: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    images: set[str] = field(default_factory=set)
    timed: bool = False

    def key(self) -> tuple:
        return (tuple(sorted(self.roots)), tuple(sorted(self.series.items())),
                tuple(sorted((k, tuple(sorted(v))) for k, v in self.texts.items())), tuple(sorted(self.graphs.items())),
                tuple(sorted(self.images)), self.timed)


class ReplayLog:
    """One rerun recording: robot, cloth, paths, Gaussians, AOG, actions and series.

    Parameters
    ----------
    path
        ``.rrd`` file to write (parent directories are created), or None.
    app_id
        Rerun application id (groups recordings in the viewer).
    serve
        Start a loopback web viewer (:class:`WebViewer`) and stream to it; its URL is
        :attr:`url`. It keeps running after :meth:`close` (so the user can look) until
        :meth:`stop_viewer` or the end of the process; with a ``path`` too, the file is
        finished by :meth:`stop_viewer`.
    connect
        gRPC URL of a running viewer to stream to (``rerun+http://127.0.0.1:9876/proxy``).
    config
        Timeline and drawing settings.
    streamed
        The data comes in many small batches (a live run): the finished file's chunks are
        merged (:meth:`_compact`) so that a viewer opens it quickly.

    Use as a context manager, or call :meth:`close`: the file is complete only after it.
    Every method takes its times explicitly and leaves the stream's sticky time cleared
    (``reset_time``); log an entity either static (a model) or timed (a replay), not both:
    rerun lets static data win. The layout goes out on :meth:`close`; a live stream sends it
    earlier with :meth:`send_layout` (again whenever new kinds of data have arrived).
    """

    def __init__(self, path: str | Path | None, *, app_id: str = "teleop-aog", serve: bool = False,
                 connect: str | None = None, config: LogConfig | None = None, streamed: bool = False) -> None:
        if path is None and not serve and connect is None:
            raise ViewerError("rerun log: nowhere to send it (give a path, serve or connect)")
        self.config = config or LogConfig()
        self.path = Path(path) if path is not None else None
        self.streamed = streamed
        self.viewer = WebViewer() if serve else None
        self.url = self.viewer.url if self.viewer else None
        self.recording = rr.RecordingStream(app_id)
        try:
            self.recording.set_sinks(*self._sinks(connect))
        except BaseException:
            self.stop_viewer()
            raise
        self.recording.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._urdf: rr.urdf.UrdfTree | None = None
        self._robot_points: np.ndarray = np.zeros((0, 3))
        self._framing: Framing | None = None
        self._closed = False
        self._logged = _Logged()
        self._sent: tuple | None = None  # the _Logged key and framing of the last layout sent

    def _sinks(self, connect: str | None) -> list:
        sinks = []
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(self.path)))
        if self.viewer is not None:
            sinks.append(rr.GrpcSink(self.viewer.grpc_url))
        if connect is not None:
            sinks.append(rr.GrpcSink(connect))
        return sinks

    def __enter__(self) -> ReplayLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Send the layout if it changed, flush everything and finish the file (idempotent).
        A served viewer keeps running until :meth:`stop_viewer` (so the user can look at it)."""
        if self._closed:
            return
        self._closed = True
        if self._sent != self._layout_key():
            self.send_layout()
        self.recording.flush()
        if self.viewer is None:
            self.recording.disconnect()
            self._compact()

    def stop_viewer(self) -> None:
        """Stop the served web viewer, if any."""
        if self.viewer is not None:
            self.recording.disconnect()
            self.viewer.close()
            if self._closed:
                self._compact()

    def _compact(self) -> None:
        """A ``streamed`` log's file, finished, rewritten with its chunks merged (``rerun rrd
        optimize``): a live run sends thousands of small batches, which the web viewer ingests
        so slowly on a software renderer that a 22 s run had not loaded after 4 minutes; merged
        (about 25 times fewer chunks) it opens like a replay's. If that fails the file stays as
        it was, complete, and a warning says so."""
        if not self.streamed or self.path is None or not self.path.is_file():
            return
        merged = self.path.with_name(self.path.name + ".optimizing")
        try:
            done = subprocess.run([sys.executable, "-m", "rerun", "rrd", "optimize", str(self.path), "-o", str(merged)],
                                  capture_output=True, text=True, timeout=300)
            if done.returncode == 0 and merged.is_file():
                os.replace(merged, self.path)
                return
            reason = (done.stderr.strip().splitlines() or [f"exit {done.returncode}"])[-1]
        except (OSError, subprocess.SubprocessError) as exc:
            reason = str(exc)
        merged.unlink(missing_ok=True)
        print(f"teleop: warning: {self.path}: its chunks were not merged ({reason}); the file is complete, "
              "only slower to open", file=sys.stderr, flush=True)

    # ---- layout -----------------------------------------------------------------------------

    def frame(self, framing: Framing) -> None:
        """Say what the 3D views look at (:class:`Framing`); the robot, once logged (its
        column from the base to the highest link), is kept in the operator view too."""
        _unit_xy(framing.toward_operator)
        self._framing = framing

    def send_layout(self) -> None:
        """Send :meth:`layout` now, as the viewer's active and default blueprint."""
        self.recording.send_blueprint(self.layout(), make_active=True, make_default=True)
        self._sent = self._layout_key()

    def _layout_key(self) -> tuple:
        return (self._logged.key(), self._framing, len(self._robot_points))

    def layout(self):
        """The blueprint for what was logged.

        Left (3/5 of the width), the operator view above the AOG (4:3); right, the view from
        above, the plots in tabs (metrics and other groups first, then the joints), the camera
        images in tabs (if any) and the text logs and documents in tabs (5:3:3, or 5:3:3:3). Each 3D eye is fitted to its view's shape in a
        :data:`VIEWPORT`-sized window. The time panel opens on ``sim_time``, in seconds
        (hidden for static data).
        """
        import rerun.blueprint as rrb

        graphs, plots, texts = self._graph_views(), self._plot_views(), self._text_views()
        images = [rrb.Spatial2DView(origin=f"/{e}", name=e.split("/")[-1]) for e in sorted(self._logged.images)]
        rest = ([rrb.Tabs(*plots)] if plots else []) + ([rrb.Tabs(*images)] if images else []) + \
            ([rrb.Tabs(*texts)] if texts else [])
        if "world" in self._logged.roots:
            framed = self._framing is not None
            left_shares, right_shares = [4] + [3] * len(graphs), [5] * framed + [3] * len(rest)
            width = 3 / 5 if right_shares else 1.0
            operator, above = self._world_views(_aspect(width, 4 / sum(left_shares)),
                                                _aspect(2 / 5, 5 / max(sum(right_shares), 1)))
            left, right = [operator] + graphs, [above] * framed + rest
        else:
            left, right = (graphs, rest) if graphs else (rest[:1], rest[1:])
            left_shares, right_shares = [1] * len(left), [1] * len(right)
        parts = [rrb.Vertical(*left, row_shares=left_shares)] if left else []
        if right:
            parts.append(rrb.Vertical(*right, row_shares=right_shares))
        time_state = "collapsed" if self._logged.timed else "hidden"
        return rrb.Blueprint(rrb.Horizontal(*parts, column_shares=[3, 2][: len(parts)]),
                             rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                             rrb.TimePanel(state=time_state, timeline=SIM_TIME))

    def _framing_with_robot(self) -> Framing | None:
        f = self._framing
        if f is None or not len(self._robot_points):
            return f
        include = tuple(map(tuple, f.include)) + tuple(map(tuple, self._robot_points))
        return Framing(f.center, f.size, f.toward_operator, include, f.floor_z, f.above)

    def _world_views(self, operator_aspect: float, above_aspect: float) -> tuple:
        """The operator view and, with a framing, the view from above (else None), their eyes
        fitted to views of these width-to-height ratios."""
        import rerun.blueprint as rrb

        framing = self._framing_with_robot()
        if framing is None:
            return rrb.Spatial3DView(origin="/world", name=VIEW_OPERATOR), None
        op, up = operator_eye(framing, aspect=operator_aspect), above_eye(framing, aspect=above_aspect)
        grid = (rrb.LineGrid3D(visible=True, plane=rr.components.Plane3D.XY.with_distance(framing.floor_z))
                if framing.floor_z is not None else rrb.LineGrid3D(visible=False))
        return (
            rrb.Spatial3DView(origin="/world", name=VIEW_OPERATOR, line_grid=grid,
                              eye_controls=rrb.EyeControls3D(position=op.position, look_target=op.look_target, eye_up=op.up)),
            rrb.Spatial3DView(origin="/world", name=VIEW_ABOVE, contents=["+ $origin/**", f"- /{ROBOT_PREFIX}/baxter/**"],
                              line_grid=rrb.LineGrid3D(visible=False),
                              eye_controls=rrb.EyeControls3D(position=up.position, look_target=up.look_target, eye_up=up.up)),
        )

    def _graph_views(self) -> list:
        import rerun.blueprint as rrb
        import rerun.blueprint.archetypes as rba

        views = []
        for entity, (x0, y0, x1, y1, mx) in sorted(self._logged.graphs.items()):
            my = 0.5 * AOG_SPACING[1]
            views.append(rrb.GraphView(
                origin=f"/{entity}", name=VIEW_AOG if entity == "aog" else entity,
                visual_bounds=rrb.VisualBounds2D(x_range=[x0 - mx, x1 + mx], y_range=[y0 - my, y1 + my]),
                force_link=rba.ForceLink(enabled=False), force_many_body=rba.ForceManyBody(enabled=False),
                force_position=rba.ForcePosition(enabled=False), force_collision_radius=rba.ForceCollisionRadius(enabled=False),
                force_center=rba.ForceCenter(enabled=False)))
        return views

    def _plot_views(self) -> list:
        import rerun.blueprint as rrb

        def view(parent: str):
            legend = rrb.PlotLegend(visible=self._logged.series[parent] <= 8)
            return rrb.TimeSeriesView(origin=f"/{parent}", name=parent.removeprefix("plots/").replace("/", " "),
                                      plot_legend=legend)

        joints = [view(p) for p in sorted(self._logged.series) if p.startswith("plots/joints/")]
        others = [view(p) for p in sorted(self._logged.series) if not p.startswith("plots/joints/")]
        return others + joints

    def _text_views(self) -> list:
        import rerun.blueprint as rrb
        from rerun.blueprint.encodings import TextLogColumn

        columns = rrb.TextLogColumns(text_log_columns=[TextLogColumn("EntityPath", visible=False), TextLogColumn("LogLevel"),
                                                       TextLogColumn("Body")])
        texts = [rrb.TextLogView(origin=f"/{e}", name=e, columns=columns) for e in sorted(self._logged.texts["log"])]
        return texts + [rrb.TextDocumentView(origin=f"/{e}", name=e) for e in sorted(self._logged.texts["document"])]

    def log_images(self, entity: str, times_s, jpegs: Sequence[bytes], media_types: Sequence[str] | None = None) -> None:
        """Encoded pictures (a camera's frames; JPEG unless ``media_types`` says otherwise, one
        each) at ``times_s`` (T,), s of the timeline; shown in a 2D view of their own, named
        after the entity's last part."""
        self._logged.images.add(entity.strip("/"))
        types = list(media_types) if media_types is not None else ["image/jpeg"] * len(jpegs)
        self._send(entity, np.asarray(times_s, dtype=np.float64), rr.EncodedImage.columns(blob=list(jpegs), media_type=types))

    def _note(self, entity: str, *, timed: bool = False) -> None:
        path = entity.strip("/")
        self._logged.roots.add(path.split("/")[0])
        self._logged.timed |= timed
        if path.startswith("plots/"):
            parent = path.rsplit("/", 1)[0]
            self._logged.series[parent] = self._logged.series.get(parent, 0) + 1

    # ---- time -----------------------------------------------------------------------------

    def _indexes(self, times_s: np.ndarray) -> list[rr.TimeColumn]:
        steps = np.round(times_s * self.config.step_hz).astype(np.int64)
        return [rr.TimeColumn(SIM_TIME, duration=times_s), rr.TimeColumn(STEP, sequence=steps)]

    def _at(self, time_s: float) -> None:
        self.recording.set_time(SIM_TIME, duration=float(time_s))
        self.recording.set_time(STEP, sequence=int(round(time_s * self.config.step_hz)))

    def _send(self, entity: str, times_s, columns) -> None:
        self._note(entity, timed=True)
        self.recording.send_columns(entity, indexes=self._indexes(times_s), columns=columns)

    # ---- robot ----------------------------------------------------------------------------

    def log_robot_model(self, urdf: str | Path | None = None, *, base_position=(0.0, 0.0, 0.0)) -> rr.urdf.UrdfTree:
        """Log Baxter's links with their meshes (static).

        Parameters
        ----------
        urdf
            A URDF whose meshes rerun reads; default :func:`replay.meshes.rerun_urdf`.
        base_position
            (3,) where the URDF's root link sits in ``world``, m (pybullet's base position).
        """
        if urdf is None:
            from teleop_aog.viewer.meshes import rerun_urdf

            urdf = rerun_urdf()
        self._note(ROBOT_PREFIX)
        self.recording.log_file_from_path(Path(urdf), entity_path_prefix=ROBOT_PREFIX, static=True)
        self._urdf = rr.urdf.UrdfTree.from_file_path(Path(urdf), ROBOT_PREFIX)
        root = self._urdf.root_link().name
        # The URDF's frames are named after its links; hang its root on the world entity.
        self.recording.log(ROBOT_PREFIX, rr.Transform3D(translation=base_position, parent_frame="tf#/world",
                                                        child_frame=root), static=True)
        base = np.asarray(base_position, dtype=np.float64)
        origins = _link_origin_map(self._urdf)
        top = max(p[2] for p in origins.values())
        arms = [base + origins[name] for name in origins if name.endswith(ARM_LINKS)]
        # kept in the operator view: its column, base to head, and both arms' shoulders and
        # upper arms (as at zero joints: the arms' reach sideways); the hands come with the framing
        self._robot_points = np.array([base, base + [0.0, 0.0, top], *arms])
        return self._urdf

    def log_joint_positions(self, times_s, names: Sequence[str], positions, velocities=None) -> None:
        """Joint motion: link transforms that move the meshes, plus angle and velocity series.

        Parameters
        ----------
        times_s
            (T,) sample times, s, increasing.
        names
            (J,) URDF joint names (e.g. ``left_s0``). Joints that mimic one of them (the
            gripper's second finger) follow it.
        positions
            (T, J) joint positions, rad (revolute) or m (prismatic).
        velocities
            (T, J) joint velocities (e.g. ruckig's), rad/s; default: finite differences of
            ``positions``.
        """
        if self._urdf is None:
            raise ViewerError("rerun log: call log_robot_model() before log_joint_positions()")
        times_s = _times(times_s)
        positions = np.asarray(positions, dtype=np.float64)
        if positions.shape != (len(times_s), len(names)):
            raise ViewerError(f"rerun log: joint positions: expected shape ({len(times_s)}, {len(names)}), "
                              f"got {positions.shape}")
        if velocities is None:
            velocities = _velocities(times_s, positions)
        velocities = np.asarray(velocities, dtype=np.float64)
        if velocities.shape != positions.shape:
            raise ViewerError(f"rerun log: joint velocities: expected shape {positions.shape}, got {velocities.shape}")
        for j, name in enumerate(names):
            joint = self._urdf.get_joint_by_name(name)
            if joint is None:
                raise ViewerError(f"rerun log: joint {name!r} is not in the robot's URDF")
            self._send(f"{JOINTS}/{name}", times_s, joint.compute_transform_columns(positions[:, j], clamp=False))
            self._send(f"plots/joints/position/{name}", times_s, rr.Scalars.columns(scalars=positions[:, j]))
            self._send(f"plots/joints/velocity/{name}", times_s, rr.Scalars.columns(scalars=velocities[:, j]))
        for mimic, driver, multiplier, offset in self._mimics(names):
            values = multiplier * positions[:, list(names).index(driver)] + offset
            self._send(f"{JOINTS}/{mimic.name}", times_s, mimic.compute_transform_columns(values, clamp=False))

    def _mimics(self, names: Sequence[str]):
        for joint in self._urdf.joints():
            m = joint.mimic
            if m is not None and m.joint in names and joint.name not in names:
                yield joint, m.joint, m.multiplier, m.offset

    # ---- scene ----------------------------------------------------------------------------

    def log_cloth(self, times_s, vertices, triangles, *, vertex_colors=None, entity: str = "world/cloth") -> None:
        """The garment mesh over time (topology and colours static, vertices and normals per frame).

        Parameters
        ----------
        times_s
            (T,) frame times, s.
        vertices
            (T, N, 3) vertex positions in the world frame, m.
        triangles
            (M, 3) vertex indices, the same for every frame.
        vertex_colors
            (N, 3) or (N, 4) colours, 0-255 (e.g. by garment part); default one colour,
            ``LogConfig.cloth_color``.
        """
        times_s = _times(times_s)
        vertices = np.asarray(vertices, dtype=np.float32)
        triangles = np.asarray(triangles, dtype=np.uint32)
        if vertices.ndim != 3 or vertices.shape[0] != len(times_s) or vertices.shape[2] != 3:
            raise ViewerError(f"rerun log: cloth vertices: expected shape ({len(times_s)}, N, 3), got {vertices.shape}")
        if triangles.ndim != 2 or triangles.shape[1] != 3 or (triangles.size and triangles.max() >= vertices.shape[1]):
            raise ViewerError(f"rerun log: cloth triangles: expected (M, 3) indices < {vertices.shape[1]}")
        n = vertices.shape[1]
        if vertex_colors is None:
            topology = rr.Mesh3D.from_fields(triangle_indices=triangles, albedo_factor=self.config.cloth_color)
        else:
            vertex_colors = np.asarray(vertex_colors, dtype=np.uint8)
            if vertex_colors.ndim != 2 or vertex_colors.shape[0] != n or vertex_colors.shape[1] not in (3, 4):
                raise ViewerError(f"rerun log: cloth colours: expected shape ({n}, 3) or ({n}, 4), got {vertex_colors.shape}")
            topology = rr.Mesh3D.from_fields(triangle_indices=triangles, vertex_colors=vertex_colors)
        self.recording.log(entity, topology, static=True)
        normals = vertex_normals(vertices, triangles)
        columns = rr.Mesh3D.columns(vertex_positions=vertices.reshape(-1, 3),
                                    vertex_normals=normals.reshape(-1, 3)).partition([n] * len(times_s))
        self._send(entity, times_s, columns)

    def log_path(self, entity: str, times_s, points, *, color=None) -> None:
        """A path: the whole line (shown from its first sample on) and a moving point.

        Parameters
        ----------
        entity
            e.g. ``world/paths/left_gripper``; the line goes to ``<entity>/line``, the point
            to ``<entity>/now``.
        times_s
            (T,) sample times, s.
        points
            (T, 3) positions, m.
        """
        times_s = _times(times_s)
        points = np.asarray(points, dtype=np.float32)
        if points.shape != (len(times_s), 3):
            raise ViewerError(f"rerun log: path {entity}: expected shape ({len(times_s)}, 3), got {points.shape}")
        if len(times_s) == 0:
            return
        self._at(times_s[0])
        self.recording.log(f"{entity}/line", rr.LineStrips3D([points], radii=self.config.path_radius, colors=color))
        self.recording.reset_time()
        self._send(f"{entity}/now", times_s,
                   rr.Points3D.columns(positions=points).partition([1] * len(times_s)))
        if color is not None:
            self.recording.log(f"{entity}/now", rr.Points3D.from_fields(colors=[color], radii=[0.01]), static=True)

    def log_poses(self, entity: str, times_s, positions, quaternions_xyzw, *, axis_length: float = 0.1) -> None:
        """A moving frame (head, hand): its transform per sample, drawn as axes.

        Parameters
        ----------
        positions
            (T, 3) translations of the frame in its parent entity's frame, m.
        quaternions_xyzw
            (T, 4) rotations, scalar last.
        """
        times_s = _times(times_s)
        positions = np.asarray(positions, dtype=np.float64)
        quaternions_xyzw = np.asarray(quaternions_xyzw, dtype=np.float64)
        if positions.shape != (len(times_s), 3) or quaternions_xyzw.shape != (len(times_s), 4):
            raise ViewerError(f"rerun log: poses {entity}: expected (T, 3) and (T, 4) for T={len(times_s)}, "
                              f"got {positions.shape} and {quaternions_xyzw.shape}")
        self.recording.log(entity, rr.TransformAxes3D(axis_length), static=True)
        self._send(entity, times_s, rr.Transform3D.columns(translation=positions, quaternion=quaternions_xyzw))

    def log_line(self, entity: str, points, *, color=None, radius: float | None = None,
                 time_s: float | None = None) -> None:
        """One polyline (an outline, a mean trajectory), static unless ``time_s`` is given.

        Parameters
        ----------
        points
            (n, 3) vertices, m.
        """
        points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        strip = rr.LineStrips3D([points], colors=color, radii=radius or self.config.path_radius)
        self._static_or_at(entity, strip, time_s)

    def log_box(self, entity: str, center, half_size, *, color=(180, 160, 130, 255)) -> None:
        """A static solid box (the table), centre and half extents in m."""
        self._static_or_at(entity, rr.Boxes3D(centers=[center], half_sizes=[half_size], colors=[color],
                                              fill_mode=rr.components.FillMode.Solid), None)

    def log_points(self, entity: str, points, *, labels: Sequence[str] | None = None, color=None,
                   radius: float = 0.01, time_s: float | None = None) -> None:
        """A few labelled points (keypoints, grasp points), static unless ``time_s`` is given;
        ``color`` one colour or one per point."""
        points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        self._static_or_at(entity, rr.Points3D(points, labels=labels, colors=color, radii=radius,
                                               show_labels=self.config.show_labels), time_s)

    def log_gaussians(self, entity: str, means, covs, *, labels: Sequence[str] | None = None, color=None,
                      n_sigma: float = 2.0, plane=None, time_s: float | None = None) -> None:
        """2-D Gaussians (the paper's Eq. 13) as ellipses: their ``n_sigma`` contours as closed lines.

        Parameters
        ----------
        means
            (K, 2) centres in the plane, m.
        covs
            (K, 2, 2) covariances, m^2.
        color
            One colour or one per Gaussian.
        plane
            Maps the plane's points ``(x, y, 0)`` into the entity's frame (anything with an
            ``apply`` taking (n, 3) points, e.g. a ``scipy`` RigidTransform: world from garment,
            lifted above the table); default: the entity's own z = 0 plane.
        """
        outlines = ellipse_outlines(means, covs, n_sigma)
        if plane is not None:
            outlines = np.stack([plane.apply(o) for o in outlines]) if len(outlines) else outlines
        strips = rr.LineStrips3D(outlines.astype(np.float32), colors=color, labels=labels,
                                 radii=rr.Radius.ui_points(self.config.line_width), show_labels=self.config.show_labels)
        self._static_or_at(entity, strips, time_s)

    def log_arrows(self, entity: str, origins, vectors, *, labels: Sequence[str] | None = None, color=None,
                   time_s: float | None = None) -> None:
        """Arrows (a grasp point to where it was laid down), static unless ``time_s`` is given.

        Parameters
        ----------
        origins, vectors
            (K, 3) tails and tail-to-head vectors, m.
        """
        origins = np.asarray(origins, dtype=np.float32).reshape(-1, 3)
        vectors = np.asarray(vectors, dtype=np.float32).reshape(-1, 3)
        arrows = rr.Arrows3D(origins=origins, vectors=vectors, colors=color, labels=labels,
                             radii=rr.Radius.ui_points(self.config.line_width), show_labels=self.config.show_labels)
        self._static_or_at(entity, arrows, time_s)

    def log_aog(self, nodes: Sequence[TreeNode], *, path: Collection[str] = (), done: Collection[str] = (),
                current: str | None = None, time_s: float | None = None, entity: str = "aog") -> None:
        """An And-Or-Graph drawn as a tree with fixed positions (no force layout).

        Colours: on a drawing with a ``path``, nodes off it are grey (the branches not
        taken), ``done`` nodes green, ``current`` red and marked ``>``; the rest (and every
        node without a ``path``) by kind: And blue, Or amber, terminals dark.

        Parameters
        ----------
        nodes
            :class:`TreeNode` s, ids unique, every parent among them.
        path
            Ids of the executed parse graph (the chosen branches and their ancestors).
        done
            Ids already executed.
        current
            Id being executed, or None.
        time_s
            When this drawing starts; None logs it static (a model, no timeline).
        """
        ids = [n.id for n in nodes]
        known = set(ids)
        unknown = sorted(({n.parent for n in nodes} - {None} | set(path) | set(done) | ({current} - {None})) - known)
        if unknown or len(known) != len(ids):
            raise ViewerError(f"rerun log: AOG: unknown nodes {unknown}" if unknown else "rerun log: AOG: node ids repeat")
        dx, dy = leaf_spacing(nodes), AOG_SPACING[1]
        positions = np.array([[n.x * dx, n.y * dy] for n in nodes], dtype=np.float32).reshape(-1, 2)
        labels = [f"> {n.label}" if n.id == current else n.label for n in nodes]
        colors = [_node_color(n, path, done, current) for n in nodes]
        graph = [rr.GraphNodes(ids, positions=positions, labels=labels, colors=colors, show_labels=True),
                 rr.GraphEdges([(n.parent, n.id) for n in nodes if n.parent is not None], graph_type="directed")]
        if len(positions):  # the view's bounds: the positions, and half the widest label beyond them
            half_label = 0.5 * (LABEL_CHAR * max(len(x) for x in labels) + LABEL_PAD)
            lo, hi = positions.min(axis=0).tolist(), positions.max(axis=0).tolist()
            self._logged.graphs[entity.strip("/")] = (*lo, *hi, half_label)
        self._static_or_at(entity, graph, time_s)

    def log_action(self, time_s: float, text: str, *, level: str = "INFO", entity: str = "actions") -> None:
        """One line of text at ``time_s`` (the action starting, a skip, a failure)."""
        self._logged.texts["log"].add(entity.strip("/"))
        self._static_or_at(entity, rr.TextLog(text, level=level), time_s)

    def log_document(self, entity: str, text: str, *, media_type: str = "text/markdown") -> None:
        """A static text document (scene info, a model summary)."""
        self._logged.texts["document"].add(entity.strip("/"))
        self._note(entity)
        self.recording.log(entity, rr.TextDocument(text, media_type=media_type), static=True)

    def log_scalars(self, name: str, times_s, values) -> None:
        """A time series ``plots/<name>`` (a metric, a controller input).

        Parameters
        ----------
        times_s
            (T,) sample times, s.
        values
            (T,) values.
        """
        times_s = _times(times_s)
        values = np.asarray(values, dtype=np.float64)
        if values.shape != times_s.shape:
            raise ViewerError(f"rerun log: series {name}: expected {times_s.shape[0]} values, got shape {values.shape}")
        self._send(f"plots/{name}", times_s, rr.Scalars.columns(scalars=values))

    def _static_or_at(self, entity: str, archetypes, time_s: float | None) -> None:
        self._note(entity, timed=time_s is not None)
        if time_s is None:
            self.recording.log(entity, *_as_list(archetypes), static=True)
            return
        self._at(time_s)
        self.recording.log(entity, *_as_list(archetypes))
        self.recording.reset_time()


def leaf_spacing(nodes: Sequence[TreeNode]) -> float:
    """Graph-view units per layout unit across: the least that keeps neighbouring labels on a
    level apart (``LABEL_CHAR`` per character, ``LABEL_PAD`` between), and at least
    ``AOG_SPACING[0]``. The current-node mark (``> ``) is counted on every label."""
    levels: dict[float, list[TreeNode]] = {}
    for n in nodes:
        levels.setdefault(n.y, []).append(n)
    spacing = AOG_SPACING[0]
    for row in levels.values():
        row = sorted(row, key=lambda n: n.x)
        for a, b in zip(row, row[1:]):
            if b.x > a.x:
                width = LABEL_CHAR * (0.5 * (len(a.label) + len(b.label)) + 2) + LABEL_PAD
                spacing = max(spacing, width / (b.x - a.x))
    return spacing


def _aspect(width_share: float, height_share: float) -> float:
    """Width over height of a view taking these shares of a :data:`VIEWPORT` window."""
    return VIEWPORT[0] * width_share / (VIEWPORT[1] * height_share)


def _node_color(node: TreeNode, path: Collection[str], done: Collection[str], current: str | None) -> tuple[int, int, int]:
    if node.id == current:
        return _CURRENT_COLOR
    if node.id in done:
        return _DONE_COLOR
    if path and node.id not in path:
        return _OFF_PATH_COLOR
    return _KIND_COLORS.get(node.kind, _OFF_PATH_COLOR)


def _as_list(x) -> list:
    return list(x) if isinstance(x, list) else [x]


def _times(times_s) -> np.ndarray:
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    if t.size > 1 and np.any(np.diff(t) < 0):
        raise ViewerError("rerun log: sample times must not decrease")
    return t


def _velocities(times_s: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Finite-difference joint velocities (central inside, one-sided at the ends), (T, J)."""
    if len(times_s) < 2:
        return np.zeros_like(positions)
    return np.gradient(positions, times_s, axis=0)


def link_origins(urdf: rr.urdf.UrdfTree) -> np.ndarray:
    """Every link's origin with all joints at zero, in the URDF root's frame, (L, 3) m:
    each joint's ``origin`` (xyz, then roll-pitch-yaw about fixed x, y, z) composed from the
    root down."""
    return np.array(list(_link_origin_map(urdf).values())).reshape(-1, 3)


def _link_origin_map(urdf: rr.urdf.UrdfTree) -> dict[str, np.ndarray]:
    """:func:`link_origins` by link name."""
    from scipy.spatial.transform import RigidTransform, Rotation

    by_parent: dict[str, list] = {}
    for joint in urdf.joints():
        by_parent.setdefault(joint.parent_link, []).append(joint)
    poses = {urdf.root_link().name: RigidTransform.identity()}
    stack = [urdf.root_link().name]
    while stack:
        link = stack.pop()
        for joint in by_parent.get(link, []):
            step = RigidTransform.from_components(joint.origin_xyz, Rotation.from_euler("xyz", joint.origin_rpy))
            poses[joint.child_link] = poses[link] * step
            stack.append(joint.child_link)
    return {name: np.asarray(p.translation, dtype=np.float64) for name, p in poses.items()}


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals of every frame.

    Parameters
    ----------
    vertices
        (T, N, 3) positions.
    triangles
        (M, 3) indices.

    Returns
    -------
    numpy.ndarray
        (T, N, 3) float32; a vertex in no triangle gets +z.
    """
    from scipy.sparse import csr_matrix

    t, n, _ = vertices.shape
    a, b, c = (vertices[:, triangles[:, k]] for k in range(3))
    face = np.cross(b - a, c - a)  # (T, M, 3), length = 2 x area
    m = len(triangles)
    rows = triangles.reshape(-1)
    cols = np.repeat(np.arange(m), 3)
    incidence = csr_matrix((np.ones(3 * m, dtype=np.float32), (rows, cols)), shape=(n, m))
    summed = np.stack([incidence @ face[i] for i in range(t)]) if t else np.zeros((0, n, 3))
    length = np.linalg.norm(summed, axis=2, keepdims=True)
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0], dtype=np.float32), summed.shape)
    return np.where(length > 1e-12, summed / np.maximum(length, 1e-12), up).astype(np.float32)


def ellipse_outlines(means, covs, n_sigma: float = 2.0, points: int = 65) -> np.ndarray:
    """The ``n_sigma`` contours of 2-D Gaussians as closed polylines in the z = 0 plane.

    The contour of mean ``mu`` and covariance ``S = V diag(l) V^T`` is
    ``mu + n_sigma * V diag(sqrt(l)) [cos t, sin t]^T``, t in [0, 2 pi]: the points whose
    Mahalanobis distance from ``mu`` is ``n_sigma``. The first point is repeated last.

    Parameters
    ----------
    means
        (K, 2) centres, m.
    covs
        (K, 2, 2) symmetric positive semi-definite covariances, m^2.

    Returns
    -------
    numpy.ndarray
        (K, points, 3) float64, z = 0.
    """
    means = np.atleast_2d(np.asarray(means, dtype=np.float64))
    if means.ndim != 2 or means.shape[1] != 2:
        raise ViewerError(f"rerun log: Gaussians: expected 2-D means, got dimension {means.shape[1]}")
    covs = np.asarray(covs, dtype=np.float64)
    if covs.shape != (len(means), 2, 2):
        raise ViewerError(f"rerun log: Gaussians: expected covariances of shape ({len(means)}, 2, 2), got {covs.shape}")
    eigvals, eigvecs = np.linalg.eigh(0.5 * (covs + np.swapaxes(covs, 1, 2)))
    t = np.linspace(0.0, 2 * np.pi, points)
    circle = np.stack([np.cos(t), np.sin(t)])  # (2, P)
    axes = eigvecs * (n_sigma * np.sqrt(np.clip(eigvals, 0.0, None)))[:, None, :]  # columns scaled
    xy = means[:, :, None] + axes @ circle  # (K, 2, P)
    out = np.zeros((len(means), points, 3))
    out[:, :, :2] = np.swapaxes(xy, 1, 2)
    return out
