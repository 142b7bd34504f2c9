"""Reading recordings: messages, metadata, and a description of a file (``teleop info``).

Everything downstream (the learner, replay, ``teleop stream``) reads MCAP through
:func:`read_messages` and :func:`read_metadata`, so a bad file is reported here, once, as
``RecorderError("<path>: <problem>")``: missing, empty, not MCAP, truncated (no footer: a
crashed recorder; ``teleop recover`` salvages it) or corrupt.

:func:`info` reads a whole file and describes it as a :class:`FileInfo`: per-topic counts,
rates and drops (from ``seq`` gaps), invalid and unknown messages, episodes (from the
``episode_start``/``episode_end`` events, else the ``teleop.session`` metadata) and the scenes
(from the SceneInfo messages).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import NamedTuple

from mcap.reader import make_reader
from mcap.records import Metadata

from teleop_aog.recorder.chunk_reader import McapFormatError, read_file_messages, read_file_messages_by_log_time
from teleop_aog.recorder.chunk_writer import MAGIC as MCAP_MAGIC
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.messages import InvalidMessage, TeleopMessage, decode, key_of_invalid, schema_name_for_key, seq_of
from teleop_aog.recorder.schemas import parse_json
from teleop_aog.recorder.writer import SESSION_METADATA, SeqTracker, WriterStats


class Message(NamedTuple):
    """One recorded message; ``schema_name`` is None on schemaless channels. (A NamedTuple:
    a learner run reads millions of them, and a frozen dataclass costs more each.)"""

    topic: str
    schema_name: str | None
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes

    def json(self):
        """The payload parsed as strict JSON (no NaN/Infinity), untyped."""
        obj, reason = parse_json(self.data)
        if reason is not None:
            raise RecorderError(f"{self.topic} at {self.log_time_ns} ns: {reason}")
        return obj

    def decode(self) -> TeleopMessage:
        """The typed message (:mod:`recorder.messages`) of a message on a schema's channel.

        Raises
        ------
        InvalidMessage
            The payload fails its schema (a file written without validation), or the channel
            has no schema.
        """
        if self.schema_name is None:
            raise InvalidMessage(f"{self.topic}: a channel without a schema")
        return decode(self.schema_name, self.data)


def check_mcap(path: str | Path) -> Path:
    """Fail with ``RecorderError("<path>: <problem>")`` unless ``path`` is a complete MCAP file."""
    path = Path(path)
    if not path.exists():
        raise RecorderError(f"{path}: no such file")
    if path.is_dir():
        raise RecorderError(f"{path}: is a directory, expected an .mcap file")
    size = path.stat().st_size
    if size == 0:
        raise RecorderError(f"{path}: empty file")
    with open(path, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            raise RecorderError(f"{path}: not an MCAP file (bad magic)")
        f.seek(max(0, size - len(MCAP_MAGIC)))
        tail = f.read()
    if size < 2 * len(MCAP_MAGIC) or tail != MCAP_MAGIC:
        raise RecorderError(f"{path}: truncated MCAP file (no footer); salvage it with `teleop recover {path}`")
    return path


def read_messages(path: str | Path, *, log_time_order: bool = True) -> Iterator[Message]:
    """All messages of a complete recording, in log-time order (equal log times in file
    order), holding only the chunks that overlap in time (:func:`recorder.chunk_reader.read_file_messages_by_log_time`);
    or, with ``log_time_order=False``, in file order, one chunk at a time.

    Raises
    ------
    RecorderError
        At the call for a missing/empty/non-MCAP/truncated file, during iteration for corrupt data.
    """
    path = check_mcap(path)
    return _iter_messages(path, log_time_order)


def _iter_messages(path: Path, log_time_order: bool) -> Iterator[Message]:
    # log-time order as a stable sort gives it (equal log times in file order), merged chunk by chunk
    messages = read_file_messages_by_log_time(path, Message, _LOG_TIME) if log_time_order else read_file_messages(path, Message)
    try:
        yield from messages
    except McapFormatError as exc:
        raise RecorderError(f"{path}: corrupt MCAP data ({exc})") from None
    except OSError as exc:
        raise RecorderError(f"{path}: cannot read ({exc.strerror or exc})") from None


_LOG_TIME = itemgetter(2)


def read_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """Metadata records by name (a later record of the same name wins)."""
    path = check_mcap(path)
    with open(path, "rb") as f:
        try:
            records: list[Metadata] = list(make_reader(f).iter_metadata())
        except Exception as exc:  # see _iter_messages
            raise RecorderError(f"{path}: corrupt MCAP metadata ({type(exc).__name__}: {exc})") from exc
    return {r.name: dict(r.metadata) for r in records}


@dataclass
class TopicInfo:
    """One topic of a file. ``rate_hz`` = (count - 1) / span of its log times."""

    topic: str
    schema_name: str | None
    count: int
    rate_hz: float
    first_log_time_ns: int
    last_log_time_ns: int
    drops: int = 0
    restarts: int = 0


@dataclass
class EpisodeInfo:
    """An episode: its number and the log times of its start/end events (None if absent)."""

    episode: int
    start_ns: int | None = None
    end_ns: int | None = None

    @property
    def duration_s(self) -> float | None:
        if self.start_ns is None or self.end_ns is None:
            return None
        return (self.end_ns - self.start_ns) / 1e9


@dataclass
class FileInfo:
    """What ``teleop info`` says about one recording."""

    path: Path
    size_bytes: int
    messages: int
    start_ns: int | None
    end_ns: int | None
    topics: list[TopicInfo]
    invalid: dict[str, int]  # key -> messages kept on _invalid/<key>
    unknown: list[str]  # keys recorded without a schema
    episodes: list[EpisodeInfo]
    scenes: list[dict]  # distinct SceneInfo summaries, in order of appearance
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    #: topic -> messages on a schema's channel that fail it (written by a tool that does not validate)
    malformed: dict[str, int] = field(default_factory=dict)
    #: what the recorder could not recover, from its teleop.Gap records: stream, first_seq,
    #: last_seq, count, start_ns, end_ns
    gaps: list[dict] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    @property
    def drops(self) -> int:
        return sum(t.drops for t in self.topics)

    @property
    def total_invalid(self) -> int:
        return sum(self.invalid.values())

    def to_json(self) -> dict:
        """A JSON-ready dict (what ``teleop info --json`` prints)."""
        out = asdict(self)
        out["path"] = str(self.path)
        out["duration_s"] = self.duration_s
        out["drops"] = self.drops
        out["total_invalid"] = self.total_invalid
        for ep, src in zip(out["episodes"], self.episodes):
            ep["duration_s"] = src.duration_s
            ep["complete"] = src.duration_s is not None
        return out


def scene_fields(scene) -> dict:
    """The SceneInfo fields ``teleop info`` shows, of a decoded ``recorder.messages.SceneInfo``."""
    rig = scene.rig if isinstance(scene.rig, str) else None
    return {"scene": scene.scene, "physics": scene.physics, "interaction": scene.interaction, "alpha": scene.alpha,
            "beta": scene.beta, "garment": scene.garment.type, "subject": scene.subject, "rig": rig}


class _InfoBuilder:
    """Accumulates a FileInfo from messages in log-time order."""

    def __init__(self):
        self.stats = WriterStats(path=Path())
        self._seq = SeqTracker(self.stats)
        self.topics: dict[str, TopicInfo] = {}
        self.episodes: dict[int, EpisodeInfo] = {}
        self.scenes: list[dict] = []
        self.malformed: dict[str, int] = {}
        self.gaps: list[dict] = []

    def add(self, m: Message) -> None:
        t = self.topics.get(m.topic)
        if t is None:
            t = self.topics[m.topic] = TopicInfo(m.topic, m.schema_name, 0, 0.0, m.log_time_ns, m.log_time_ns)
        t.count += 1
        t.first_log_time_ns = min(t.first_log_time_ns, m.log_time_ns)
        t.last_log_time_ns = max(t.last_log_time_ns, m.log_time_ns)
        key = key_of_invalid(m.topic)
        schema_name = m.schema_name or schema_name_for_key(m.topic)  # another tool may write no schemas
        if key is not None or schema_name is None:
            self._seq.see(key or m.topic, seq_of(m.data))
            return
        try:
            message = decode(schema_name, m.data, explain=False)
        except InvalidMessage:
            self.malformed[m.topic] = self.malformed.get(m.topic, 0) + 1
            self._seq.see(m.topic, seq_of(m.data))
            return
        seq = getattr(message, "seq", None)
        self._seq.see(m.topic, seq if type(seq) is int else None)
        if schema_name == "teleop.Event":
            self._event(message, m.log_time_ns)
        elif schema_name == "teleop.SceneInfo":
            summary = scene_fields(message)
            if summary not in self.scenes:
                self.scenes.append(summary)
        elif schema_name == "teleop.Gap":
            self.gaps.append({"stream": message.stream, "first_seq": message.first_seq, "last_seq": message.last_seq,
                              "count": message.count, "start_ns": message.start.ns, "end_ns": message.end.ns})

    def _event(self, event, log_time_ns: int) -> None:
        if event.kind not in ("episode_start", "episode_end"):
            return
        ep = self.episodes.setdefault(event.episode, EpisodeInfo(event.episode))
        when = event.timestamp.ns or log_time_ns
        if event.kind == "episode_start":
            ep.start_ns = when
        else:
            ep.end_ns = when

    def build(self, path: Path, metadata: dict[str, dict[str, str]]) -> FileInfo:
        for key, t in self.topics.items():
            span = (t.last_log_time_ns - t.first_log_time_ns) / 1e9
            t.rate_hz = (t.count - 1) / span if span > 0 else 0.0
            t.drops = self.stats.drops.get(key, 0)
            t.restarts = self.stats.restarts.get(key, 0)
        topics = sorted(self.topics.values(), key=lambda t: t.topic)
        episodes = sorted(self.episodes.values(), key=lambda e: e.episode)
        session = metadata.get(SESSION_METADATA, {})
        if not episodes and session.get("episode", "").isdigit():
            episodes = [EpisodeInfo(int(session["episode"]))]
        starts = [t.first_log_time_ns for t in topics]
        ends = [t.last_log_time_ns for t in topics]
        return FileInfo(
            path=path,
            size_bytes=path.stat().st_size if path.exists() else 0,
            messages=sum(t.count for t in topics),
            start_ns=min(starts) if starts else None,
            end_ns=max(ends) if ends else None,
            topics=[t for t in topics if key_of_invalid(t.topic) is None],
            invalid={key_of_invalid(t.topic): t.count for t in topics if key_of_invalid(t.topic) is not None},
            unknown=[t.topic for t in topics if t.schema_name is None and key_of_invalid(t.topic) is None
                     and schema_name_for_key(t.topic) is None],
            episodes=episodes,
            scenes=self.scenes,
            metadata=metadata,
            malformed=dict(self.malformed),
            gaps=self.gaps,
        )


def info(path: str | Path) -> FileInfo:
    """Describe a complete recording (reads every message once)."""
    path = check_mcap(path)
    builder = _InfoBuilder()
    for m in read_messages(path):
        builder.add(m)
    return builder.build(path, read_metadata(path))


def dumps_info(infos: list[FileInfo]) -> str:
    """``teleop info --json``: ``{"files": [FileInfo...], "total": {...}}``, for a file or a dir."""
    total = {
        "files": len(infos),
        "messages": sum(i.messages for i in infos),
        "duration_s": sum(i.duration_s for i in infos),
        "episodes": sum(len(i.episodes) for i in infos),
        "drops": sum(i.drops for i in infos),
        "invalid": sum(i.total_invalid for i in infos),
    }
    return json.dumps({"files": [i.to_json() for i in infos], "total": total}, indent=2)


def find_recordings(paths: str | Path | Iterable[str | Path]) -> list[Path]:
    """The recordings named by ``paths``: the one way every verb finds them.

    A file stands for itself; a directory for every ``*.mcap`` file below it, recursively,
    sorted by path. Paths are taken in the order given and each file is listed once.

    Raises
    ------
    RecorderError
        For no paths, a path that does not exist, or a directory with no ``.mcap`` below it.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    found: dict[Path, None] = {}
    for path in map(Path, paths):
        if path.is_dir():
            files = sorted(p for p in path.rglob("*.mcap") if p.is_file())
            if not files:
                raise RecorderError(f"{path}: no .mcap files in this directory or below it")
            found.update(dict.fromkeys(files))
        elif path.exists():
            found[path] = None
        else:
            raise RecorderError(f"{path}: no such file or directory")
    if not found:
        raise RecorderError("no recordings given")
    return list(found)


def find_recording(path: str | Path) -> Path:
    """The one recording ``path`` names (a file, or a directory holding exactly one)."""
    files = find_recordings(path)
    if len(files) > 1:
        raise RecorderError(f"{path}: holds {len(files)} recordings; give one file")
    return files[0]


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


def format_info(fi: FileInfo) -> str:
    """A readable block for one file: header line, scene/episode lines, one row per topic."""
    lines = [f"{fi.path}: {fi.messages} messages, {fi.duration_s:.2f} s, {_size(fi.size_bytes)}"]
    for s in fi.scenes:
        fid = f"alpha {s['alpha']}, beta {s['beta']}" if s["alpha"] is not None else ""
        lines.append(f"  scene {s['scene']} ({s['physics']} physics, {s['interaction']} interaction; {fid}), "
                     f"garment {s['garment']}, subject {s['subject']}, rig {s['rig']}")
    for ep in fi.episodes:
        if ep.duration_s is not None:
            dur = f"{ep.duration_s:.2f} s"
        elif fi.metadata.get(SESSION_METADATA, {}).get("episode_end") == "missing":
            dur = "incomplete: no episode_end (the publisher stopped or vanished mid-episode)"
        else:
            dur = "incomplete (start or end event missing)"
        lines.append(f"  episode {ep.episode}: {dur}")
    width = max([len(t.topic) for t in fi.topics] + [5])
    lines.append(f"  {'topic':<{width}}  {'schema':<24} {'count':>8} {'rate Hz':>8} {'drops':>6}")
    for t in fi.topics:
        restart = f"  ({t.restarts} publisher restart{'s' * (t.restarts != 1)})" if t.restarts else ""
        lines.append(f"  {t.topic:<{width}}  {t.schema_name or '(no schema)':<24} {t.count:>8} "
                     f"{t.rate_hz:>8.1f} {t.drops:>6}{restart}")
    for key, n in fi.invalid.items():
        lines.append(f"  invalid: {n} on {key} (kept on _invalid/{key})")
    for gap in fi.gaps:
        span = (gap["end_ns"] - gap["start_ns"]) / 1e9
        lines.append(f"  gap: {gap['count']} samples of {gap['stream']} lost (seq {gap['first_seq']}-{gap['last_seq']}, "
                     f"{span:.2f} s), not recovered by the recorder")
    for topic, n in fi.malformed.items():
        lines.append(f"  malformed: {n} on {topic} fail its schema (the file was written without validation)")
    if fi.unknown:
        lines.append(f"  unknown keys (no schema): {', '.join(fi.unknown)}")
    lines.append(f"  drops {fi.drops}, invalid {fi.total_invalid}")
    return "\n".join(lines)


def format_infos(infos: list[FileInfo]) -> str:
    """What ``teleop info`` prints for readable recordings: each file, then a total for several."""
    text = "\n\n".join(format_info(i) for i in infos)
    return text + ("\n\n" + format_total(infos) if len(infos) > 1 else "")


def format_total(infos: list[FileInfo]) -> str:
    """One line totalling several files."""
    t = json.loads(dumps_info(infos))["total"]
    return (f"total: {t['files']} files, {t['messages']} messages, {t['duration_s']:.2f} s, "
            f"{t['episodes']} episodes, drops {t['drops']}, invalid {t['invalid']}")
