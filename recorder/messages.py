"""The wire format in one place: stream keys and the typed teleop messages.

Every reader and writer of teleop messages goes through this module: the recorder's writer
(verdict, stamp and ``seq`` of each payload), ``teleop info``, the learner, ``teleop inspect``
and the publishers in ``fixtures/``. Nobody else parses a key or a payload.

Keys (docs/design.md "Wire and record format"): ``teleop/<rig>/<part>/<kind>`` for the 90 Hz
streams (part ``head``, ``left`` or ``right``; kind ``pose`` or ``input``),
``teleop/<rig>/camera/<name>/image`` for a rig's camera (part ``camera/<name>``, kind
``image``: :func:`camera_key`) and ``teleop/<rig>/<kind>`` for ``events``, ``scene`` and ``tf``; the recorder's own records are
under ``teleop/_recorder/`` (``events``, and ``gaps``: :class:`Gap`). A payload that fails its
schema is recorded on ``_invalid/<key>``.

Messages are ``msgspec`` structs that mirror the JSON Schemas in ``recorder/schemas/``
field for field, with the schemas' ranges as constraints. Decoding a payload is one call of a
compiled ``msgspec`` decoder (cheaper than ``json.loads`` alone; docs/benchmarks.md), which
also validates. The schema stays the judge: a payload ``msgspec`` rejects is checked against
the JSON Schema (:func:`recorder.schemas.validate`), so a valid payload that ``msgspec``'s
stricter typing refuses (``"sec": 1.0`` for an integer) is still valid and is converted
leniently. The one deviation, shared with :func:`recorder.schemas.parse_json`: numbers that
overflow a float64 (``1e999``) are refused.

Structs are frozen, keyword-only and, like the schemas, ignore members they do not know.
Optional members the payload left out are ``msgspec.UNSET``. Foxglove's time has no required
members (its published schemas say so), teleop's time requires both: :class:`FoxgloveTime`
and :class:`Time`.
"""

from __future__ import annotations

import base64
import json
from typing import Annotated, Any, Literal, NamedTuple

import msgspec
import numpy as np
from msgspec import UNSET, Meta, Struct, UnsetType
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.schemas import validate

NS_PER_S = 1_000_000_000
#: MCAP times are uint64 ns; a valid message may still carry a larger timestamp.
MAX_TIME_NS = 2**64 - 1
INVALID_PREFIX = "_invalid/"
PARTS = ("head", "left", "right")
HANDS = ("left", "right")

#: Schema names by a key's kind (its last segment).
SCHEMA_BY_KIND = {
    "pose": "foxglove.PoseInFrame",
    "input": "teleop.ControllerInput",
    "events": "teleop.Event",
    "scene": "teleop.SceneInfo",
    "tf": "foxglove.FrameTransform",
    "gaps": "teleop.Gap",
    "image": "foxglove.CompressedImage",
}


# -- keys ----------------------------------------------------------------------------------


class StreamKey(NamedTuple):
    """A parsed ``teleop/...`` key: ``rig``, ``part`` (None for rig-wide streams) and ``kind``
    (the last segment: ``pose``, ``input``, ``events``, ``scene``, ``tf``, ``image``, or another
    word for a stream without a schema)."""

    rig: str
    part: str | None
    kind: str

    @property
    def schema_name(self) -> str | None:
        return SCHEMA_BY_KIND.get(self.kind)

    @property
    def hand(self) -> str | None:
        """``left``/``right`` for a hand's stream, else None."""
        return self.part if self.part in HANDS else None

    @property
    def camera(self) -> str | None:
        """The camera's name for a camera's pictures (:func:`camera_key`), else None."""
        if self.kind == "image" and self.part is not None and self.part.startswith("camera/"):
            return self.part[len("camera/"):]
        return None


def parse_key(key: str) -> StreamKey | None:
    """``teleop/<rig>[/<part>]/<kind>`` as a :class:`StreamKey`; None for any other key
    (including ``_invalid/...`` topics)."""
    segments = key.split("/")
    if len(segments) < 3 or segments[0] != "teleop" or not segments[1] or not all(segments[2:]):
        return None
    part = "/".join(segments[2:-1]) or None
    return StreamKey(segments[1], part, segments[-1])


def stream_key(rig: str, kind: str, part: str | None = None) -> str:
    """The key of a rig's stream: ``stream_key("rig0", "pose", "left")`` -> ``teleop/rig0/left/pose``."""
    return f"teleop/{rig}/{part}/{kind}" if part else f"teleop/{rig}/{kind}"


def camera_key(rig: str, name: str) -> str:
    """The key of a rig's camera ``name``: ``camera_key("rig0", "head")`` -> ``teleop/rig0/camera/head/image``."""
    return stream_key(rig, "image", f"camera/{name}")


def schema_name_for_key(key: str) -> str | None:
    """The schema a key's payloads follow, by its kind; None for a key without one."""
    parsed = parse_key(key)
    return None if parsed is None else parsed.schema_name


def invalid_topic(key: str) -> str:
    """The schemaless topic that keeps the rejected payloads of ``key`` verbatim."""
    return INVALID_PREFIX + key


def key_of_invalid(topic: str) -> str | None:
    """``key`` of an ``_invalid/<key>`` topic, else None."""
    return topic[len(INVALID_PREFIX):] if topic.startswith(INVALID_PREFIX) else None


# -- messages ------------------------------------------------------------------------------

Count = Annotated[int, Meta(ge=0)]
Unit = Annotated[float, Meta(ge=0.0, le=1.0)]
SignedUnit = Annotated[float, Meta(ge=-1.0, le=1.0)]
Nanoseconds = Annotated[int, Meta(ge=0, le=999_999_999)]
Positive = Annotated[float, Meta(gt=0.0)]
Hand = Literal["left", "right"]
Level = Literal["low", "median", "high"]
EVENT_KINDS = ("episode_start", "episode_end", "grasp", "release", "action", "annotation")

_STRUCT = {"frozen": True, "kw_only": True, "gc": False}


def _ns(sec: int, nsec: int) -> int | None:
    ns = sec * NS_PER_S + nsec
    return ns if ns <= MAX_TIME_NS else None


class Time(Struct, **_STRUCT):
    """teleop's ``time``: ``sec`` and ``nsec`` since the Unix epoch, both required."""

    sec: Count
    nsec: Nanoseconds

    @property
    def ns(self) -> int | None:
        """Integer nanoseconds, or None past what an MCAP time holds (uint64)."""
        return _ns(self.sec, self.nsec)

    @classmethod
    def from_ns(cls, t_ns: int) -> Time:
        return cls(sec=t_ns // NS_PER_S, nsec=t_ns % NS_PER_S)


class FoxgloveTime(Struct, **_STRUCT):
    """Foxglove's ``time``: the same members, neither required by its published schemas."""

    sec: Count | UnsetType = UNSET
    nsec: Nanoseconds | UnsetType = UNSET

    @property
    def ns(self) -> int | None:
        """Integer nanoseconds, or None when a member is missing or the time is past uint64."""
        if self.sec is UNSET or self.nsec is UNSET:
            return None
        return _ns(self.sec, self.nsec)

    @classmethod
    def from_ns(cls, t_ns: int) -> FoxgloveTime:
        return cls(sec=t_ns // NS_PER_S, nsec=t_ns % NS_PER_S)


class Vector3(Struct, **_STRUCT):
    x: float
    y: float
    z: float

    def array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z])


class Quaternion(Struct, **_STRUCT):
    """A rotation quaternion, scalar last (Foxglove's and scipy's order)."""

    x: float
    y: float
    z: float
    w: float

    def array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z, self.w])


class Pose(Struct, **_STRUCT):
    """Foxglove's ``Pose``: frame ``child`` in frame ``parent`` (``table_in_vr_world``)."""

    position: Vector3
    orientation: Quaternion

    def transform(self) -> RigidTransform:
        """The pose as ``parent_from_child``: ``p_parent = transform.apply(p_child)``.

        Raises
        ------
        RecorderError
            For a zero or non-finite quaternion, or a non-finite position.
        """
        q, t = self.orientation.array(), self.position.array()
        if not (np.isfinite(q).all() and np.isfinite(t).all()) or np.linalg.norm(q) < 1e-9:
            raise RecorderError(f"pose {t.tolist()} {q.tolist()}: not finite or a zero quaternion")
        return RigidTransform.from_components(t, Rotation.from_quat(q))

    @classmethod
    def from_transform(cls, parent_from_child: RigidTransform, decimals: int | None = None) -> Pose:
        """The pose of a transform (quaternion with w >= 0), rounded to ``decimals`` if given."""
        t, rotation = parent_from_child.as_components()
        q = rotation.as_quat(canonical=True)
        if decimals is not None:
            t, q = np.round(t, decimals) + 0.0, np.round(q, decimals) + 0.0  # + 0.0: no -0.0
        return cls(position=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
                   orientation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))


class PoseInFrame(Struct, **_STRUCT):
    """``foxglove.PoseInFrame``: a head or controller pose (``frame_id`` ``vr_world``)."""

    timestamp: FoxgloveTime
    frame_id: str
    pose: Pose
    seq: Count | UnsetType = UNSET


class FrameTransform(Struct, **_STRUCT):
    """``foxglove.FrameTransform``: ``child_frame_id``'s pose in ``parent_frame_id``."""

    timestamp: FoxgloveTime
    parent_frame_id: str
    child_frame_id: str
    translation: Vector3
    rotation: Quaternion
    seq: Count | UnsetType = UNSET

    def transform(self) -> RigidTransform:
        """``parent_from_child``, as :meth:`Pose.transform`."""
        return Pose(position=self.translation, orientation=self.rotation).transform()


class Buttons(Struct, **_STRUCT):
    a: bool
    b: bool
    x: bool
    y: bool
    thumbstick: bool
    menu: bool


class Thumbstick(Struct, **_STRUCT):
    x: SignedUnit
    y: SignedUnit


class ControllerInput(Struct, **_STRUCT):
    """``teleop.ControllerInput``: one controller's trigger, grip (> 0.5: holding), buttons."""

    timestamp: Time
    hand: Hand
    seq: Count
    trigger: Unit
    grip: Unit
    buttons: Buttons
    thumbstick: Thumbstick


class Event(Struct, **_STRUCT):
    """``teleop.Event``: episode bounds, grasps, releases, actions, annotations."""

    timestamp: Time
    kind: Literal[EVENT_KINDS]
    episode: Count
    hand: Hand | None
    data: dict[str, Any]
    seq: Count | UnsetType = UNSET


class Features(Struct, **_STRUCT):
    """What a scene's recording lets the learner use (docs/design.md "Scenes", the paper's Table I)."""

    procedure: bool
    grasp_point: bool
    trajectory: Literal["none", "predefined", "estimated", "full"]


class GarmentInfo(Struct, **_STRUCT):
    """The demonstrated garment: ``size`` [w, l] (m), its frame's ``pose`` in ``table``,
    ``keypoints`` and ``outline`` in the garment frame (m), ``roles`` by keypoint."""

    type: str
    size: tuple[Positive, Positive]
    pose: Pose
    keypoints: dict[str, tuple[float, float]]
    roles: dict[str, str]
    outline: list[tuple[float, float]] | UnsetType = UNSET


class Calibration(Struct, **_STRUCT):
    table_in_vr_world: Pose


class EpisodeStart(Struct, **_STRUCT):
    """When the episode in progress started and each stream's first ``seq`` in it (by key):
    what a recorder that joins mid-episode lacks is written down from there (``teleop.Gap``)."""

    timestamp: Time
    first_seq: dict[str, Count]


class SceneInfo(Struct, **_STRUCT):
    """``teleop.SceneInfo``: the scene of an episode (fidelity, features, garment, calibration);
    ``episode_start`` on a live rig's SceneInfo during an episode (absent in older files)."""

    timestamp: Time
    seq: Count | UnsetType = UNSET
    rig: str | UnsetType = UNSET
    scene: Literal["A", "B", "C", "D", "E", "F"]
    physics: Level
    interaction: Level
    alpha: Unit
    beta: Unit
    features: Features
    garment: GarmentInfo
    calibration: Calibration
    subject: str
    episode: Count
    episode_start: EpisodeStart | UnsetType = UNSET

    def garment_from_vr(self) -> RigidTransform:
        """``vr_world`` -> ``garment`` (docs/design.md "Frames and units"): the inverse of
        ``vr_from_table * table_from_garment``."""
        vr_from_table = self.calibration.table_in_vr_world.transform()
        table_from_garment = self.garment.pose.transform()
        return (vr_from_table * table_from_garment).inv()


class Gap(Struct, **_STRUCT):
    """``teleop.Gap``: samples ``first_seq`` .. ``last_seq`` of ``stream`` that the recorder
    never received and could not recover; ``start``/``end`` are the stamps of the samples
    around the gap (a gap from an episode's start: the episode's start), ``timestamp`` when
    the recorder noticed it."""

    timestamp: Time
    stream: str
    first_seq: Count
    last_seq: Count
    count: Annotated[int, Meta(ge=1)]
    start: Time
    end: Time
    seq: Count | UnsetType = UNSET


class CompressedImage(Struct, **_STRUCT):
    """``foxglove.CompressedImage``: one camera picture, ``data`` its bytes in base64 (as the
    schema has it: JSON carries no bytes), ``format`` ``jpeg`` from ``teleop camera``."""

    timestamp: FoxgloveTime
    frame_id: str
    data: str
    format: str
    seq: Count | UnsetType = UNSET

    def __post_init__(self) -> None:
        # The schema's contentEncoding: the verdict's fastjsonschema checks it with Python's
        # lenient b64decode, so the typed decoder does the same (a ValueError refuses).
        base64.b64decode(self.data)


TeleopMessage = PoseInFrame | FrameTransform | ControllerInput | Event | SceneInfo | Gap | CompressedImage
MESSAGE_TYPES: dict[str, type] = {
    "foxglove.PoseInFrame": PoseInFrame,
    "foxglove.FrameTransform": FrameTransform,
    "teleop.ControllerInput": ControllerInput,
    "teleop.Event": Event,
    "teleop.SceneInfo": SceneInfo,
    "teleop.Gap": Gap,
    "foxglove.CompressedImage": CompressedImage,
}


# -- decoding and encoding -----------------------------------------------------------------


class InvalidMessage(RecorderError):
    """A payload that is not a valid message of its schema; ``reason`` names the field."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


def _typed_decoder(cls: type):
    """The compiled decoder of ``cls``, plus the UTF-8 check msgspec skips for members it does
    not know (JSON text is UTF-8; an ASCII payload, the usual one, needs no decoding)."""
    decode = msgspec.json.Decoder(cls).decode

    def typed(payload: bytes):
        message = decode(payload)
        if not payload.isascii():
            payload.decode("utf-8")
        return message

    return typed


#: Each schema's typed decoder: what a hot path calls first. It raises msgspec.DecodeError or
#: UnicodeDecodeError for anything :func:`decode` must judge.
FAST_DECODE = {name: _typed_decoder(cls) for name, cls in MESSAGE_TYPES.items()}
_DECODE_ERRORS = (msgspec.DecodeError, UnicodeDecodeError)


def decode(schema_name: str, payload: bytes, *, explain: bool = True) -> TeleopMessage:
    """The typed message of ``payload``, valid against schema ``schema_name``.

    ``explain=False`` skips the search for the clearest reason of a rejection (for a flood of
    invalid payloads of which only the first reason is kept).

    Raises
    ------
    InvalidMessage
        The payload is not valid against the schema (the reason names the offending field).
    KeyError
        ``schema_name`` is not one of :data:`MESSAGE_TYPES`.
    """
    try:
        return FAST_DECODE[schema_name](payload)
    except _DECODE_ERRORS:
        pass
    obj, reason = validate(schema_name, payload, explain=explain)  # the JSON Schema decides
    if reason is not None:
        raise InvalidMessage(reason)
    try:  # valid, but outside msgspec's stricter types (e.g. 1.0 or 2e50 for an integer)
        return msgspec.convert(_integral_floats_as_ints(obj), MESSAGE_TYPES[schema_name], strict=False)
    except msgspec.ValidationError as exc:
        raise InvalidMessage(f"not representable: {exc}") from None


def _integral_floats_as_ints(value: Any) -> Any:
    """``value`` with every float that has no fractional part as an int (JSON Schema 2020-12
    counts ``1.0`` and ``2e50`` as integers; a float member takes an int as well)."""
    if isinstance(value, float):
        return int(value) if value.is_integer() else value
    if isinstance(value, list):
        return [_integral_floats_as_ints(v) for v in value]
    if isinstance(value, dict):
        return {k: _integral_floats_as_ints(v) for k, v in value.items()}
    return value


class _SeqOnly(Struct, gc=False):
    seq: Any = None


_SEQ_DECODER = msgspec.json.Decoder(_SeqOnly)


def seq_of(payload: bytes) -> int | None:
    """The integer ``seq`` member of a JSON object payload, or None: for drop counting on any
    stream, including rejected payloads (read as leniently as Python's json, NaN and all)."""
    try:
        seq = _SEQ_DECODER.decode(payload).seq
    except _DECODE_ERRORS:
        try:
            obj = json.loads(payload)
        except (ValueError, UnicodeDecodeError, RecursionError):
            return None
        seq = obj.get("seq") if isinstance(obj, dict) else None
    return seq if type(seq) is int else None


def _numpy_scalar(obj: object) -> object:
    if isinstance(obj, np.generic):  # numpy's float64 and int64 are not encoded by msgspec itself
        return obj.item()
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


_ENCODER = msgspec.json.Encoder(enc_hook=_numpy_scalar)


def encode(message: TeleopMessage) -> bytes:
    """Compact JSON of a message, members in the struct's order, unset ones left out."""
    return _ENCODER.encode(message)
