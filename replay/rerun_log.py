"""Everything replay and inspection log to rerun, through one object: :class:`ReplayLog`.

A :class:`ReplayLog` wraps one ``rr.RecordingStream`` (no global rerun state) and sends it to a
``.rrd`` file, a loopback web viewer it starts (:class:`WebViewer`), a running viewer, or
several of these at once. Bulk data (joint trajectories, cloth meshes, poses, series) goes
through ``send_columns``: one call per entity, never one ``log`` per sample.

Timelines: ``sim_time`` (duration, seconds of simulated or recorded time) and ``step``
(sequence: the simulation step, ``round(sim_time * step_hz)``, so every stream agrees on it).

Entity layout (``world`` is the pybullet world, +z up, the robot's base at its origin):

=============================== ==========================================================
``world/robot/baxter/...``      Baxter's links with their real meshes (URDF, static)
``world/robot/joints/<joint>``  the joint's transform (named frames parent -> child link)
``world/cloth``                 the garment's mesh over time
``world/...``                   paths, points, poses, Gaussians (caller-chosen names)
``plots/joints/{position,velocity}/<joint>``  joint angles (rad) and velocities (rad/s)
``plots/<name>``                any other series (metrics such as R)
``aog``                         the And-Or-Graph, the current node highlighted
``actions``                     the current action, as text log lines
=============================== ==========================================================
"""

from __future__ import annotations

import socket
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rerun as rr

from teleop_aog.recorder.bridge import free_port
from teleop_aog.replay.child_process import ChildProcess
from teleop_aog.replay.errors import ReplayError

SIM_TIME = "sim_time"
STEP = "step"
ROBOT_PREFIX = "world/robot"
JOINTS = "world/robot/joints"

_KIND_COLORS = {"and": (66, 133, 244), "or": (251, 188, 5), "terminal": (52, 168, 83)}
_CURRENT_COLOR = (234, 67, 53)


@dataclass(frozen=True)
class LogConfig:
    """How :class:`ReplayLog` stamps and draws things.

    Attributes
    ----------
    step_hz
        Simulation steps per second: ``step = round(sim_time * step_hz)``.
    cloth_color
        RGBA of the garment mesh.
    path_radius
        Line radius of paths, m.
    """

    step_hz: float = 240.0
    cloth_color: tuple[int, int, int, int] = (70, 130, 200, 255)
    path_radius: float = 0.003


class WebViewer:
    """The rerun web viewer and its gRPC proxy, served on loopback by the rerun CLI.

    The SDK's own ``serve_grpc``/``serve_web_viewer`` listen on every interface; the CLI takes
    ``--bind``, so the server runs as a child process (:class:`replay.child_process.ChildProcess`)
    bound to 127.0.0.1.

    Attributes
    ----------
    grpc_url
        Where logging SDKs connect (``rerun+http://127.0.0.1:PORT/proxy``).
    url
        What a browser opens.
    """

    def __init__(self, *, bind: str = "127.0.0.1", timeout_s: float = 20.0) -> None:
        import rerun_cli

        grpc_port, web_port = free_port(bind), free_port(bind)
        binary = Path(rerun_cli.__file__).parent / "rerun"
        self._child = ChildProcess([binary, "--serve-web", "--bind", bind, "--port", str(grpc_port),
                                    "--web-viewer-port", str(web_port), "--hide-welcome-screen"])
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
            raise ReplayError(f"rerun web viewer exited at start (code {child.returncode})")
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise ReplayError(f"rerun web viewer: nothing listening on {host}:{port} after {timeout_s:.0f} s")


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

    Use as a context manager, or call :meth:`close`: the file is complete only after it.
    Every method takes its times explicitly and leaves the stream's sticky time cleared
    (``reset_time``); log an entity either static (a model) or timed (a replay), not both:
    rerun lets static data win.
    """

    def __init__(self, path: str | Path | None, *, app_id: str = "teleop-aog", serve: bool = False,
                 connect: str | None = None, config: LogConfig | None = None) -> None:
        if path is None and not serve and connect is None:
            raise ReplayError("rerun log: nowhere to send it (give a path, serve or connect)")
        self.config = config or LogConfig()
        self.path = Path(path) if path is not None else None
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
        self._closed = False
        self._roots: set[str] = set()  # top-level entities logged, for the layout
        self._series: set[str] = set()  # parents of scalar series, one plot each
        self._texts: dict[str, set[str]] = {"log": set(), "document": set()}  # text entities by view kind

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
        """Flush everything and finish the file (idempotent). A served viewer keeps running
        until :meth:`stop_viewer` (so the user can look at it)."""
        if self._closed:
            return
        self._closed = True
        self.recording.send_blueprint(self.layout())
        self.recording.flush()
        if self.viewer is None:
            self.recording.disconnect()

    def stop_viewer(self) -> None:
        """Stop the served web viewer, if any."""
        if self.viewer is not None:
            self.recording.disconnect()
            self.viewer.close()

    def layout(self):
        """A viewer layout for what was logged: the 3D world large, plots, graph and text
        beside it (sent on :meth:`close`)."""
        import rerun.blueprint as rrb

        side = [rrb.TimeSeriesView(origin=f"/{parent}", name=parent.removeprefix("plots/"))
                for parent in sorted(self._series)]
        side = [rrb.Tabs(*side)] if side else []
        if "aog" in self._roots:
            side.append(rrb.GraphView(origin="/aog", name="AOG"))
        texts = [rrb.TextLogView(origin=f"/{e}", name=e) for e in sorted(self._texts["log"])]
        texts += [rrb.TextDocumentView(origin=f"/{e}", name=e) for e in sorted(self._texts["document"])]
        side += [rrb.Tabs(*texts)] if texts else []
        views = [rrb.Spatial3DView(origin="/world", name="world")] if "world" in self._roots else []
        if side:
            views.append(rrb.Vertical(*side))
        return rrb.Blueprint(rrb.Horizontal(*views, column_shares=[2, 1][: len(views)]), collapse_panels=True)

    def _note(self, entity: str) -> None:
        path = entity.strip("/")
        self._roots.add(path.split("/")[0])
        if path.startswith("plots/"):
            self._series.add(path.rsplit("/", 1)[0])

    # ---- time -----------------------------------------------------------------------------

    def _indexes(self, times_s: np.ndarray) -> list[rr.TimeColumn]:
        steps = np.round(times_s * self.config.step_hz).astype(np.int64)
        return [rr.TimeColumn(SIM_TIME, duration=times_s), rr.TimeColumn(STEP, sequence=steps)]

    def _at(self, time_s: float) -> None:
        self.recording.set_time(SIM_TIME, duration=float(time_s))
        self.recording.set_time(STEP, sequence=int(round(time_s * self.config.step_hz)))

    def _send(self, entity: str, times_s, columns) -> None:
        self._note(entity)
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
            from teleop_aog.replay.meshes import rerun_urdf

            urdf = rerun_urdf()
        self._note(ROBOT_PREFIX)
        self.recording.log_file_from_path(Path(urdf), entity_path_prefix=ROBOT_PREFIX, static=True)
        self._urdf = rr.urdf.UrdfTree.from_file_path(Path(urdf), ROBOT_PREFIX)
        root = self._urdf.root_link().name
        # The URDF's frames are named after its links; hang its root on the world entity.
        self.recording.log(ROBOT_PREFIX, rr.Transform3D(translation=base_position, parent_frame="tf#/world",
                                                        child_frame=root), static=True)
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
            raise ReplayError("rerun log: call log_robot_model() before log_joint_positions()")
        times_s = _times(times_s)
        positions = np.asarray(positions, dtype=np.float64)
        if positions.shape != (len(times_s), len(names)):
            raise ReplayError(f"rerun log: joint positions: expected shape ({len(times_s)}, {len(names)}), "
                              f"got {positions.shape}")
        if velocities is None:
            velocities = _velocities(times_s, positions)
        velocities = np.asarray(velocities, dtype=np.float64)
        if velocities.shape != positions.shape:
            raise ReplayError(f"rerun log: joint velocities: expected shape {positions.shape}, got {velocities.shape}")
        for j, name in enumerate(names):
            joint = self._urdf.get_joint_by_name(name)
            if joint is None:
                raise ReplayError(f"rerun log: joint {name!r} is not in the robot's URDF")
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

    def log_cloth(self, times_s, vertices, triangles, *, entity: str = "world/cloth") -> None:
        """The garment mesh over time (topology static, vertices and normals per frame).

        Parameters
        ----------
        times_s
            (T,) frame times, s.
        vertices
            (T, N, 3) vertex positions in the world frame, m.
        triangles
            (M, 3) vertex indices, the same for every frame.
        """
        times_s = _times(times_s)
        vertices = np.asarray(vertices, dtype=np.float32)
        triangles = np.asarray(triangles, dtype=np.uint32)
        if vertices.ndim != 3 or vertices.shape[0] != len(times_s) or vertices.shape[2] != 3:
            raise ReplayError(f"rerun log: cloth vertices: expected shape ({len(times_s)}, N, 3), got {vertices.shape}")
        if triangles.ndim != 2 or triangles.shape[1] != 3 or (triangles.size and triangles.max() >= vertices.shape[1]):
            raise ReplayError(f"rerun log: cloth triangles: expected (M, 3) indices < {vertices.shape[1]}")
        n = vertices.shape[1]
        self.recording.log(entity, rr.Mesh3D.from_fields(triangle_indices=triangles,
                                                         albedo_factor=self.config.cloth_color), static=True)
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
            raise ReplayError(f"rerun log: path {entity}: expected shape ({len(times_s)}, 3), got {points.shape}")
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
            raise ReplayError(f"rerun log: poses {entity}: expected (T, 3) and (T, 4) for T={len(times_s)}, "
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
        """A few labelled points (keypoints, grasp points), static unless ``time_s`` is given."""
        points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        self._static_or_at(entity, rr.Points3D(points, labels=labels, colors=color, radii=radius), time_s)

    def log_gaussians(self, entity: str, means, covs, *, labels: Sequence[str] | None = None, color=None,
                      n_sigma: float = 2.0, time_s: float | None = None) -> None:
        """Gaussians as ellipsoids at ``n_sigma`` standard deviations (the paper's Eq. 13).

        Parameters
        ----------
        means
            (K, 2) or (K, 3) centres, m. 2-D Gaussians lie in the entity's z = 0 plane and
            are drawn 2 mm thick.
        covs
            (K, d, d) covariances, m^2, d = means.shape[1].
        """
        centres, half_sizes, quaternions = ellipsoids_from_gaussians(means, covs, n_sigma)
        arch = rr.Ellipsoids3D(centers=centres, half_sizes=half_sizes, quaternions=quaternions,
                               labels=labels, colors=color, fill_mode=rr.components.FillMode.TransparentFillMajorWireframe)
        self._static_or_at(entity, arch, time_s)

    def log_aog(self, nodes: Mapping[str, str], edges: Sequence[tuple[str, str]], *,
                kinds: Mapping[str, str] | None = None, current: str | None = None,
                time_s: float | None = None, entity: str = "aog") -> None:
        """The And-Or-Graph as a graph, ``current`` drawn larger and red.

        Parameters
        ----------
        nodes
            ``{node id: label}``.
        edges
            ``(parent id, child id)`` pairs (directed).
        kinds
            ``{node id: "and" | "or" | "terminal"}`` for colours.
        current
            Node id to highlight (the action being executed), or None.
        time_s
            When this highlight starts; None logs it static (a model, no timeline).
        """
        ids = list(nodes)
        unknown = sorted({n for e in edges for n in e} - set(ids))
        if current is not None and current not in nodes:
            unknown.append(current)
        if unknown:
            raise ReplayError(f"rerun log: AOG edges or current name unknown nodes {unknown}")
        kinds = kinds or {}
        colors = [_CURRENT_COLOR if i == current else _KIND_COLORS.get(kinds.get(i, ""), (150, 150, 150))
                  for i in ids]
        radii = [12.0 if i == current else 6.0 for i in ids]
        graph = [rr.GraphNodes(ids, labels=[nodes[i] for i in ids], colors=colors, radii=radii, show_labels=True),
                 rr.GraphEdges([tuple(e) for e in edges], graph_type="directed")]
        self._static_or_at(entity, graph, time_s)

    def log_action(self, time_s: float, text: str, *, level: str = "INFO", entity: str = "actions") -> None:
        """One line of text at ``time_s`` (the action starting, a skip, a failure)."""
        self._texts["log"].add(entity.strip("/"))
        self._static_or_at(entity, rr.TextLog(text, level=level), time_s)

    def log_document(self, entity: str, text: str, *, media_type: str = "text/markdown") -> None:
        """A static text document (scene info, a model summary)."""
        self._texts["document"].add(entity.strip("/"))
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
            raise ReplayError(f"rerun log: series {name}: expected {times_s.shape[0]} values, got shape {values.shape}")
        self._send(f"plots/{name}", times_s, rr.Scalars.columns(scalars=values))

    def _static_or_at(self, entity: str, archetypes, time_s: float | None) -> None:
        self._note(entity)
        if time_s is None:
            self.recording.log(entity, *_as_list(archetypes), static=True)
            return
        self._at(time_s)
        self.recording.log(entity, *_as_list(archetypes))
        self.recording.reset_time()


def _as_list(x) -> list:
    return list(x) if isinstance(x, list) else [x]


def _times(times_s) -> np.ndarray:
    t = np.asarray(times_s, dtype=np.float64).reshape(-1)
    if t.size > 1 and np.any(np.diff(t) < 0):
        raise ReplayError("rerun log: sample times must not decrease")
    return t


def _velocities(times_s: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Finite-difference joint velocities (central inside, one-sided at the ends), (T, J)."""
    if len(times_s) < 2:
        return np.zeros_like(positions)
    return np.gradient(positions, times_s, axis=0)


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


def ellipsoids_from_gaussians(means, covs, n_sigma: float = 2.0):
    """Ellipsoid centres, half-axes and orientations of Gaussians (principal axes).

    The half-axes are ``n_sigma * sqrt(eigenvalues of cov)`` along the eigenvectors; the
    eigenvector matrix is made a proper rotation (det +1) before conversion.

    Parameters
    ----------
    means
        (K, d) with d = 2 or 3, m.
    covs
        (K, d, d), symmetric positive semi-definite, m^2.

    Returns
    -------
    tuple of numpy.ndarray
        centres (K, 3), half_sizes (K, 3), quaternions_xyzw (K, 4).
    """
    from scipy.spatial.transform import Rotation

    means = np.atleast_2d(np.asarray(means, dtype=np.float64))
    covs = np.asarray(covs, dtype=np.float64).reshape(len(means), means.shape[1], means.shape[1])
    k, d = means.shape
    if d not in (2, 3):
        raise ReplayError(f"rerun log: Gaussians: expected 2-D or 3-D means, got dimension {d}")
    centres = np.zeros((k, 3))
    centres[:, :d] = means
    full = np.zeros((k, 3, 3))
    full[:, :d, :d] = 0.5 * (covs + np.swapaxes(covs, 1, 2))
    eigvals, eigvecs = np.linalg.eigh(full)
    eigvecs[np.linalg.det(eigvecs) < 0, :, 0] *= -1
    half_sizes = n_sigma * np.sqrt(np.clip(eigvals, 0.0, None))
    if d == 2:  # the zero-variance axis is the plane normal: give it a visible thickness
        half_sizes = np.maximum(half_sizes, 0.001)
    return centres, half_sizes, Rotation.from_matrix(eigvecs).as_quat()
