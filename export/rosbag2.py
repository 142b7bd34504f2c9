"""A recording, or a replay's robot data (:func:`write_robot_bag`), as a rosbag2 directory:
``metadata.yaml`` and one MCAP file with ``ros2msg`` schemas and CDR payloads, which
``ros2 bag``, ``rosbags`` and Foxglove read.

One bag per recording file: a file is one episode (the recorder writes
``<scene>_<episode>.mcap``), so a bag keeps that name and a session directory becomes a
directory of bags with the same tree. One bag for a whole session would put every episode on
the same topics one after the other, and ``ros2 bag play`` would replay the pauses between them.

Messages are built and serialised with ``rosbags`` against its ROS 2 Jazzy typestore, and the
bag is version 9 (``metadata.yaml`` as Jazzy's ``ros2 bag`` writes it). Jazzy is the current
long-term release; the four message types used here have the same definitions (and so the same
CDR bytes) in Humble.

The mapping (docs/export.md "rosbag2"), for a key ``teleop/<rig>/...`` (its ROS 2 name is the key
with a leading ``/``; a character ROS 2 names do not allow becomes ``_``):

=================================  =================================  ==========================
key                                topic                              type
=================================  =================================  ==========================
``teleop/<rig>/<part>/pose``       ``/teleop/<rig>/<part>/pose``      geometry_msgs/msg/PoseStamped
``teleop/<rig>/<hand>/input``      ``/teleop/<rig>/<hand>/joy``       sensor_msgs/msg/Joy
``teleop/<rig>/tf``                ``/tf_static`` (or ``/tf``)        tf2_msgs/msg/TFMessage
``teleop/<rig>/camera/<n>/image``  ``/teleop/<rig>/camera/<n>/image``  sensor_msgs/msg/CompressedImage
``teleop/<rig>/events``            ``/teleop/<rig>/events``           std_msgs/msg/String (JSON)
``teleop/<rig>/scene``             ``/teleop/<rig>/scene``            std_msgs/msg/String (JSON)
``teleop/_recorder/<kind>``        ``/teleop/_recorder/<kind>``       std_msgs/msg/String (JSON)
=================================  =================================  ==========================

Every message is written at its recorded log time; a header's stamp is the message's own
``timestamp`` (the rig's clock), or the log time where a pose has none. ``Joy.axes`` is
``[trigger, grip, thumbstick.x, thumbstick.y]`` and ``Joy.buttons`` is ``[a, b, x, y,
thumbstick, menu]`` (1 pressed), its ``frame_id`` the hand. A camera's picture (``teleop
camera``) keeps its JPEG bytes, ``format`` and ``frame_id``. The transforms go on ``/tf_static``
(one message, latched: transient-local durability) when each parent/child pair keeps one value
through the file, which the rig's calibration does, else every message on ``/tf``. JSON
messages are the recorded payloads verbatim. Payloads that fail their schema and
``_invalid/...`` topics are left out and counted.
"""

from __future__ import annotations

import base64
import contextlib
import re
import shutil
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from teleop_aog.export.errors import ExportError

#: The bag format version: what Jazzy's ``ros2 bag`` writes.
BAG_VERSION = 9
#: The axes and buttons of ``sensor_msgs/msg/Joy``, in order.
JOY_AXES = ("trigger", "grip", "thumbstick.x", "thumbstick.y")
JOY_BUTTONS = ("a", "b", "x", "y", "thumbstick", "menu")
POSE = "geometry_msgs/msg/PoseStamped"
JOY = "sensor_msgs/msg/Joy"
TF = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"
#: Seconds between progress lines while a bag is written.
PROGRESS_S = 2.0

_NOT_IN_A_NAME = re.compile(r"[^A-Za-z0-9_/]")


@dataclass
class BagSummary:
    """What one export wrote: the bag directory, messages per topic, what was left out."""

    source: Path
    bag: Path
    topics: dict[str, int] = field(default_factory=dict)
    types: dict[str, str] = field(default_factory=dict)
    #: payloads that fail their schema, ``_invalid/...`` and keys without a schema, by topic
    skipped: dict[str, int] = field(default_factory=dict)
    static_tf: bool = False

    @property
    def messages(self) -> int:
        return sum(self.topics.values())


def ros_name(key: str) -> str:
    """The ROS 2 name of a key: a leading ``/``, and ``_`` for each character ROS 2 names do not
    allow (a segment that starts with a digit gets a ``_`` before it)."""
    segments = [_NOT_IN_A_NAME.sub("_", s) for s in key.split("/") if s]
    return "/" + "/".join(f"_{s}" if s[:1].isdigit() else s for s in segments)


def ros_topic(key: str, kind: str) -> str:
    """The topic of a key's messages (module docstring); tf is handled by :func:`write_bag`."""
    if kind == "input":
        return ros_name(key.rsplit("/", 1)[0] + "/joy")
    return ros_name(key)


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _latched_qos():
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL, zero, zero,
               QosLiveliness.AUTOMATIC, zero, False)


class _Builder:
    """Turns decoded teleop messages into rosbags message objects."""

    def __init__(self, typestore):
        self.ts = typestore
        t = typestore.types
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Header = t["std_msgs/msg/Header"]
        self.Pose = t["geometry_msgs/msg/Pose"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.Quat = t["geometry_msgs/msg/Quaternion"]
        self.Vec = t["geometry_msgs/msg/Vector3"]
        self.Transform = t["geometry_msgs/msg/Transform"]
        self.TransformStamped = t["geometry_msgs/msg/TransformStamped"]
        self.PoseStamped = t[POSE]
        self.Joy = t[JOY]
        self.TFMessage = t[TF]
        self.String = t[STRING]
        self.CompressedImage = t[COMPRESSED_IMAGE]

    def header(self, stamp_ns: int, frame_id: str):
        return self.Header(stamp=self.Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000),
                           frame_id=frame_id)

    def pose(self, m, log_time_ns: int):
        p, q = m.pose.position, m.pose.orientation
        stamp = m.timestamp.ns if m.timestamp.ns is not None else log_time_ns
        return self.PoseStamped(header=self.header(stamp, m.frame_id),
                                pose=self.Pose(position=self.Point(x=p.x, y=p.y, z=p.z),
                                               orientation=self.Quat(x=q.x, y=q.y, z=q.z, w=q.w)))

    def joy(self, m):
        import numpy as np

        b = m.buttons
        axes = np.array([m.trigger, m.grip, m.thumbstick.x, m.thumbstick.y], dtype=np.float32)
        buttons = np.array([b.a, b.b, b.x, b.y, b.thumbstick, b.menu], dtype=np.int32)
        return self.Joy(header=self.header(m.timestamp.ns, m.hand), axes=axes, buttons=buttons)

    def transform(self, m, log_time_ns: int):
        t, r = m.translation, m.rotation
        stamp = m.timestamp.ns if m.timestamp.ns is not None else log_time_ns
        return self.TransformStamped(
            header=self.header(stamp, m.parent_frame_id), child_frame_id=m.child_frame_id,
            transform=self.Transform(translation=self.Vec(x=t.x, y=t.y, z=t.z),
                                     rotation=self.Quat(x=r.x, y=r.y, z=r.z, w=r.w)))

    def image(self, m, log_time_ns: int):
        import base64

        import numpy as np

        stamp = m.timestamp.ns if m.timestamp.ns is not None else log_time_ns
        return self.CompressedImage(header=self.header(stamp, m.frame_id), format=m.format,
                                    data=np.frombuffer(base64.b64decode(m.data), dtype=np.uint8))

    def string(self, payload: bytes):
        return self.String(data=payload.decode("utf-8"))


def _survey(path: Path) -> tuple[bool, list]:
    """Whether the recording has poses, and its transforms ((message, decoded) in log-time
    order): what must be known before the first message is written."""
    from teleop_aog.recorder.errors import RecorderError
    from teleop_aog.recorder.messages import InvalidMessage, decode, parse_key
    from teleop_aog.recorder.reader import read_messages

    poses, tfs = False, []
    try:
        for m in read_messages(path, log_time_order=False):
            key = parse_key(m.topic)
            if key is None:
                continue
            if key.kind == "pose":
                poses = True
            elif key.kind == "tf":
                try:
                    tfs.append((m, decode("foxglove.FrameTransform", m.data)))
                except InvalidMessage:
                    pass
    except RecorderError as exc:
        raise ExportError(str(exc)) from None
    tfs.sort(key=lambda md: md[0].log_time_ns)
    return poses, tfs


def _decoded(path: Path):
    """(message, decoded or None, kind) of every message of the recording, in log-time order."""
    from teleop_aog.recorder.errors import RecorderError
    from teleop_aog.recorder.messages import InvalidMessage, decode, key_of_invalid, parse_key, schema_name_for_key
    from teleop_aog.recorder.reader import read_messages

    try:
        for m in read_messages(path):
            parsed = parse_key(m.topic)
            schema = m.schema_name or schema_name_for_key(m.topic)
            if parsed is None or key_of_invalid(m.topic) is not None or schema is None:
                yield m, None, None
                continue
            try:
                yield m, decode(schema, m.data), parsed.kind
            except InvalidMessage:
                yield m, None, None
    except RecorderError as exc:
        raise ExportError(str(exc)) from None


def write_bag(path: str | Path, bag: str | Path, progress: Callable[[str], None] | None = None) -> BagSummary:
    """Write the recording ``path`` as the rosbag2 directory ``bag`` (which must not exist).

    The bag is written beside its final name and renamed when complete, so a failed export
    leaves nothing at ``bag``. ``progress`` hears a line every :data:`PROGRESS_S` of writing.

    Raises
    ------
    ExportError
        For a file the recorder cannot read (not MCAP, truncated, corrupt), a recording without
        pose messages, or an existing ``bag``.
    """
    path, bag = Path(path), Path(bag)
    if bag.exists():
        raise ExportError(f"{bag}: already exists; remove it or choose another --out")
    has_poses, tfs = _survey(path)
    if not has_poses:
        raise ExportError(f"{path}: no pose messages (teleop/<rig>/{{head,left,right}}/pose): not an episode of a teleop recording")
    ts = _typestore()
    build = _Builder(ts)
    summary = BagSummary(source=path, bag=bag)
    skipped: Counter = Counter()

    values: dict[tuple[str, str], set] = {}
    for _, d in tfs:
        values.setdefault((d.parent_frame_id, d.child_frame_id), set()).add(
            (d.translation.x, d.translation.y, d.translation.z, d.rotation.x, d.rotation.y, d.rotation.z, d.rotation.w))
    summary.static_tf = bool(tfs) and all(len(v) == 1 for v in values.values())

    with _bag_writer(bag, ts, summary) as write:
        if summary.static_tf:  # one latched message: the first of each pair, at the first tf's log time
            first: dict[tuple[str, str], tuple] = {}
            for m, d in tfs:
                first.setdefault((d.parent_frame_id, d.child_frame_id), (m, d))
            transforms = [build.transform(d, m.log_time_ns) for m, d in first.values()]
            write("/tf_static", TF, tfs[0][0].log_time_ns, build.TFMessage(transforms=transforms), latched=True)
        shown = time.monotonic()
        for m, d, kind in _decoded(path):
            if progress is not None and time.monotonic() - shown > PROGRESS_S:
                shown = time.monotonic()
                progress(f"{path}: {sum(summary.topics.values())} messages written")
            if d is None:
                skipped[m.topic] += 1
            elif kind == "pose":
                write(ros_topic(m.topic, kind), POSE, m.log_time_ns, build.pose(d, m.log_time_ns))
            elif kind == "input":
                write(ros_topic(m.topic, kind), JOY, m.log_time_ns, build.joy(d))
            elif kind == "image":
                write(ros_topic(m.topic, kind), COMPRESSED_IMAGE, m.log_time_ns, build.image(d, m.log_time_ns))
            elif kind == "tf":
                if not summary.static_tf:
                    write("/tf", TF, m.log_time_ns, build.TFMessage(transforms=[build.transform(d, m.log_time_ns)]))
            else:  # events, scene, the recorder's own records: the payload as it was recorded
                write(ros_topic(m.topic, kind), STRING, m.log_time_ns, build.string(m.data))
    summary.skipped = dict(skipped)
    return summary


@contextlib.contextmanager
def _bag_writer(bag: Path, ts, summary: BagSummary):
    """``write(topic, msgtype, log_time_ns, msg, latched=False)`` into a bag written beside its
    final name, in a folder of its own (the storage file takes the bag's name), and renamed to
    ``bag`` when the block ends without an error."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    scratch = bag.with_name(f".{bag.name}.partial")
    if scratch.exists():
        shutil.rmtree(scratch)
    scratch.mkdir(parents=True)
    partial = scratch / bag.name
    try:
        with Writer(partial, version=BAG_VERSION, storage_plugin=StoragePlugin.MCAP) as writer:
            connections: dict[str, object] = {}

            def write(topic: str, msgtype: str, log_time_ns: int, msg, latched: bool = False) -> None:
                conn = connections.get(topic)
                if conn is None:
                    qos = (_latched_qos(),) if latched else ()
                    conn = connections[topic] = writer.add_connection(topic, msgtype, typestore=ts, offered_qos_profiles=qos)
                    summary.types[topic] = msgtype
                writer.write(conn, log_time_ns, ts.serialize_cdr(msg, msgtype))
                summary.topics[topic] = summary.topics.get(topic, 0) + 1

            yield write
        partial.rename(bag)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


JOINT_STATE = "sensor_msgs/msg/JointState"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
POINT_CLOUD = "sensor_msgs/msg/PointCloud2"


def robot_topic(topic: str) -> str:
    """The ROS 2 topic of a robot-data topic (docs/export.md "rosbag2 from a replay")."""
    if topic.endswith("/image"):
        return ros_name(topic) + "/compressed"
    if topic.endswith("/calibration"):
        return ros_name(topic.rsplit("/", 1)[0] + "/camera_info")
    return ros_name(topic)


def write_robot_bag(path: str | Path, bag: str | Path, progress: Callable[[str], None] | None = None) -> BagSummary:
    """Write a replay's robot data ``path`` (``teleop replay --robot-mcap``) as the rosbag2
    directory ``bag`` (which must not exist): joint states and commands as
    ``sensor_msgs/JointState``, end-effector poses as ``geometry_msgs/PoseStamped``, camera
    frames as ``sensor_msgs/CompressedImage`` with their ``sensor_msgs/CameraInfo``, the cloth
    as ``sensor_msgs/PointCloud2``, tf on ``/tf_static`` (the frames written once: ``table``,
    ``garment``) and ``/tf``, and the action segments as ``std_msgs/String`` (their JSON).

    Raises
    ------
    ExportError
        For a file the reader cannot read, one that is not robot data, or an existing ``bag``.
    """
    import numpy as np

    from teleop_aog.export.robot import is_robot_data
    from teleop_aog.recorder.errors import RecorderError
    from teleop_aog.recorder.messages import decode
    from teleop_aog.recorder.reader import read_messages

    path, bag = Path(path), Path(bag)
    if bag.exists():
        raise ExportError(f"{bag}: already exists; remove it or choose another --out")
    if not is_robot_data(path):
        raise ExportError(f"{path}: not a replay's robot data (no teleop.robot metadata)")
    ts = _typestore()
    build = _Builder(ts)
    t = ts.types
    summary = BagSummary(source=path, bag=bag)
    try:
        messages = list(read_messages(path))
        tfs = [(m, decode("foxglove.FrameTransform", m.data)) for m in messages if m.topic == "robot/tf"]
    except RecorderError as exc:
        raise ExportError(str(exc)) from None
    written = Counter(d.child_frame_id for _, d in tfs)
    static = [(m, d) for m, d in tfs if written[d.child_frame_id] == 1]
    summary.static_tf = bool(static)

    def stamp(d: dict) -> int:
        return int(d["timestamp"]["sec"]) * 1_000_000_000 + int(d["timestamp"]["nsec"])

    with _bag_writer(bag, ts, summary) as write:
        if static:
            write("/tf_static", TF, static[0][0].log_time_ns,
                  build.TFMessage(transforms=[build.transform(d, m.log_time_ns) for m, d in static]), latched=True)
        shown = time.monotonic()
        for m in messages:
            if progress is not None and time.monotonic() - shown > PROGRESS_S:
                shown = time.monotonic()
                progress(f"{path}: {sum(summary.topics.values())} messages written")
            topic, when = m.topic, m.log_time_ns
            if topic == "robot/tf":
                d = decode("foxglove.FrameTransform", m.data)
                if written[d.child_frame_id] > 1:
                    write("/tf", TF, when, build.TFMessage(transforms=[build.transform(d, when)]))
                continue
            if topic.endswith("/ee_pose"):
                write(robot_topic(topic), POSE, when, build.pose(decode("foxglove.PoseInFrame", m.data), when))
                continue
            d = m.json()
            header = build.header(stamp(d), d.get("frame_id", ""))
            if topic in ("robot/joint_states", "robot/joint_commands"):
                write(robot_topic(topic), JOINT_STATE, when, t[JOINT_STATE](
                    header=header, name=list(d["name"]), position=np.array(d["position"], dtype=np.float64),
                    velocity=np.array(d["velocity"], dtype=np.float64), effort=np.zeros(0, dtype=np.float64)))
            elif topic.endswith("/image"):
                data = np.frombuffer(base64.b64decode(d["data"]), dtype=np.uint8)
                write(robot_topic(topic), COMPRESSED_IMAGE, when,
                      t[COMPRESSED_IMAGE](header=header, format=d["format"], data=data))
            elif topic.endswith("/calibration"):
                roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
                write(robot_topic(topic), CAMERA_INFO, when, t[CAMERA_INFO](
                    header=header, height=d["height"], width=d["width"], distortion_model=d["distortion_model"],
                    d=np.array(d["D"], dtype=np.float64), k=np.array(d["K"], dtype=np.float64),
                    r=np.array(d["R"], dtype=np.float64), p=np.array(d["P"], dtype=np.float64),
                    binning_x=0, binning_y=0, roi=roi))
            elif topic == "robot/cloth":
                data = np.frombuffer(base64.b64decode(d["data"]), dtype=np.uint8)
                step = int(d["point_stride"])
                fields = [t["sensor_msgs/msg/PointField"](name=f["name"], offset=f["offset"], datatype=f["type"], count=1)
                          for f in d["fields"]]
                write(robot_topic(topic), POINT_CLOUD, when, t[POINT_CLOUD](
                    header=header, height=1, width=len(data) // step, fields=fields, is_bigendian=False,
                    point_step=step, row_step=len(data), data=data, is_dense=True))
            else:  # the action segments: the payload as it was written
                write(robot_topic(topic), STRING, when, build.string(m.data))
    return summary
