"""Low-level MCAP reading shared by the reader, ``info`` and ``doctor``.

A closed recording is read through its summary and indexes. A recording whose writer was killed
has no summary: it is read by a linear scan of its complete records, and what was lost at the
torn tail is reported, not raised.
"""

from __future__ import annotations

import heapq
import io
import os
import struct
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import lz4.frame
import numpy as np
import zstandard
from isal.isal_zlib import crc32
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    Footer,
    McapRecord,
    Message,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer

from piflog.errors import NotARecordingError, RecordingError

MAGIC = b"\x89MCAP0\r\n"


@dataclass(frozen=True)
class RawMessage:
    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    log_time: int
    sequence: int
    data: bytes


@dataclass
class ScanReport:
    """What a linear scan found: where the last complete record ends, and what came after."""

    size: int = 0
    end_of_complete: int = 0
    footer: bool = False
    error: str | None = None
    chunks: int = 0  # complete chunks read

    @property
    def torn_bytes(self) -> int:
        return self.size - self.end_of_complete


def check_magic(path: Path) -> None:
    """Raise :class:`NotARecordingError` unless ``path`` is a readable file starting with MCAP's
    magic."""
    if not path.exists():
        raise NotARecordingError(f"{path}: no such file")
    if not path.is_file():
        raise NotARecordingError(f"{path}: not a file (expected an .mcap recording)")
    try:
        with open(path, "rb") as f:
            head = f.read(len(MAGIC))
    except OSError as exc:
        raise NotARecordingError(f"{path}: cannot read: {exc.strerror}") from None
    if head != MAGIC:
        raise NotARecordingError(f"{path}: not an MCAP file (expected an .mcap recording)")


def has_footer(path: Path) -> bool:
    """True when the file ends with MCAP's closing magic, i.e. its writer finished."""
    size = path.stat().st_size
    if size < 2 * len(MAGIC):
        return False
    with open(path, "rb") as f:
        f.seek(-len(MAGIC), os.SEEK_END)
        return f.read() == MAGIC


def read_summary(path: Path, stream: IO[bytes]) -> Summary | None:
    """The summary of a finished file, or None if there is none (or it cannot be read)."""
    if not has_footer(path):
        return None
    try:
        size = stream.seek(0, os.SEEK_END)
        footer_at = size - len(MAGIC) - _FOOTER.size
        stream.seek(footer_at)
        opcode, length, summary_start, _offsets, _crc = _FOOTER.unpack(stream.read(_FOOTER.size))
        if opcode != Opcode.FOOTER or length != _FOOTER.size - 9 or summary_start == 0:
            return None
        if not len(MAGIC) <= summary_start <= footer_at:
            return None
        stream.seek(summary_start)
        return parse_summary(stream.read(footer_at - summary_start))
    except (McapError, struct.error, ValueError, EOFError, OSError, KeyError):
        return None


# Record framing: opcode (u8) and length (u64); MCAP is little-endian throughout.
_RECORD = struct.Struct("<BQ")
_FOOTER = struct.Struct("<BQQQI")  # opcode, length 20, summary start, summary offset start, crc
_CHUNK_INDEX_HEAD = struct.Struct("<QQQQI")  # start/end time, chunk offset/length, map bytes
_CHUNK_HEAD = struct.Struct("<QQQII")  # start/end time, uncompressed size/crc, compression len
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_U64 = struct.Struct("<Q")
_SUMMARY_RECORDS: dict[int, Any] = {
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.STATISTICS: Statistics,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex,
    Opcode.METADATA_INDEX: MetadataIndex,
}


def _mcap_record(cls: Any, data: bytes, start: int, end: int) -> Any:
    """A record parsed by the mcap package (for the few records that are not hot)."""
    return cls.read(ReadDataStream(io.BytesIO(data[start:end])))


def parse_summary(data: bytes) -> Summary:
    """The records of a summary section.

    Same result as the mcap package's reader, ~10x faster on chunk indexes: a recording has
    two or three chunks a trial, and the trial table of a 2925-trial sweep begins by reading
    all their indexes.
    """
    summary = Summary()
    pos, size = 0, len(data)
    while pos < size:
        opcode, length = _RECORD.unpack_from(data, pos)
        start = pos + _RECORD.size
        end = start + length
        if end > size:
            raise McapError(f"summary record at {pos} runs past the summary")
        if opcode == Opcode.CHUNK_INDEX:
            summary.chunk_indexes.append(_chunk_index(data, start))
        elif opcode in _SUMMARY_RECORDS:
            record = _mcap_record(_SUMMARY_RECORDS[opcode], data, start, end)
            if isinstance(record, Schema):
                summary.schemas[record.id] = record
            elif isinstance(record, Channel):
                summary.channels[record.id] = record
            elif isinstance(record, Statistics):
                summary.statistics = record
            elif isinstance(record, AttachmentIndex):
                summary.attachment_indexes.append(record)
            else:
                summary.metadata_indexes.append(record)
        pos = end
    return summary


def _chunk_index(data: bytes, pos: int) -> ChunkIndex:
    start_time, end_time, offset, length, map_bytes = _CHUNK_INDEX_HEAD.unpack_from(data, pos)
    pos += _CHUNK_INDEX_HEAD.size
    offsets = dict(struct.iter_unpack("<HQ", data[pos : pos + map_bytes]))
    pos += map_bytes
    (index_length,) = _U64.unpack_from(data, pos)
    (name_length,) = struct.unpack_from("<I", data, pos + 8)
    pos += 12
    compression = data[pos : pos + name_length].decode()
    compressed, uncompressed = struct.unpack_from("<QQ", data, pos + name_length)
    return ChunkIndex(
        message_start_time=start_time,
        message_end_time=end_time,
        chunk_start_offset=offset,
        chunk_length=length,
        message_index_offsets=offsets,
        message_index_length=index_length,
        compression=compression,
        compressed_size=compressed,
        uncompressed_size=uncompressed,
    )


@dataclass
class ReadStats:
    """What an indexed read fetched from the file: the proof that a read skipped chunks."""

    chunks: int = 0
    bytes: int = 0  # chunk records read, as stored (compressed)


def read_chunk(
    stream: IO[bytes], chunk_index: ChunkIndex, *, validate_crc: bool = False
) -> list[McapRecord]:
    """The records of the chunk that ``chunk_index`` points at (raises on a damaged chunk).

    Parses the chunk's messages directly (the hot path of every indexed read); schema and
    channel records in it are left to the mcap package.
    """
    stream.seek(chunk_index.chunk_start_offset)
    raw = stream.read(chunk_index.chunk_length)
    opcode, length = _RECORD.unpack_from(raw, 0)
    if opcode != Opcode.CHUNK or _RECORD.size + length > len(raw):
        raise McapError(f"no chunk at byte {chunk_index.chunk_start_offset}")
    pos = _RECORD.size
    _start, _end, uncompressed_size, crc, name_length = _CHUNK_HEAD.unpack_from(raw, pos)
    pos += _CHUNK_HEAD.size
    compression = raw[pos : pos + name_length].decode()
    pos += name_length
    (records_length,) = _U64.unpack_from(raw, pos)
    pos += _U64.size
    records = raw[pos : pos + records_length]
    if len(records) != records_length:
        raise McapError(f"chunk at byte {chunk_index.chunk_start_offset} is cut short")
    if compression == "zstd":
        records = _zstd().decompress(records, max_output_size=uncompressed_size)
    elif compression == "lz4":
        records = lz4.frame.decompress(records)
    elif compression:
        raise McapError(f"unknown chunk compression {compression!r}")
    if validate_crc and crc != 0 and crc32(records) != crc:
        raise McapError(
            f"chunk CRC mismatch: recorded {crc:#010x}, computed {crc32(records):#010x}"
        )
    return parse_chunk_records(records)


_local = threading.local()


def _zstd_compressor() -> zstandard.ZstdCompressor:
    """This thread's zstd compressor, made once (making one per chunk cost a third of
    compressing a simulated trial's chunk). Level 1: on a simulated trial's bulk chunk, between
    physics steps, zstd's default level 3 took 2.4x the time for a 4 % smaller chunk."""
    compressor: zstandard.ZstdCompressor | None = getattr(_local, "zstd_compressor", None)
    if compressor is None:
        compressor = _local.zstd_compressor = zstandard.ZstdCompressor(level=1)
    return compressor


def _zstd() -> zstandard.ZstdDecompressor:
    """This thread's zstd decompressor (making one per chunk cost as much as decompressing)."""
    decompressor: zstandard.ZstdDecompressor | None = getattr(_local, "zstd", None)
    if decompressor is None:
        decompressor = _local.zstd = zstandard.ZstdDecompressor()
    return decompressor


def parse_chunk_records(data: bytes) -> list[McapRecord]:
    """The records of a chunk's (uncompressed) content."""
    out: list[McapRecord] = []
    pos, size = 0, len(data)
    while pos < size:
        opcode, length = _RECORD.unpack_from(data, pos)
        start = pos + _RECORD.size
        end = start + length
        if end > size:
            raise McapError(f"chunk record at {pos} runs past the chunk")
        if opcode == Opcode.MESSAGE:
            channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(data, start)
            out.append(
                Message(
                    channel_id=channel_id,
                    sequence=sequence,
                    log_time=log_time,
                    publish_time=publish_time,
                    data=data[start + _MESSAGE_HEAD.size : end],
                )
            )
        elif opcode == Opcode.SCHEMA:
            out.append(_mcap_record(Schema, data, start, end))
        elif opcode == Opcode.CHANNEL:
            out.append(_mcap_record(Channel, data, start, end))
        pos = end
    return out


def chunk_topics(summary: Summary, chunk_index: ChunkIndex) -> set[str]:
    """The topics a chunk holds, from its message index offsets."""
    return {
        summary.channels[cid].topic
        for cid in chunk_index.message_index_offsets
        if cid in summary.channels
    }


# Ties in log time: a trial's start comes before anything else logged at the same instant.
_FIRST_AT_TIE = frozenset({"/piflog/session", "/piflog/trial/start"})


def iter_indexed(
    stream: IO[bytes],
    summary: Summary,
    topics: Iterable[str] | None = None,
    *,
    start_ns: int | None = None,
    end_ns: int | None = None,
    log_time_order: bool = False,
    stats: ReadStats | None = None,
) -> Iterator[RawMessage]:
    """Messages of a finished file through its chunk indexes: chunks that hold none of
    ``topics`` (or lie outside the time window ``[start_ns, end_ns)``) are never read.

    In log time order, chunks are read lazily: a chunk is read only once no message still
    to be yielded can come after one of its messages.
    """
    wanted = None if topics is None else set(topics)
    ids = {cid for cid, c in summary.channels.items() if wanted is None or c.topic in wanted}
    selected = [
        ci
        for ci in summary.chunk_indexes
        if (start_ns is None or ci.message_end_time >= start_ns)
        and (end_ns is None or ci.message_start_time < end_ns)
        and (wanted is None or not ids.isdisjoint(ci.message_index_offsets))
    ]

    def messages(ci: ChunkIndex) -> list[RawMessage]:
        if stats is not None:
            stats.chunks += 1
            stats.bytes += ci.chunk_length
        out = []
        for record in read_chunk(stream, ci):
            if not isinstance(record, Message) or record.channel_id not in ids:
                continue
            if start_ns is not None and record.log_time < start_ns:
                continue
            if end_ns is not None and record.log_time >= end_ns:
                continue
            channel = summary.channels[record.channel_id]
            out.append(_raw(summary.schemas.get(channel.schema_id), channel, record))
        return out

    if not log_time_order:
        for ci in sorted(selected, key=lambda ci: ci.chunk_start_offset):
            yield from messages(ci)
        return
    selected.sort(key=lambda ci: (ci.message_start_time, ci.chunk_start_offset))
    heap: list[tuple[int, int, int, int, RawMessage]] = []
    next_chunk = 0
    while next_chunk < len(selected) or heap:
        while next_chunk < len(selected) and (
            not heap or selected[next_chunk].message_start_time <= heap[0][0]
        ):
            for j, raw in enumerate(messages(selected[next_chunk])):
                rank = 0 if raw.topic in _FIRST_AT_TIE else 1
                heapq.heappush(heap, (raw.log_time, rank, next_chunk, j, raw))
            next_chunk += 1
        if heap:
            yield heapq.heappop(heap)[-1]


def _raw(schema: Schema | None, channel: Channel, message: Message) -> RawMessage:
    return RawMessage(
        topic=channel.topic,
        schema_name=schema.name if schema else "",
        schema_encoding=schema.encoding if schema else "",
        message_encoding=channel.message_encoding,
        log_time=message.log_time,
        sequence=message.sequence,
        data=message.data,
    )


class _Tell:
    """A read-only file wrapper that counts what was read (not a RawIOBase on purpose: the
    stream reader would wrap that in a read-ahead buffer and the count would run ahead)."""

    def __init__(self, raw: IO[bytes]) -> None:
        self._raw = raw
        self.pos = 0

    def read(self, n: int = -1) -> bytes:
        data = self._raw.read(n)
        self.pos += len(data)
        return data


def iter_linear_records(
    stream: IO[bytes], report: ScanReport, *, validate_crcs: bool = False
) -> Iterator[list[McapRecord]]:
    """The complete records of a file in file order, by a linear scan: a chunk comes as the
    list of the records it holds, any other record as a list of one. Stops quietly at a torn
    or damaged record and says in ``report`` where the complete part ended and why."""
    stream.seek(0, os.SEEK_END)
    report.size = stream.tell()
    stream.seek(0)
    tell = _Tell(stream)
    reader = StreamReader(tell, emit_chunks=True, validate_crcs=validate_crcs)  # type: ignore[arg-type]
    records = reader.records
    while True:
        try:
            record = next(records)
            group: list[McapRecord] = (
                breakup_chunk(record, validate_crc=validate_crcs)
                if isinstance(record, Chunk)
                else [record]
            )
        except StopIteration:
            break
        except (McapError, struct.error, ValueError, EOFError, OSError, KeyError) as exc:
            report.error = f"{type(exc).__name__}: {exc}".rstrip(": ")
            break
        report.end_of_complete = tell.pos
        report.chunks += isinstance(record, Chunk)
        if isinstance(record, Footer):
            report.footer = True
        yield group


def iter_linear(
    stream: IO[bytes],
    report: ScanReport,
    topics: Iterable[str] | None = None,
    *,
    validate_crcs: bool = False,
) -> Iterator[RawMessage]:
    """Every message of every complete chunk, in file order, by a linear scan (see
    :func:`iter_linear_records`)."""
    wanted = None if topics is None else set(topics)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    for group in iter_linear_records(stream, report, validate_crcs=validate_crcs):
        for item in group:
            if isinstance(item, Schema):
                schemas[item.id] = item
            elif isinstance(item, Channel):
                channels[item.id] = item
            elif isinstance(item, Message):
                channel = channels.get(item.channel_id)
                if channel is None or (wanted is not None and channel.topic not in wanted):
                    continue
                yield _raw(schemas.get(channel.schema_id), channel, item)


# A message record's head (opcode, length, channel id, sequence, log and publish time) and a
# message index entry (log time, offset in the chunk), packed, as numpy records: a chunk's heads
# and indexes are laid out by one array fill each, not packed message by message.
_MESSAGE_RECORD = np.dtype(
    [("opcode", "u1"), ("length", "<u8"), ("channel_id", "<u2"), ("sequence", "<u4"),
     ("log_time", "<u8"), ("publish_time", "<u8")]
)  # fmt: skip
_INDEX_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8")])


def write_chunk(
    writer: Writer,
    stream: IO[bytes],
    messages: list[tuple[int, int, tuple[bytes, ...], int]],
    compression: CompressionType,
) -> None:
    """Write ``messages`` (channel id, log time, payload in parts, sequence) as one chunk with
    its message indexes straight to ``stream``, and enter it in ``writer``'s chunk indexes and
    statistics as the writer itself would.

    Two reasons not to go through the writer: the camera frames' path (the mcap writer copies
    each payload three times on its way to the file, which halved the image write throughput;
    here an uncompressed chunk goes to the file with one gathering write, ``os.writev``, of the
    payloads as they are), and a simulated trial's ~60 messages (the writer's per-message
    Python was most of its recording time). The channels must already be registered (and
    their records written) with ``writer``.
    """
    if not messages:
        return
    stats = getattr(writer, "_Writer__statistics", None)
    chunk_indexes = getattr(writer, "_Writer__chunk_indices", None)
    if stats is None or chunk_indexes is None:
        raise RecordingError("unsupported mcap version: cannot write a chunk")
    n = len(messages)
    ids, times, payloads, sequences = zip(*messages, strict=True)
    channel_ids = np.array(ids, dtype=np.uint16)
    log_times = np.array(times, dtype=np.uint64)
    sizes = np.array([sum(map(len, payload)) for payload in payloads], dtype=np.uint64)
    heads = np.empty(n, dtype=_MESSAGE_RECORD)
    heads["opcode"] = Opcode.MESSAGE
    heads["length"] = sizes + _MESSAGE_HEAD.size
    heads["channel_id"] = channel_ids
    heads["sequence"] = sequences
    heads["log_time"] = heads["publish_time"] = log_times
    record_sizes = sizes + _MESSAGE_RECORD.itemsize
    offsets = np.cumsum(record_sizes) - record_sizes
    offset = int(record_sizes.sum())
    head_bytes, h = heads.tobytes(), _MESSAGE_RECORD.itemsize
    parts: list[bytes] = []
    for i, payload in enumerate(payloads):
        parts.append(head_bytes[i * h : (i + 1) * h])
        parts.extend(payload)
    index: dict[int, bytes] = {}
    counts: dict[int, int] = {}
    for channel_id in dict.fromkeys(channel_ids.tolist()):
        mine = channel_ids == channel_id
        table = np.empty(int(mine.sum()), dtype=_INDEX_ENTRY)
        table["log_time"], table["offset"] = log_times[mine], offsets[mine]
        index[channel_id], counts[channel_id] = table.tobytes(), len(table)
    if compression == CompressionType.NONE:
        name, stored, stored_size = "", parts, offset
        crc = 0
        for part in parts:
            crc = crc32(part, crc)
    else:
        records = b"".join(parts)
        crc = crc32(records)
        if compression == CompressionType.ZSTD:
            name, packed = "zstd", _zstd_compressor().compress(records)
        else:
            name, packed = "lz4", lz4.frame.compress(records)
        stored, stored_size = [packed], len(packed)
    start_time, end_time = int(log_times.min()), int(log_times.max())
    body_length = _CHUNK_HEAD.size + len(name) + _U64.size + stored_size
    chunk_head = (
        _RECORD.pack(Opcode.CHUNK, body_length)
        + _CHUNK_HEAD.pack(start_time, end_time, offset, crc, len(name))
        + name.encode()
        + _U64.pack(stored_size)
    )
    writer.flush()  # nothing of the writer's own may be pending in its buffers
    chunk_start = stream.tell()
    index_start = position = chunk_start + len(chunk_head) + stored_size
    index_records: list[bytes] = []
    index_offsets: dict[int, int] = {}
    for channel_id, entries in index.items():
        body = struct.pack("<HI", channel_id, len(entries)) + entries
        record = _RECORD.pack(Opcode.MESSAGE_INDEX, len(body)) + body
        index_offsets[channel_id] = position
        position += len(record)
        index_records.append(record)
    _write_all(stream, [chunk_head, *stored, *index_records])
    chunk_indexes.append(
        ChunkIndex(
            message_start_time=start_time,
            message_end_time=end_time,
            chunk_start_offset=chunk_start,
            chunk_length=_RECORD.size + body_length,
            message_index_offsets=index_offsets,
            message_index_length=position - index_start,
            compression=name,
            compressed_size=stored_size,
            uncompressed_size=offset,
        )
    )
    stats.message_start_time = (
        min(start_time, stats.message_start_time) if stats.message_count else start_time
    )
    stats.message_end_time = max(end_time, stats.message_end_time)
    stats.message_count += n
    stats.chunk_count += 1
    for channel_id, count in counts.items():
        stats.channel_message_counts[channel_id] += count


_IOV_MAX = 1024  # POSIX guarantees at least 16; Linux allows 1024 buffers per writev


def _write_all(stream: IO[bytes], parts: list[bytes]) -> None:
    """Append ``parts`` to ``stream``: one gathering write to its file, or plain writes."""
    try:
        fd = stream.fileno()
    except (AttributeError, OSError, io.UnsupportedOperation):
        for part in parts:
            stream.write(part)
        return
    stream.flush()
    views = [memoryview(part) for part in parts if part]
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
    stream.seek(0, os.SEEK_END)  # the buffered stream's position follows the file's end


def set_compression(writer: Writer, compression: CompressionType) -> None:
    """Set the compression of the writer's next chunks.

    The mcap writer compresses with one setting for the whole file; piflog picks one per chunk
    class, so it sets the writer's (name-mangled) attribute between chunks.
    """
    if not hasattr(writer, "_Writer__compression"):
        raise RecordingError("unsupported mcap version: cannot set chunk compression")
    setattr(writer, "_Writer__compression", compression)  # noqa: B010 (name-mangled)
