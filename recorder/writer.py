"""Writing one recording: payloads in, an indexed zstd-chunked MCAP file out.

:class:`EpisodeWriter` is what ``teleop record`` and the synthetic demonstrator write through
(docs/ARCHITECTURE.md "recorder/ (files)"). For each ``write(key, payload, log_time_ns)`` it

- decodes the payload as its key's message (:func:`recorder.messages.decode`: a typed
  decoder that validates, the JSON Schema judging what it refuses); a valid message
  goes to topic ``key`` (schema registered once per file, channel once per key, message
  encoding ``json``); an invalid one is counted and kept verbatim on the schemaless channel
  ``_invalid/<key>``; a key with no schema is recorded schemaless and counted as unknown;
- writes the payload bytes unchanged, with ``log_time`` = the arrival time given,
  ``publish_time`` = the message's own ``timestamp`` (else, or when it does not fit MCAP's
  uint64 ns, the arrival time) and MCAP
  ``sequence`` = a per-channel counter from 0;
- counts drops from gaps in the messages' ``seq`` per key; a ``seq`` that goes backwards is a
  restarted publisher (counted as a restart, not as negative drops). With
  ``WriterConfig.gap_records`` (the live recorder) each gap is also written down, before the
  sample after it, as a ``teleop.Gap`` message on :data:`GAPS_KEY`. A session's writers share
  a :class:`StreamMemory`, so a gap across two files is seen too;
- with ``gap_records``, also writes down what a recorder that joined (or restarted) mid-episode
  lacks from the episode's start: a live rig's SceneInfo says when the episode started and each
  stream's first ``seq`` in it (``episode_start``); a stream first seen at a later ``seq`` gets
  a leading ``teleop.Gap`` from that first ``seq`` on, written when the writer has both (before
  the stream's first sample when the SceneInfo came first, else just before the SceneInfo).

Crash bound: :meth:`EpisodeWriter.flush_if_due` closes the chunk in progress and writes it
out when it holds messages and the last flush is ``flush_interval_s`` (0.5 s) old; the owner
calls it periodically (``teleop record``: every session tick, 50 ms), so after a SIGKILL
nothing older than ~0.55 s was only in memory (``teleop recover`` salvages the rest). The file
object is flushed to the OS, not fsynced: a killed process loses nothing the OS has; a power
cut is not covered. No thread of its own flushes: it would need a lock on the recorder's
per-message path (docs/benchmarks.md "The recorder's per-message costs").

Threads: none of its own and no lock: the caller serialises all calls (the recorder holds
:attr:`recorder.record.Intake.lock`).

On close the file gets a ``teleop.session`` metadata record (rig, scene, subject, episode,
tool version, start time; values the caller did not give are taken from the first
SceneInfo), then the summary and index.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
from msgspec import UNSET

from teleop_aog import __version__
from teleop_aog.recorder.chunk_writer import ChunkWriter
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.messages import (
    FAST_DECODE,
    Gap,
    InvalidMessage,
    SceneInfo,
    Time,
    decode,
    encode,
    invalid_topic,
    key_of_invalid,
    parse_key,
    schema_name_for_key,
    seq_of,
)
from teleop_aog.recorder.schemas import MESSAGE_ENCODING, SCHEMA_ENCODING, schema_bytes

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
    gap_records : bool
        Write a ``teleop.Gap`` message for each gap in a stream's ``seq`` (what a live recorder
        could not recover; files written offline leave their data's own gaps as they are).
    """

    chunk_size: int = 512 * 1024
    flush_interval_s: float = 0.5
    gap_records: bool = False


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
    gaps: list = field(default_factory=list)  # the teleop.Gap messages written (recorder.messages.Gap)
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


#: What a typed decoder raises for a payload it refuses (TypeError: a key without a decoder).
_REFUSED = (msgspec.DecodeError, UnicodeDecodeError, TypeError)


def _stamp_ns(message: object, fallback_ns: int) -> int:
    """A message's own time (ns), else ``fallback_ns`` (no message, no stamp, past uint64)."""
    stamp = getattr(message, "timestamp", None)
    ns = stamp.ns if stamp is not None else None
    return fallback_ns if ns is None else ns


#: Where the recorder writes down what it could not recover (``teleop.Gap``).
GAPS_KEY = "teleop/_recorder/gaps"


@dataclass
class StreamMemory:
    """What a recording session remembers of each stream across its files: the last ``seq``
    and the last message stamp (ns) per key; the latest SceneInfo's ``episode_start`` (its
    time and first ``seq`` per key); the streams seen from a sample with no ``seq`` before
    it (first seen, or a restarted publisher) that no episode start has been set against yet
    (key -> that sample's seq and stamp); and the last ``teleop.Gap`` written on each key (its
    first and last seq)."""

    seq: dict[str, int] = field(default_factory=dict)
    stamp_ns: dict[str, int] = field(default_factory=dict)
    episode_first_seq: dict[str, int] = field(default_factory=dict)
    episode_start_ns: int = 0
    unmatched: dict[str, tuple[int, int]] = field(default_factory=dict)
    gap: dict[str, tuple[int, int]] = field(default_factory=dict)

    def accounts_for(self, key: str, seq: int) -> bool:
        """Whether sample ``seq`` of ``key`` is in the session's files: the last one written on
        the key, or in the key's last gap record with the stream written on past it (the
        end-of-data confirmation, ``recorder.delivery``)."""
        last = self.seq.get(key)
        if last is None:
            return False
        if last == seq:
            return True
        gap = self.gap.get(key)
        return gap is not None and gap[0] <= seq <= gap[1] < last


class SeqTracker:
    """Per-key ``seq`` bookkeeping: gaps are drops, a step backwards is a restart."""

    def __init__(self, stats: WriterStats, last: dict[str, int] | None = None):
        self.last: dict[str, int] = {} if last is None else last  # key -> the last seq seen
        self._stats = stats

    def see(self, key: str, seq: int | None) -> None:
        """Note a message's ``seq`` (None: it has none)."""
        if seq is None:
            return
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
        Chunking, flushing, gap records.
    memory : StreamMemory
        Shared by a session's writers (default: this writer's own).
    """

    def __init__(self, path: str | Path, *, metadata: dict, config: WriterConfig = WriterConfig(),
                 memory: StreamMemory | None = None):
        self.path = Path(path)
        self._metadata = {str(k): str(v) for k, v in metadata.items() if v is not None}
        self._config = config
        self.stats = WriterStats(path=self.path)
        memory = memory if memory is not None else StreamMemory()
        self._seq = SeqTracker(self.stats, memory.seq)
        self._seq_last = memory.seq
        self._stamps = memory.stamp_ns
        self._memory = memory
        self._gaps = 0  # this file's teleop.Gap messages (their own seq)
        self._schema_ids: dict[str, int] = {}
        self._channels: dict[str, int] = {}  # topic -> channel id
        self._kinds: dict[str, tuple[str | None, Callable | None]] = {}  # key -> (schema, typed decoder)
        self._scene = None  # the first valid teleop.SceneInfo (recorder.messages.SceneInfo)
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
            kind = self._kinds[key] = (name, FAST_DECODE.get(name))
        name, fast = kind
        try:
            message = fast(data)  # valid (recorder.messages): the per-message hot path
        except _REFUSED:
            topic, name, message, seq = self._route(key, name, data)
            if publish_time_ns is None:
                publish_time_ns = _stamp_ns(message, log_time_ns)
        else:
            topic = key
            seq = message.seq
            if publish_time_ns is None:
                publish_time_ns = message.timestamp.ns
                if publish_time_ns is None:
                    publish_time_ns = log_time_ns
            if self._scene is None and name == "teleop.SceneInfo":
                self._scene = message
        if seq.__class__ is int:  # SeqTracker.see, inlined; no seq is None or UNSET
            last_seq = self._seq_last.get(key)
            if last_seq is None:
                if self._config.gap_records:
                    self._first_sight(key, seq, log_time_ns, publish_time_ns)
            elif seq != last_seq + 1:
                self._jump(key, last_seq, seq, log_time_ns, publish_time_ns)
            self._seq_last[key] = seq
            self._stamps[key] = publish_time_ns
        if message.__class__ is SceneInfo and message.episode_start is not UNSET and self._config.gap_records:
            self._episode_started(message.episode_start, log_time_ns)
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

    def note(self, **fields: str) -> None:
        """Add fields to the file's ``teleop.session`` record (e.g. ``episode_end="missing"``)."""
        self._metadata.update({k: str(v) for k, v in fields.items()})

    def close(self) -> WriterStats:
        """Finish the file (metadata, summary, index) and return what was written."""
        if self._closed:
            return self.stats
        self._closed = True
        try:
            self._mcap.add_metadata(SESSION_METADATA, self.session_metadata())
            self._mcap.finish()
        finally:
            self._file.close()  # also after a failed finish (a full disk): the flushed chunks stay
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
            value = getattr(self._scene, name, None)
            if not meta.get(name) and value is not None and value is not msgspec.UNSET:
                meta[name] = str(value)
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
    def _jump(self, key: str, last_seq: int, seq: int, log_time_ns: int, publish_time_ns: int) -> None:
        """``seq`` does not follow ``last_seq`` on ``key``: count it, and write a gap down."""
        self._seq.jump(key, last_seq, seq)
        if not self._config.gap_records or key == GAPS_KEY:
            return
        if seq <= last_seq:  # a repeat or a restart is no gap; a restarted publisher's stream starts anew
            self._memory.episode_first_seq.pop(key, None)  # the old publisher's episode start
            self._first_sight(key, seq, log_time_ns, publish_time_ns)
            return
        start_ns = self._stamps.get(key, publish_time_ns)
        self._write_gap(key, last_seq + 1, seq - 1, start_ns, publish_time_ns, log_time_ns)

    def _first_sight(self, key: str, seq: int, log_time_ns: int, publish_time_ns: int) -> None:
        """``key``'s first sample (or a restarted publisher's): set it against the episode start
        known, or keep it until a SceneInfo says (module docstring)."""
        first = self._memory.episode_first_seq.get(key)
        if first is None:
            if key != GAPS_KEY:
                self._memory.unmatched[key] = (seq, publish_time_ns)
        elif seq > first:
            self._leading_gap(key, first, seq, publish_time_ns, log_time_ns)

    def _episode_started(self, start, log_time_ns: int) -> None:
        """A SceneInfo's ``episode_start``: remember it, and write the leading gap of every
        stream first seen before it at a later ``seq`` than the episode's first."""
        memory = self._memory
        memory.episode_first_seq = dict(start.first_seq)
        memory.episode_start_ns = start.timestamp.ns or 0
        for key in [k for k in memory.unmatched if k in start.first_seq]:
            seq, stamp_ns = memory.unmatched.pop(key)
            if seq > start.first_seq[key]:
                self._leading_gap(key, start.first_seq[key], seq, stamp_ns, log_time_ns)

    def _leading_gap(self, key: str, first: int, seq: int, stamp_ns: int, log_time_ns: int) -> None:
        """Samples ``first`` .. ``seq - 1`` of ``key``, from the episode's start, never received."""
        self.stats.drops[key] = self.stats.drops.get(key, 0) + seq - first
        self._write_gap(key, first, seq - 1, self._memory.episode_start_ns, stamp_ns, log_time_ns)

    def _write_gap(self, key: str, first: int, last: int, start_ns: int, end_ns: int, log_time_ns: int) -> None:
        gap = Gap(timestamp=Time.from_ns(log_time_ns), stream=key, first_seq=first, last_seq=last, count=last - first + 1,
                  start=Time.from_ns(min(start_ns, end_ns)), end=Time.from_ns(end_ns), seq=self._gaps)
        self._gaps += 1
        self.stats.gaps.append(gap)
        self._memory.gap[key] = (first, last)
        self.write(GAPS_KEY, encode(gap), log_time_ns)


    def _route(self, key: str, name: str | None, data: bytes) -> tuple[str, str | None, object, int | None]:
        """(topic, schema name or None, message or None, seq) of a payload the typed decoder
        refused (or of a key without a schema): the full validation judges it; counts unknown
        and invalid messages."""
        if name is None:
            self.stats.unknown[key] = self.stats.unknown.get(key, 0) + 1
            return key, None, None, seq_of(data)
        try:
            message = decode(name, data, explain=key not in self.stats.invalid_reasons)
        except InvalidMessage as exc:
            self.stats.invalid[key] = self.stats.invalid.get(key, 0) + 1
            self.stats.invalid_reasons.setdefault(key, exc.reason)
            return invalid_topic(key), None, None, seq_of(data)  # it may still carry its seq
        if self._scene is None and name == "teleop.SceneInfo":
            self._scene = message
        seq = message.seq
        return key, name, message, seq if seq.__class__ is int else None

    def _channel(self, topic: str, name: str | None, key: str) -> int:
        """Register the channel of ``topic`` (first sight in this file); returns its id."""
        if name is None:
            schema_id, encoding = 0, ("" if key_of_invalid(topic) is not None else MESSAGE_ENCODING)
        else:
            schema_id, encoding = self._schema_id(name), MESSAGE_ENCODING
        meta = {"key": key} if topic != key else {}
        if self._rig is None:
            parsed = parse_key(key)
            self._rig = parsed.rig if parsed is not None else None
        channel_id = self._channels[topic] = self._mcap.register_channel(topic, encoding, schema_id, meta)
        return channel_id

    def _schema_id(self, name: str) -> int:
        if name not in self._schema_ids:
            self._schema_ids[name] = self._mcap.register_schema(name, SCHEMA_ENCODING, schema_bytes(name))
        return self._schema_ids[name]

