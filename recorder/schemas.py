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
and 2020-12. Payloads are parsed with hooks that refuse ``NaN``/``Infinity`` and numbers that
overflow to infinity such as ``1e999`` (Python's ``json`` accepts them, JSON has no such values),
and a failure comes back as one short line, e.g. ``pose.position.x: 'a' is not of type 'number'``.

The fast path (:func:`fast_reader`): for the 90 Hz kinds (pose, input, tf) one grammar per
schema whose language holds only payloads the full path accepts -- the members in the order the
project's publishers write them (``fixtures/messages.py``), compact or with JSON whitespace
between tokens, JSON's number grammar bounded so no value can overflow to infinity, ranges
(``nsec``, ``trigger``, ``grip``, ``thumbstick``) written into the grammar, strings limited to
printable ASCII without escapes. Each grammar is written once, as a tree, and compiled to a
program for the C matcher ``recorder._grammar`` (~0.25 us a pose, with ``timestamp`` and
``seq`` read) and to regular expressions (~1.4 us; the fallback where the extension is not
built), where parsing and validating take ~13 us. :func:`fast_matcher` gives the regex match
itself, whose named groups also hold what the learner reads (a pose's position, an input's
grip), so it decodes without JSON (~3 us less a message). A payload the fast path does not
match is not judged by it: the caller takes :func:`validate`. So a miss only costs time; a match
of an invalid payload would be a bug, which ``tests/test_fast_validation.py`` hunts with seeded
mutations of valid payloads, on both engines.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from importlib import resources

import fastjsonschema
import jsonschema

from teleop_aog.recorder.errors import RecorderError

try:
    from teleop_aog.recorder import _grammar
except ImportError:  # installed without a C compiler: the regular expressions alone
    _grammar = None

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


# -- the fast path -------------------------------------------------------------------------
# A grammar is a tree, written once and compiled two ways: to regular expressions (the
# pure-Python path, and the learner's matcher with its named groups) and, when the C extension
# is built, to a program for recorder._grammar (~0.25 us a pose read where the regex takes ~1.4).
# Nodes: Value(kind, group), OneOf(words) and Object(members, optional last member).
# Bytes patterns, so \d is [0-9] only; possessive repeats and optional groups (never followed
# by what they take) save backtracking bookkeeping, and make every construct deterministic,
# which is what lets the C matcher go without backtracking at all.
_WS = rb"[ \t\n\r]*+"  # JSON's four whitespace bytes; \s would also take \f and \v
_UNIT = rb"(?:0(?:\.\d++)?+|1(?:\.0++)?+)"  # a number in [0, 1], no exponent
_TOKENS = {
    "count": rb"(?:0|[1-9]\d{0,17}+)",  # an integer >= 0 below 10**18
    # seconds below 10**10 (year 2286), so sec * 10**9 + nsec always fits MCAP's uint64 times
    "sec": rb"(?:0|[1-9]\d{0,9}+)",
    "nsec": rb"(?:0|[1-9]\d{0,8}+)",  # 0 .. 999999999 by its length
    # A JSON number with at most 16 integer digits and a 2-digit exponent: |x| < 1e116, never inf.
    "number": rb"-?(?:0|[1-9]\d{0,15}+)(?:\.\d++)?+(?:[eE][+-]?\d\d?)?+",
    "unit": _UNIT,
    "signed_unit": rb"-?" + _UNIT,  # a number in [-1, 1]
    "string": rb'"[ !#-\[\]-~]*+"',  # printable ASCII but quote and backslash: needs no escape
}


@dataclass(frozen=True)
class Value:
    """A token of ``kind`` (a key of ``_TOKENS``), captured as the named group ``group``."""

    kind: str
    group: str | None = None


@dataclass(frozen=True)
class OneOf:
    """One of the literal ``words`` (none a prefix of another)."""

    words: tuple[bytes, ...]


@dataclass(frozen=True)
class Object:
    """A JSON object of exactly ``members``, in order, then maybe ``optional``."""

    members: tuple[tuple[str, Value | OneOf | Object], ...]
    optional: tuple[str, Value | OneOf | Object] | None = None


Node = Value | OneOf | Object


def _regex(node: Node, ws: bytes) -> bytes:
    """``node`` as a regular expression, with ``ws`` between tokens (``b""``: compact JSON)."""
    if isinstance(node, Value):
        pattern = _TOKENS[node.kind]
        return pattern if node.group is None else b"(?P<" + node.group.encode() + b">" + pattern + b")"
    if isinstance(node, OneOf):
        return b"(?:" + b"|".join(re.escape(w) for w in node.words) + b")"

    def member(name: str, value: Node) -> bytes:
        return ws + b'"' + name.encode() + b'"' + ws + b":" + ws + _regex(value, ws) + ws

    body = b",".join(member(*m) for m in node.members)
    if node.optional is not None:
        body += b"(?:," + member(*node.optional) + b")?"
    return b"\\{" + body + b"\\}"


def _program(node: Node) -> bytes:
    """``node`` as a recorder._grammar program (its op codes are documented in _grammar.c)."""
    g = _grammar
    if isinstance(node, Value):
        slot = {"sec": g.SLOT_SEC, "nsec": g.SLOT_NSEC, "seq": g.SLOT_SEQ}.get(node.group, 0)
        return bytes([g.OP_VALUE, getattr(g, "K_" + node.kind.upper()), slot])
    if isinstance(node, OneOf):
        return bytes([g.OP_ONE_OF, len(node.words)]) + b"".join(bytes([len(w)]) + w for w in node.words)

    def literal(text: bytes) -> bytes:
        return bytes([g.OP_LITERAL, len(text)]) + text

    def member(name: str, value: Node) -> bytes:
        return literal(b'"' + name.encode() + b'"') + literal(b":") + _program(value)

    body = literal(b",").join(member(*m) for m in node.members)
    if node.optional is not None:
        rest = literal(b",") + member(*node.optional)
        body += bytes([g.OP_OPTIONAL]) + len(rest).to_bytes(2, "little") + rest
    return literal(b"{") + body + literal(b"}")


# Named groups: sec, nsec and seq in every grammar; x, y, z (a pose's position) and grip.
_STAMP = Object((("sec", Value("sec", "sec")), ("nsec", Value("nsec", "nsec"))))
_SEQ = ("seq", Value("count", "seq"))
_BOOL = OneOf((b"true", b"false"))
_VECTOR3 = Object(tuple((axis, Value("number")) for axis in "xyz"))
_QUATERNION = Object(tuple((axis, Value("number")) for axis in "xyzw"))
_FAST_GRAMMARS: dict[str, Object] = {
    "foxglove.PoseInFrame": Object(
        (
            ("timestamp", _STAMP),
            ("frame_id", Value("string")),
            ("pose", Object((("position", Object(tuple((a, Value("number", a)) for a in "xyz"))),
                             ("orientation", _QUATERNION)))),
        ),
        optional=_SEQ,
    ),
    "foxglove.FrameTransform": Object(
        (
            ("timestamp", _STAMP),
            ("parent_frame_id", Value("string")),
            ("child_frame_id", Value("string")),
            ("translation", _VECTOR3),
            ("rotation", _QUATERNION),
        ),
        optional=_SEQ,
    ),
    "teleop.ControllerInput": Object((
        ("timestamp", _STAMP),
        ("hand", OneOf((b'"left"', b'"right"'))),
        _SEQ,
        ("trigger", Value("unit")),
        ("grip", Value("unit", "grip")),
        ("buttons", Object(tuple((b, _BOOL) for b in ("a", "b", "x", "y", "thumbstick", "menu")))),
        ("thumbstick", Object((("x", Value("signed_unit")), ("y", Value("signed_unit"))))),
    )),
}
#: Schemas with a fast path.
FAST_SCHEMAS = tuple(sorted(_FAST_GRAMMARS))
#: What :func:`fast_reader` matches with: "c" (recorder._grammar) or "regex".
FAST_ENGINE = "regex" if _grammar is None else "c"

FastFields = tuple[int, int, int | None]  # (timestamp.sec, timestamp.nsec, seq or None)


@cache
def _compiled(name: str) -> tuple[Callable, Callable]:
    """The compact and the whitespace-tolerant fullmatch of schema ``name``'s grammar."""
    grammar = _FAST_GRAMMARS[name]
    # Compact JSON (what the publishers send) first: whitespace between tokens costs ~1.4 us
    # more a pose in the regex engine, so the spaced grammar only runs when the compact misses.
    return re.compile(_regex(grammar, b"")).fullmatch, re.compile(_WS + _regex(grammar, _WS) + _WS).fullmatch


@cache
def fast_matcher(name: str | None) -> Callable[[bytes], re.Match | None] | None:
    """The fast path of schema ``name`` as a match, or None for a schema without one.

    The match function returns a match (named groups ``sec``, ``nsec``, ``seq`` -- None when
    absent -- plus ``x``, ``y``, ``z`` of a pose's position and an input's ``grip``) for a
    payload that is certainly valid against ``name``, and None for any other payload -- which
    may still be valid: then :func:`validate` decides.
    """
    if name not in _FAST_GRAMMARS:
        return None
    compact, spaced = _compiled(name)

    def match(payload: bytes) -> re.Match | None:
        return compact(payload) or spaced(payload)

    return match


@cache
def fast_reader(name: str | None, engine: str = FAST_ENGINE) -> Callable[[bytes], FastFields | None] | None:
    """:func:`fast_matcher`'s verdict as ``(sec, nsec, seq)`` (``seq`` None when absent), or
    None; None for a schema without a fast path. The recorder's per-message path.

    ``engine``: "c" (the default when recorder._grammar is built) or "regex"; the two give
    the same answers (tests/test_fast_validation.py).
    """
    if name not in _FAST_GRAMMARS:
        return None
    if engine == "c":
        if _grammar is None:
            raise RecorderError("the C fast path (recorder._grammar) is not built in this install")
        return _grammar.Grammar(_program(_FAST_GRAMMARS[name])).read
    compact, spaced = _compiled(name)

    def read(payload: bytes) -> FastFields | None:
        m = compact(payload) or spaced(payload)  # fast_matcher's, inlined: 100k calls a second
        if m is None:
            return None
        sec, nsec, seq = m.group("sec", "nsec", "seq")
        return int(sec), int(nsec), None if seq is None else int(seq)

    return read


def _explain(name: str, obj: object, fallback: str) -> str:
    error = jsonschema.exceptions.best_match(_explaining_validator(name).iter_errors(obj))
    if error is None:  # the two libraries disagree on an edge case: keep the verdict's words
        return _shorten(fallback)
    where = ".".join(str(p) for p in error.absolute_path) or "(message)"
    return _shorten(f"{where}: {error.message}")


def _shorten(text: str) -> str:
    text = " ".join(text.split())
    return text if len(text) <= _MAX_REASON else text[: _MAX_REASON - 3] + "..."
