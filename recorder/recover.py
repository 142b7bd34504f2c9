"""Salvaging a crashed or truncated recording into a valid, indexed MCAP file.

A recorder killed mid-write leaves a file with no summary, index or footer; readers that rely
on the index see nothing (docs/dependencies.md "mcap"). :func:`recover` reads it front to back with
mcap's ``StreamReader`` (every complete, CRC-valid chunk) until the end of the data or the
first damaged record, and writes what it got (schemas, channels, messages with their times
and sequence numbers, metadata, attachments) into a new file with summary and index.

If the source had no ``teleop.session`` metadata (it is written at close, so a crashed
recording has none), one is rebuilt from the first SceneInfo message (and the rig from the
``teleop/<rig>/...`` topics), marked ``recovered: true``. A ``teleop.recovery`` record says where the file came from.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import msgspec
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from teleop_aog import __version__
from teleop_aog.recorder.errors import RecorderError
from teleop_aog.recorder.messages import InvalidMessage, SceneInfo, decode, parse_key
from teleop_aog.recorder.reader import MCAP_MAGIC
from teleop_aog.recorder.writer import SCENE_FIELDS, SESSION_METADATA

RECOVERY_METADATA = "teleop.recovery"


@dataclass
class RecoverReport:
    """What :func:`recover` kept.

    ``complete`` is True when the source read to its footer (nothing was lost); ``problem``
    says what stopped the read otherwise; ``readable`` is False when not even the header
    could be read (nothing written).
    """

    source: Path
    output: Path
    readable: bool
    complete: bool
    messages: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    first_log_time_ns: int | None = None
    last_log_time_ns: int | None = None
    metadata: list[str] = field(default_factory=list)
    problem: str | None = None

    @property
    def span_s(self) -> float:
        if self.first_log_time_ns is None or self.last_log_time_ns is None:
            return 0.0
        return (self.last_log_time_ns - self.first_log_time_ns) / 1e9


def default_output(source: Path) -> Path:
    """``<stem>.recovered.mcap`` beside the source."""
    return source.with_name(f"{source.stem}.recovered.mcap")


def recover(source: str | Path, output: str | Path | None = None) -> RecoverReport:
    """Copy every readable record of ``source`` into a new, indexed file ``output``.

    Raises
    ------
    RecorderError
        When ``source`` does not exist or is a directory, or ``output`` is ``source``.
    """
    source = Path(source)
    output = default_output(source) if output is None else Path(output)
    if not source.is_file():
        raise RecorderError(f"{source}: no such file")
    if output.resolve() == source.resolve():
        raise RecorderError(f"{output}: the output must not be the file being recovered")
    report = RecoverReport(source=source, output=output, readable=False, complete=False)
    with open(source, "rb") as f:
        head = f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            report.problem = "empty file" if not head else "not an MCAP file (bad magic)"
            return report
        f.seek(0)
        report.readable = True
        try:
            out = open(output, "wb")
        except OSError as exc:
            raise RecorderError(f"{output}: cannot create ({exc.strerror})") from exc
        with out:
            _Copier(out, report).copy(StreamReader(f, validate_crcs=True).records, f)
    return report


class _Copier:
    """Re-writes records into a fresh Writer, mapping schema and channel ids."""

    def __init__(self, out, report: RecoverReport):
        self.writer = Writer(out, compression=CompressionType.ZSTD)
        self.writer.start(profile="", library=f"teleop-aog/{__version__} recover")
        self.report = report
        self.schemas: dict[int, int] = {}
        self.channels: dict[int, int] = {}
        self.topics: dict[int, str] = {}
        self.session_seen = False
        self.scene: SceneInfo | None = None

    def copy(self, records, f) -> None:
        try:
            for record in records:
                self._record(record)
                if isinstance(record, Footer):
                    self.report.complete = True
        except Exception as exc:  # truncation (EndOfFile) or damage: keep what came before
            where = f.tell()
            kind = "truncated" if type(exc).__name__ == "EndOfFile" else f"damaged ({type(exc).__name__}: {exc})"
            self.report.problem = f"{kind} near byte {where}"
        self._finish()

    def _record(self, record) -> None:
        if isinstance(record, Schema):
            if record.id not in self.schemas:
                self.schemas[record.id] = self.writer.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel):
            if record.id not in self.channels:
                self._channel(record)
        elif isinstance(record, Message):
            self._message(record)
        elif isinstance(record, Metadata):
            self.session_seen |= record.name == SESSION_METADATA
            if record.name != RECOVERY_METADATA:
                self.writer.add_metadata(record.name, dict(record.metadata))
                self.report.metadata.append(record.name)
        elif isinstance(record, Attachment):
            self.writer.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)

    def _channel(self, ch: Channel) -> None:
        schema_id = self.schemas.get(ch.schema_id, 0) if ch.schema_id else 0
        self.channels[ch.id] = self.writer.register_channel(ch.topic, ch.message_encoding, schema_id, dict(ch.metadata))
        self.topics[ch.id] = ch.topic

    def _message(self, m: Message) -> None:
        new_id = self.channels.get(m.channel_id)
        if new_id is None:  # a message before its channel: not a valid file from here on
            raise RecorderError(f"message on unknown channel {m.channel_id}")
        self.writer.add_message(new_id, m.log_time, m.data, m.publish_time, m.sequence)
        r = self.report
        topic = self.topics[m.channel_id]
        r.counts[topic] = r.counts.get(topic, 0) + 1
        r.messages += 1
        r.first_log_time_ns = m.log_time if r.first_log_time_ns is None else min(r.first_log_time_ns, m.log_time)
        r.last_log_time_ns = m.log_time if r.last_log_time_ns is None else max(r.last_log_time_ns, m.log_time)
        if self.scene is None and topic.endswith("/scene"):
            try:
                self.scene = decode("teleop.SceneInfo", m.data, explain=False)
            except InvalidMessage:
                pass  # another SceneInfo may follow; a file without one gets no session record

    def _finish(self) -> None:
        if not self.session_seen:
            meta = {}
            for name in SCENE_FIELDS if self.scene is not None else ():
                value = getattr(self.scene, name)
                if value is not msgspec.UNSET:
                    meta[name] = str(value)
            rigs = [k.rig for k in map(parse_key, self.topics.values()) if k is not None]
            if "rig" not in meta and rigs:
                meta["rig"] = rigs[0]
            if meta:
                meta["recovered"] = "true"
                self.writer.add_metadata(SESSION_METADATA, meta)
                self.report.metadata.append(SESSION_METADATA)
        r = self.report
        self.writer.add_metadata(RECOVERY_METADATA, {
            "source": r.source.name,
            "complete": str(r.complete).lower(),
            "messages": str(r.messages),
            "problem": r.problem or "",
        })
        self.writer.finish()
