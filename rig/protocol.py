"""The messages between the page and the server, one JSON text message each (docs/xr.md).

Page to server, tagged by ``type``:

- ``frame``: one XR frame (WebXR ``XRFrame``): ``n`` the page's frame counter, ``t`` the frame
  time in ms on the page's ``performance.now()`` timeline (``XRFrame.predictedDisplayTime``
  where the browser has it, else the time handed to the ``requestAnimationFrame`` callback),
  ``head`` the viewer pose, ``left``/``right`` the input sources, ``skipped`` frames the page
  did not send since the last one (its socket was backed up). Poses are ``[x, y, z, qx, qy,
  qz, qw]`` in the ``local-floor`` reference space (metres, quaternion scalar last).
- ``pong``: the answer to a ``ping``: its ``id`` and the page's ``performance.now()`` then.
- ``reset``: the ``local-floor`` space was reset (WebXR ``XRReferenceSpaceEvent``); its
  ``transform`` is the new origin in the old space, or null when the browser does not know it.
- ``session``: the XR session ``started`` (with its ``mode``) or ``ended``.

An input source (:class:`Hand`) is a controller (``grip`` and ``aim`` poses: WebXR
``gripSpace`` and ``targetRaySpace``; ``buttons`` values and ``axes`` of its ``xr-standard``
gamepad, WebXR Gamepads Module section 3.3) or a tracked hand (WebXR Hand Input: ``wrist`` the
wrist joint's pose, ``pinch`` the distance from the thumb tip to the index finger tip, m).

Server to page: ``ping`` (``id``) and ``status`` (what the headset shows, :mod:`.bridge`).
Decoding validates: a message that is not JSON, lacks a member, has one of the wrong type or
out of range (a button value outside [0, 1]), or is not finite, is :class:`BadMessage`.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec
from msgspec import Meta, Struct

Count = Annotated[int, Meta(ge=0)]
Unit = Annotated[float, Meta(ge=0.0, le=1.0)]
Axis = Annotated[float, Meta(ge=-1.0, le=1.0)]
#: A pose as sent: position (m) then quaternion (scalar last).
Pose7 = tuple[float, float, float, float, float, float, float]

_STRUCT = {"frozen": True, "kw_only": True, "gc": False, "forbid_unknown_fields": False}


class Hand(Struct, **_STRUCT):
    """One input source of a frame (module docstring)."""

    kind: Literal["controller", "hand"]
    grip: Pose7 | None = None
    aim: Pose7 | None = None
    wrist: Pose7 | None = None
    buttons: list[Unit] = []
    axes: list[Axis] = []
    pinch: Annotated[float, Meta(ge=0.0)] | None = None


class Frame(Struct, tag="frame", tag_field="type", **_STRUCT):
    n: Count
    t: float
    head: Pose7 | None = None
    left: Hand | None = None
    right: Hand | None = None
    skipped: Count = 0


class Pong(Struct, tag="pong", tag_field="type", **_STRUCT):
    id: Count
    t: float


class Reset(Struct, tag="reset", tag_field="type", **_STRUCT):
    transform: Pose7 | None = None


class Session(Struct, tag="session", tag_field="type", **_STRUCT):
    state: Literal["started", "ended"]
    mode: str = ""


PageMessage = Frame | Pong | Reset | Session
_DECODER = msgspec.json.Decoder(PageMessage)
_ENCODER = msgspec.json.Encoder()


class BadMessage(ValueError):
    """A page message that is not valid; the text says why (msgspec names the member)."""


def decode(data: str | bytes) -> PageMessage:
    """The typed message of one WebSocket message; :class:`BadMessage` if it is not one."""
    if isinstance(data, str):
        data = data.encode("utf-8", "surrogatepass")
    try:
        return _DECODER.decode(data)
    except (msgspec.DecodeError, UnicodeDecodeError) as exc:
        raise BadMessage(str(exc)) from None


def ping(ping_id: int) -> str:
    return _ENCODER.encode({"type": "ping", "id": ping_id}).decode()


def status(fields: dict) -> str:
    return _ENCODER.encode({"type": "status", **fields}).decode()


def geometry(lines: list[dict]) -> str:
    return _ENCODER.encode({"type": "geometry", "lines": lines}).decode()
