"""Message schemas: which schema a zenoh key carries, the schema bytes, and validation.

The JSON Schema files live in ``recorder/schemas/<name>.json`` (DESIGN.md "Wire and record
format"): Foxglove's published ``foxglove.PoseInFrame`` and ``foxglove.FrameTransform`` (plus
the optional teleop-aog ``seq`` property), and the project's ``teleop.ControllerInput``,
``teleop.Event`` and ``teleop.SceneInfo``. The bytes of each file are what goes into every
MCAP file as the schema record (encoding ``jsonschema``).

Validators are compiled once per process. The verdict comes from ``fastjsonschema`` (the
schema compiled to Python code: ~5 us a pose message, where ``jsonschema`` takes ~80 us, too slow
for a recorder that must keep up with 100k msg/s); the reason for a rejection comes from
``jsonschema``'s ``best_match`` (clearer messages), which only runs for invalid payloads. The
constructs used (types, enums, ranges, ``required``, local ``$ref``) mean the same in draft 7
and 2020-12. Payloads are parsed with a hook that refuses ``NaN``/``Infinity`` (Python's
``json`` accepts them, JSON does not), and a failure comes back as one short line, e.g.
``pose.position.x: 'a' is not of type 'number'``.
"""

from __future__ import annotations

import json
from functools import cache
from importlib import resources

import fastjsonschema
import jsonschema

from recorder.errors import RecorderError

#: Schema names by the last segment of a key (``teleop/<rig>/left/pose`` -> ``pose``).
SCHEMA_BY_SUFFIX = {
    "pose": "foxglove.PoseInFrame",
    "input": "teleop.ControllerInput",
    "events": "teleop.Event",
    "scene": "teleop.SceneInfo",
    "tf": "foxglove.FrameTransform",
}
SCHEMA_NAMES = tuple(sorted(set(SCHEMA_BY_SUFFIX.values())))
SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

_MAX_REASON = 160


def schema_name_for_key(key: str) -> str | None:
    """The schema of a stream, by its key's last segment; None for an unknown kind of key."""
    if not key.startswith("teleop/"):
        return None
    return SCHEMA_BY_SUFFIX.get(key.rsplit("/", 1)[-1])


@cache
def schema_bytes(name: str) -> bytes:
    """The JSON Schema file of ``name``, byte for byte (what MCAP files carry)."""
    if name not in SCHEMA_NAMES:
        raise RecorderError(f"{name}: unknown schema (known: {', '.join(SCHEMA_NAMES)})")
    return resources.files("recorder").joinpath("schemas", f"{name}.json").read_bytes()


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


# One decoder for the process: json.loads(..., parse_constant=...) builds a new one per call.
_STRICT = json.JSONDecoder(parse_constant=_refuse_constant)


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
