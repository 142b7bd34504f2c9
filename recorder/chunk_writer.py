"""A chunked MCAP writer whose per-message path is one C call.

:class:`ChunkWriter` writes the same file as ``mcap.writer.Writer(compression=ZSTD)`` with
its default indexes (schemas and channels in the chunk that first uses them and repeated in
the summary, one message index per channel per chunk, chunk/metadata indexes, statistics,
summary offsets, footer CRC). It exists because mcap's ``add_message`` builds a ``Message``
dataclass and serialises it field by field, which would be most of the recorder's cost per
message. Here the chunk in progress is a ``ChunkBuffer``: the C one of ``recorder._chunk``, or
:class:`_PyChunkBuffer`, the same in Python (the reference, and what runs where the extension
was not built; their costs: docs/benchmarks.md "The recorder's per-message costs"). Given the same
calls, either writes the same bytes as mcap's ``Writer`` (tests/recorder/test_chunk_writer.py).

Only the message path is the project's own: every other record (header, schema, channel,
chunk index, statistics, metadata, footer) is built by ``mcap.records`` and mcap's
``RecordBuilder``, once per file or per chunk. The files are read back by mcap's reader,
TypeScript's ``@mcap/core`` and ``teleop recover`` in the tests (tests/recorder/test_chunk_writer.py).

MCAP format: https://mcap.dev/spec (record layouts cited below by opcode).
"""

from __future__ import annotations

import struct
import zlib
from typing import BinaryIO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
#: Message (0x05): opcode u8, record length u64, channel_id u16, sequence u32, log_time u64,
#: publish_time u64, then the data to the record's end.
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 2 + 4 + 8 + 8
#: Chunk (0x06) up to its records: start, end, uncompressed size, CRC, compression string.
_CHUNK_HEAD = struct.Struct("<BQQQQII")
#: Message Index (0x07) up to its entries: channel_id u16, entries' byte length u32.
_MESSAGE_INDEX_HEAD = struct.Struct("<BQHI")
_ZSTD = b"zstd"
_MAX_SEQUENCE = 0xFFFFFFFF  # MCAP's sequence is u32


class _PyChunkBuffer:
    """The chunk in progress: records, and each channel's message index (log time, offset).

    The interface and the reference of ``recorder._chunk.ChunkBuffer`` (its C file says what
    each call does); ``on_full()`` is called when the records pass ``chunk_size`` bytes.
    """

    def __init__(self, chunk_size: int, on_full):
        self._chunk_size = chunk_size
        self._on_full = on_full
        self._records = bytearray()
        self._index: dict[int, list[int]] = {}  # channel -> [log_time, offset, log_time, ...]

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int) -> None:
        # the record first: packing checks the fields, so a bad call changes nothing
        record = _MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIELDS + len(data), channel_id,
                               sequence & _MAX_SEQUENCE, log_time, publish_time) + data
        records = self._records
        index = self._index.get(channel_id)
        if index is None:
            index = self._index[channel_id] = []
        index += (log_time, len(records))
        records += record
        if len(records) > self._chunk_size:
            self._on_full()

    def extend(self, record: bytes) -> None:
        self._records += record

    def __len__(self) -> int:
        return len(self._records)

    @property
    def pending(self) -> bool:
        return bool(self._index)

    def take(self) -> tuple[bytes, int, int, list[tuple[int, int, bytes]]]:
        times = [t for entries in self._index.values() for t in entries[0::2]]
        channels = [(channel_id, len(entries) // 2, struct.pack(f"<{len(entries)}Q", *entries))
                    for channel_id, entries in self._index.items()]
        taken = bytes(self._records), min(times, default=0), max(times, default=0), channels
        self._records, self._index = bytearray(), {}
        return taken


try:
    from teleop_aog.recorder._chunk import ChunkBuffer
except ImportError:  # installed without a C compiler
    ChunkBuffer = _PyChunkBuffer


def _record(*records) -> bytes:
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    return builder.end()


class ChunkWriter:
    """Write an MCAP file to ``stream``: ``start``, register schemas and channels, add
    messages (and metadata), ``flush`` whenever the chunk in progress should reach the file,
    ``finish``.

    ``add_message(channel_id, log_time, data, publish_time, sequence)`` appends one Message
    record to the chunk in progress, which is closed once it passes ``chunk_size``: it is the
    ``ChunkBuffer``'s own method, so the hot path runs no Python of this class.

    Not thread-safe: the caller serialises calls (the recorder holds ``Intake.lock``).

    Parameters
    ----------
    stream : binary file
        Written sequentially; ``tell()`` is not needed (offsets are counted here).
    chunk_size : int
        Uncompressed bytes after which the chunk in progress is closed.
    zstd_level : int
        zstandard's compression level (3 is zstd's and mcap's default).
    """

    def __init__(self, stream: BinaryIO, *, chunk_size: int = 512 * 1024, zstd_level: int = 3):
        self._stream = stream
        self._chunk_size = chunk_size
        self._compress = zstandard.ZstdCompressor(level=zstd_level).compress
        self._offset = 0  # bytes written to the stream so far
        self._chunk = ChunkBuffer(chunk_size, self._close_chunk)
        self.add_message = self._chunk.add_message
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = {}  # channel -> messages in closed chunks
        self._start_time: int | None = None
        self._end_time = 0
        self._finished = False

    # -- the data section ---------------------------------------------------------------
    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MAGIC + _record(Header(profile=profile, library=library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._chunk.extend(_record(schema))  # in the chunk, so a salvaged chunk is self-describing
        self._close_full_chunk()
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata))
        self._channels.append(channel)
        self._chunk.extend(_record(channel))
        self._close_full_chunk()
        return channel.id

    @property
    def pending(self) -> bool:
        """Whether the chunk in progress holds a message (what ``flush`` would write)."""
        return self._chunk.pending

    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        """A Metadata record (0x0C) in the data section, outside any chunk (the chunk in
        progress stays open, as in mcap's writer), indexed in the summary."""
        record = _record(Metadata(name=name, metadata=dict(metadata)))
        self._metadata_indexes.append(MetadataIndex(offset=self._offset, length=len(record), name=name))
        self._write(record)

    def flush(self) -> None:
        """Close the chunk in progress (if it holds a message) and flush the stream to the OS."""
        self._close_chunk()
        self._stream.flush()

    # -- the summary --------------------------------------------------------------------
    def finish(self) -> None:
        """Close the last chunk, then write DataEnd, the summary, the footer and the magic."""
        if self._finished:
            return
        self._finished = True
        self._close_chunk()
        self._write(_record(DataEnd(data_section_crc=0)))
        summary_start = self._offset
        # Every group gets a Summary Offset, an empty one too (no attachments), as mcap's does.
        groups: list[tuple[int, list]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [self._statistics()]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, []),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        summary = bytearray()
        offsets = []
        for opcode, records in groups:
            data = _record(*records)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + len(summary),
                                         group_length=len(data)))
            summary += data
        summary_offset_start = summary_start + len(summary)
        summary += _record(*offsets)
        # The footer's CRC covers the summary and the footer up to the CRC itself (spec 0x02).
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))
        footer = _record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                summary_crc=crc))
        self._write(bytes(summary) + footer + MAGIC)
        self._stream.flush()

    # -- internals ----------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        self._stream.write(data)
        self._offset += len(data)

    def _close_full_chunk(self) -> None:
        if len(self._chunk) > self._chunk_size:
            self._close_chunk()

    def _close_chunk(self) -> None:
        """Compress the chunk in progress into a Chunk record (0x06), followed by one Message
        Index (0x07) per channel, and index it. A chunk without messages waits (it may hold a
        schema or channel that the next message needs)."""
        if not self._chunk.pending:
            return
        records, start, end, channels = self._chunk.take()
        compressed = self._compress(records)
        chunk_offset = self._offset
        compression = _ZSTD
        head = _CHUNK_HEAD.pack(Opcode.CHUNK, 8 + 8 + 8 + 4 + 4 + len(compression) + 8 + len(compressed),
                                start, end, len(records), zlib.crc32(records), len(compression))
        self._write(head + compression + struct.pack("<Q", len(compressed)) + compressed)
        chunk_length = self._offset - chunk_offset
        message_index_start = self._offset
        index_offsets = {}
        parts = []
        for channel_id, n, entries in channels:  # entries: n (log_time, offset) pairs, u64 LE
            index_offsets[channel_id] = message_index_start + sum(len(p) for p in parts)
            parts.append(_MESSAGE_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(entries), channel_id,
                                                  len(entries)) + entries)
            self._counts[channel_id] = self._counts.get(channel_id, 0) + n
        self._write(b"".join(parts))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
            chunk_length=chunk_length, message_index_offsets=index_offsets,
            message_index_length=self._offset - message_index_start, compression=compression.decode(),
            compressed_size=len(compressed), uncompressed_size=len(records)))
        self._start_time = start if self._start_time is None else min(self._start_time, start)
        self._end_time = max(self._end_time, end)

    def _statistics(self) -> Statistics:
        return Statistics(
            message_count=sum(self._counts.values()),
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=0 if self._start_time is None else self._start_time,
            message_end_time=self._end_time,
            channel_message_counts=dict(self._counts),  # channels with messages, first seen first
        )
