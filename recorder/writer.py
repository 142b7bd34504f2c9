"""Writing one recording: payloads in, an indexed zstd-chunked MCAP file out.

:class:`EpisodeWriter` is what ``teleop record`` and the synthetic demonstrator write through
(docs/ARCHITECTURE.md "recorder/ (files)"). For each ``write(key, payload, log_time_ns)`` it

- validates the payload against the key's schema (:mod:`recorder.schemas`: its fast path for
  the 90 Hz kinds, else the full validation); a valid message
  goes to topic ``key`` (schema registered once per file, channel once per key, message
  encoding ``json``); an invalid one is counted and kept verbatim on the schemaless channel
  ``_invalid/<key>``; a key with no schema is recorded schemaless and counted as unknown;
- writes the payload bytes unchanged, with ``log_time`` = the arrival time given,
  ``publish_time`` = the message's own ``timestamp`` (else, or when it does not fit MCAP's
  uint64 ns, the arrival time) and MCAP
  ``sequence`` = a per-channel counter from 0;
- counts drops from gaps in the messages' ``seq`` per key; a ``seq`` that goes backwards is a
  restarted publisher (counted as a restart, not as negative drops).

Crash bound: :meth:`EpisodeWriter.flush_if_due` closes the chunk in progress and writes it
out when it holds messages and the last flush is ``flush_interval_s`` (0.5 s) old; the owner
calls it periodically (``teleop record``: every session tick, 50 ms), so after a SIGKILL
nothing older than ~0.55 s was only in memory (``teleop recover`` salvages the rest). The file
object is flushed to the OS, not fsynced: a killed process loses nothing the OS has; a power
cut is not covered. A thread of its own flushing under a lock cost ~0.1 us a message in the
lock alone, on the recorder's 100k msg/s path.

Threads: none of its own and no lock: the caller serialises all calls (the recorder holds
:attr:`recorder.record.Intake.lock`).

On close the file gets a ``teleop.session`` metadata record (rig, scene, subject, episode,
tool version, start time; values the caller did not give are taken from the first
SceneInfo), then the summary and index.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from teleop_aog import __version__
from teleop_aog.recorder.chunk_writer import ChunkWriter
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.schemas import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    fast_reader,
    parse_json,
    schema_bytes,
    schema_name_for_key,
    validate,
)

INVALID_PREFIX = "_invalid/"
SESSION_METADATA = "teleop.session"
#: Session fields filled from the first SceneInfo when the caller left them out.
SCENE_FIELDS = ("rig", "scene", "subject", "episode")


@dataclass(frozen=True)
class WriterConfig:
    """How an :class:`EpisodeWriter` chunks and flushes.

    Parameters
    ----------
    chunk_size : int
        Bytes of uncompressed records after which a chunk is closed early (mcap's own bound).
    flush_interval_s : float
        Seconds after which :meth:`EpisodeWriter.flush_if_due` flushes the chunk in progress
        (the crash bound). 0 turns time-bound flushes off (files written offline in one go).
    """

    chunk_size: int = 512 * 1024
    flush_interval_s: float = 0.5


@dataclass
class WriterStats:
    """What one writer wrote. Counts are per MCAP topic (``_invalid/<key>`` is a topic too);
    ``drops``, ``restarts``, ``invalid`` and ``unknown`` are per key."""

    path: Path
    counts: dict[str, int] = field(default_factory=dict)
    drops: dict[str, int] = field(default_factory=dict)
    restarts: dict[str, int] = field(default_factory=dict)
    invalid: dict[str, int] = field(default_factory=dict)
    invalid_reasons: dict[str, str] = field(default_factory=dict)  # the first reason per key
    unknown: dict[str, int] = field(default_factory=dict)
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    flushes: int = 0

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    @property
    def total_drops(self) -> int:
        return sum(self.drops.values())

    @property
    def total_invalid(self) -> int:
        return sum(self.invalid.values())


def rig_of_key(key: str) -> str | None:
    """``<rig>`` of a ``teleop/<rig>/...`` key, else None."""
    parts = key.split("/")
    return parts[1] if len(parts) > 2 and parts[0] == "teleop" and parts[1] else None


#: MCAP times are uint64 ns; a valid message may still carry a larger timestamp.
MAX_TIME_NS = 2**64 - 1


def stamp_ns(obj: object) -> int | None:
    """``obj["timestamp"]`` (``{sec, nsec}``) as integer ns, or None when absent, malformed or
    past what an MCAP time holds (uint64 ns)."""
    if not isinstance(obj, dict):
        return None
    ts = obj.get("timestamp")
    if not isinstance(ts, dict):
        return None
    sec, nsec = ts.get("sec"), ts.get("nsec")
    if type(sec) is not int or type(nsec) is not int:
        return None
    ns = sec * 1_000_000_000 + nsec
    return ns if 0 <= ns <= MAX_TIME_NS else None


def lenient_json(data: bytes) -> object | None:
    """Parse as Python's json does (NaN allowed), for reading ``seq`` off a rejected payload."""
    try:
        return json.loads(data)
    except (ValueError, UnicodeDecodeError, RecursionError):
        return None


class SeqTracker:
    """Per-key ``seq`` bookkeeping: gaps are drops, a step backwards is a restart."""

    def __init__(self, stats: WriterStats):
        self.last: dict[str, int] = {}  # key -> the last seq seen
        self._stats = stats

    def see(self, key: str, obj: object) -> None:
        """Note the ``seq`` of a parsed payload, if it has an integer one."""
        seq = obj.get("seq") if isinstance(obj, dict) else None
        if type(seq) is int:
            self.see_seq(key, seq)

    def see_seq(self, key: str, seq: int) -> None:
        last = self.last.get(key)
        if last is not None and seq != last + 1:
            self.jump(key, last, seq)
        self.last[key] = seq

    def jump(self, key: str, last: int, seq: int) -> None:
        """``seq`` follows ``last`` but not by one: a gap (drops) or a restart."""
        if seq > last:
            self._stats.drops[key] = self._stats.drops.get(key, 0) + seq - last - 1
        else:
            self._stats.restarts[key] = self._stats.restarts.get(key, 0) + 1


class EpisodeWriter:
    """Write one MCAP recording; see the module docstring for what ``write`` does.

    Parameters
    ----------
    path : str or Path
        The file to create (parent folders are created).
    metadata : dict
        ``teleop.session`` fields known up front (rig, scene, subject, episode, ...);
        values are stored as strings.
    config : WriterConfig
        Chunking and flushing.
    """

    def __init__(self, path: str | Path, *, metadata: dict, config: WriterConfig = WriterConfig()):
        self.path = Path(path)
        self._metadata = {str(k): str(v) for k, v in metadata.items() if v is not None}
        self._config = config
        self.stats = WriterStats(path=self.path)
        self._seq = SeqTracker(self.stats)
        self._seq_last = self._seq.last
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}  # topic -> channel id
        self._kinds: dict[str, tuple[str | None, Callable | None]] = {}  # key -> (schema, fast reader)
        self._scene: dict | None = None
        self._rig: str | None = None  # from the first teleop/<rig>/... key, if no SceneInfo says
        self._start_time_ns = time.time_ns()
        self._last_flush = time.monotonic()
        self._closed = False
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")
        except OSError as exc:
            raise RecorderError(f"{self.path}: cannot create ({exc.strerror})") from exc
        self._mcap = ChunkWriter(self._file, chunk_size=config.chunk_size)
        self._mcap.start(profile="", library=f"teleop-aog/{__version__}")

    # -- public -------------------------------------------------------------------------
    def write(self, key: str, payload: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Record one payload received on ``key`` at ``log_time_ns`` (bytes kept unchanged)."""
        if self._closed:
            raise RecorderError(f"{self.path}: write after close")
        data = payload if type(payload) is bytes else bytes(payload)
        kind = self._kinds.get(key)
        if kind is None:
            name = schema_name_for_key(key)
            kind = self._kinds[key] = (name, fast_reader(name))
        name, fast = kind
        fields = fast(data) if fast is not None else None
        if fields is not None:  # certainly valid (recorder.schemas "fast path"): no parsing
            topic = key
            sec, nsec, seq = fields
            if seq is not None:  # SeqTracker.see_seq, inlined: this is the 100k msg/s path
                last_seq = self._seq_last.get(key)
                if last_seq is not None and seq != last_seq + 1:
                    self._seq.jump(key, last_seq, seq)
                self._seq_last[key] = seq
            if publish_time_ns is None:
                publish_time_ns = sec * 1_000_000_000 + nsec
        else:
            topic, name, obj = self._route(key, name, data)
            self._seq.see(key, obj)
            if publish_time_ns is None:
                publish_time_ns = stamp_ns(obj)
                if publish_time_ns is None:
                    publish_time_ns = log_time_ns
        stats = self.stats
        sequence = stats.counts.get(topic, 0)  # the channel's own counter: one channel per topic
        channel_id = self._channels.get(topic)
        if channel_id is None:
            channel_id = self._channel(topic, name, key)
        self._mcap.add_message(channel_id, log_time_ns, data, publish_time_ns, sequence)
        stats.counts[topic] = sequence + 1
        last = stats.last_log_time_ns
        if last is None or log_time_ns > last:  # in order: the usual case, one comparison
            stats.last_log_time_ns = log_time_ns
            if last is None:
                stats.first_log_time_ns = log_time_ns
        elif log_time_ns < stats.first_log_time_ns:
            stats.first_log_time_ns = log_time_ns

    def close(self) -> WriterStats:
        """Finish the file (metadata, summary, index) and return what was written."""
        if self._closed:
            return self.stats
        self._closed = True
        self._mcap.add_metadata(SESSION_METADATA, self.session_metadata())
        self._mcap.finish()
        self._file.close()
        return self.stats

    def flush_if_due(self, now: float | None = None) -> bool:
        """Write the chunk in progress to the file if it holds messages and the last flush is
        ``flush_interval_s`` old (``now``: ``time.monotonic()``); True if it flushed."""
        interval = self._config.flush_interval_s
        now = time.monotonic() if now is None else now
        if self._closed or interval <= 0 or now - self._last_flush < interval or not self._mcap.pending:
            return False
        self._mcap.flush()
        self._last_flush = now
        self.stats.flushes += 1
        return True

    def session_metadata(self) -> dict[str, str]:
        """The ``teleop.session`` record: caller's fields, then the first SceneInfo's, then the
        rig named by the keys."""
        meta = dict(self._metadata)
        for name in SCENE_FIELDS:
            if not meta.get(name) and self._scene is not None and name in self._scene:
                meta[name] = str(self._scene[name])
        if not meta.get("rig") and self._rig is not None:
            meta["rig"] = self._rig
        meta.setdefault("tool_version", __version__)
        meta.setdefault("start_time_ns", str(self._start_time_ns))
        return meta

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals ----------------------------------------------------------------------
    def _route(self, key: str, name: str | None, data: bytes) -> tuple[str, str | None, object]:
        """(topic, schema name or None, parsed payload or None) for one payload of schema
        ``name`` (None: unknown key) by the full validation; counts unknown and invalid messages."""
        if name is None:
            self.stats.unknown[key] = self.stats.unknown.get(key, 0) + 1
            return key, None, parse_json(data)[0]
        obj, reason = validate(name, data, explain=key not in self.stats.invalid_reasons)
        if reason is None:
            if self._scene is None and name == "teleop.SceneInfo":
                self._scene = obj
            return key, name, obj
        self.stats.invalid[key] = self.stats.invalid.get(key, 0) + 1
        self.stats.invalid_reasons.setdefault(key, reason)
        return INVALID_PREFIX + key, None, lenient_json(data)  # it may still carry its seq

    def _channel(self, topic: str, name: str | None, key: str) -> int:
        """Register the channel of ``topic`` (first sight in this file); returns its id."""
        if name is None:
            schema_id, encoding = 0, ("" if topic.startswith(INVALID_PREFIX) else MESSAGE_ENCODING)
        else:
            schema_id, encoding = self._schema_id(name), MESSAGE_ENCODING
        meta = {"key": key} if topic != key else {}
        if self._rig is None:
            self._rig = rig_of_key(key)
        channel_id = self._channels[topic] = self._mcap.register_channel(topic, encoding, schema_id, meta)
        return channel_id

    def _schema_id(self, name: str) -> int:
        if name not in self._schema_ids:
            self._schema_ids[name] = self._mcap.register_schema(name, SCHEMA_ENCODING, schema_bytes(name))
        return self._schema_ids[name]

