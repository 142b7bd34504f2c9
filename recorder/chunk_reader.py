"""Reading an MCAP file's messages in one pass: each chunk decompressed whole, then its
records walked with ``struct.unpack_from``.

The counterpart of :mod:`recorder.chunk_writer`, for the read side's hot path: mcap's reader
builds a record object per message through a stream wrapper, which makes reading most of the
learner's time; this walks the same bytes several times faster (docs/benchmarks.md).
It reads what the MCAP spec allows in a data section (https://mcap.dev/spec): chunked or
not, zstd, lz4 (when the ``lz4`` package is there) or uncompressed chunks, schemas and channels
anywhere before their first use. Indexes and the summary are not needed for a full read and
are skipped; :mod:`recorder.reader` checks the footer before calling this, and uses mcap's own
reader for metadata and summaries.

Any inconsistency (a record running past its container, an unknown channel or schema, a bad
chunk CRC, undecompressable data) raises :class:`McapFormatError` with the byte offset.
"""

from __future__ import annotations

import heapq
import mmap
import struct
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

import zstandard

from teleop_aog.recorder.chunk_writer import MAGIC

_RECORD = struct.Struct("<BQ")  # opcode, record length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_MESSAGE_HEAD = 9 + _MESSAGE.size
_CHUNK = struct.Struct("<QQQI")  # start, end, uncompressed size, uncompressed CRC
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_SCHEMA, _CHANNEL, _MESSAGE_OP, _CHUNK_OP, _DATA_END, _FOOTER = 0x03, 0x04, 0x05, 0x06, 0x0F, 0x02

T = TypeVar("T")
#: make(topic, schema_name or None, log_time, publish_time, sequence, data) -> one message
MakeMessage = Callable[[str, "str | None", int, int, int, bytes], T]


class McapFormatError(Exception):
    """The file's bytes are not a consistent MCAP data section."""


def read_file_messages(path: str | Path, make: MakeMessage) -> Iterator[T]:
    """Every message of the MCAP file at ``path`` in file order, built by ``make``."""
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        if buf[: len(MAGIC)] != MAGIC:
            raise McapFormatError("not an MCAP file (bad magic)")
        try:
            for unit in _DataSection(make).units(buf, len(MAGIC), len(buf)):
                yield from unit
        except struct.error as exc:  # a length field that leaves too few bytes for the fields
            raise McapFormatError(f"a record is shorter than its fields ({exc})") from None


def read_file_messages_by_log_time(path: str | Path, make: MakeMessage, log_time: Callable[[T], int]) -> Iterator[T]:
    """Every message of the MCAP file at ``path`` in log-time order (equal times in file
    order: what a stable sort of :func:`read_file_messages` gives), holding only the messages
    that a later chunk could still precede.

    A merge over the data section's top-level units (chunks, and messages outside chunks), by
    the earliest log time each declares (a chunk's ``message_start_time``, which the MCAP spec
    makes the earliest log time in it, as mcap's own log-time-order reader also relies on): a
    read message is handed on once no unit still to come starts before it. Files whose chunks
    follow each other in time (a recorder's) thus hold about one chunk; a file whose first
    chunk starts last holds everything, like a sort. A message earlier than its chunk declares
    raises :class:`McapFormatError`.
    """
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        if buf[: len(MAGIC)] != MAGIC:
            raise McapFormatError("not an MCAP file (bad magic)")
        try:
            starts = _unit_starts(buf, len(MAGIC), len(buf))
            later = [0] * len(starts)  # later[k]: the earliest start of the units after k
            earliest = 1 << 64
            for k in range(len(starts) - 1, -1, -1):
                later[k] = earliest
                earliest = min(earliest, starts[k])
            heap: list[tuple[int, int, T]] = []
            order = 0
            for k, unit in enumerate(_DataSection(make).units(buf, len(MAGIC), len(buf))):
                for message in unit:
                    t = log_time(message)
                    if t < starts[k]:
                        raise McapFormatError(f"a message at log time {t} precedes its chunk's declared start {starts[k]}")
                    heapq.heappush(heap, (t, order, message))
                    order += 1
                bound = later[k] if k < len(later) else 1 << 64
                while heap and heap[0][0] <= bound:
                    yield heapq.heappop(heap)[2]
            while heap:
                yield heapq.heappop(heap)[2]
        except struct.error as exc:
            raise McapFormatError(f"a record is shorter than its fields ({exc})") from None


def _unit_starts(buf, pos: int, end: int) -> list[int]:
    """The earliest log time each top-level chunk or message of ``buf[pos:end]`` declares, in
    file order (the record headers only: nothing is decompressed)."""
    starts = []
    while pos < end:
        if pos + 9 > end:
            raise McapFormatError(f"record header at byte {pos} runs past the end")
        op, length = _RECORD.unpack_from(buf, pos)
        if pos + 9 + length > end:
            raise McapFormatError(f"record (opcode 0x{op:02x}) at byte {pos} runs past the end")
        if op == _CHUNK_OP:
            starts.append(_CHUNK.unpack_from(buf, pos + 9)[0])
        elif op == _MESSAGE_OP:
            starts.append(_MESSAGE.unpack_from(buf, pos + 9)[2])
        elif op in (_DATA_END, _FOOTER):
            break
        pos += 9 + length
    return starts


class _DataSection:
    """Schemas and channels seen so far, and the record walk that uses them."""

    def __init__(self, make: MakeMessage):
        self.make = make
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, str | None]] = {}  # id -> (topic, schema name)

    def units(self, buf, pos: int, end: int) -> Iterator[Iterator]:
        """The data section ``buf[pos:end]`` as its top-level units in file order: each a
        chunk's messages, or one message outside any chunk (each unit read before the next)."""
        while pos < end:
            if pos + 9 > end:
                raise McapFormatError(f"record header at byte {pos} runs past the end")
            op, length = _RECORD.unpack_from(buf, pos)
            stop = pos + 9 + length
            if stop > end:
                raise McapFormatError(f"record (opcode 0x{op:02x}) at byte {pos} runs past the end")
            if op == _CHUNK_OP:
                yield self._chunk_messages(buf, pos, stop)
            elif op == _MESSAGE_OP:
                yield self.walk(buf, pos, stop)
            elif op == _SCHEMA:
                self._schema(buf, pos + 9, stop)
            elif op == _CHANNEL:
                self._channel(buf, pos + 9, stop, pos)
            elif op in (_DATA_END, _FOOTER):
                return
            pos = stop

    def _chunk_messages(self, buf, pos: int, stop: int) -> Iterator:
        try:
            yield from self.walk(*self._chunk(buf, pos + 9, stop, pos))
        except McapFormatError as exc:
            raise McapFormatError(f"in the chunk at byte {pos}: {exc}") from None

    def walk(self, buf, pos: int, end: int) -> Iterator:
        """Records of ``buf[pos:end]`` (one chunk's records, or one top-level message)."""
        unpack_record, unpack_message = _RECORD.unpack_from, _MESSAGE.unpack_from
        channels, make = self.channels, self.make
        while pos < end:
            if pos + 9 > end:
                raise McapFormatError(f"record header at byte {pos} runs past the end")
            op, length = unpack_record(buf, pos)
            body, stop = pos + 9, pos + 9 + length
            if stop > end:
                raise McapFormatError(f"record (opcode 0x{op:02x}) at byte {pos} runs past the end")
            if op == _MESSAGE_OP:
                if length < _MESSAGE.size:
                    raise McapFormatError(f"message at byte {pos} is {length} bytes, too short")
                channel_id, sequence, log_time, publish_time = unpack_message(buf, body)
                try:
                    topic, schema_name = channels[channel_id]
                except KeyError:
                    raise McapFormatError(f"message at byte {pos} on unknown channel {channel_id}") from None
                yield make(topic, schema_name, log_time, publish_time, sequence, buf[pos + _MESSAGE_HEAD : stop])
            elif op == _SCHEMA:
                self._schema(buf, body, stop)
            elif op == _CHANNEL:
                self._channel(buf, body, stop, pos)
            pos = stop

    def _chunk(self, buf, body: int, stop: int, at: int) -> tuple[bytes, int, int]:
        _start, _end, size, crc = _CHUNK.unpack_from(buf, body)
        compression, pos = _string(buf, body + _CHUNK.size, stop)
        (length,) = _U64.unpack_from(buf, pos)
        pos += 8
        if pos + length > stop:
            raise McapFormatError(f"chunk at byte {at}: its records run past the record")
        data = buf[pos : pos + length]
        try:
            if compression == "zstd":
                records = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
            elif compression == "lz4":
                import lz4.frame

                records = lz4.frame.decompress(data)
            elif compression == "":
                records = data
            else:
                raise McapFormatError(f"chunk at byte {at}: unknown compression {compression!r}")
        except ImportError:
            raise McapFormatError(f"chunk at byte {at}: lz4 chunks need the lz4 package") from None
        except (zstandard.ZstdError, RuntimeError) as exc:
            raise McapFormatError(f"chunk at byte {at}: cannot decompress ({exc})") from None
        if len(records) != size:
            raise McapFormatError(f"chunk at byte {at}: {len(records)} bytes decompressed, {size} expected")
        if crc and zlib.crc32(records) != crc:
            raise McapFormatError(f"chunk at byte {at}: CRC mismatch")
        return records, 0, size

    def _schema(self, buf, body: int, stop: int) -> None:
        (schema_id,) = _U16.unpack_from(buf, body)
        name, _ = _string(buf, body + 2, stop)
        self.schemas[schema_id] = name

    def _channel(self, buf, body: int, stop: int, at: int) -> None:
        channel_id, schema_id = struct.unpack_from("<HH", buf, body)
        topic, _ = _string(buf, body + 4, stop)
        if schema_id == 0:
            schema_name = None
        elif schema_id in self.schemas:
            schema_name = self.schemas[schema_id]
        else:
            raise McapFormatError(f"channel {channel_id} at byte {at} refers to unknown schema {schema_id}")
        self.channels[channel_id] = (topic, schema_name)


def _string(buf, pos: int, stop: int) -> tuple[str, int]:
    """A u32-prefixed UTF-8 string at ``pos``, and the position after it."""
    if pos + 4 > stop:
        raise McapFormatError(f"string at byte {pos} runs past its record")
    (length,) = _U32.unpack_from(buf, pos)
    if pos + 4 + length > stop:
        raise McapFormatError(f"string at byte {pos} runs past its record")
    try:
        return str(buf[pos + 4 : pos + 4 + length], "utf-8"), pos + 4 + length
    except UnicodeDecodeError:
        raise McapFormatError(f"string at byte {pos} is not UTF-8") from None
