"""The JSON Schemas: the files, their bytes, and the full validation of a payload.

The JSON Schema files live in ``recorder/schemas/<name>.json`` (docs/design.md "Wire and record
format"): Foxglove's published ``foxglove.PoseInFrame``, ``foxglove.FrameTransform`` and
``foxglove.CompressedImage`` (each plus the optional teleop-aog ``seq`` property), and the project's ``teleop.ControllerInput``,
``teleop.Event`` and ``teleop.SceneInfo``, and ``teleop.Gap``, the recorder's own record of
samples it could not recover. The bytes of each file are what goes into every
MCAP file as the schema record (encoding ``jsonschema``).

:func:`validate` is the judge of a payload. It is not the per-message path: the typed decoders
of :mod:`recorder.messages` accept valid payloads without it and only what they refuse comes
here. The verdict comes from ``fastjsonschema`` (the schema compiled to Python code; a flood
of invalid payloads stays cheap); the reason for a rejection from ``jsonschema``'s
``best_match`` (clearer messages), which runs for the first rejection of a stream only when
asked. The constructs used (types, enums, ranges, ``required``, local ``$ref``) mean the same
in draft 7 and 2020-12. Payloads are parsed with hooks that refuse ``NaN``/``Infinity`` and
numbers that overflow to infinity such as ``1e999`` (Python's ``json`` accepts them, JSON has
no such values), and a failure comes back as one short line, e.g.
``pose.position.x: 'a' is not of type 'number'``.
"""

from __future__ import annotations

import json
import math
from functools import cache
from importlib import resources

import fastjsonschema
import jsonschema

from teleop_aog.recorder.errors import RecorderError

SCHEMA_NAMES = ("foxglove.CompressedImage", "foxglove.FrameTransform", "foxglove.PoseInFrame", "teleop.ControllerInput",
                "teleop.Event", "teleop.Gap", "teleop.SceneInfo")
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

_MAX_REASON = 160


@cache
def schema_bytes(name: str) -> bytes:
    """The JSON Schema file of ``name``, byte for byte (what MCAP files carry)."""
    if name not in SCHEMA_NAMES:
        raise RecorderError(f"{name}: unknown schema (known: {', '.join(SCHEMA_NAMES)})")
    return resources.files(__package__).joinpath("schemas", f"{name}.json").read_bytes()


@cache
def _fast_validator(name: str):
    return fastjsonschema.compile(json.loads(schema_bytes(name)))


@cache
def _explaining_validator(name: str):
    schema = json.loads(schema_bytes(name))
    cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)
    cls.check_schema(schema)
    return cls(schema)


def _refuse_constant(token: str):
    raise ValueError(f"{token} is not valid JSON")


def _finite_float(token: str) -> float:
    value = float(token)
    if math.isinf(value):  # Python's json turns 1e999 into inf, which is no JSON value
        raise ValueError(f"{token[:40]} is out of range (overflows to infinity)")
    return value


# One decoder for the process: json.loads(..., parse_constant=...) builds a new one per call.
_STRICT = json.JSONDecoder(parse_constant=_refuse_constant, parse_float=_finite_float)


def parse_json(payload: bytes) -> tuple[object | None, str | None]:
    """Parse strict UTF-8 JSON (no NaN/Infinity): ``(value, None)`` or ``(None, reason)``."""
    try:
        return _STRICT.decode(payload.decode("utf-8")), None
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError
        return None, _shorten(f"not JSON: {exc}")
    except RecursionError:
        return None, "not JSON: nested too deeply"


def validate(name: str, payload: bytes, *, explain: bool = True) -> tuple[dict | None, str | None]:
    """Parse and validate one payload against schema ``name``.

    ``explain=False`` skips the (slow, ~0.1 ms) search for the clearest reason and returns
    fastjsonschema's own words: for a flood of invalid messages of which only the first
    reason is kept.

    Returns
    -------
    (obj, None) when the payload is a valid message, else (None, reason) with a one-line
    reason naming the offending field.
    """
    obj, reason = parse_json(payload)
    if reason is not None:
        return None, reason
    try:
        _fast_validator(name)(obj)
        return obj, None
    except fastjsonschema.JsonSchemaValueException as exc:
        return None, _explain(name, obj, exc.message) if explain else _shorten(exc.message)


def _explain(name: str, obj: object, fallback: str) -> str:
    error = jsonschema.exceptions.best_match(_explaining_validator(name).iter_errors(obj))
    if error is None:  # the two libraries disagree on an edge case: keep the verdict's words
        return _shorten(fallback)
    where = ".".join(str(p) for p in error.absolute_path) or "(message)"
    return _shorten(f"{where}: {error.message}")


def _shorten(text: str) -> str:
    text = " ".join(text.split())
    return text if len(text) <= _MAX_REASON else text[: _MAX_REASON - 3] + "..."
