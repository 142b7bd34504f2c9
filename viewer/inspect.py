"""``teleop inspect``: a recording or a model turned into a rerun recording.

A recording becomes, in the ``table`` frame (+z up; the rerun ``world`` entity):

- ``world/<rig>/<part>``: head and hand poses as moving frames (axes), ``<part>`` = head,
  left, right; ``world/<rig>/paths/<part>``: their paths;
- ``world/<rig>/grasps``: grasp / release points of the events; ``world/garment``: the
  garment's outline and keypoints (coloured by role, :func:`role_color`) from the SceneInfo;
- ``plots/input/<rig>/<hand>/{trigger,grip}``: controller inputs as time series;
- ``cameras/<rig>/<name>``: a rig's camera pictures (``teleop camera``,
  ``teleop/<rig>/camera/<name>/image``) as encoded images at their stamps, each camera in a 2D
  view of its own (JPEG and PNG; another format is counted in ``events``, not shown);
- ``events``: every event as a text line (and scene changes, invalid messages);
- ``scene``: the first SceneInfo and the file's metadata as a document.

Poses arrive in ``vr_world`` (OpenXR: +y up, -z forward). A point goes vr_world -> table by the
inverse of ``SceneInfo.calibration.table_in_vr_world`` (docs/design.md); without a SceneInfo,
the ``vr_world -> table`` FrameTransform is used, and without either the poses are shown in
vr_world, rotated so +y is up, and the ``events`` log says so.

Time: ``sim_time`` is seconds since the recording's first message, taken from each message's
own ``timestamp`` when it has one (the sample time at the headset) and from the log time
otherwise.

A model (``model.json``, read with ``learner.model.load_model``) becomes, static, in the
``garment`` frame (the ``world`` entity): ``aog``, the T-AOG drawn as the tree of the learner's
figure (:func:`aog_graph_nodes`; Or-branches labelled with their probabilities);
``world/actions/<label>/<keypoint>/{start,end}``, the grasp-point Gaussians (Eq. 13) as 2-sigma
ellipses, ``.../move`` an arrow from the start mean to the end mean, ``.../trajectory`` the mean
trajectory (Eq. 14-15), all in the keypoint's role colour; ``world/garment``, the demonstrated
garment; ``scene``, a summary with the PCFG and KETF.

Both are framed (:class:`replay.rerun_log.Framing`) on the garment, seen from the
demonstrator's side: where the recorded head was, or the garment's hem side (-y) for a model.
"""

from __future__ import annotations

import base64
import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import msgspec
import numpy as np
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.recorder.errors import RecorderError
from teleop_aog.robot.garments import ROLES
from teleop_aog.viewer.errors import ViewerError
from teleop_aog.viewer.rerun_log import Framing, ReplayLog, TreeNode

if TYPE_CHECKING:
    from teleop_aog.learner.model import VirtualGarment

POSE_PARTS = ("head", "left", "right")
INPUT_AXES = ("trigger", "grip")
#: The picture formats of ``foxglove.CompressedImage`` that rerun is handed, by their media type.
IMAGE_MEDIA_TYPES = {"jpeg": "image/jpeg", "jpg": "image/jpeg", "png": "image/png"}

#: vr_world (+y up, -z forward) shown +z up, -y forward, when there is no calibration.
_Z_UP_FROM_Y_UP = Rotation.from_euler("x", 90, degrees=True)


@dataclass(frozen=True)
class InspectOptions:
    """What ``teleop inspect`` was asked to do.

    Attributes
    ----------
    source
        A recording (``.mcap``) or a model (``.json``).
    out
        ``.rrd`` to write; None = no file (only with ``serve`` or ``connect``).
    serve
        Start the loopback web viewer and stream to it.
    connect
        gRPC URL of a running viewer.
    """

    source: Path
    out: Path | None
    serve: bool = False
    connect: str | None = None


@dataclass
class InspectSummary:
    """What went into the rerun recording."""

    source: Path
    kind: str  # "recording" | "model"
    duration_s: float = 0.0
    counts: dict[str, int] = field(default_factory=dict)
    calibrated: bool = False

    def lines(self) -> list[str]:
        parts = ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items()))
        if self.kind == "model":
            return [f"{self.source}: model, {parts}; points and trajectories in the garment frame"]
        frame = "table frame" if self.calibrated else "vr_world (no calibration found)"
        return [f"{self.source}: {self.kind}, {self.duration_s:.1f} s, {parts}; poses in {frame}"]


def default_out(source: Path) -> Path:
    """``out/inspect/<stem>.rrd``."""
    return Path("out") / "inspect" / f"{Path(source).stem}.rrd"


def open_log(options: InspectOptions) -> ReplayLog:
    """The :class:`ReplayLog` the options ask for."""
    return ReplayLog(options.out, app_id="teleop-inspect", serve=options.serve, connect=options.connect)


def source_kind(source: Path) -> str:
    """``"recording"`` for a complete MCAP file, ``"model"`` for a valid model.json; raises
    ViewerError/RecorderError/LearnerError naming the file otherwise. Called before any output
    is created."""
    source = Path(source)
    if not source.is_file():
        raise ViewerError(f"{source}: no such file")
    with open(source, "rb") as f:
        head = f.read(8)
    if head.startswith(b"\x89MCAP"):
        from teleop_aog.recorder.reader import check_mcap

        check_mcap(source)
        return "recording"
    if head.lstrip()[:1] == b"{":
        from teleop_aog.learner.model import load_model

        load_model(source)
        return "model"
    raise ViewerError(f"{source}: neither an MCAP recording nor a model.json")


def inspect_file(source: Path, log: ReplayLog) -> InspectSummary:
    """Log a recording or a model, chosen by the file's content (:func:`source_kind`)."""
    if source_kind(source) == "model":
        return inspect_model(Path(source), log)
    return inspect_recording(Path(source), log)


# ---- recordings ---------------------------------------------------------------------------


@dataclass
class _Streams:
    """A recording's messages (``recorder.messages`` structs) sorted into what gets logged;
    times in ns, absolute."""

    poses: dict[tuple[str, str], list[tuple[int, object]]] = field(default_factory=lambda: defaultdict(list))
    inputs: dict[tuple[str, str], list[tuple[int, object]]] = field(default_factory=lambda: defaultdict(list))
    events: list[tuple[int, str, object]] = field(default_factory=list)
    scenes: list[tuple[int, object]] = field(default_factory=list)
    tfs: list[object] = field(default_factory=list)
    images: dict[tuple[str, str], list[tuple[int, bytes, str]]] = field(default_factory=lambda: defaultdict(list))
    invalid: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    malformed: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    first_ns: int | None = None
    last_ns: int | None = None

    def stamp(self, t_ns: int) -> int:
        self.first_ns = t_ns if self.first_ns is None else min(self.first_ns, t_ns)
        self.last_ns = t_ns if self.last_ns is None else max(self.last_ns, t_ns)
        return t_ns


def read_streams(path: Path) -> _Streams:
    """Sort every message of a recording by what it is (its key); a payload that fails its
    schema (a file written without validation) is counted as malformed and not drawn."""
    from teleop_aog.recorder.messages import InvalidMessage, decode, key_of_invalid, parse_key
    from teleop_aog.recorder.reader import read_messages

    streams = _Streams()
    for m in read_messages(path):
        invalid = key_of_invalid(m.topic)
        if invalid is not None:
            streams.invalid[invalid] += 1
            continue
        key = parse_key(m.topic)
        if key is None or key.schema_name is None:
            continue
        try:  # by the key's schema: a file from another tool may have channels without one
            message = decode(key.schema_name, m.data, explain=False)
        except InvalidMessage:
            streams.malformed[m.topic] += 1
            continue
        t_ns = streams.stamp(message.timestamp.ns or m.log_time_ns)
        if key.kind == "pose" and key.part in POSE_PARTS:
            streams.poses[(key.rig, key.part)].append((t_ns, message.pose))
        elif key.kind == "input" and key.hand is not None:
            streams.inputs[(key.rig, key.hand)].append((t_ns, message))
        elif key.kind == "events":
            streams.events.append((t_ns, key.rig, message))
        elif key.kind == "scene":
            streams.scenes.append((t_ns, message))
        elif key.kind == "tf":
            streams.tfs.append(message)
        elif key.camera is not None:
            streams.images[(key.rig, key.camera)].append((t_ns, base64.b64decode(message.data), message.format))
    return streams


def table_from_vr(streams: _Streams) -> tuple[RigidTransform, bool]:
    """``table_from_vr``, the transform taking vr_world coordinates to table coordinates, and
    whether it came from the recording's calibration (else vr_world turned +y up -> +z up)."""
    for _, scene in streams.scenes:
        try:
            return scene.calibration.table_in_vr_world.transform().inv(), True
        except RecorderError:
            continue
    for tf in streams.tfs:
        if tf.parent_frame_id == "vr_world" and tf.child_frame_id == "table":
            try:
                return tf.transform().inv(), True
            except RecorderError:
                continue
    return RigidTransform.from_rotation(_Z_UP_FROM_Y_UP), False


def inspect_recording(path: Path, log: ReplayLog) -> InspectSummary:
    """Log a recording (see the module docstring for what goes where)."""
    streams = read_streams(path)
    summary = InspectSummary(Path(path), "recording")
    if streams.first_ns is None:
        log.log_document("scene", f"# {Path(path).name}\n\nNo messages.")
        return summary
    t0 = streams.first_ns
    summary.duration_s = (streams.last_ns - t0) / 1e9
    table_from_vr_world, summary.calibrated = table_from_vr(streams)
    if not summary.calibrated:
        log.log_action(0.0, "no calibration (SceneInfo or vr_world->table tf): poses shown in vr_world, +y up "
                            "turned to +z up", level="WARN", entity="events")
    tracked = {}
    for (rig, part), samples in sorted(streams.poses.items()):
        samples.sort(key=lambda s: s[0])
        times = (np.array([t for t, _ in samples], dtype=np.int64) - t0) / 1e9
        vr_from_part = RigidTransform.from_components(
            np.array([p.position.array() for _, p in samples]).reshape(-1, 3),
            Rotation.from_quat(np.array([p.orientation.array() for _, p in samples]).reshape(-1, 4)))
        table_from_part = table_from_vr_world * vr_from_part
        positions, rotations = table_from_part.as_components()
        tracked[(rig, part)] = positions
        log.log_poses(f"world/{rig}/{part}", times, positions, rotations.as_quat())
        log.log_path(f"world/{rig}/paths/{part}", times, positions, color=_PART_COLORS[part])
    for (rig, hand), samples in sorted(streams.inputs.items()):
        samples.sort(key=lambda s: s[0])
        times = (np.array([t for t, _ in samples], dtype=np.int64) - t0) / 1e9
        values = np.array([[m.trigger, m.grip] for _, m in samples], dtype=np.float64)
        for k, axis in enumerate(INPUT_AXES):
            log.log_scalars(f"input/{rig}/{hand}/{axis}", times, values[:, k])
    shown = {}
    for (rig, camera), pictures in sorted(streams.images.items()):
        pictures.sort(key=lambda p: p[0])
        kept = [p for p in pictures if p[2] in IMAGE_MEDIA_TYPES]
        if kept:
            log.log_images(f"cameras/{rig}/{camera}", [(t - t0) / 1e9 for t, _, _ in kept], [data for _, data, _ in kept],
                           media_types=[IMAGE_MEDIA_TYPES[f] for _, _, f in kept])
        shown[(rig, camera)] = len(kept)
        if len(kept) < len(pictures):
            log.log_action(0.0, f"camera {rig}/{camera}: {len(pictures) - len(kept)} picture(s) in a format rerun "
                                f"is not given here (not jpeg or png), not shown", level="WARN", entity="events")
    _log_events(streams, log, t0, table_from_vr_world)
    _log_scene(path, streams, log)
    log.frame(recording_framing(streams.scenes[0][1].garment if streams.scenes else None, tracked))
    summary.counts = {
        "poses": sum(len(v) for v in streams.poses.values()),
        "inputs": sum(len(v) for v in streams.inputs.values()),
        "events": len(streams.events),
        "scene": len(streams.scenes),
        "invalid": sum(streams.invalid.values()),
        "malformed": sum(streams.malformed.values()),
        **({"camera pictures": sum(shown.values())} if shown else {}),
    }
    return summary


def recording_framing(garment, tracked: dict[tuple[str, str], np.ndarray]) -> Framing:
    """Where the views of a recording look (table frame): at the garment (its outline's extent,
    from its SceneInfo pose), else at the hands' paths; from the side the head was on, else
    from -y; the hands' paths kept in sight, in both views (their 1st-99th percentile boxes:
    a tracking glitch does not shrink the work, the hands at rest by the body stay in).
    ``tracked``: (N, 3) table-frame positions by (rig, part)."""
    include = []
    for (_, part), points in tracked.items():
        if part == "head":  # the eye sits on its side; framing it too would shrink the work
            continue
        lo, hi = np.percentile(points, [1, 99], axis=0)
        include += [[(lo, hi)[i >> k & 1][k] for k in range(3)] for i in range(8)]  # the box's 8 corners
    shape = _garment_table_points(garment)
    if len(shape):
        lo, hi = shape.min(axis=0), shape.max(axis=0)
    elif include:
        lo, hi = np.min(include, axis=0), np.max(include, axis=0)
        lo[2] = hi[2] = 0.0
    else:
        lo, hi = np.full(3, -0.5), np.full(3, 0.5)
    center = 0.5 * (lo + hi)
    toward = np.array([0.0, -1.0])
    heads = [points for (_, part), points in tracked.items() if part == "head"]
    if heads:
        away = np.median(np.vstack(heads), axis=0)[:2] - center[:2]
        toward = away if np.linalg.norm(away) > 1e-6 else toward
    include = tuple(map(tuple, include))
    return Framing(tuple(center), tuple(np.maximum(hi - lo, 0.05)[:2]), tuple(toward), include, above=include)


def _garment_table_points(garment) -> np.ndarray:
    """The garment's outline (else its keypoints) in the table frame, (n, 3); empty without one."""
    if garment is None:
        return np.zeros((0, 3))
    try:
        table_from_garment = garment.pose.transform()
    except RecorderError:
        return np.zeros((0, 3))
    xy = list(garment.outline) if isinstance(garment.outline, list) and garment.outline else list(garment.keypoints.values())
    return table_from_garment.apply(_xyz(xy)) if xy else np.zeros((0, 3))


_PART_COLORS = {"head": (200, 200, 200, 255), "left": (66, 133, 244, 255), "right": (234, 67, 53, 255)}
_GRASP_COLOR = (255, 200, 0, 255)


def _log_events(streams: _Streams, log: ReplayLog, t0: int, table_from_vr_world: RigidTransform) -> None:
    grasps: dict[str, list[tuple[list[float], str]]] = defaultdict(list)
    for t_ns, rig, event in sorted(streams.events, key=lambda e: e[0]):
        words = [event.kind] + ([event.hand] if event.hand else []) + (
            [json.dumps(event.data, sort_keys=True)] if event.data else [])
        log.log_action((t_ns - t0) / 1e9, " ".join(words), entity="events")
        point = event.data.get("point")
        if event.kind in ("grasp", "release") and _is_xyz(point):
            grasps[rig].append((point, f"{event.kind} {event.hand or ''}".strip()))
    for rig, points in grasps.items():
        xyz = table_from_vr_world.apply(np.array([p for p, _ in points], dtype=np.float64))
        log.log_points(f"world/{rig}/grasps", xyz, labels=[label for _, label in points], color=_GRASP_COLOR)
    for topic, n in sorted(streams.invalid.items()):
        log.log_action(0.0, f"{n} invalid messages on {topic} (kept verbatim on _invalid/{topic})",
                       level="WARN", entity="events")
    for topic, n in sorted(streams.malformed.items()):
        log.log_action(0.0, f"{n} messages on {topic} fail its schema (not shown)", level="WARN", entity="events")
    seen = set()
    for t_ns, scene in streams.scenes:
        key = (scene.scene, scene.episode, scene.subject)
        if key not in seen:
            seen.add(key)
            log.log_action((t_ns - t0) / 1e9, f"scene {key[0]} episode {key[1]} subject {key[2]}", entity="events")


def _is_xyz(point) -> bool:
    return isinstance(point, list) and len(point) == 3 and all(isinstance(v, (int, float)) for v in point)


def _log_scene(path: Path, streams: _Streams, log: ReplayLog) -> None:
    from teleop_aog.recorder.reader import read_metadata

    lines = [f"# {Path(path).name}", ""]
    for name, record in sorted(read_metadata(path).items()):
        lines += [f"## metadata `{name}`", ""] + [f"- **{k}**: {v}" for k, v in sorted(record.items())] + [""]
    if streams.scenes:
        scene = streams.scenes[0][1]
        doc = json.dumps(msgspec.to_builtins(scene), indent=2, sort_keys=True)
        lines += ["## SceneInfo (first)", "", "```json", doc, "```"]
        _log_garment(scene.garment, log)
    log.log_document("scene", "\n".join(lines))


def _log_garment(garment, log: ReplayLog) -> None:
    """The garment's outline and keypoints, garment frame -> table by ``garment.pose``."""
    try:
        table_from_garment = garment.pose.transform()
    except RecorderError:
        return

    def to_table(xy) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return table_from_garment.apply(np.hstack([xy, np.zeros((len(xy), 1))]))

    shape = msgspec.to_builtins(garment)
    _log_garment_shape(shape.get("outline") or [], shape.get("keypoints") or {}, shape.get("roles") or {}, log, to_table)


# ---- colours ------------------------------------------------------------------------------

#: One colour per garment role (robot.garments.ROLES, in its order): saturated, told apart from
#: each other and from the tan table; mirrored roles are a hue pair (blue/orange, green/red, ...).
ROLE_PALETTE = (
    (31, 119, 180), (255, 127, 14),  # left_side, right_side
    (44, 160, 44), (214, 39, 40),  # bottom_left, bottom_right
    (148, 103, 189), (227, 119, 194),  # top_left, top_right
    (23, 190, 207),  # top
    (57, 59, 121), (188, 189, 34),  # middle_left, middle_right
)
_NO_ROLE_COLOR = (200, 200, 200)
#: Parts of keypoints whose role is not in the vocabulary (or missing), in keypoint order: a
#: model's own garment is coloured by part as well as a library one.
EXTRA_PALETTE = ((140, 86, 75), (127, 127, 127), (0, 128, 128), (128, 0, 128), (170, 110, 40), (70, 70, 160))
#: A garment part no action grasps: off-white, like plain cloth, clear on the tan table.
CLOTH_COLOR = (236, 236, 240, 255)


def role_color(role: str | None, alpha: int = 255) -> tuple[int, int, int, int]:
    """The RGBA colour of a garment role (:data:`ROLE_PALETTE`); light grey for none."""
    rgb = ROLE_PALETTE[ROLES.index(role)] if role in ROLES else _NO_ROLE_COLOR
    return (*rgb, alpha)


def lighter(color, amount: float = 0.5) -> tuple[int, int, int, int]:
    """``color`` blended ``amount`` of the way to white (alpha kept)."""
    rgb = np.asarray(color[:3], dtype=np.float64)
    return (*np.round(rgb + amount * (255 - rgb)).astype(int).tolist(), color[3] if len(color) > 3 else 255)


def part_colors(rest_xy, keypoints: dict, roles: dict, *, only=None) -> np.ndarray:
    """Colour garment vertices by part: each vertex takes the role colour of the keypoint
    nearest to it on the flat garment (a Voronoi partition of the garment by its keypoints);
    a keypoint without a known role takes the next :data:`EXTRA_PALETTE` colour, so any
    garment with keypoints (a library one, or a model's own) is coloured by part; with
    ``only``, parts of keypoints not in it are :data:`CLOTH_COLOR`. Nothing is looked up by
    garment name: the keypoints and roles are the data.

    Parameters
    ----------
    rest_xy
        (N, 2) vertex positions of the flat garment, garment frame, m.
    keypoints
        ``{name: (x, y)}`` garment frame.
    roles
        ``{name: role}``.
    only
        The keypoints whose parts are coloured (e.g. those the task grasps); None: all.

    Returns
    -------
    numpy.ndarray
        (N, 4) uint8 RGBA.
    """
    rest_xy = np.asarray(rest_xy, dtype=np.float64).reshape(-1, 2)
    if not keypoints:
        return np.tile(np.array(role_color(None), dtype=np.uint8), (len(rest_xy), 1))
    names = list(keypoints)
    kp = np.array([keypoints[n] for n in names], dtype=np.float64).reshape(-1, 2)
    nearest = np.argmin(np.linalg.norm(rest_xy[:, None, :] - kp[None], axis=2), axis=1)
    extra = iter(EXTRA_PALETTE * (1 + len(names) // len(EXTRA_PALETTE)))
    colors = [role_color(roles.get(n)) if roles.get(n) in ROLES else (*next(extra), 255) for n in names]
    palette = np.array([c if only is None or n in only else CLOTH_COLOR for n, c in zip(names, colors)], dtype=np.uint8)
    return palette[nearest]


# ---- the AOG --------------------------------------------------------------------------------


def aog_graph_nodes(model) -> tuple[list[TreeNode], dict[str, str]]:
    """The T-AOG as the tree the learner's figure draws (``learner.figures``: leaves one unit
    apart, a parent above the mean of its children, one level per depth; a node shared by
    several parents drawn under each), for :meth:`ReplayLog.log_aog`.

    Returns the nodes and, for each node, the AOG node it draws. A node id is its AOG id, with
    ``#k`` added for the k-th further copy. Labels: a terminal's action, an And or Or node's
    id after its kind (``AND S``, ``OR1``), ``skip`` for the empty And-node; an Or-branch adds
    its probability (IV-A-4) in brackets.
    """
    from teleop_aog.learner.figures import tree_layout

    rows = tree_layout(model.aog)
    seen: dict[str, int] = {}
    ids = []
    for nid, *_ in rows:
        ids.append(nid if nid not in seen else f"{nid}#{seen[nid]}")  # further copies of a shared node
        seen[nid] = seen.get(nid, 0) + 1
    nodes, source = [], {}
    for (nid, x, y, parent, prob), node_id in zip(rows, ids):
        node = model.aog.nodes[nid]
        label = _node_label(nid, node) + (f" ({prob:.2f})" if prob is not None else "")
        nodes.append(TreeNode(node_id, label, node.kind, float(x), float(-y), None if parent is None else ids[parent]))
        source[node_id] = nid
    return nodes, source


def _node_label(nid: str, node) -> str:
    """A terminal's action; ``skip`` for the empty And-node; else the id, after its kind unless
    the id already starts with it (``OR1``, but ``AND S``)."""
    if node.kind == "terminal":
        return node.label
    if node.kind == "and" and not node.children:
        return "skip"
    kind = node.kind.upper()
    return nid if nid.upper().startswith(kind) else f"{kind} {nid}"


@dataclass(frozen=True)
class ParsePath:
    """A parse graph on the drawn tree: ``terminals`` the terminal node ids in execution order
    (END last); ``ends`` for each node of the parse graph, how many terminals have been
    executed once it is complete (a terminal's own place plus one; a skip's, the count before
    it), so the nodes done after ``k`` terminals are those with ``ends <= k``."""

    terminals: list[str]
    ends: dict[str, int]

    @property
    def nodes(self) -> list[str]:
        return sorted(self.ends)

    def done(self, k: int) -> list[str]:
        """The parse graph's nodes complete once the first ``k`` terminals are executed."""
        return sorted(nid for nid, end in self.ends.items() if end <= k)


def executed_path(model, nodes: list[TreeNode], source: dict[str, str], labels: list[str]) -> ParsePath | None:
    """The drawn tree's parse graph for the action ``labels`` (:class:`ParsePath`), or None if
    they are no parse of the AOG.

    The labels, then END, are matched against the tree: an And-node's children in order, one
    branch of each Or-node, the first match in the tree's order.
    """
    from teleop_aog.learner.aog import END

    children: dict[str | None, list[str]] = {}
    for n in nodes:
        children.setdefault(n.parent, []).append(n.id)
    kinds = {n.id: n.kind for n in nodes}
    tokens = tuple(labels) + (END,)

    def match(nid: str, pos: int):  # yields (end, terminals used, ((node, its end), ...))
        if kinds[nid] == "terminal":
            if pos < len(tokens) and model.aog.nodes[source[nid]].label == tokens[pos]:
                yield pos + 1, (nid,), ((nid, pos + 1),)
        elif kinds[nid] == "or":
            for child in children.get(nid, []):
                for end, terms, used in match(child, pos):
                    yield end, terms, used + ((nid, end),)
        else:
            for end, terms, used in sequence(children.get(nid, []), pos):
                yield end, terms, used + ((nid, end),)

    def sequence(kids: list[str], pos: int):
        if not kids:
            yield pos, (), ()
            return
        for mid, terms, used in match(kids[0], pos):
            for end, more, rest in sequence(kids[1:], mid):
                yield end, terms + more, used + rest

    for end, terms, used in match(children[None][0], 0):
        if end == len(tokens):
            return ParsePath(list(terms), dict(used))
    return None


# ---- models -------------------------------------------------------------------------------


def _entity_name(text: str) -> str:
    """An entity path part for an action label (``a+b`` joins two keypoints)."""
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in text)


def _xyz(points) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    points = points.reshape(len(points), -1)
    return points if points.shape[1] == 3 else np.hstack([points[:, :2], np.zeros((len(points), 1))])


def inspect_model(path: Path, log: ReplayLog) -> InspectSummary:
    """Log a model: the T-AOG as a tree; per action and grasped keypoint the start and end
    grasp-point Gaussians (Eq. 13) as ellipses, an arrow between their means and the mean
    trajectory (Eq. 14-15) as a line, in the keypoint's role colour, all in the garment frame
    (the ``world`` entity); the garment; the PCFG and KETF as text."""
    from teleop_aog.learner.model import load_model

    model = load_model(path)
    nodes, _ = aog_graph_nodes(model)
    log.log_aog(nodes)
    counts = {"actions": len(model.actions), "gaussians": 0, "trajectories": 0, "aog nodes": len(model.aog.nodes)}
    roles = model.garment.roles
    include = []
    for label, action in sorted(model.actions.items()):
        for keypoint, part in sorted(action.parts.items()):
            base = f"world/actions/{_entity_name(label)}/{_entity_name(keypoint)}"
            color = role_color(part.role or roles.get(keypoint))
            for name, gaussian, shade in (("start", part.start, color), ("end", part.end, lighter(color))):
                if gaussian is not None:
                    log.log_gaussians(f"{base}/{name}", [gaussian.mean], [gaussian.cov], color=shade,
                                      labels=[f"{label}: {keypoint} {name}"])
                    counts["gaussians"] += 1
            if part.start is not None and part.end is not None:
                tail = _xyz([part.start.mean])
                log.log_arrows(f"{base}/move", tail, _xyz([part.end.mean]) - tail, color=color, labels=[f"{label}: {keypoint}"])
            if part.trajectory is not None and len(part.trajectory) >= 2:
                log.log_line(f"{base}/trajectory", _xyz(part.trajectory), color=color)
                include += _xyz(part.trajectory).tolist()
                counts["trajectories"] += 1
    _log_model_garment(model.garment, log)
    log.log_document("scene", _model_document(Path(path), model))
    size = model.garment.size
    log.frame(Framing((0.0, 0.0, 0.0), (float(size[0]), float(size[1])), (0.0, -1.0), tuple(map(tuple, include)),
                      above=tuple(map(tuple, include))))  # the trajectories in the view from above too
    return InspectSummary(Path(path), "model", counts=counts, calibrated=True)


def _log_model_garment(garment: VirtualGarment, log: ReplayLog) -> None:
    _log_garment_shape(list(garment.outline or ()), garment.keypoints, garment.roles, log, _xyz)


def _log_garment_shape(outline: list, keypoints: dict, roles: dict, log: ReplayLog, to_xyz) -> None:
    """The garment's ``outline`` and labelled ``keypoints`` (garment frame, m), each in its
    role's colour (``roles``); ``to_xyz`` maps garment-frame (x, y) points into the entity's frame."""
    if len(outline) >= 2:
        log.log_line("world/garment/outline", to_xyz(list(outline) + [outline[0]]), color=(120, 120, 120))
    if keypoints:
        names = sorted(keypoints)
        log.log_points("world/garment/keypoints", to_xyz([keypoints[n] for n in names]), labels=names,
                       color=[role_color(roles.get(n)) for n in names], radius=0.008)


def _model_document(path: Path, model) -> str:
    lines = [f"# {path.name}", "", f"- **scene**: {model.scene}", f"- **garment**: {model.garment.type}",
             f"- **created by**: {model.created_by}", f"- **demonstrations**: {len(model.demos)}", ""]
    for label, action in sorted(model.actions.items()):
        lines.append(f"- action **{label}**: seen {action.count} times, features {', '.join(action.features_used)}")
    lines += ["", "## PCFG", "", "```", model.pcfg.strip(), "```"]
    if model.ketf is not None:
        lines += ["", "## KETF", "", "```json", json.dumps(model.ketf.to_json(), indent=2, sort_keys=True), "```"]
    return "\n".join(lines)
