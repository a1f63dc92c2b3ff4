"""Writing MCAP files: :class:`McapWriter`, the one writer of the recorder, the labels sidecar
and ``doctor --recover`` (reading is :mod:`piflog.recording.mcap.reader`).

piflog writes every record itself, to the MCAP specification (https://mcap.dev/spec): the
magic, the header, schemas and channels, its chunks with their message indexes, metadata and
attachments, and at :meth:`McapWriter.finish` the data end, the summary section (schemas,
channels, statistics, chunk indexes, attachment indexes, metadata indexes), the summary
offsets, the footer with the summary's CRC, and the closing magic. The records outside
chunks are serialised by the mcap package's public record classes (``mcap.records``, each
``write`` into a ``mcap.data_stream.RecordBuilder``); a chunk, its message records and its
message indexes are laid out here, by numpy, because they are the hot path:

- camera frames: the mcap package's writer copied each payload three times on its way to the
  file, which halved the image write throughput; here an uncompressed chunk goes to the file
  with one gathering write (``os.writev``) of the payloads as they are;
- a simulated trial's ~60 messages: a per-message Python loop was most of its recording time;
  here a chunk's message heads and index entries are laid out by one array fill each.

Each chunk is compressed its own way (piflog's chunk classes, see
:mod:`piflog.recording.chunkedfile`). Schema and channel records added since the last chunk go
into the next chunk, before its messages, so a linear scan of a file without summary (its
writer killed) knows every channel before any of its messages. Nothing of any library's
private state is used.
"""

from __future__ import annotations

import functools
import io
import os
import struct
import threading
from collections.abc import Sequence
from typing import IO, TYPE_CHECKING

import lz4.frame
import zstandard
from isal.isal_zlib import crc32
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC as MAGIC
from mcap.writer import CompressionType

from piflog.errors import RecordingError
from piflog.recording.mcap.records import CHUNK_HEAD, RECORD, U64

if TYPE_CHECKING:
    import numpy as np

_MESSAGE_HEAD_SIZE = 2 + 4 + 8 + 8  # channel id, sequence, log time, publish time
_INDEX_HEAD = struct.Struct("<HI")  # a message index: channel id, bytes of entries
_FOOTER_HEAD = struct.Struct("<BQQQ")  # opcode, length, summary start, summary offset start


@functools.cache
def _layouts() -> tuple[np.dtype[np.void], np.dtype[np.void]]:
    """A message record's head (opcode, length, channel id, sequence, log and publish time)
    and a message index entry (log time, offset in the chunk), packed, as numpy records: a
    chunk's heads and indexes are laid out by one array fill each, not packed message by
    message. (numpy is imported here, not with the module: reading needs none of it.)"""
    import numpy as np

    message_record = np.dtype(
        [("opcode", "u1"), ("length", "<u8"), ("channel_id", "<u2"), ("sequence", "<u4"),
         ("log_time", "<u8"), ("publish_time", "<u8")]
    )  # fmt: skip
    index_entry = np.dtype([("log_time", "<u8"), ("offset", "<u8")])
    assert message_record.itemsize == RECORD.size + _MESSAGE_HEAD_SIZE
    return message_record, index_entry


#: A message to write: channel id, log time, its payload in parts (joined only in the file),
#: sequence.
ChunkMessage = tuple[int, int, Sequence[bytes], int]

_local = threading.local()


def _zstd_compressor() -> zstandard.ZstdCompressor:
    """This thread's zstd compressor, made once (making one per chunk cost a third of
    compressing a simulated trial's chunk). Level 1: on a simulated trial's bulk chunk, between
    physics steps, zstd's default level 3 took 2.4x the time for a 4 % smaller chunk."""
    compressor: zstandard.ZstdCompressor | None = getattr(_local, "zstd_compressor", None)
    if compressor is None:
        compressor = _local.zstd_compressor = zstandard.ZstdCompressor(level=1)
    return compressor


def _record_bytes(*records: McapRecord) -> bytes:
    """Records serialised by the mcap package's public record classes."""
    builder = RecordBuilder()
    for record in records:
        record.write(builder)
    data: bytes = builder.end()
    return data


class McapWriter:
    """One MCAP file being written to ``stream`` (binary, positioned at its start or where the
    file begins); one thread at a time uses it.

    ``add_schema`` / ``add_channel`` return the ids to write messages with, ``write_chunk``
    writes a chunk at once, ``add_metadata`` / ``add_attachment`` a Metadata or Attachment
    record (indexed in the summary), and ``finish`` the summary and footer. The stream is
    flushed after every chunk (a chunk is in the operating system once ``write_chunk``
    returns); ``fsync`` is the caller's.
    """

    def __init__(self, stream: IO[bytes], *, library: str, profile: str = "") -> None:
        self._stream = stream
        self._position = stream.tell()
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._pending: list[McapRecord] = []  # schemas and channels for the next chunk
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._message_counts: dict[int, int] = {}
        self._message_count = 0
        self._start_time = self._end_time = 0
        self._finished = False
        self._write([MAGIC, _record_bytes(Header(profile=profile, library=library))])

    # -- records

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Register a schema; its record goes into the next chunk. Returns its id (from 1)."""
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._pending.append(schema)
        return schema.id

    def add_channel(
        self,
        topic: str,
        message_encoding: str,
        schema_id: int,
        metadata: dict[str, str] | None = None,
    ) -> int:
        """Register a channel; its record goes into the next chunk. Returns its id (from 1)."""
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=dict(metadata or {}),
        )
        self._channels.append(channel)
        self._pending.append(channel)
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write a Metadata record now, indexed in the summary."""
        record = _record_bytes(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(self._position, len(record), name))
        self._write([record])

    def add_attachment(
        self, name: str, media_type: str, data: bytes, *, log_time: int, create_time: int
    ) -> None:
        """Write an Attachment record now (its CRC covers ``data``), indexed in the summary."""
        record = _record_bytes(
            Attachment(create_time=create_time, log_time=log_time, name=name,
                       media_type=media_type, data=data)
        )  # fmt: skip
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=self._position,
                length=len(record),
                log_time=log_time,
                create_time=create_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )
        self._write([record])

    # -- chunks

    def write_chunk(
        self,
        messages: Sequence[ChunkMessage],
        compression: CompressionType,
        *,
        publish_times: Sequence[int] | None = None,
    ) -> int | None:
        """Write ``messages`` as one chunk (compressed by ``compression``) followed by its
        message indexes, and enter it in the summary; returns the chunk's byte offset (None:
        no messages, no chunk). The schema and channel records registered since the last
        chunk lead its content. ``publish_times`` (one per message): each message's publish
        time, else its log time."""
        if self._finished:
            raise RecordingError("the MCAP file is finished: no more chunks")
        if not messages:
            return None
        import numpy as np

        message_record, index_entry = _layouts()
        n = len(messages)
        ids, times, payloads, sequences = zip(*messages, strict=True)
        channel_ids = np.array(ids, dtype=np.uint16)
        log_times = np.array(times, dtype=np.uint64)
        sizes = np.array([sum(map(len, payload)) for payload in payloads], dtype=np.uint64)
        heads = np.empty(n, dtype=message_record)
        heads["opcode"] = Opcode.MESSAGE
        heads["length"] = sizes + _MESSAGE_HEAD_SIZE
        heads["channel_id"] = channel_ids
        heads["sequence"] = sequences
        heads["log_time"] = log_times
        heads["publish_time"] = log_times if publish_times is None else publish_times
        lead = _record_bytes(*self._pending) if self._pending else b""
        record_sizes = sizes + message_record.itemsize
        offsets = np.cumsum(record_sizes) - record_sizes + len(lead)
        uncompressed = int(record_sizes.sum()) + len(lead)
        head_bytes, h = heads.tobytes(), message_record.itemsize
        parts: list[bytes] = [lead] if lead else []
        for i, payload in enumerate(payloads):
            parts.append(head_bytes[i * h : (i + 1) * h])
            parts.extend(payload)
        index: dict[int, bytes] = {}
        for channel_id in dict.fromkeys(channel_ids.tolist()):
            mine = channel_ids == channel_id
            table = np.empty(int(mine.sum()), dtype=index_entry)
            table["log_time"], table["offset"] = log_times[mine], offsets[mine]
            index[channel_id] = table.tobytes()
            self._message_counts[channel_id] = self._message_counts.get(channel_id, 0) + len(table)
        if compression == CompressionType.NONE:
            name, stored, stored_size = "", parts, uncompressed
            crc = 0
            for part in parts:
                crc = crc32(part, crc)
        else:
            content = b"".join(parts)
            crc = crc32(content)
            if compression == CompressionType.ZSTD:
                name, packed = "zstd", _zstd_compressor().compress(content)
            else:
                name, packed = "lz4", lz4.frame.compress(content)
            stored, stored_size = [packed], len(packed)
        start_time, end_time = int(log_times.min()), int(log_times.max())
        body_length = CHUNK_HEAD.size + len(name) + U64.size + stored_size
        chunk_head = (
            RECORD.pack(Opcode.CHUNK, body_length)
            + CHUNK_HEAD.pack(start_time, end_time, uncompressed, crc, len(name))
            + name.encode()
            + U64.pack(stored_size)
        )
        chunk_start = self._position
        index_start = position = chunk_start + len(chunk_head) + stored_size
        index_records: list[bytes] = []
        index_offsets: dict[int, int] = {}
        for channel_id, entries in index.items():
            record = (
                RECORD.pack(Opcode.MESSAGE_INDEX, _INDEX_HEAD.size + len(entries))
                + _INDEX_HEAD.pack(channel_id, len(entries))
                + entries
            )
            index_offsets[channel_id] = position
            position += len(record)
            index_records.append(record)
        self._write([chunk_head, *stored, *index_records])
        self._pending.clear()
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start_time,
                message_end_time=end_time,
                chunk_start_offset=chunk_start,
                chunk_length=RECORD.size + body_length,
                message_index_offsets=index_offsets,
                message_index_length=position - index_start,
                compression=name,
                compressed_size=stored_size,
                uncompressed_size=uncompressed,
            )
        )
        self._start_time = min(start_time, self._start_time) if self._message_count else start_time
        self._end_time = max(end_time, self._end_time)
        self._message_count += n
        return chunk_start

    # -- the end

    def statistics(self) -> Statistics:
        """The file's statistics so far (as the summary will hold them)."""
        return Statistics(
            message_count=self._message_count,
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._start_time,
            message_end_time=self._end_time,
            channel_message_counts=dict(self._message_counts),
        )

    def finish(self) -> None:
        """Write the data end, the summary (schemas, channels, statistics, chunk indexes,
        attachment and metadata indexes), its offsets, the footer and the closing magic; flush
        the stream."""
        if self._finished:
            return
        self._finished = True
        # a schema or channel no chunk took: outside chunks, so the data section has it too
        data_end = b"".join(_record_bytes(r) for r in self._pending) + _record_bytes(DataEnd(0))
        self._pending.clear()
        self._write([data_end])
        summary_start = self._position
        groups: list[tuple[int, Sequence[McapRecord]]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [self.statistics()]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        summary = bytearray()
        offsets: list[McapRecord] = []
        for opcode, records in groups:
            if not records:
                continue
            group = _record_bytes(*records)
            offsets.append(SummaryOffset(opcode, summary_start + len(summary), len(group)))
            summary += group
        offset_start = summary_start + len(summary)
        summary += _record_bytes(*offsets)
        crc = crc32(bytes(summary))
        crc = crc32(_FOOTER_HEAD.pack(Opcode.FOOTER, 20, summary_start, offset_start), crc)
        footer = _record_bytes(Footer(summary_start, offset_start, crc))
        self._write([bytes(summary), footer, MAGIC])

    # -- bytes out

    def _write(self, parts: list[bytes]) -> None:
        """Append ``parts`` to the file: one gathering write to its descriptor (the frames go
        out as they are), or plain writes to a stream without one; then flushed."""
        self._position += sum(map(len, parts))
        try:
            fd = self._stream.fileno()
        except (AttributeError, OSError, io.UnsupportedOperation):
            for part in parts:
                self._stream.write(part)
            self._stream.flush()
            return
        self._stream.flush()
        _writev_all(fd, [memoryview(part) for part in parts if part])
        self._stream.seek(0, os.SEEK_END)  # the buffered stream's position follows the file's


_IOV_MAX = 1024  # POSIX guarantees at least 16; Linux allows 1024 buffers per writev


def _writev_all(fd: int, views: list[memoryview]) -> None:
    i = 0
    while i < len(views):
        batch = views[i : i + _IOV_MAX]
        written = os.writev(fd, batch)
        if written == sum(map(len, batch)):  # the usual case: all of it
            i += len(batch)
            continue
        while written and i < len(views):  # a short write: go on where it stopped
            if written >= len(views[i]):
                written -= len(views[i])
                i += 1
            else:
                views[i] = views[i][written:]
                written = 0
