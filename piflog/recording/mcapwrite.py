"""Writing MCAP chunks straight to the file: the recorder's fast path (reading is
:mod:`piflog.recording.mcapio`).

Two reasons not to go through the mcap writer for every chunk: camera frames (it copies each
payload three times on its way to the file, which halved the image write throughput) and a
simulated trial's ~60 messages (its per-message Python was most of the recording time). The
chunks written here are entered in the mcap writer's own chunk indexes and statistics, so its
summary covers them.
"""

from __future__ import annotations

import io
import os
import struct
import threading
from typing import IO

import lz4.frame
import numpy as np
import zstandard
from isal.isal_zlib import crc32
from mcap.opcode import Opcode
from mcap.records import ChunkIndex
from mcap.writer import CompressionType, Writer

from piflog.errors import RecordingError
from piflog.recording.mcapio import _CHUNK_HEAD, _MESSAGE_HEAD, _RECORD, _U64

_local = threading.local()


def _zstd_compressor() -> zstandard.ZstdCompressor:
    """This thread's zstd compressor, made once (making one per chunk cost a third of
    compressing a simulated trial's chunk). Level 1: on a simulated trial's bulk chunk, between
    physics steps, zstd's default level 3 took 2.4x the time for a 4 % smaller chunk."""
    compressor: zstandard.ZstdCompressor | None = getattr(_local, "zstd_compressor", None)
    if compressor is None:
        compressor = _local.zstd_compressor = zstandard.ZstdCompressor(level=1)
    return compressor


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
