"""``teleop inspect``: a recording or a model turned into a rerun recording.

A recording becomes, in the ``table`` frame (+z up; the rerun ``world`` entity):

- ``world/<rig>/<part>``: head and hand poses as moving frames (axes), ``<part>`` = head,
  left, right; ``world/<rig>/paths/<part>``: their paths;
- ``world/<rig>/grasps``: grasp / release points of the events; ``world/garment``: the
  garment's outline and keypoints from the SceneInfo;
- ``plots/input/<rig>/<hand>/{trigger,grip}``: controller inputs as time series;
- ``events``: every event as a text line (and scene changes, invalid messages);
- ``scene``: the first SceneInfo and the file's metadata as a document.

Poses arrive in ``vr_world`` (OpenXR: +y up, -z forward). A point goes vr_world -> table by the
inverse of ``SceneInfo.calibration.table_in_vr_world`` (ARCHITECTURE.md); without a SceneInfo,
the ``vr_world -> table`` FrameTransform is used, and without either the poses are shown in
vr_world, rotated so +y is up, and the ``events`` log says so.

Time: ``sim_time`` is seconds since the recording's first message, taken from each message's
own ``timestamp`` when it has one (the sample time at the headset) and from the log time
otherwise.

A model (``model.json``, read with ``learner.model.load_model``) becomes, static, in the
``garment`` frame (the ``world`` entity): ``aog``, the T-AOG (Or-nodes labelled with their
branch probabilities); ``world/actions/<label>/<keypoint>/{start,end}``, the grasp-point
Gaussians (Eq. 13) as 2-sigma ellipsoids; ``.../trajectory``, the mean trajectory (Eq. 14-15);
``world/garment``, the demonstrated garment; ``scene``, a summary with the PCFG and KETF.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.recorder.errors import RecorderError
from teleop_aog.replay.errors import ReplayError
from teleop_aog.replay.rerun_log import ReplayLog

POSE_PARTS = ("head", "left", "right")
INPUT_AXES = ("trigger", "grip")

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
    ReplayError/RecorderError/LearnerError naming the file otherwise. Called before any output
    is created."""
    source = Path(source)
    if not source.is_file():
        raise ReplayError(f"{source}: no such file")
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
    raise ReplayError(f"{source}: neither an MCAP recording nor a model.json")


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
    for (rig, part), samples in sorted(streams.poses.items()):
        samples.sort(key=lambda s: s[0])
        times = (np.array([t for t, _ in samples], dtype=np.int64) - t0) / 1e9
        vr_from_part = RigidTransform.from_components(
            np.array([p.position.array() for _, p in samples]).reshape(-1, 3),
            Rotation.from_quat(np.array([p.orientation.array() for _, p in samples]).reshape(-1, 4)))
        table_from_part = table_from_vr_world * vr_from_part
        positions, rotations = table_from_part.as_components()
        log.log_poses(f"world/{rig}/{part}", times, positions, rotations.as_quat())
        log.log_path(f"world/{rig}/paths/{part}", times, positions, color=_PART_COLORS[part])
    for (rig, hand), samples in sorted(streams.inputs.items()):
        samples.sort(key=lambda s: s[0])
        times = (np.array([t for t, _ in samples], dtype=np.int64) - t0) / 1e9
        values = np.array([[m.trigger, m.grip] for _, m in samples], dtype=np.float64)
        for k, axis in enumerate(INPUT_AXES):
            log.log_scalars(f"input/{rig}/{hand}/{axis}", times, values[:, k])
    _log_events(streams, log, t0, table_from_vr_world)
    _log_scene(path, streams, log)
    summary.counts = {
        "poses": sum(len(v) for v in streams.poses.values()),
        "inputs": sum(len(v) for v in streams.inputs.values()),
        "events": len(streams.events),
        "scene": len(streams.scenes),
        "invalid": sum(streams.invalid.values()),
        "malformed": sum(streams.malformed.values()),
    }
    return summary


_PART_COLORS = {"head": (200, 200, 200, 255), "left": (66, 133, 244, 255), "right": (234, 67, 53, 255)}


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
        log.log_points(f"world/{rig}/grasps", xyz, labels=[label for _, label in points], color=(255, 200, 0))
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

    _log_garment_shape(msgspec.to_builtins(garment), log, to_table)


# ---- models -------------------------------------------------------------------------------

_START_COLOR, _END_COLOR, _TRAJ_COLOR = (66, 133, 244, 255), (234, 67, 53, 255), (251, 188, 5, 255)


def aog_graph(aog) -> tuple[dict[str, str], list[tuple[str, str]], dict[str, str]]:
    """Nodes ``{id: label}``, edges and kinds of a T-AOG, for :meth:`ReplayLog.log_aog`.

    A terminal shows its action label; an Or-node its branch probabilities (Section IV-A-4),
    in the order of its children.
    """
    nodes, edges, kinds = {}, [], {}
    for nid, node in aog.nodes.items():
        kinds[nid] = node.kind
        if node.kind == "terminal":
            nodes[nid] = node.label
        elif node.kind == "or":
            nodes[nid] = f"OR {nid} (" + " / ".join(f"{p:.2f}" for p in node.probabilities) + ")"
        else:
            nodes[nid] = f"AND {nid}"
        edges += [(nid, child) for child in node.children]
    return nodes, edges, kinds


def _entity_name(text: str) -> str:
    """An entity path part for an action label (``a+b`` joins two keypoints)."""
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in text)


def _xyz(points) -> np.ndarray:
    points = np.asarray(points, dtype=np.float64)
    points = points.reshape(len(points), -1)
    return points if points.shape[1] == 3 else np.hstack([points[:, :2], np.zeros((len(points), 1))])


def inspect_model(path: Path, log: ReplayLog) -> InspectSummary:
    """Log a model: the T-AOG as a graph; per action and grasped keypoint the start and end
    grasp-point Gaussians (Eq. 13) as ellipsoids and the mean trajectory (Eq. 14-15) as a line,
    all in the garment frame (the ``world`` entity); the garment; the PCFG and KETF as text."""
    from teleop_aog.learner.model import load_model

    model = load_model(path)
    nodes, edges, kinds = aog_graph(model.aog)
    log.log_aog(nodes, edges, kinds=kinds)
    counts = {"actions": len(model.actions), "gaussians": 0, "trajectories": 0, "aog nodes": len(nodes)}
    for label, action in sorted(model.actions.items()):
        for keypoint, part in sorted(action.parts.items()):
            base = f"world/actions/{_entity_name(label)}/{_entity_name(keypoint)}"
            for name, gaussian, color in (("start", part.start, _START_COLOR), ("end", part.end, _END_COLOR)):
                if gaussian is not None:
                    log.log_gaussians(f"{base}/{name}", [gaussian.mean], [gaussian.cov], color=color,
                                      labels=[f"{label}: {keypoint} {name}"])
                    counts["gaussians"] += 1
            if part.trajectory is not None and len(part.trajectory) >= 2:
                log.log_line(f"{base}/trajectory", _xyz(part.trajectory), color=_TRAJ_COLOR)
                counts["trajectories"] += 1
    _log_model_garment(model.garment, log)
    log.log_document("scene", _model_document(Path(path), model))
    return InspectSummary(Path(path), "model", counts=counts, calibrated=True)


def _log_model_garment(garment: dict, log: ReplayLog) -> None:
    _log_garment_shape(garment, log, _xyz)


def _log_garment_shape(garment: dict, log: ReplayLog, to_xyz) -> None:
    """The garment's outline and labelled keypoints; ``to_xyz`` maps garment-frame (x, y)
    points into the entity's frame."""
    outline = garment.get("outline") or []
    if len(outline) >= 2:
        log.log_line("world/garment/outline", to_xyz(list(outline) + [outline[0]]), color=(120, 120, 120))
    keypoints = garment.get("keypoints") or {}
    if keypoints:
        names = sorted(keypoints)
        log.log_points("world/garment/keypoints", to_xyz([keypoints[n] for n in names]), labels=names,
                       color=(52, 168, 83), radius=0.008)


def _model_document(path: Path, model) -> str:
    lines = [f"# {path.name}", "", f"- **scene**: {model.scene}", f"- **garment**: {model.garment.get('type')}",
             f"- **created by**: {model.created_by}", f"- **demonstrations**: {len(model.demos)}", ""]
    for label, action in sorted(model.actions.items()):
        lines.append(f"- action **{label}**: seen {action.count} times, features {', '.join(action.features_used)}")
    lines += ["", "## PCFG", "", "```", model.pcfg.strip(), "```"]
    if model.ketf:
        lines += ["", "## KETF", "", "```json", json.dumps(model.ketf, indent=2, sort_keys=True), "```"]
    return "\n".join(lines)
