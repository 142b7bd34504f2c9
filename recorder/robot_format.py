"""The robot data format: the MCAP kind a replay writes its robot side in
(``teleop replay --robot-mcap``, :mod:`replay.robot_data`) and ``teleop export`` reads
(:mod:`export.robot`): the metadata record's name, the topics and the schemas this kind adds
to the recorder's (docs/design.md "A replay's robot data"). One definition, for the writer
and the reader."""

from __future__ import annotations

KIND = "teleop.robot"
JOINT_STATES = "robot/joint_states"
JOINT_COMMANDS = "robot/joint_commands"
ACTIONS = "robot/actions"
TF = "robot/tf"
CLOTH = "robot/cloth"
WORLD = "world"
ARMS = ("left", "right")
#: ``foxglove.PackedElementField`` type of a float32.
FLOAT32 = 7


def ee_topic(arm: str) -> str:
    return f"robot/{arm}/ee_pose"


def image_topic(camera: str) -> str:
    return f"robot/cameras/{camera}/image"


def image_camera(topic: str) -> str | None:
    """The camera whose images ``topic`` carries (:func:`image_topic`'s inverse), else None."""
    head, tail = "robot/cameras/", "/image"
    if topic.startswith(head) and topic.endswith(tail) and len(topic) > len(head) + len(tail):
        return topic[len(head):-len(tail)]
    return None


def calibration_topic(camera: str) -> str:
    return f"robot/cameras/{camera}/calibration"


_TIME = {"type": "object", "title": "time", "properties": {
    "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}
_POSE = {"title": "foxglove.Pose", "type": "object", "properties": {
    "position": {"title": "foxglove.Vector3", "type": "object",
                 "properties": {k: {"type": "number"} for k in "xyz"}},
    "orientation": {"title": "foxglove.Quaternion", "type": "object",
                    "properties": {k: {"type": "number"} for k in "xyzw"}}}}
_FOXGLOVE = "Foxglove's published {} field definitions (foxglove-sdk schemas/jsonschema)"
_NUMBERS = {"type": "array", "items": {"type": "number"}}
#: The schemas this module adds (the recorder's own, ``recorder/schemas/``, give the poses, tf and
#: images: ``foxglove.CompressedImage`` is one file for a rig's cameras and a replay's).
SCHEMAS = {
    "teleop.JointState": {
        "title": "teleop.JointState",
        "description": "Joint positions (rad, or m for a prismatic joint) and velocities at one instant: "
                       "sensor_msgs/JointState without effort (Foxglove has no joint-state schema)",
        "type": "object",
        "properties": {"timestamp": _TIME, "name": {"type": "array", "items": {"type": "string"}},
                       "position": _NUMBERS, "velocity": _NUMBERS},
        "required": ["timestamp", "name", "position", "velocity"]},
    "teleop.ActionSegment": {
        "title": "teleop.ActionSegment",
        "description": "One executed atomic action of a replay: its label (the AOG's action) and time span",
        "type": "object",
        "properties": {"timestamp": _TIME, "start": _TIME, "end": _TIME, "label": {"type": "string"},
                       "index": {"type": "integer", "minimum": 0}},
        "required": ["timestamp", "start", "end", "label", "index"]},
    "foxglove.CameraCalibration": {
        "title": "foxglove.CameraCalibration", "description": "Camera calibration parameters",
        "$comment": _FOXGLOVE.format("foxglove.CameraCalibration"), "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"},
                       "width": {"type": "integer", "minimum": 0}, "height": {"type": "integer", "minimum": 0},
                       "distortion_model": {"type": "string"}, "D": _NUMBERS,
                       "K": {**_NUMBERS, "minItems": 9, "maxItems": 9}, "R": {**_NUMBERS, "minItems": 9, "maxItems": 9},
                       "P": {**_NUMBERS, "minItems": 12, "maxItems": 12}}},
    "foxglove.PointCloud": {
        "title": "foxglove.PointCloud", "description": "A collection of N-dimensional points",
        "$comment": _FOXGLOVE.format("foxglove.PointCloud"), "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE,
                       "point_stride": {"type": "integer", "minimum": 0},
                       "fields": {"type": "array", "items": {
                           "title": "foxglove.PackedElementField", "type": "object",
                           "properties": {"name": {"type": "string"}, "offset": {"type": "integer", "minimum": 0},
                                          "type": {"type": "integer", "minimum": 0, "maximum": 8}}}},
                       "data": {"type": "string", "contentEncoding": "base64"}}},
}
