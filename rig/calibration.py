"""The table frame from three touched corners, kept in a file; the garment's place on it.

Frames (docs/design.md "Frames and units"): ``vr_world`` is WebXR ``local-floor`` (+y up, -z
forward); ``table`` has its origin at a corner of the table top and +z up; ``garment`` is on
the table. Names say direction: ``vr_from_table`` maps table coordinates to ``vr_world``
(``p_vr = vr_from_table.apply(p_table)``), which is SceneInfo's ``table_in_vr_world``.

The operator touches the table's corner that becomes the origin, then its two neighbours, in
either order, with the right controller's tip (the origin of its WebXR ``targetRaySpace``):

    x = a / |a|,  z = (a x b) / |a x b| pointing up,  y = z x x

with ``(a, b)`` the two edges from ``p0`` in the order that makes ``z`` point up, so the
table lies in the frame's +x +y quadrant and the frame is the same whichever neighbour was
touched first: x runs along the edge that has the table on its left, seen from above. The
table's size is ``(|a|, b . y)``. Touches that cannot be a table's corner are refused: edges shorter than
:data:`MIN_EDGE_M`, a corner angle more than :data:`MAX_SKEW_DEG` from a right angle, or a
top tilted more than :data:`MAX_TILT_DEG` from level.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
from scipy.spatial.transform import RigidTransform, Rotation

from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.messages import Pose
from teleop_aog.rig.errors import RigError

MIN_EDGE_M = 0.10
MAX_SKEW_DEG = 15.0
MAX_TILT_DEG = 20.0
UP_IN_VR = np.array([0.0, 1.0, 0.0])
FILE_FORMAT = "teleop-xr-calibration/1"


class CalibrationError(RigError):
    """Touched points that do not make a table corner (the text says what to do)."""


@dataclass(frozen=True)
class TableCalibration:
    """The table in ``vr_world``: ``vr_from_table``, its ``size`` (m along table x, y) and the
    three touched ``corners`` (``vr_world``, m)."""

    vr_from_table: RigidTransform
    size: tuple[float, float]
    corners: tuple[tuple[float, float, float], ...]

    def pose(self) -> Pose:
        """SceneInfo's ``calibration.table_in_vr_world``."""
        return Pose.from_transform(self.vr_from_table, 6)

    def after_reset(self, old_from_new: RigidTransform) -> TableCalibration:
        """The same table after ``local-floor`` was reset: ``old_from_new`` is the new origin
        in the old space (``XRReferenceSpaceEvent.transform``)."""
        new_from_old = old_from_new.inv()
        corners = new_from_old.apply(np.asarray(self.corners, dtype=float))
        return TableCalibration(new_from_old * self.vr_from_table, self.size, tuple(map(tuple, corners.tolist())))


def table_from_corners(points) -> TableCalibration:
    """The table frame of three touched points ``[p0, p1, p2]`` in ``vr_world`` (module
    docstring); :class:`CalibrationError` for points that make no table corner."""
    p = np.asarray(points, dtype=float)
    if p.shape != (3, 3) or not np.isfinite(p).all():
        raise CalibrationError(f"expected three finite 3-D points, got {p.tolist()}")
    a, b = p[1] - p[0], p[2] - p[0]
    for name, edge in (("first", a), ("second", b)):
        if np.linalg.norm(edge) < MIN_EDGE_M:
            raise CalibrationError(f"the {name} edge is {np.linalg.norm(edge) * 100:.1f} cm: touch corners at least "
                                   f"{MIN_EDGE_M * 100:.0f} cm apart")
    normal = np.cross(a, b)
    if normal @ UP_IN_VR < 0:
        a, b, normal = b, a, -normal
    angle = math.degrees(math.acos(np.clip(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0)))
    if abs(angle - 90.0) > MAX_SKEW_DEG:
        raise CalibrationError(f"the corner's edges meet at {angle:.0f} deg: touch a corner, then the two corners next to it")
    z = normal / np.linalg.norm(normal)
    tilt = math.degrees(math.acos(np.clip(z @ UP_IN_VR, -1.0, 1.0)))
    if tilt > MAX_TILT_DEG:
        raise CalibrationError(f"the touched top is tilted {tilt:.0f} deg from level: touch the table top's corners")
    x = a / np.linalg.norm(a)
    y = np.cross(z, x)
    rotation = Rotation.from_matrix(np.column_stack([x, y, z]))
    size = (float(np.linalg.norm(a)), float(b @ y))
    return TableCalibration(RigidTransform.from_components(p[0], rotation), size, tuple(map(tuple, p.tolist())))


# -- the file ------------------------------------------------------------------------------


class _File(msgspec.Struct, frozen=True, kw_only=True):
    format: str
    table_in_vr_world: Pose
    size: tuple[float, float]
    corners: list[tuple[float, float, float]]
    made: str = ""


def save(calibration: TableCalibration, path: Path) -> None:
    """Write ``calibration`` to ``path`` (JSON; atomically, so a crash leaves the old file)."""
    record = _File(format=FILE_FORMAT, table_in_vr_world=calibration.pose(), size=calibration.size,
                   corners=list(calibration.corners), made=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    partial.write_bytes(msgspec.json.format(msgspec.json.encode(record)) + b"\n")
    os.replace(partial, path)


def load(path: Path) -> TableCalibration:
    """The calibration kept in ``path``; RigError naming the file if it is not one."""
    try:
        record = msgspec.json.decode(path.read_bytes(), type=_File)
    except FileNotFoundError:
        raise RigError(f"{path}: no such calibration file") from None
    except (msgspec.DecodeError, UnicodeDecodeError) as exc:
        raise RigError(f"{path}: not a calibration file ({exc})") from None
    if record.format != FILE_FORMAT:
        raise RigError(f"{path}: format {record.format!r}, expected {FILE_FORMAT!r}")
    try:
        vr_from_table = record.table_in_vr_world.transform()
    except (RecorderError, RigError) as exc:
        raise RigError(f"{path}: table_in_vr_world: {exc}") from None
    return TableCalibration(vr_from_table, tuple(record.size), tuple(tuple(c) for c in record.corners))


def default_path() -> Path:
    """Where the calibration is kept unless ``--calibration`` says otherwise."""
    base = os.environ.get("XDG_CONFIG_HOME") or os.path.join(os.path.expanduser("~"), ".config")
    return Path(base) / "teleop-aog" / "xr" / "calibration.json"


# -- the garment's pose on the table -------------------------------------------------------


def parse_garment_pose(text: str) -> RigidTransform:
    """``table_from_garment`` from ``X,Y[,YAW_DEG]`` (m, m, degrees about the table's +z) or a
    JSON file holding ``{"x": .., "y": .., "yaw_deg": ..}`` or a Pose (``position``,
    ``orientation``); RigError naming the flag or the file."""
    path = Path(text)
    if path.suffix == ".json" or path.is_file():
        try:
            obj = json.loads(path.read_text())
        except FileNotFoundError:
            raise RigError(f"--garment-pose {text}: no such file") from None
        except (ValueError, UnicodeDecodeError) as exc:
            raise RigError(f"{path}: not JSON ({exc})") from None
        return _pose_from_json(obj, str(path))
    parts = text.split(",")
    try:
        values = [float(v) for v in parts]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise RigError(f"--garment-pose {text}: expected X,Y[,YAW_DEG] (metres, degrees) or a JSON file")
    return _planar(*values)


def _planar(x: float, y: float, yaw_deg: float = 0.0) -> RigidTransform:
    return RigidTransform.from_components([x, y, 0.0], Rotation.from_euler("z", yaw_deg, degrees=True))


def _pose_from_json(obj, where: str) -> RigidTransform:
    if isinstance(obj, dict) and {"x", "y"} <= obj.keys():
        try:
            values = [float(obj["x"]), float(obj["y"]), float(obj.get("yaw_deg", 0.0))]
        except (TypeError, ValueError):
            values = [math.nan]
        if all(math.isfinite(v) for v in values):
            return _planar(*values)
    try:
        return msgspec.convert(obj, Pose).transform()
    except (msgspec.ValidationError, RecorderError) as exc:
        raise RigError(f"{where}: expected {{\"x\", \"y\", \"yaw_deg\"}} (m, degrees) or a Pose ({exc})") from None
