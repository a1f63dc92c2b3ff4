"""A chunk: read where its index points (or found by its head), decompressed within bounds,
its CRC checked, and its records parsed (messages with ``struct``: the hot path of every
indexed read)."""

from __future__ import annotations

import os
import struct
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from typing import IO

import lz4.frame
import zstandard
from isal.isal_zlib import crc32
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, McapRecord, Message, Schema
from mcap.summary import Summary

from piflog.recording.mcap.damage import (
    BadLength,
    BadOpcode,
    CrcMismatch,
    DecompressionFailed,
)
from piflog.recording.mcap.records import (
    CHUNK_HEAD,
    RECORD,
    U64,
    mcap_record,
    record_head,
    records_in,
)

#: A chunk claiming more uncompressed bytes than this is damage (piflog's chunks hold ~4 MiB).
MAX_CHUNK_BYTES = 512 * 1024 * 1024

_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


@dataclass(frozen=True)
class ChunkRead:
    """An intact chunk (its records) or a lone record outside chunks, at ``offset``."""

    offset: int
    length: int
    records: list[McapRecord]
    chunk: bool = True


_local = threading.local()


def _zstd() -> zstandard.ZstdDecompressor:
    """This thread's zstd decompressor (making one per chunk cost as much as decompressing)."""
    decompressor: zstandard.ZstdDecompressor | None = getattr(_local, "zstd", None)
    if decompressor is None:
        decompressor = _local.zstd = zstandard.ZstdDecompressor()
    return decompressor


_ZSTD, _LZ4 = b"zstd", b"lz4"
_UNKNOWN_SIZE = (-1, zstandard.CONTENTSIZE_UNKNOWN)


def chunk_data(
    record: bytes, *, validate_crc: bool, require_crc: bool = False
) -> tuple[bytes, int, int]:
    """The uncompressed records of a chunk record (opcode and length first, checked by the
    caller), and its message start and end time; raises :class:`DamageError` on damage.

    The hot path of every indexed read (a table chunk a trial): offsets into the record, no
    copies but the records themselves."""
    end = len(record)
    pos = RECORD.size + CHUNK_HEAD.size
    if end < pos + 8:
        raise BadLength("chunk record cut short")
    start_time, end_time, size, crc, name_length = CHUNK_HEAD.unpack_from(record, RECORD.size)
    if name_length > 8 or pos + name_length + 8 > end:
        raise BadLength("chunk head damaged (compression name)")
    compression = record[pos : pos + name_length]
    pos += name_length
    (records_length,) = U64.unpack_from(record, pos)
    pos += U64.size
    if records_length != end - pos:
        raise BadLength(
            f"chunk records of {records_length} bytes do not fit its record of {end} bytes"
        )
    if size > MAX_CHUNK_BYTES:
        raise BadLength(
            f"chunk claims {size} bytes uncompressed, more than piflog reads ({MAX_CHUNK_BYTES})"
        )
    if require_crc and crc == 0:
        raise CrcMismatch("chunk without CRC")
    if compression == _ZSTD:
        data = _unzstd(memoryview(record)[pos:], size)
    elif not compression:
        data = record[pos:]
    elif compression == _LZ4:
        data = _unlz4(record[pos:], size)
    else:
        name = compression.decode("ascii", "replace")
        raise DecompressionFailed(f"unknown chunk compression {name!r}")
    if len(data) != size:
        raise BadLength(f"chunk decompressed to {len(data)} bytes, its head says {size}")
    if validate_crc and crc and crc32(data) != crc:
        raise CrcMismatch(f"chunk CRC mismatch: recorded {crc:#010x}, computed {crc32(data):#010x}")
    return data, start_time, end_time


def _unzstd(stored: memoryview, size: int) -> bytes:
    """A chunk's zstd frame decompressed (at most ``size`` bytes, its head's size)."""
    try:
        claimed = zstandard.frame_content_size(stored)
        if claimed != size and claimed not in _UNKNOWN_SIZE:
            raise BadLength(f"zstd frame of {claimed} bytes in a chunk of {size} bytes")
        return _zstd().decompress(stored, max_output_size=size)
    except zstandard.ZstdError as exc:
        raise DecompressionFailed(f"zstd: {_first_line(exc)}") from None


def _unlz4(stored: bytes, size: int) -> bytes:
    """A chunk's lz4 frame decompressed (at most ``size`` bytes, its head's size)."""
    decompressor = lz4.frame.LZ4FrameDecompressor()
    try:
        data: bytes = decompressor.decompress(stored, max_length=size)
    except RuntimeError as exc:  # what lz4.frame raises on a frame that does not decode
        raise DecompressionFailed(f"lz4: {_first_line(exc)}") from None
    if not decompressor.eof:
        raise BadLength(f"lz4 frame longer than the chunk's {size} bytes")
    return data


def _first_line(exc: BaseException) -> str:
    text = str(exc)
    return text.splitlines()[0] if text else type(exc).__name__


def read_chunk(
    stream: IO[bytes],
    chunk_index: ChunkIndex,
    *,
    validate_crc: bool = True,
    size: int | None = None,
) -> list[McapRecord]:
    """The records of the chunk that ``chunk_index`` points at; raises :class:`DamageError` on
    a damaged chunk. ``size``: the file's size (read here when not given).

    Parses the chunk's messages directly (the hot path of every indexed read); schema and
    channel records in it are left to the mcap package.
    """
    offset, length = chunk_index.chunk_start_offset, chunk_index.chunk_length
    if size is None:
        size = stream.seek(0, os.SEEK_END)
    if length < RECORD.size or offset + length > size:
        problem = f"the chunk index points past the end of the file ({offset}+{length})"
        raise BadLength(problem, offset)
    stream.seek(offset)
    raw = stream.read(length)
    opcode, body_length = record_head(raw, 0, len(raw), "chunk")
    if opcode != Opcode.CHUNK:
        raise BadOpcode(f"no chunk at byte {offset} (opcode {opcode:#04x})", offset)
    if RECORD.size + body_length != len(raw):
        raise BadLength(f"no chunk at byte {offset} (its length is not its index's)", offset)
    return parse_chunk_records(chunk_data(raw, validate_crc=validate_crc)[0])


def parse_chunk_records(data: bytes) -> list[McapRecord]:
    """The records of a chunk's (uncompressed) content; raises on a record running past it."""
    out: list[McapRecord] = []
    for opcode, pos, start, end in records_in(data, "chunk"):
        if opcode == Opcode.MESSAGE:
            if end - start < _MESSAGE_HEAD.size:
                raise BadLength(f"message record at {pos} of the chunk is cut short")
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
            out.append(mcap_record(Schema, data, start, end))
        elif opcode == Opcode.CHANNEL:
            out.append(mcap_record(Channel, data, start, end))
    return out


def chunk_topics(summary: Summary, chunk_index: ChunkIndex) -> set[str]:
    """The topics a chunk holds, from its message index offsets."""
    return {
        summary.channels[cid].topic
        for cid in chunk_index.message_index_offsets
        if cid in summary.channels
    }


_CHUNK_START_HEAD = struct.Struct("<BQQQQII")  # opcode, length, start/end, size, crc, name len


def chunk_index_at(stream: IO[bytes], offset: int, channel_ids: Iterable[int]) -> ChunkIndex:
    """A chunk index for the chunk at byte ``offset``, made from the chunk's own head (for a
    chunk found through a trial summary: the summary's chunk indexes are not read). It lists
    ``channel_ids`` as the chunk's (a chunk is then read for any of them; messages are
    filtered as they are read). Raises :class:`DamageError` when no chunk starts there."""
    stream.seek(offset)
    head = stream.read(_CHUNK_START_HEAD.size)
    if len(head) < _CHUNK_START_HEAD.size:
        raise BadLength(f"no chunk at byte {offset} (the file ends)", offset)
    opcode, length, start, end, size, _crc, name_length = _CHUNK_START_HEAD.unpack(head)
    if opcode != Opcode.CHUNK:
        raise BadOpcode(f"no chunk at byte {offset} (opcode {opcode:#04x})", offset)
    if name_length > 16:
        problem = f"chunk at byte {offset}: a compression name of {name_length} bytes"
        raise BadLength(problem, offset)
    rest = stream.read(name_length + U64.size)
    if len(rest) < name_length + U64.size:
        raise BadLength(f"chunk at byte {offset}: its head is cut off (the file ends)", offset)
    name = rest[:name_length].decode("ascii", errors="replace")
    (stored,) = U64.unpack(rest[name_length:])
    return ChunkIndex(
        message_start_time=start,
        message_end_time=end,
        chunk_start_offset=offset,
        chunk_length=RECORD.size + length,
        message_index_offsets=dict.fromkeys(channel_ids, 0),
        message_index_length=0,
        compression=name,
        compressed_size=stored,
        uncompressed_size=size,
    )
