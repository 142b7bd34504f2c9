"""Recording zenoh streams into MCAP files: the engine behind ``teleop record``.

Data path: each sample is written in the zenoh delivery thread that brought it
(:class:`Intake`): arrival time stamped, then :class:`recorder.writer.EpisodeWriter` (validation,
``_invalid/<key>`` and seq drops live there), under a lock that the session loop takes every
``TICK_S`` for the keys, the status, the limits and the time-bound flush
(:meth:`recorder.writer.EpisodeWriter.flush_if_due`: a crash loses at most what arrived in the
last ``flush_interval_s + TICK_S``, about 0.55 s). No queue of our own: a writer that falls
behind holds zenoh's delivery back, which pushes back through zenoh to BLOCK publishers instead
of losing data (docs/ARCHITECTURE.md says why not a writer thread). Two exceptions: at the
start, live samples wait in memory while the recorder fetches the publishers' caches
(:meth:`Intake.hold`), so that a recorder that joins late writes each stream from its history
on, in order; and a rig met again after an outage has its samples wait until its streams have
caught up, so that they are written in the order it put them, as do all live samples while the
cache of a publisher met after the start is fetched (:mod:`recorder.rejoin`).

Files: ``<out_dir>/<scene>_<episode:03d>.mcap`` (scene from SceneInfo, ``X`` while unknown).
A file's name is settled when it is closed (the scene or the episode number may arrive after
the first message); a crashed file keeps the name it was opened under. Split modes:

- ``episode`` (default): a new file at each ``episode_start`` event, unless the current file
  holds no episode yet. What arrives before the first episode, or between an ``episode_end``
  and the next ``episode_start``, stays in the file of the episode around it: nothing
  received is dropped.
- ``none``: one file; ``size:MB`` / ``duration:S``: a new file when the current one passes
  that size on disk or that span of log time.

Episodes can also be marked by hand (``toggle_episode``, the space key of ``teleop record``):
the recorder then writes ``teleop.Event`` messages of its own on ``teleop/_recorder/events``,
so the rig's own streams stay byte-identical. ``restart_episode`` (key ``r``) deletes the
current file and records the episode again.
"""

from __future__ import annotations

import dataclasses
import errno
import os
import shutil
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from teleop_aog.recorder.defaults import DEFAULT_MIN_FREE_MB
from teleop_aog.recorder.delivery import RECORDER_CONTROL_PREFIX, RecorderPresence, fetch_history, subscribe
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.messages import Event, InvalidMessage, Time, decode, encode
from teleop_aog.recorder.rejoin import HeldSamples, Publisher, PublisherWatch, publisher_of
from teleop_aog.recorder.session import ZenohOptions, open_session
from teleop_aog.recorder.writer import EpisodeWriter, StreamMemory, WriterConfig, WriterStats

RECORDER_EVENTS_KEY = "teleop/_recorder/events"
#: The longest an end-of-data query waits for the lock a write holds, s.
SYNC_LOCK_WAIT_S = 0.5
UNKNOWN_SCENE = "X"
Sample = tuple[str, bytes, int]  # (key, payload, arrival_ns)


@dataclass(frozen=True)
class SplitPolicy:
    """When to start a new file: ``mode`` in none|episode|size|duration, ``limit`` in bytes or s."""

    mode: str = "episode"
    limit: float = 0.0

    @classmethod
    def parse(cls, text: str) -> SplitPolicy:
        """``none``, ``episode``, ``size:MB`` or ``duration:S``; RecorderError naming the flag."""
        mode, _, value = text.partition(":")
        if mode in ("none", "episode") and not value:
            return cls(mode)
        if mode in ("size", "duration") and value:
            try:
                limit = float(value)
            except ValueError:
                limit = -1.0
            if limit > 0:
                return cls(mode, limit * 1e6 if mode == "size" else limit)
        raise RecorderError(f"--split {text}: expected none, episode, size:MB or duration:S (a number > 0)")


#: How often the free space is looked at while recording, s.
DISK_CHECK_S = 1.0


@dataclass(frozen=True)
class RecordOptions:
    """What to subscribe to, where to write, when to stop.

    ``duration_s`` / ``episodes``: stop after that much wall time / that many ``episode_end``
    events (None: until stopped). ``min_free_mb``: stop cleanly when the output directory's
    file system has less free space than this (0: never).
    """

    out_dir: Path
    keys: tuple[str, ...] = ("teleop/**",)
    split: SplitPolicy = field(default_factory=SplitPolicy)
    duration_s: float | None = None
    episodes: int | None = None
    zenoh: ZenohOptions = field(default_factory=ZenohOptions)
    writer: WriterConfig = field(default_factory=WriterConfig)
    min_free_mb: float = DEFAULT_MIN_FREE_MB


def validate_options(options: RecordOptions) -> None:
    """Refuse options that cannot work, naming the flag (pure, no I/O)."""
    if options.duration_s is not None and options.duration_s <= 0:
        raise RecorderError(f"--duration {options.duration_s:g}: must be > 0 seconds")
    if options.episodes is not None and options.episodes <= 0:
        raise RecorderError(f"--episodes {options.episodes}: must be >= 1")
    if not options.keys:
        raise RecorderError("--keys: at least one key expression is needed")
    if not options.min_free_mb >= 0:
        raise RecorderError(f"--min-free {options.min_free_mb:g}: must be >= 0 MB")
    if options.out_dir.exists() and not options.out_dir.is_dir():
        raise RecorderError(f"{options.out_dir}: exists and is not a directory (--out)")


# -- the zenoh side ----------------------------------------------------------------------
class Intake:
    """Where zenoh's callbacks hand samples to the recorder: each sample is written in the
    delivery thread that brought it, under one lock shared with the session loop.

    ``callback`` cannot raise (zenoh would drop the sample silently): the first error of a
    write is kept in ``error`` for the session loop to raise, and later samples are refused.
    Once the files are closed (:meth:`close`), a sample whose callback was already under way
    when the subscribers were undeclared is counted in ``RecordResult.after_close``, not
    written into a file nobody would close.

    History (:meth:`hold`, :meth:`release`): while the recorder fetches the publishers' caches
    (``recorder.delivery.fetch_history``), live samples are held back; then history and held
    samples are written together in the order the publishers put them (their zenoh
    timestamps), each once. A sample delivered again (the same publisher's sequence number,
    zenoh's ``source_sn``, not above the last one written on its key: zenoh-ext's own history
    and recovery bring some of what the recorder fetched itself) is counted in
    ``RecordResult.duplicates`` and not written. A lower number from another
    publisher is a restarted one: written. (Duplicates are told apart on one publisher per key
    at a time, a rig's case.)

    Publishers met again (:mod:`recorder.rejoin`): from a publisher's liveliness token lost
    (:meth:`lose`) until it and every other publisher lost with it have caught up (:meth:`back`,
    :meth:`fetched`), their samples are held in :class:`recorder.rejoin.HeldSamples` and written
    in put order as far as each publisher still catching up has come; and every live sample
    is held while the cache of a publisher met after the start (:meth:`meet`) is fetched.
    """

    def __init__(self, recorder: Recorder, on_written: Callable[[Sample, int], None] | None = None):
        self.lock = threading.Lock()
        self.error: BaseException | None = None
        self.last_arrival_ns = 0
        self._recorder = recorder
        self._on_written = on_written
        self._closed = False
        self._held: list | None = None  # while history is fetched: (order, key, data, arrival_ns, source_info)
        self._lost = HeldSamples(STEERING)  # the samples of publishers lost, until they have caught up
        self._sn: dict[str, int] = {}  # key -> the source_sn of the last sample written on it
        self._source: dict[str, Publisher] = {}  # key -> the publisher of that sample

    def hold(self) -> None:
        """Hold live samples back from now until :meth:`release`."""
        with self.lock:
            self._held = []

    def release(self, history: list) -> None:
        """Write ``history`` (zenoh samples from the caches) and the samples held back since
        :meth:`hold`, merged in put order, each once, all with the log time of now; write live
        samples straight on from now."""
        arrival_ns = time.time_ns()
        fetched = [_entry(sample, arrival_ns) for sample in history]
        with self.lock:
            held, self._held = self._held or [], None
            self._recorder.result.history += len(fetched)
            written = self._write_all(sorted(fetched + held, key=lambda e: e[0])) + self._write_ready()
        self._report(written)

    # -- publishers met again (recorder.rejoin.PublisherWatch calls these) ----------------------
    def lose(self, publisher: Publisher, key: str) -> None:
        """``publisher``'s token on ``key`` is gone: hold its samples from now."""
        with self.lock:
            last = self._sn.get(key, -1) if self._source.get(key) == publisher else -1
            self._lost.lose(publisher, key, last)

    def meet(self, publisher: Publisher, key: str) -> bool:
        """``publisher``'s token on ``key`` appeared (not one lost): unless its samples are being
        written already, or the recorder is still fetching the history it starts with, hold
        every live sample until the recorder has fetched its cache (:meth:`fetched`); a lost
        publisher on ``key`` is replaced by it. True if held."""
        with self.lock:
            if self._held is not None or self._source.get(key) == publisher or self._lost.is_lost(publisher):
                return False  # during the start, the start's own history fetch has it
            replaced = self._lost.keys.get(key)
            if replaced is not None:
                self._lost.forget(replaced)
            self._lost.lose(publisher, key, -1, met=True)
            written = self._write_ready()
        self._report(written)
        return True

    def is_lost(self, publisher: Publisher) -> bool:
        with self.lock:
            return self._lost.is_lost(publisher)

    def back(self, publisher: Publisher, newest_sn: int | None) -> None:
        """``publisher``'s token is back and its cache's newest sample is ``newest_sn``."""
        with self.lock:
            self._recorder.result.rejoins += self._lost.back(publisher, newest_sn, time.monotonic())
            written = self._write_ready()
        self._report(written)

    def fetched(self, publisher: Publisher, samples: list) -> None:
        """What the recorder fetched of ``publisher``'s cache
        (:meth:`recorder.rejoin.HeldSamples.fetched`)."""
        arrival_ns = time.time_ns()
        with self.lock:
            self._recorder.result.history += len(samples)
            mine = [(sample.source_info.source_sn, _entry(sample, arrival_ns)) for sample in samples
                    if sample.source_info is not None and publisher_of(sample.source_info) == publisher]
            self._lost.fetched(publisher, mine, time.monotonic())
            written = self._write_ready()
        self._report(written)

    def settle(self) -> None:
        """Write what time has let out of the held samples (the session loop's every tick)."""
        with self.lock:
            written = self._write_ready() if self._lost.keys or self._lost.per_key else []
        self._report(written)

    def overdue(self):
        """:meth:`recorder.rejoin.HeldSamples.overdue`, now."""
        with self.lock:
            return self._lost.overdue(time.monotonic())

    def forget(self, publisher: Publisher) -> None:
        """``publisher`` stays away (undeclared): wait for it no longer."""
        with self.lock:
            self._lost.forget(publisher)
            written = self._write_ready()
        self._report(written)

    def _write_ready(self) -> list:
        """Write what the held samples of lost or met publishers allow (under the lock); nothing
        while the start's history is fetched: those go out merged with it (:meth:`release`)."""
        return [] if self._held is not None else self._write_all(self._lost.ready())

    def _write_all(self, entries: list) -> list:
        """Write held ``entries`` in the order given, under the lock, with the log time of now
        (logged when written, and no earlier than the last write, :meth:`Recorder.write`, so a
        reader in log-time order sees each stream in put order); what was written (a write
        error is kept for the session loop, as in :meth:`callback`)."""
        arrival_ns = time.time_ns()
        written = []
        try:
            for _, key, data, _, info in entries:
                if self._write(key, data, arrival_ns, info):
                    written.append((key, data, arrival_ns))
        except BaseException as exc:
            self.error = self.error or exc
        return written

    def _report(self, written: list) -> None:
        if self._on_written is not None:
            for entry in written:
                self._on_written(entry, time.time_ns())

    def on_miss(self, miss) -> None:
        """zenoh could not recover ``miss.nb`` samples from ``miss.source`` (its seq gap is
        written down by the writer as a teleop.Gap when the next sample arrives)."""
        with self.lock:
            self._recorder.result.missed += miss.nb

    def lacking(self, wanted: dict[str, int], wait_s: float = SYNC_LOCK_WAIT_S) -> dict[str, int | None]:
        """Of ``wanted`` (key -> a publisher's last ``seq``: its end-of-data query), the keys whose
        seq is not in the files yet, each with the last seq written on it (None: none, or not
        known: the lock was not free within ``wait_s``, a write under way that long). Called from
        zenoh's query thread; it never waits longer than ``wait_s``."""
        if not self.lock.acquire(timeout=wait_s):
            return dict.fromkeys(wanted)
        try:
            return self._recorder.lacking(wanted)
        finally:
            self.lock.release()

    def close(self) -> RecordResult:
        """Close the recorder's files (what is still held of lost publishers written first, in
        put order); from now on samples are counted, not written."""
        with self.lock:
            written = self._write_all(self._lost.release_all())
            self._closed = True
            result = self._recorder.close()
            result.early = self._lost.early
        self._report(written)
        return result

    def callback(self, sample) -> None:
        """Called by zenoh for every sample."""
        arrival_ns = time.time_ns()
        try:
            key, data = str(sample.key_expr), sample.payload.to_bytes()
            with self.lock:
                if self._held is not None:
                    self._held.append(_entry(sample, arrival_ns, key, data))
                    return
                if self._lost.keys or self._lost.per_key:  # publishers lost or met, or samples held
                    written = self._through_hold(sample, key, data, arrival_ns)
                    self._report(written)  # in the lock: rare, and the order reported is the written one
                    return
                written = self._write(key, data, arrival_ns, sample.source_info)
            if written and self._on_written is not None:
                self._on_written((key, data, arrival_ns), time.time_ns())
        except BaseException as exc:  # disk full, a bug: stop the session, say why
            if self.error is None:
                self.error = exc

    def _through_hold(self, sample, key: str, data: bytes, arrival_ns: int) -> list:
        """A live sample while publishers are lost or samples held (under the lock): held if
        its publisher is lost, its key has samples held (never written ahead of them) or a
        publisher met after the start has its cache fetched, else written; what this let
        out, in the order written."""
        held, info = self._lost, sample.source_info
        publisher = publisher_of(info)
        lost = held.keys.get(key)
        if lost is not None and info is not None and publisher != lost:
            held.forget(lost)  # another publisher on the key: the lost one was replaced (a restarted rig)
            lost = None
        entry = _entry(sample, arrival_ns, key, data)
        if (lost is not None and lost == publisher) or held.holds(key) or held.gathering:
            held.add(publisher, -1 if info is None else info.source_sn, entry)
            return self._write_ready()  # in put order with what it was added behind
        return self._write_ready() + self._write_all([entry])

    def _write(self, key: str, data: bytes, arrival_ns: int, info) -> bool:
        """One sample, under the lock, unless it is delivered again; True if written."""
        recorder = self._recorder
        if self._closed:
            recorder.result.after_close += 1
            return False
        if self.error is not None:
            return False
        if info is not None:  # the sample's zenoh source_info
            sn, last = info.source_sn, self._sn.get(key)
            if last is None or sn != last + 1:  # the next one of the same publisher needs no look at who sent it
                source = publisher_of(info)
                if last is not None and sn <= last and source == self._source.get(key):
                    recorder.result.duplicates += 1
                    return False
                self._source[key] = source
            self._sn[key] = sn
        recorder.write(key, data, arrival_ns)
        self.last_arrival_ns = arrival_ns
        return True


def _entry(sample, arrival_ns: int, key: str | None = None, data: bytes | None = None) -> tuple:
    """A held sample: ``(put order, key, payload, arrival_ns, source_info)``; not the zenoh
    sample itself, which would keep a second copy of the payload."""
    return (_put_order(sample), str(sample.key_expr) if key is None else key,
            sample.payload.to_bytes() if data is None else data, arrival_ns, sample.source_info)


def _put_order(sample) -> tuple:
    """Where ``sample`` falls in its publishers' put order: its zenoh timestamp (one session's
    clock orders all of a rig's streams), then its publisher and sequence number."""
    stamp, info = sample.timestamp, sample.source_info
    ns = stamp.get_time_as_ntp64().as_nanos() if stamp is not None else 0
    return (ns, str(info.source_id), info.source_sn) if info is not None else (ns, "", 0)


# -- files and episodes -----------------------------------------------------------------
@dataclass
class _OpenFile:
    writer: EpisodeWriter
    scene_guess: str | None = None  # the session's scene when it was opened
    scene: str | None = None  # from the first SceneInfo written into it
    episode: int | None = None  # from the first episode_start written into it
    provisional_episode: int = 0


@dataclass
class RecordResult:
    """What a recording session wrote: one WriterStats per file kept, and totals."""

    out_dir: Path
    files: list[WriterStats] = field(default_factory=list)
    discarded: list[Path] = field(default_factory=list)
    received: dict[str, int] = field(default_factory=dict)
    episodes_done: int = 0
    elapsed_s: float = 0.0
    stopped_by: str = ""
    after_close: int = 0  # samples delivered after the files were closed (not written)
    missed: int = 0  # samples zenoh reported it could not recover (each gap is in its file too)
    failure: str = ""  # why recording could not go on (a full disk), else ""
    control: int = 0  # other recorders' control messages received (teleop/_recorder/...), not written
    history: int = 0  # samples the publishers' caches answered the recorder's history query with
    duplicates: int = 0  # samples delivered a second time (history and recovery overlapping), not written
    rejoins: int = 0  # publishers met again after their liveliness token was lost (recorder.rejoin)
    early: int = 0  # of their samples, those written before it was known to be their turn (over the hold limit)

    def _sum(self, attr: str) -> dict[str, int]:
        total: dict[str, int] = {}
        for stats in self.files:
            for key, n in getattr(stats, attr).items():
                total[key] = total.get(key, 0) + n
        return total

    @property
    def counts(self) -> dict[str, int]:
        return self._sum("counts")

    @property
    def drops(self) -> dict[str, int]:
        return self._sum("drops")

    @property
    def invalid(self) -> dict[str, int]:
        return self._sum("invalid")

    @property
    def unknown(self) -> dict[str, int]:
        return self._sum("unknown")

    @property
    def invalid_reasons(self) -> dict[str, str]:
        reasons: dict[str, str] = {}
        for stats in self.files:
            for key, why in stats.invalid_reasons.items():
                reasons.setdefault(key, why)
        return reasons

    @property
    def messages(self) -> int:
        return sum(s.messages for s in self.files)


#: Keys whose messages steer the files (episode events, SceneInfo).
STEERING = ("/events", "/scene")
#: A size/duration split is looked at after this many samples (and at every session tick):
#: a stat() per sample would cost more than the write.
SPLIT_CHECK_EVERY = 64


class Recorder:
    """Routes received samples into episode files. Not thread-safe: callers hold
    :attr:`Intake.lock` (see the module docstring)."""

    def __init__(self, options: RecordOptions):
        self.options = options
        self.result = RecordResult(out_dir=options.out_dir)
        self.received: dict[str, int] = self.result.received
        self._file: _OpenFile | None = None
        self._scene: str | None = None
        self.in_episode = False
        self.episode: int | None = None  # the episode in progress or last seen
        self._next_episode = 0
        self._own_seq = 0
        self._memory = StreamMemory()  # seq and stamps per stream, across the session's files
        self._writer_config = dataclasses.replace(options.writer, gap_records=True)
        self.started = time.monotonic()
        self._disk_checked = self.started
        self._limited = options.split.mode in ("size", "duration")
        self._unchecked = 0  # samples written since the last look at the size/duration limit
        #: The log time of the last write. Each write is logged no earlier: a sample stamped on
        #: arrival can reach the lock after later arrivals (another delivery thread, or a batch
        #: of held samples written first), and a reader in log-time order must see each stream
        #: in the order it was written.
        self._last_log_ns = 0

    # -- data ---------------------------------------------------------------------------
    def write(self, key: str, data: bytes, arrival_ns: int) -> None:
        """Route one received sample: events and SceneInfo steer the files; all is written but
        other recorders' control traffic (``teleop/_recorder/...``), which is counted in
        ``RecordResult.control``."""
        if key.startswith(RECORDER_CONTROL_PREFIX):
            self.result.control += 1
            return
        received = self.received
        received[key] = received.get(key, 0) + 1
        if arrival_ns < self._last_log_ns:  # log times follow the write order (see _last_log_ns)
            arrival_ns = self._last_log_ns
        self._last_log_ns = arrival_ns
        if not key.endswith(STEERING):  # the 90 Hz streams: straight to the open file
            current = self._file
            writer = current.writer if current is not None else self._writer(arrival_ns)
            writer.write(key, data, arrival_ns)
        elif key.endswith("/events"):
            self._event(key, data, arrival_ns)
        else:
            scene = self._note_scene(data)
            writer = self._writer(arrival_ns)
            if scene is not None and self._file.scene is None:
                self._file.scene = scene  # the file is named after the first SceneInfo it holds
            writer.write(key, data, arrival_ns)
        if self._limited:
            self._unchecked += 1
            if self._unchecked >= SPLIT_CHECK_EVERY:
                self.maybe_split_by_limit(arrival_ns)

    def _event(self, key: str, data: bytes, arrival_ns: int) -> None:
        try:
            event = decode("teleop.Event", data, explain=False)
        except InvalidMessage:
            event = None  # written below, where the writer counts it and keeps it on _invalid/
        if event is not None and event.kind == "episode_start":
            self._start_episode(event.episode, arrival_ns)
        self._writer(arrival_ns).write(key, data, arrival_ns)
        if event is not None and event.kind == "episode_end":
            self._end_episode(event.episode)

    def _note_scene(self, data: bytes) -> str | None:
        """The scene of a valid SceneInfo (also the session's scene from now on), else None."""
        try:
            self._scene = decode("teleop.SceneInfo", data, explain=False).scene
        except InvalidMessage:
            return None
        return self._scene

    # -- episodes -----------------------------------------------------------------------
    def _start_episode(self, episode: int, now_ns: int) -> None:
        current = self._file
        if self.in_episode and current is not None:  # the last one never ended: its publisher went away
            current.writer.note(episode_end="missing")
        if current is not None and self.options.split.mode == "episode" and current.episode is not None:
            self._close_file()
        self._writer(now_ns, provisional_episode=episode)
        if self._file.episode is None:
            self._file.episode = episode
        self.in_episode, self.episode = True, episode
        self._next_episode = max(self._next_episode, episode + 1)

    def _end_episode(self, episode: int) -> None:
        if self.in_episode:
            self.result.episodes_done += 1
        self.in_episode, self.episode = False, episode

    def toggle_episode(self) -> None:
        """Start an episode by hand, or end the one in progress (recorder's own events)."""
        now_ns = time.time_ns()
        if self.in_episode:
            episode = self.episode
            self._write_own_event("episode_end", episode, now_ns)
            self._end_episode(episode)
        else:
            episode = self._next_episode
            self._start_episode(episode, now_ns)
            self._write_own_event("episode_start", episode, now_ns)

    def restart_episode(self) -> bool:
        """Discard the file of the episode in progress and record that episode again from now.

        Outside an episode it does nothing and returns False (a finished episode is kept); so
        it does with a split mode other than ``episode``, where the file holds more than the
        episode.
        """
        if not self.can_restart:
            return False
        path = self._file.writer.path
        self._file.writer.close()
        path.unlink(missing_ok=True)
        self.result.discarded.append(path)
        self._file = None
        now_ns = time.time_ns()
        self._writer(now_ns, provisional_episode=self.episode, path=path)
        self._file.episode = self.episode
        self._write_own_event("episode_start", self.episode, now_ns)
        return True

    @property
    def can_restart(self) -> bool:
        return self.in_episode and self._file is not None and self.options.split.mode == "episode"

    def _write_own_event(self, kind: str, episode: int, now_ns: int) -> None:
        now_ns = self._last_log_ns = max(now_ns, self._last_log_ns)
        payload = encode(Event(timestamp=Time.from_ns(now_ns), kind=kind, episode=episode, hand=None,
                               data={"source": "recorder"}, seq=self._own_seq))
        self._own_seq += 1
        self._writer(now_ns).write(RECORDER_EVENTS_KEY, payload, now_ns)

    # -- files --------------------------------------------------------------------------
    def _writer(self, now_ns: int, *, provisional_episode: int | None = None, path: Path | None = None) -> EpisodeWriter:
        if self._file is None:
            episode = self._next_episode if provisional_episode is None else provisional_episode
            path = path or _unique(self.options.out_dir / _file_name(self._scene, episode))
            writer = EpisodeWriter(path, metadata={}, config=self._writer_config, memory=self._memory)
            self._file = _OpenFile(writer, scene_guess=self._scene, provisional_episode=episode)
        return self._file.writer

    def flush_if_due(self) -> None:
        """The open file's time-bound flush (the crash bound; see recorder.writer)."""
        if self._file is not None:
            self._file.writer.flush_if_due()

    def maybe_split_by_limit(self, now_ns: int) -> None:
        """Start a new file when the open one passed ``--split size:MB|duration:S``."""
        self._unchecked = 0
        split, current = self.options.split, self._file
        if current is None or split.mode not in ("size", "duration"):
            return
        if split.mode == "size":
            full = _size_on_disk(current.writer.path) >= split.limit
        else:
            first = current.writer.stats.first_log_time_ns
            full = first is not None and (now_ns - first) / 1e9 >= split.limit
        if full:
            episode = current.episode if current.episode is not None else current.provisional_episode
            self._close_file()
            self._writer(now_ns, provisional_episode=episode)
            if self.in_episode:
                self._file.episode = episode

    def _close_file(self) -> None:
        current, self._file = self._file, None
        try:
            stats = current.writer.close()
        except OSError as exc:
            if not _is_disk_full(exc):
                raise
            stats = current.writer.stats  # left under its first name, without a footer
            self.result.failure = self.result.failure or (
                f"{stats.path}: no space left to finish it ({exc.strerror}); `teleop recover {stats.path}` "
                "gets back what was flushed")
            self.result.files.append(stats)
            return
        episode = current.episode if current.episode is not None else current.provisional_episode
        wanted = self.options.out_dir / _file_name(current.scene or current.scene_guess, episode)
        if not _is_variant(stats.path, wanted):
            target = _unique(wanted)
            os.replace(stats.path, target)
            stats.path = target
        self.result.files.append(stats)

    def close(self) -> RecordResult:
        """Close the open file (finished, indexed, named) and return the session's result; an
        episode still open is marked ``episode_end: missing`` in its file's session record."""
        if self._file is not None:
            if self.in_episode:
                self._file.writer.note(episode_end="missing")
            self._close_file()
        self.result.elapsed_s = time.monotonic() - self.started
        return self.result

    def lacking(self, wanted: dict[str, int]) -> dict[str, int | None]:
        """Of ``wanted`` (key -> seq), the keys whose seq the session's files do not account
        for (:meth:`recorder.writer.StreamMemory.accounts_for`: written, or in a gap record),
        each with the last seq written on it (None: none)."""
        memory = self._memory
        return {key: memory.seq.get(key) for key, seq in wanted.items() if not memory.accounts_for(key, seq)}

    # -- status -------------------------------------------------------------------------
    def live_stats(self) -> list[WriterStats]:
        """Stats of the files closed so far plus the open one (for the live status)."""
        live = list(self.result.files)
        if self._file is not None:
            live.append(self._file.writer.stats)
        return live

    @property
    def current_path(self) -> Path | None:
        return self._file.writer.path if self._file is not None else None

    @property
    def current_name(self) -> str | None:
        """The name the open file gets when it is closed (it is written under ``current_path``)."""
        current = self._file
        if current is None:
            return None
        episode = current.episode if current.episode is not None else current.provisional_episode
        wanted = self.options.out_dir / _file_name(current.scene or current.scene_guess, episode)
        return current.writer.path.name if _is_variant(current.writer.path, wanted) else wanted.name

    def done(self) -> str:
        """Why the session should stop by itself now, or '' to go on (a full disk sets
        ``result.failure`` too)."""
        o = self.options
        if o.episodes is not None and self.result.episodes_done >= o.episodes:
            return f"{o.episodes} episode(s) recorded"
        if o.duration_s is not None and time.monotonic() - self.started >= o.duration_s:
            return f"--duration {o.duration_s:g} s reached"
        now = time.monotonic()
        if o.min_free_mb > 0 and now - self._disk_checked >= DISK_CHECK_S:
            self._disk_checked = now
            free_mb = free_space_mb(o.out_dir)
            if free_mb < o.min_free_mb:
                self.result.failure = (f"{o.out_dir}: only {free_mb:.0f} MB free, below --min-free {o.min_free_mb:g} MB: "
                                       "recording stopped")
                return "low disk space"
        return ""


def _file_name(scene: str | None, episode: int) -> str:
    return f"{scene or UNKNOWN_SCENE}_{episode:03d}.mcap"


def _unique(path: Path) -> Path:
    """``path``, or ``<stem>-2<suffix>``, ``-3``... if a file of that name exists."""
    candidate, n = path, 1
    while candidate.exists():
        n += 1
        candidate = path.with_name(f"{path.stem}-{n}{path.suffix}")
    return candidate


def _is_variant(path: Path, wanted: Path) -> bool:
    """Whether ``path`` is ``wanted`` or one of its ``_unique`` variants (``<stem>-N``)."""
    if path.name == wanted.name:
        return True
    stem, _, n = path.stem.rpartition("-")
    return stem == wanted.stem and n.isdigit() and path.suffix == wanted.suffix


def _size_on_disk(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


# -- the session loop -------------------------------------------------------------------
class Controls:
    """What drives a session besides the data: the UI's keys and periodic status.

    The default does nothing; :mod:`recorder.status` provides the terminal and log versions.
    ``tick`` is called every ``TICK_S`` with the recorder locked against the writing
    callbacks, and returns the commands typed since the last call (``"episode"``,
    ``"restart"``, ``"quit"``).
    """

    def start(self, recorder: Recorder) -> None:
        pass

    def tick(self, recorder: Recorder) -> Iterable[str]:
        return ()

    def stop(self, recorder: Recorder) -> None:
        """Always called at the end, also on errors (restore the terminal here)."""


#: The session loop's period: keys, status, limits and splits are looked at this often.
TICK_S = 0.05


def record(
    options: RecordOptions,
    *,
    stop: threading.Event | None = None,
    controls: Controls | None = None,
    session=None,
    on_written: Callable[[Sample, int], None] | None = None,
) -> RecordResult:
    """Subscribe to ``options.keys`` and record until ``stop`` is set or a limit is reached.

    ``session``: an open zenoh session to subscribe on (default: one opened per
    ``options.zenoh``, listening side). ``on_written(sample, written_ns)``: called after
    each sample reached the writer (the bench measures latency with it).
    """
    validate_options(options)
    stop = stop or threading.Event()
    controls = controls or Controls()
    options.out_dir.mkdir(parents=True, exist_ok=True)
    check_free_space(options)
    own_session = session is None
    if own_session:
        session = open_session(options.zenoh, listen_default=True)
    recorder = Recorder(options)
    intake = Intake(recorder, on_written)
    declared, presence, watch = [], None, None  # subscribers, miss listeners, the recorder's presence, rejoins
    try:
        intake.hold()  # until the publishers' caches have answered: history first, then live
        history: list = []
        try:
            for key in options.keys:
                declared.extend(subscribe(session, key, intake.callback, intake.on_miss))
            presence = RecorderPresence(session, options.keys, intake.lacking)
            watch = PublisherWatch(session, options.keys, intake)
            for key in options.keys:
                history.extend(fetch_history(session, key))
        finally:
            intake.release(history)
        with intake.lock:
            controls.start(recorder)
        recorder.result.stopped_by = _loop(recorder, intake, controls, stop, watch)
    finally:
        try:
            for entity in declared:  # no new callback starts after this
                entity.undeclare()
            if watch is not None:
                watch.undeclare()
            result = intake.close()
            if intake.error is not None and _is_disk_full(intake.error):
                result.failure = result.failure or f"{options.out_dir}: no space left on device: recording stopped"
            if presence is not None:
                if result.failure or not stop.is_set():  # it stopped on its own: publishers should know
                    presence.say_done(result.failure or result.stopped_by, complete=not result.failure)
                else:  # its operator stopped it: publishers should not wait for it
                    presence.say_done(result.stopped_by or "stopped", complete=False, stopped=True)
                presence.undeclare()
        finally:
            with intake.lock:
                controls.stop(recorder)
            if own_session:
                session.close()
    if intake.error is not None and not _is_disk_full(intake.error):
        raise intake.error
    return result


def check_free_space(options: RecordOptions) -> None:
    """Refuse to start below ``--min-free``: an OSError (ENOSPC) naming the directory."""
    free_mb = free_space_mb(options.out_dir)
    if free_mb < options.min_free_mb:
        raise OSError(errno.ENOSPC, f"only {free_mb:.0f} MB free, below --min-free {options.min_free_mb:g} MB",
                      str(options.out_dir))


def free_space_mb(directory: Path) -> float:
    """Free MB on the file system ``directory`` is (or will be, when made) on."""
    existing = Path(directory).absolute()
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    return shutil.disk_usage(existing).free / 1e6


def _is_disk_full(error: BaseException) -> bool:
    return isinstance(error, OSError) and error.errno in (errno.ENOSPC, errno.EDQUOT)


#: After the last of ``--episodes N`` ends, samples still in flight on other keys are written
#: until the streams have been quiet this long, for at most STOP_DRAIN_MAX_S: zenoh keeps each
#: key's order, not the order among keys, so the last poses can arrive after episode_end.
STOP_QUIET_S = 0.2
STOP_DRAIN_MAX_S = 1.0


def _drain(intake: Intake) -> None:
    deadline = time.monotonic() + STOP_DRAIN_MAX_S
    while time.monotonic() < deadline and intake.error is None:
        if time.time_ns() - intake.last_arrival_ns >= STOP_QUIET_S * 1e9:
            return
        time.sleep(TICK_S)


def _loop(recorder: Recorder, intake: Intake, controls: Controls, stop: threading.Event, watch: PublisherWatch) -> str:
    while not stop.wait(TICK_S):
        if intake.error is not None:
            return "error"
        watch.poll()
        with intake.lock:
            reason = recorder.done()
            if not reason:
                try:  # the time-bound flush writes too: a full disk shows here first
                    recorder.flush_if_due()
                    recorder.maybe_split_by_limit(time.time_ns())
                except OSError as exc:
                    if not _is_disk_full(exc):
                        raise
                    intake.error = exc
                    return "error"
                commands = list(controls.tick(recorder))
                for command in commands:
                    if command == "quit":
                        return "q pressed"
                    if command == "episode":
                        recorder.toggle_episode()
                    elif command == "restart":
                        recorder.restart_episode()
        if reason:
            if recorder.options.episodes is not None:
                _drain(intake)
            return reason
    return "signal"


class _Subscribed(Controls):
    """``inner`` controls that also tell when the recorder has declared its subscribers."""

    def __init__(self, inner: Controls) -> None:
        self.ready = threading.Event()
        self._inner = inner

    def start(self, recorder: Recorder) -> None:
        self._inner.start(recorder)
        self.ready.set()

    def tick(self, recorder: Recorder) -> Iterable[str]:
        return self._inner.tick(recorder)

    def stop(self, recorder: Recorder) -> None:
        self._inner.stop(recorder)


class BackgroundRecorder:
    """:func:`record` in a thread, as ``teleop record --quiet`` runs it, for embedding (the demo,
    tests).

    Entering starts it and returns once it has subscribed, or raises the error that stopped it
    before (a RecorderError such as a port already taken); :meth:`finish` stops it (or, with
    ``wait=True``, waits for it to stop by itself at its ``episodes`` or ``duration`` limit) and
    returns its result; leaving always stops it and waits for its files to be closed.
    ``controls`` and ``on_written`` are passed to :func:`record`.
    """

    def __init__(self, options: RecordOptions, *, controls: Controls | None = None,
                 on_written: Callable[[Sample, int], None] | None = None) -> None:
        self.options = options
        self.stop = threading.Event()
        self._controls = _Subscribed(controls or Controls())
        self._on_written = on_written
        self._result: RecordResult | None = None
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="teleop-record", daemon=True)

    def _run(self) -> None:
        try:
            self._result = record(self.options, stop=self.stop, controls=self._controls, on_written=self._on_written)
        except BaseException as exc:  # raised again in the caller's thread
            self._error = exc

    def __enter__(self) -> BackgroundRecorder:
        self._thread.start()
        while not self._controls.ready.wait(0.05):
            if not self._thread.is_alive():  # record() raised before it subscribed
                raise self._error
        return self

    def finish(self, timeout_s: float, *, wait: bool = False) -> RecordResult:
        """Stop (or with ``wait``, let it stop by itself) within ``timeout_s``; its result.

        Raises
        ------
        RecorderError
            It did not stop within ``timeout_s`` (with ``wait``: its limit was not reached).
        """
        if not wait:
            self.stop.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            limit = f"{self.options.episodes} episode(s)" if self.options.episodes else "its limit"
            raise RecorderError(f"the recorder did not reach {limit} within {timeout_s:g} s")
        if self._error is not None:
            raise self._error
        return self._result

    def __exit__(self, *exc) -> None:
        self.stop.set()
        self._thread.join()

