"""Streaming a recording over zenoh: the engine behind ``teleop stream``.

Every message of the recording is published on its key (the MCAP topic is the key, docs/design.md)
with its payload bytes unchanged, at its original timing: the gaps between log times, divided
by ``rate`` (``rate=0`` sends as fast as the link takes them). One exception: a SceneInfo
without ``episode_start`` (a file written offline: a fixture, another tool's) gets one, as a
live rig's has, so that a recorder meeting the stream mid-episode, later than the caches span,
writes down in a gap record what it lacks from the episode's start (:class:`EpisodeStarts`).
Topics under ``_invalid/`` (what the recorder kept of malformed messages) and
``teleop/_recorder/`` (the recorder's own episode marks) are not the rig's streams and are
never published. A directory plays its ``.mcap``
files in name order, back to back (the pause between two files is not replayed).

Publishing goes through :class:`recorder.delivery.Publishers` (advanced publishers with a
cache of ``cache.seconds`` seconds within ``cache.mb`` MB, so a recorder that lost the link
fetches again what it missed). Each topic's cache is sized from the recording (one pass over
its messages before sending, :func:`stream_sizes`): its largest payload, and its rate in its
busiest second of log time, times ``rate``.
Nothing is sent before a subscriber matches: the engine waits with a timeout, and then gives
the other keys a moment to match too (a subscriber on ``teleop/**`` matches them all at once;
one on a few keys never matches the others). At the end every recorder seen is asked to
confirm it has everything (``StreamResult.delivery``).
"""

from __future__ import annotations

import bisect
import functools
import re
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
from msgspec import UNSET

from teleop_aog.recorder.delivery import RECORDER_CONTROL_PREFIX, CacheBudget, Delivery, Publishers, StreamSize
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.messages import (
    INVALID_PREFIX,
    EpisodeStart,
    Event,
    InvalidMessage,
    decode,
    encode,
    schema_name_for_key,
    seq_of,
)
from teleop_aog.recorder.session import ZenohOptions, open_session
from teleop_aog.utils.pacing import Pacer

#: Topics a stream never publishes (recorder annotations, not rig streams).
SKIPPED_PREFIXES = (INVALID_PREFIX, RECORDER_CONTROL_PREFIX)


@dataclass(frozen=True)
class StreamOptions:
    """What to stream and how.

    ``rate`` scales time (2.0 = twice as fast, 0 = no pacing); ``start_offset_s`` skips that
    many seconds from the start of each file; ``topics`` is a regular expression a topic must
    match (``re.search``); ``match_timeout_s`` bounds the wait for a subscriber; ``cache`` is
    the seconds of samples each publisher keeps for recorders that missed them, and the memory
    all of them may take.
    """

    paths: tuple[Path, ...]
    rate: float = 1.0
    loop: bool = False
    topics: str | None = None
    start_offset_s: float = 0.0
    match_timeout_s: float = 10.0
    cache: CacheBudget = field(default_factory=CacheBudget)
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)


@dataclass
class StreamResult:
    """What was sent: per-topic message counts, wall time spent sending, passes over the input."""

    sent: dict[str, int] = field(default_factory=dict)
    duration_s: float = 0.0
    passes: int = 0
    interrupted: bool = False
    unmatched: tuple[str, ...] = ()
    delivery: Delivery = field(default_factory=Delivery)

    @property
    def total(self) -> int:
        return sum(self.sent.values())

    @property
    def synced(self) -> int:
        """Recorders that confirmed they had everything before the session closed."""
        return len(self.delivery.confirmed)


def compile_topic_filter(pattern: str | None) -> re.Pattern | None:
    if pattern is None:
        return None
    try:
        return re.compile(pattern)
    except re.error as exc:
        raise RecorderError(f"--topics {pattern!r}: not a regular expression: {exc}") from None


def validate_options(options: StreamOptions) -> None:
    """Refuse options that cannot work, naming the flag (pure, no I/O)."""
    if not options.rate >= 0:  # NaN too: the pacer takes no NaN rate
        raise RecorderError(f"--rate {options.rate}: must be >= 0 (0 = as fast as possible)")
    if options.start_offset_s < 0:
        raise RecorderError(f"--start-offset {options.start_offset_s}: must be >= 0")
    if options.match_timeout_s <= 0:
        raise RecorderError(f"--wait {options.match_timeout_s}: must be > 0")
    compile_topic_filter(options.topics)


def stream(options: StreamOptions, *, session=None, stop: threading.Event | None = None) -> StreamResult:
    """Publish the recording(s) in ``options.paths``; return what was sent.

    ``session``: an open zenoh session to publish on (the pytest plugin passes its loopback
    session); by default one is opened per ``options.zenoh`` on the publisher side and closed
    at the end. ``stop``: set it to end the stream early (``result.interrupted``).
    """
    validate_options(options)
    stop = stop or threading.Event()
    topic_filter = compile_topic_filter(options.topics)
    topics = _topics(options.paths, topic_filter)
    sizes = stream_sizes(options.paths, topics, options.rate)
    starts = {path: _episode_starts(path, options, topic_filter) for path in options.paths}  # once, not per --loop pass
    own_session = session is None
    if own_session:
        session = open_session(options.zenoh, listen_default=False)
    try:
        with Publishers(session, sizes, cache=options.cache, name="teleop stream") as publishers:
            result = StreamResult(sent=dict.fromkeys(topics, 0))
            result.unmatched = publishers.wait_matched(options.match_timeout_s, stop)
            started = time.monotonic()
            try:
                _send_passes(options, topic_filter, starts, publishers, result, stop)
            finally:
                result.duration_s = time.monotonic() - started
                result.interrupted = stop.is_set()
                result.delivery = publishers.finish(patient=not stop.is_set())
            return result
    finally:
        if own_session:
            session.close()


def _send_passes(options, topic_filter, starts: dict, publishers, result: StreamResult, stop: threading.Event) -> None:
    while not stop.is_set():
        for path in options.paths:
            _send_file(path, options, topic_filter, starts[path], publishers, result.sent, stop)
            if stop.is_set():
                return
        result.passes += 1
        if not options.loop:
            return


def _send_file(path: Path, options: StreamOptions, topic_filter, starts: EpisodeStarts, publishers, sent: dict,
               stop) -> None:
    """One file at its original timing (:class:`utils.pacing.Pacer`): message i goes out at
    t0 + (log_i - log_0 - offset) / rate, log_0 being the file's first message; its SceneInfo
    with the ``episode_start`` of ``starts`` where it has none."""
    from teleop_aog.recorder.reader import read_messages

    offset_ns = int(options.start_offset_s * 1e9)
    first_ns, pacer = None, None
    for message in read_messages(path):
        if first_ns is None:  # the file's start, whatever the topic filter keeps
            first_ns = message.log_time_ns
            pacer = Pacer(first_ns + offset_ns, options.rate)
        if not _sent(message, first_ns, offset_ns, topic_filter):
            continue
        if pacer.wait_for(message.log_time_ns, stop):
            return
        data = message.data
        if _schema(message.topic) == "teleop.SceneInfo":
            data = with_episode_start(data, starts.at(message.log_time_ns))
        publishers.put(message.topic, data)
        sent[message.topic] += 1


def _sent(message, first_ns: int, offset_ns: int, topic_filter) -> bool:
    """Whether :func:`_send_file` publishes ``message`` (past the offset, a wanted topic)."""
    return message.log_time_ns - first_ns >= offset_ns and _wanted(message.topic, topic_filter)


@functools.lru_cache(maxsize=1024)
def _schema(topic: str) -> str | None:
    """:func:`recorder.messages.schema_name_for_key`, once per topic (it is asked per message)."""
    return schema_name_for_key(topic)


def _episode_starts(path: Path, options: StreamOptions, topic_filter) -> EpisodeStarts:
    """:class:`EpisodeStarts` of the file at ``path`` as :func:`_send_file` sends it."""
    from teleop_aog.recorder.reader import read_messages

    offset_ns = int(options.start_offset_s * 1e9)
    return EpisodeStarts.of(read_messages(path), lambda m, first_ns: _sent(m, first_ns, offset_ns, topic_filter))


def _episode_start_event(message) -> Event | None:
    """``message`` as a valid ``episode_start`` event of a rig (not a recorder's own), else None."""
    if message.topic.startswith(SKIPPED_PREFIXES) or _schema(message.topic) != "teleop.Event":
        return None
    try:
        event = decode("teleop.Event", message.data, explain=False)
    except InvalidMessage:
        return None
    return event if event.kind == "episode_start" else None


@dataclass(frozen=True)
class EpisodeStarts:
    """The ``episode_start`` of each episode of a file as the stream sends it.

    An episode runs from the log time of its ``episode_start`` event to the next one's (a
    message logged at the event's own time is in it, whichever of the two the file holds
    first). Its :class:`recorder.messages.EpisodeStart` is the event's timestamp and the
    ``seq`` of each key's first sent message in it (a key whose first message has no integer
    ``seq`` is left out). ``times_ns`` the events' log times, ascending; ``starts`` theirs.
    """

    times_ns: tuple[int, ...]
    starts: tuple[EpisodeStart, ...]

    @classmethod
    def of(cls, messages, sent) -> EpisodeStarts:
        """From a file's ``messages`` in log-time order; ``sent(message, first_log_time_ns)``
        says whether the stream publishes one (the offset and the topic filter)."""
        times: list[int] = []
        starts: list[EpisodeStart] = []
        seen: set[str] = set()  # the keys whose first message in the episode in progress was taken
        latest: dict[str, tuple[int, bytes]] = {}  # each key's first sent message at its latest log time
        first_ns = None

        def take(topic: str, data: bytes) -> None:
            if starts and topic not in seen:
                seen.add(topic)
                seq = seq_of(data)
                if seq is not None:
                    starts[-1].first_seq[topic] = seq

        for message in messages:
            t = message.log_time_ns
            if first_ns is None:
                first_ns = t
            event = _episode_start_event(message)
            if event is not None:
                times.append(t)
                starts.append(EpisodeStart(timestamp=event.timestamp, first_seq={}))
                seen = set()
                for topic, (t_topic, data) in latest.items():  # logged at the event's time, before it in the file
                    if t_topic == t:
                        take(topic, data)
            if sent(message, first_ns):
                if latest.get(message.topic, (None,))[0] != t:
                    latest[message.topic] = (t, message.data)
                take(message.topic, message.data)
        return cls(tuple(times), tuple(starts))

    def at(self, log_time_ns: int) -> EpisodeStart | None:
        """The start of the episode a message logged at ``log_time_ns`` is in (None before the
        file's first ``episode_start`` event: where that episode began is not in the file)."""
        k = bisect.bisect_right(self.times_ns, log_time_ns) - 1
        return self.starts[k] if k >= 0 else None


def with_episode_start(payload: bytes, start: EpisodeStart | None) -> bytes:
    """A SceneInfo ``payload`` with ``start`` as its ``episode_start`` if it has none; else,
    with no ``start``, or when it is not a valid SceneInfo, the payload unchanged (the
    recorder judges it)."""
    if start is None:
        return payload
    try:
        scene = decode("teleop.SceneInfo", payload, explain=False)
    except InvalidMessage:
        return payload
    if scene.episode_start is not UNSET:
        return payload
    return encode(msgspec.structs.replace(scene, episode_start=start))


def _wanted(topic: str, topic_filter: re.Pattern | None) -> bool:
    if topic.startswith(SKIPPED_PREFIXES):
        return False
    return topic_filter is None or topic_filter.search(topic) is not None


def _topics(paths: tuple[Path, ...], topic_filter) -> list[str]:
    """Every topic to publish (publishers are declared before sending): from each file's
    summary when it has message counts, else from a pass over its messages."""
    seen: dict[str, None] = {}
    for path in paths:
        counted = _summary_topics(path)
        if counted is None:
            from teleop_aog.recorder.reader import read_messages

            counted = [m.topic for m in read_messages(path)]
        for topic in counted:
            if _wanted(topic, topic_filter):
                seen.setdefault(topic, None)
    if not seen:
        where = ", ".join(str(p) for p in paths)
        what = f" matching --topics {topic_filter.pattern!r}" if topic_filter else ""
        raise RecorderError(f"{where}: no messages to stream{what}")
    return list(seen)


def _summary_topics(path: Path) -> list[str] | None:
    """Topics with at least one message, by channel id, from the MCAP summary (None if absent)."""
    from mcap.reader import make_reader

    from teleop_aog.recorder.reader import check_mcap

    check_mcap(path)
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # a damaged summary: the message pass reports the file properly
        return None
    if summary is None or summary.statistics is None:
        return None
    counts = summary.statistics.channel_message_counts
    return [summary.channels[cid].topic for cid in sorted(summary.channels) if counts.get(cid, 0) > 0]


def stream_sizes(paths: tuple[Path, ...], topics: list[str], rate: float) -> list[StreamSize]:
    """Each topic's :class:`recorder.delivery.StreamSize` from the recordings: its largest
    payload, and its rate as its busiest second of log time (the most intervals between its
    messages within any closed second: 30 for 31 messages 1/30 s apart; a sporadic stream's
    bursts count, not its mean; at least 1 Hz) times ``rate`` (``rate`` 0, as fast as
    possible: the recording's own rate, so the cache holds that many seconds of the recording)."""
    import numpy as np

    from teleop_aog.recorder.reader import read_messages

    wanted = set(topics)
    largest = dict.fromkeys(topics, 0)
    busiest = dict.fromkeys(topics, 1)
    for path in paths:
        times: dict[str, list[int]] = {t: [] for t in topics}
        for message in read_messages(path, log_time_order=False):
            if message.topic in wanted:
                times[message.topic].append(message.log_time_ns)
                largest[message.topic] = max(largest[message.topic], len(message.data))
        for topic, ts in times.items():
            if len(ts) > 1:
                t = np.sort(np.asarray(ts, dtype=np.int64))
                intervals = np.searchsorted(t, t + 1_000_000_000, side="right") - 1 - np.arange(len(t))
                busiest[topic] = max(busiest[topic], int(intervals.max()))
    scale = rate if rate > 0 else 1.0
    return [StreamSize(t, rate_hz=busiest[t] * scale, payload_bytes=largest[t]) for t in topics]
