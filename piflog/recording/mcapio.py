"""Reading MCAP files: the one entry point :func:`open_reader`, indexed or linear.

::

    with open_reader(path) as rec:
        for raw in rec.messages(["/piflog/trial/outcome"]):
            ...
        rec.damage  # every byte range that was skipped, and why

A closed file is read through its summary (checked against the footer's CRC) and its chunk
indexes: chunks that hold none of the topics asked for are never read. A file without a usable
summary (its writer was killed, or the summary is damaged) is read by a linear scan, which
skips a damaged record and resynchronises on the next chunk whose framing and CRC check out.
Damage never raises: every chunk or byte range skipped becomes a :class:`Damage` in
``rec.damage``, and the reader above says what it cost. Damage is a decoding failure of a named
cause, a :class:`DamageError` subclass raised where it is found (a bad CRC, length, opcode or
field, a decompression error, ...: :data:`DAMAGE_CAUSES`); any other exception met reading a
file is a bug and propagates as one. The work is bounded: no length field
is trusted beyond the file's size, no chunk is decompressed beyond :data:`MAX_CHUNK_BYTES`,
and the resynchronising scan checks at most a few times the file's bytes.

The summary and chunk records are parsed with ``struct`` (several times faster than the mcap
package on the thousands of chunk indexes of a sweep; tests hold them equal); the other
records with the mcap package's own record classes.
"""

from __future__ import annotations

import heapq
import io
import os
import re
import struct
import threading
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO, Any, ClassVar, NamedTuple

import lz4.frame
import zstandard
from isal.isal_zlib import crc32
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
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
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.summary import Summary
from mcap.writer import MCAP0_MAGIC as MAGIC

from piflog.errors import NotARecordingError, PiflogError
from piflog.recording import channels as ch

#: A chunk claiming more uncompressed bytes than this is damage (piflog's chunks hold ~4 MiB).
MAX_CHUNK_BYTES = 512 * 1024 * 1024


class UnreadableRecordingError(NotARecordingError):
    """A file of which nothing can be read as a piflog recording: damaged beyond reading, or
    not begun (a writer has only just created it)."""


class DamageError(PiflogError):
    """Bytes of a recording that do not decode, raised where the decoding fails; the reader
    turns it into a :class:`Damage` (its :attr:`kind` becomes the damage's ``cause``).

    Only these are damage: any other exception met while reading a file is a bug of piflog's
    and propagates as one. The subclasses below are the ways a file's bytes can be wrong."""

    #: what failed to decode (one of :data:`DAMAGE_CAUSES`)
    kind: ClassVar[str] = "damage"

    def __init__(self, problem: str, offset: int | None = None) -> None:
        super().__init__(problem)
        self.problem = problem
        #: the byte offset in the file where it was found (None: not known where it is raised)
        self.offset = offset


class CrcMismatch(DamageError):
    """A chunk's (or the summary's) CRC does not match its bytes."""

    kind = "crc"


class BadLength(DamageError):
    """A length field that does not fit: a record running past its chunk, its summary or the
    file, one its fields do not fill, a chunk whose size disagrees with its head."""

    kind = "length"


class BadOpcode(DamageError):
    """No record of the kind expected where one must begin (an opcode MCAP does not know, or
    not a chunk where an index points)."""

    kind = "opcode"


class DecompressionFailed(DamageError):
    """A chunk whose compressed records do not decompress (zstd or lz4 fails, an unknown
    compression name)."""

    kind = "compression"


class BadField(DamageError):
    """A record's field that does not decode or cannot hold: text that is not UTF-8, a map
    whose length is not a whole number of entries, an offset outside the file."""

    kind = "field"


class BadMagic(DamageError):
    """The leading MCAP magic is damaged (the file is read on)."""

    kind = "magic"


class MissingIndex(DamageError):
    """A summary that lacks the chunk indexes its statistics count."""

    kind = "index"


class SchemaDecodeFailed(DamageError):
    """A message whose payload does not decode by its schema (JSON or protobuf), or lacks what
    its channel promises (raised by the reader above, at the chunk holding it)."""

    kind = "schema"


#: Every ``cause`` a :class:`Damage` can have.
DAMAGE_CAUSES = frozenset(
    cls.kind
    for cls in (
        CrcMismatch,
        BadLength,
        BadOpcode,
        DecompressionFailed,
        BadField,
        BadMagic,
        MissingIndex,
        SchemaDecodeFailed,
    )
)


@dataclass(frozen=True)
class Damage:
    """A byte range of a file that was skipped."""

    offset: int
    length: int
    problem: str
    #: "chunk" (through its index), "bytes" (found by the linear scan), "summary", "magic"
    kind: str = "chunk"
    #: the topics the chunk held, from its index (empty when not known)
    topics: frozenset[str] = frozenset()
    #: the chunk's time span, from its index (None when not known)
    start_ns: int | None = None
    end_ns: int | None = None
    #: what failed to decode there: the :attr:`DamageError.kind` (one of
    #: :data:`DAMAGE_CAUSES`; "" for a byte range that is only a span to cost, not damage)
    cause: str = ""

    @classmethod
    def of(cls, exc: DamageError, offset: int, length: int, kind: str, **where: Any) -> Damage:
        """The damage ``exc`` found in the byte range ``[offset, offset + length)``."""
        return cls(offset, length, exc.problem, kind, cause=exc.kind, **where)


class RawMessage(NamedTuple):
    """One message as stored (a named tuple: a sweep's reads make hundreds of thousands, and a
    tuple is made several times faster than a frozen dataclass)."""

    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    log_time: int
    sequence: int
    data: bytes
    #: byte offset of the chunk (or record) that held it
    chunk_offset: int = 0


class ChannelCount(NamedTuple):
    """A channel of a file and how many messages it holds."""

    topic: str
    schema_name: str
    schema_encoding: str
    message_encoding: str
    messages: int


@dataclass(frozen=True)
class Contents:
    """What a file holds: its channels with messages, their time span, its chunks."""

    channels: list[ChannelCount]
    start_ns: int | None = None
    end_ns: int | None = None
    chunks: int = 0


@dataclass
class ScanReport:
    """What a linear scan found: where the complete part ends, and what was torn off after it."""

    size: int = 0
    end_of_complete: int = 0
    footer: bool = False
    error: str | None = None
    chunks: int = 0  # intact chunks read
    torn_bytes: int = 0  # bytes at the tail that hold no complete record


@dataclass
class ReadStats:
    """What an indexed read fetched from the file: the proof that a read skipped chunks."""

    chunks: int = 0
    bytes: int = 0  # chunk records read, as stored (compressed)


@dataclass(frozen=True)
class ChunkRead:
    """An intact chunk (its records) or a lone record outside chunks, at ``offset``."""

    offset: int
    length: int
    records: list[McapRecord]
    chunk: bool = True


def check_magic(path: Path) -> None:
    """Raise :class:`NotARecordingError` unless ``path`` is a readable MCAP file: its leading
    magic, or (when that is damaged) its closing magic; :class:`UnreadableRecordingError` for
    one that holds no more than the start of the magic."""
    if not path.exists():
        raise NotARecordingError(f"{path}: no such file")
    if not path.is_file():
        raise NotARecordingError(f"{path}: not a file (expected an .mcap recording)")
    try:
        with open(path, "rb") as f:
            start = f.read(len(MAGIC) + 1)
    except OSError as exc:
        raise NotARecordingError(f"{path}: cannot read: {exc.strerror}") from None
    if len(start) <= len(MAGIC) and MAGIC.startswith(start):
        # no more than the start of the magic: a recording not begun, not a foreign file
        # (unreadable, so a folder of shards being recorded reads the others)
        raise UnreadableRecordingError(
            f"{path}: {len(start)} bytes, no record yet (a recording being created, or one cut "
            "before its first record)"
        )
    head = start[: len(MAGIC)]
    if head != MAGIC and not (_magic_like(head) and has_footer(path)):
        raise NotARecordingError(f"{path}: not an MCAP file (expected an .mcap recording)")


def _magic_like(head: bytes) -> bool:
    """The leading magic with a few bits flipped, not another kind of file."""
    if len(head) != len(MAGIC):
        return False
    return sum(bin(a ^ b).count("1") for a, b in zip(head, MAGIC, strict=True)) <= 8


def has_footer(path: Path) -> bool:
    """True when the file ends with MCAP's closing magic, i.e. its writer finished."""
    size = path.stat().st_size
    if size < 2 * len(MAGIC):
        return False
    with open(path, "rb") as f:
        f.seek(-len(MAGIC), os.SEEK_END)
        return f.read() == MAGIC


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
#: Records outside chunks that the linear scan parses with the mcap package.
_LONE_RECORDS: dict[int, Any] = {
    Opcode.HEADER: Header,
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.METADATA: Metadata,
    Opcode.ATTACHMENT: Attachment,
    Opcode.DATA_END: DataEnd,
    Opcode.FOOTER: Footer,
}
#: Records the linear scan steps over without parsing (indexes: the scan does not need them).
_SKIPPED = frozenset(
    {
        Opcode.MESSAGE_INDEX,
        Opcode.CHUNK_INDEX,
        Opcode.ATTACHMENT_INDEX,
        Opcode.METADATA_INDEX,
        Opcode.STATISTICS,
        Opcode.SUMMARY_OFFSET,
    }
)
_FIXED_LENGTH: dict[int, int] = {Opcode.DATA_END: 4, Opcode.FOOTER: _FOOTER.size - 9}


def _mcap_record(cls: Any, data: bytes | memoryview, start: int, end: int) -> Any:
    """A record parsed by the mcap package (for the records that are not hot)."""
    return _parsed(cls, ReadDataStream(io.BytesIO(data[start:end])))


def _parsed(cls: Any, stream: ReadDataStream, *args: int) -> Any:
    """``cls.read(stream, *args)``, its failures on damaged bytes raised as damage: the mcap
    package's stream raises :class:`EndOfFile` (or ``struct`` an error on a short read) where
    a field runs past the record, and ``str(..., "utf-8")`` a :class:`UnicodeDecodeError` on
    text that is not UTF-8. Anything else it raises is a bug and propagates."""
    name = cls.__name__
    try:
        return cls.read(stream, *args)
    except (EndOfFile, struct.error):
        raise BadLength(f"{name} record: a field runs past its length") from None
    except UnicodeDecodeError:
        raise BadField(f"{name} record: text that is not UTF-8") from None


def _head(data: bytes | memoryview, pos: int, size: int, where: str) -> tuple[int, int]:
    """The opcode and length of the record at ``pos`` of ``data`` (of ``size`` bytes)."""
    if pos + _RECORD.size > size:
        raise BadLength(f"{where} record at {pos} cut short: {size - pos} bytes left")
    opcode, length = _RECORD.unpack_from(data, pos)
    return int(opcode), int(length)


def parse_summary(data: bytes) -> Summary:
    """The records of a summary section (raises on a damaged one).

    Same result as the mcap package's reader, ~10x faster on chunk indexes: a recording has
    two or three chunks a trial, and the trial table of a 2925-trial sweep begins by reading
    all their indexes.
    """
    summary = Summary()
    pos, size = 0, len(data)
    while pos < size:
        opcode, length = _head(data, pos, size, "summary")
        start = pos + _RECORD.size
        end = start + length
        if end > size:
            raise BadLength(f"summary record at {pos} runs past the summary")
        if opcode == Opcode.CHUNK_INDEX:
            summary.chunk_indexes.append(_chunk_index(data, start, end))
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


def _chunk_index(data: bytes, pos: int, end: int) -> ChunkIndex:
    if pos + _CHUNK_INDEX_HEAD.size > end:
        raise BadLength("chunk index cut short")
    start_time, end_time, offset, length, map_bytes = _CHUNK_INDEX_HEAD.unpack_from(data, pos)
    pos += _CHUNK_INDEX_HEAD.size
    if pos + map_bytes + 12 > end:
        raise BadLength("chunk index runs past its record")
    if map_bytes % 10:
        raise BadField(f"chunk index with a message index map of {map_bytes} bytes")
    offsets = dict(struct.iter_unpack("<HQ", data[pos : pos + map_bytes]))
    pos += map_bytes
    (index_length,) = _U64.unpack_from(data, pos)
    (name_length,) = struct.unpack_from("<I", data, pos + 8)
    pos += 12
    if pos + name_length + 16 > end:
        raise BadLength("chunk index runs past its record")
    try:
        compression = data[pos : pos + name_length].decode()
    except UnicodeDecodeError:
        raise BadField("chunk index: compression name not UTF-8") from None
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
class _SummaryRead:
    summary: Summary | None = None  # intact (its CRC checks out, every record parses)
    damaged: Summary | None = None  # parsed, but its CRC does not check out
    error: DamageError | None = None  # what is damaged about it
    offset: int = 0
    length: int = 0


def _read_summary(stream: IO[bytes], size: int) -> _SummaryRead:
    """The summary of a finished file, checked against the footer's CRC."""
    footer_at = size - len(MAGIC) - _FOOTER.size
    if footer_at < len(MAGIC):
        return _SummaryRead()
    stream.seek(footer_at)
    tail = stream.read(_FOOTER.size + len(MAGIC))
    if tail[-len(MAGIC) :] != MAGIC:
        return _SummaryRead()  # not closed: no summary, and nothing damaged about that
    footer = tail[: _FOOTER.size]
    opcode, length, summary_start, _offsets, crc = _FOOTER.unpack(footer)
    if opcode != Opcode.FOOTER or length != _FOOTER.size - 9:
        bad = BadOpcode if opcode != Opcode.FOOTER else BadLength
        return _SummaryRead(
            error=bad("footer damaged", footer_at), offset=footer_at, length=_FOOTER.size
        )
    if summary_start == 0:
        return _SummaryRead()  # a writer may leave the summary out
    if not len(MAGIC) <= summary_start <= footer_at:
        problem = f"footer points at a summary at byte {summary_start}, outside the file"
        return _SummaryRead(
            error=BadField(problem, footer_at), offset=footer_at, length=_FOOTER.size
        )
    stream.seek(summary_start)
    data = stream.read(footer_at - summary_start)
    at, length = summary_start, footer_at - summary_start + _FOOTER.size
    intact = crc == 0 or crc32(footer[:-4], crc32(data)) == crc
    try:
        summary = parse_summary(data)
    except DamageError as exc:
        error = type(exc)(f"summary damaged ({exc.problem})", at)
        return _SummaryRead(error=error, offset=at, length=length)
    if not intact:
        damaged = _piflog_channels(summary)
        error = CrcMismatch("summary CRC mismatch", at)
        return _SummaryRead(damaged=damaged, error=error, offset=at, length=length)
    return _SummaryRead(summary=summary)


def _piflog_channels(summary: Summary) -> Summary:
    """What can stand in for a damaged first chunk of a summary that fails its CRC: the
    channels that are piflog's own (topic and encoding as in its channel table; a damaged byte
    could have renamed one), each with piflog's schema name and encoding, and the metadata
    indexes (the session copy carries its own CRC)."""
    out = Summary()
    out.metadata_indexes = summary.metadata_indexes
    for cid, channel in summary.channels.items():
        known = ch.BY_TOPIC.get(channel.topic)
        encoding = "json" if known is not None and known.is_json else "protobuf"
        if known is None or channel.message_encoding != encoding:
            continue
        out.channels[cid] = channel
        schema = summary.schemas.get(channel.schema_id)
        data = (
            ch.json_schema_bytes(known.schema) if known.is_json else schema.data if schema else b""
        )
        out.schemas[channel.schema_id] = Schema(
            id=channel.schema_id,
            name=known.schema,
            encoding="jsonschema" if known.is_json else "protobuf",
            data=data,
        )
    return out


_local = threading.local()


def _zstd() -> zstandard.ZstdDecompressor:
    """This thread's zstd decompressor (making one per chunk cost as much as decompressing)."""
    decompressor: zstandard.ZstdDecompressor | None = getattr(_local, "zstd", None)
    if decompressor is None:
        decompressor = _local.zstd = zstandard.ZstdDecompressor()
    return decompressor


_ZSTD, _LZ4 = b"zstd", b"lz4"
_UNKNOWN_SIZE = (-1, zstandard.CONTENTSIZE_UNKNOWN)


def _chunk_data(
    record: bytes, *, validate_crc: bool, require_crc: bool = False
) -> tuple[bytes, int, int]:
    """The uncompressed records of a chunk record (opcode and length first, checked by the
    caller), and its message start and end time; raises :class:`DamageError` on damage.

    The hot path of every indexed read (a table chunk a trial): offsets into the record, no
    copies but the records themselves."""
    end = len(record)
    pos = _RECORD.size + _CHUNK_HEAD.size
    if end < pos + 8:
        raise BadLength("chunk record cut short")
    start_time, end_time, size, crc, name_length = _CHUNK_HEAD.unpack_from(record, _RECORD.size)
    if name_length > 8 or pos + name_length + 8 > end:
        raise BadLength("chunk head damaged (compression name)")
    compression = record[pos : pos + name_length]
    pos += name_length
    (records_length,) = _U64.unpack_from(record, pos)
    pos += _U64.size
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
    if length < _RECORD.size or offset + length > size:
        problem = f"the chunk index points past the end of the file ({offset}+{length})"
        raise BadLength(problem, offset)
    stream.seek(offset)
    raw = stream.read(length)
    opcode, body_length = _head(raw, 0, len(raw), "chunk")
    if opcode != Opcode.CHUNK:
        raise BadOpcode(f"no chunk at byte {offset} (opcode {opcode:#04x})", offset)
    if _RECORD.size + body_length != len(raw):
        raise BadLength(f"no chunk at byte {offset} (its length is not its index's)", offset)
    return parse_chunk_records(_chunk_data(raw, validate_crc=validate_crc)[0])


def parse_chunk_records(data: bytes) -> list[McapRecord]:
    """The records of a chunk's (uncompressed) content; raises on a record running past it."""
    out: list[McapRecord] = []
    pos, size = 0, len(data)
    while pos < size:
        opcode, length = _head(data, pos, size, "chunk")
        start = pos + _RECORD.size
        end = start + length
        if end > size:
            raise BadLength(f"chunk record at {pos} runs past the chunk")
        if opcode == Opcode.MESSAGE:
            if length < _MESSAGE_HEAD.size:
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

# A chunk record's start as the resynchronising scan looks for it: the chunk opcode and a
# length below 2^40 (a damaged byte run rarely has the three high bytes zero).
_CHUNK_START = re.compile(rb"\x06(?=[\x00-\xff]{5}\x00\x00\x00)", re.DOTALL)
_RESYNC_BLOCK = 1 << 20


def summary_contents(summary: Summary, chunks: int) -> Contents:
    """What a file holds as its summary's statistics say (``chunks``: how many it has)."""
    stats = summary.statistics
    per_channel = stats.channel_message_counts if stats else {}
    channels = []
    for cid, channel in sorted(summary.channels.items()):
        if not per_channel.get(cid):
            continue  # the recorder registers every channel up front; list used ones
        schema = summary.schemas.get(channel.schema_id)
        channels.append(
            ChannelCount(
                channel.topic,
                schema.name if schema else "",
                schema.encoding if schema else "",
                channel.message_encoding,
                int(per_channel[cid]),
            )
        )
    if stats is None or not stats.message_count:
        return Contents(channels, chunks=chunks)
    return Contents(channels, stats.message_start_time, stats.message_end_time, chunks)


class RecordingReader:
    """An open MCAP file, read through its summary and indexes when they are intact, else by a
    linear scan. Made by :func:`open_reader`; a context manager."""

    def __init__(self, stream: IO[bytes], path: Path, *, summary: Summary | None = None) -> None:
        self.path = path
        self._stream = stream
        self.size = stream.seek(0, os.SEEK_END)
        #: every byte range skipped so far, in the order found
        self.damage: list[Damage] = []
        self._seen: set[tuple[int, str]] = set()
        #: what the linear scan found (None: the file was read through its indexes)
        self.scan: ScanReport | None = None
        #: a summary that parses but fails its CRC: its schemas and channels stand in for
        #: those of a damaged first chunk in a linear scan
        self.fallback: Summary | None = None
        self._metadata: dict[str, dict[str, str]] = {}
        self._stream.seek(0)
        if self._stream.read(len(MAGIC)) != MAGIC:
            self._note(Damage.of(BadMagic("leading magic damaged", 0), 0, len(MAGIC), "magic"))
        if summary is not None:
            self.summary: Summary | None = summary
        else:
            read = _read_summary(self._stream, self.size)
            self.summary = read.summary
            self.fallback = read.damaged
            if read.error is not None:
                error = type(read.error)(f"{read.error.problem}: read by linear scan instead")
                self._note(Damage.of(error, read.offset, read.length, "summary"))
            elif self.summary is not None and not self.summary.chunk_indexes:
                stats = self.summary.statistics
                if stats is not None and stats.chunk_count:
                    error = MissingIndex("summary without chunk indexes: read linearly")
                    self._note(Damage.of(error, self.size, 0, "chunk"))
                    self.fallback, self.summary = self.summary, None

    # -- life cycle

    def close(self) -> None:
        self._stream.close()

    def __enter__(self) -> RecordingReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- what the file is

    @property
    def indexed(self) -> bool:
        """True when the file is read through an intact summary."""
        return self.summary is not None

    @property
    def footer(self) -> bool:
        return self.size >= 2 * len(MAGIC) and self._read_at(self.size - len(MAGIC), 8) == MAGIC

    def _note(self, damage: Damage) -> None:
        assert damage.cause in DAMAGE_CAUSES, damage  # damage is a decoding failure, named
        key = (damage.offset, damage.kind)
        if key not in self._seen:
            self._seen.add(key)
            self.damage.append(damage)

    def _read_at(self, offset: int, length: int) -> bytes:
        self._stream.seek(offset)
        return self._stream.read(length)

    # -- reading

    def messages(
        self,
        topics: Iterable[str] | None = None,
        *,
        start_ns: int | None = None,
        end_ns: int | None = None,
        log_time_order: bool = False,
        stats: ReadStats | None = None,
    ) -> Iterator[RawMessage]:
        """Messages on ``topics`` (all when None) logged in ``[start_ns, end_ns)``.

        In file order, or in log time order (``log_time_order``; the session record and a
        trial's start first at a tie). Indexed: only the chunks that hold one of the topics
        within the window are read; in log time order lazily, a chunk only once no message
        still to be yielded can come after one of its messages. Linear: the scan reads in file
        order, so in log time order the window's messages are sorted once it is read. A
        damaged chunk is skipped and noted in :attr:`damage`.
        """
        if self.summary is None:
            scanned = self._linear_messages(topics, start_ns, end_ns)
            if log_time_order:  # stable: file order at a tie in time and rank
                yield from sorted(scanned, key=lambda r: (r.log_time, r.topic not in _FIRST_AT_TIE))
            else:
                yield from scanned
            return
        summary = self.summary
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
            records = self._indexed_chunk(ci)
            out = []
            for record in records:
                if not isinstance(record, Message) or record.channel_id not in ids:
                    continue
                if start_ns is not None and record.log_time < start_ns:
                    continue
                if end_ns is not None and record.log_time >= end_ns:
                    continue
                channel = summary.channels[record.channel_id]
                schema = summary.schemas.get(channel.schema_id)
                out.append(_raw(schema, channel, record, ci.chunk_start_offset))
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

    def _indexed_chunk(self, ci: ChunkIndex) -> list[McapRecord]:
        """The records of an indexed chunk; none (and a note) when it is damaged."""
        try:
            return read_chunk(self._stream, ci, validate_crc=True, size=self.size)
        except DamageError as exc:
            assert self.summary is not None
            self._note(
                Damage.of(
                    exc,
                    ci.chunk_start_offset,
                    ci.chunk_length,
                    "chunk",
                    topics=frozenset(chunk_topics(self.summary, ci)),
                    start_ns=ci.message_start_time,
                    end_ns=ci.message_end_time,
                )
            )
            return []

    def chunks(self, *, linear: bool = False) -> Iterator[ChunkRead]:
        """Every intact chunk in file order, with its records (CRCs checked), through the
        indexes or (``linear``, or without an intact summary) by the linear scan, which also
        gives the records outside chunks."""
        if self.summary is None or linear:
            yield from self._scan()
            return
        for ci in sorted(self.summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            records = self._indexed_chunk(ci)
            if records or not any(d.offset == ci.chunk_start_offset for d in self.damage):
                yield ChunkRead(ci.chunk_start_offset, ci.chunk_length, records)

    def metadata(self, name: str) -> dict[str, str] | None:
        """The Metadata record called ``name``: through the summary's metadata index, else as
        found by a linear scan (None: no such record, or it is damaged)."""
        if name in self._metadata:
            return self._metadata[name]
        summaries = [s for s in (self.summary, self.fallback) if s is not None]
        for summary in summaries:
            for index in summary.metadata_indexes:
                if index.name != name or index.offset + index.length > self.size:
                    continue
                raw = self._read_at(index.offset, index.length)
                try:
                    opcode, length = _head(raw, 0, len(raw), "metadata")
                    if opcode == Opcode.METADATA and _RECORD.size + length == len(raw):
                        record = _mcap_record(Metadata, raw, _RECORD.size, len(raw))
                        if record.name == name:
                            return dict(record.metadata)
                except DamageError:
                    continue
        return None

    def contents(self) -> Contents:
        """What the file holds: from the summary's statistics when it is read through its
        indexes (no chunk is read), else by counting the messages the linear scan reads
        (channels in the order first met)."""
        if self.summary is None:
            counts: dict[tuple[str, str, str, str], int] = {}
            start: int | None = None
            end: int | None = None
            for raw in self.messages():
                key = (raw.topic, raw.schema_name, raw.schema_encoding, raw.message_encoding)
                counts[key] = counts.get(key, 0) + 1
                start = raw.log_time if start is None else min(start, raw.log_time)
                end = raw.log_time if end is None else max(end, raw.log_time)
            chunks = self.scan.chunks if self.scan is not None else 0
            return Contents(
                [ChannelCount(*key, n) for key, n in counts.items()], start, end, chunks
            )
        return summary_contents(self.summary, len(self.summary.chunk_indexes))

    @property
    def schemas(self) -> dict[int, Schema]:
        return self.summary.schemas if self.summary is not None else {}

    @property
    def channels(self) -> dict[int, Channel]:
        return self.summary.channels if self.summary is not None else {}

    # -- the linear scan

    def _linear_messages(
        self, topics: Iterable[str] | None, start_ns: int | None, end_ns: int | None
    ) -> Iterator[RawMessage]:
        wanted = None if topics is None else set(topics)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        fallback = self.fallback
        for group in self._scan():
            for item in group.records:
                if isinstance(item, Schema):
                    schemas[item.id] = item
                elif isinstance(item, Channel):
                    channels[item.id] = item
                elif isinstance(item, Message):
                    if start_ns is not None and item.log_time < start_ns:
                        continue
                    if end_ns is not None and item.log_time >= end_ns:
                        continue
                    channel = channels.get(item.channel_id)
                    schema_table = schemas
                    if channel is None and fallback is not None:  # first chunk damaged
                        channel, schema_table = (
                            fallback.channels.get(item.channel_id),
                            {
                                **fallback.schemas,
                                **schemas,
                            },
                        )
                    if channel is None or (wanted is not None and channel.topic not in wanted):
                        continue
                    schema = schema_table.get(channel.schema_id)
                    yield _raw(schema, channel, item, group.offset)

    def _scan(self) -> Iterator[ChunkRead]:
        """Every intact record in file order (a chunk as its records), up to the end of the
        data section; a damaged record is noted and the scan goes on at the next chunk whose
        framing and CRC check out, or ends at a torn tail."""
        report = self.scan = ScanReport(size=self.size, footer=self.footer)
        budget = [2 * self.size + (64 << 20)]  # bytes the resynchronising scan may check
        pos = len(MAGIC)
        while pos < self.size:
            error: DamageError | None = None
            head = self._read_at(pos, _RECORD.size)
            length = 0
            if len(head) < _RECORD.size:
                error = BadLength(f"record at byte {pos} cut short", pos)
            else:
                opcode, length = _RECORD.unpack(head)
                if length > self.size - pos - _RECORD.size:
                    problem = f"record at byte {pos} claims {length} bytes, past the end"
                    error = BadLength(problem, pos)
                elif not (Opcode.HEADER <= opcode <= Opcode.DATA_END or opcode >= 0x80):
                    error = BadOpcode(f"no record at byte {pos} (opcode {opcode:#04x})", pos)
            records: list[McapRecord] = []
            if error is None:
                try:
                    records = self._lone_record(opcode, pos, length)
                except DamageError as exc:
                    error = type(exc)(f"record at byte {pos}: {exc.problem}", pos)
            if error is None:
                end = pos + _RECORD.size + length
                report.end_of_complete = end
                report.chunks += opcode == Opcode.CHUNK
                for record in records:
                    if isinstance(record, Metadata):
                        self._metadata.setdefault(record.name, dict(record.metadata))
                if records or opcode == Opcode.CHUNK:
                    yield ChunkRead(pos, end - pos, records, opcode == Opcode.CHUNK)
                if opcode in (Opcode.DATA_END, Opcode.FOOTER):
                    return  # the summary follows: the linear scan does not need it
                pos = end
                continue
            found = self._resync(pos + 1, budget)
            if found is None:
                report.error = error.problem
                report.end_of_complete = pos
                report.torn_bytes = self.size - pos
                if report.footer:  # a closed file: damage, not a torn tail
                    self._note(Damage.of(error, pos, self.size - pos, "bytes"))
                return
            self._note(Damage.of(error, pos, found - pos, "bytes"))
            pos = found

    def _lone_record(self, opcode: int, pos: int, length: int) -> list[McapRecord]:
        """The records of the record at ``pos``: a chunk's, or the record itself.

        A chunk is checked by its CRC. Other records have none, so a damaged length field
        would send the scan past intact chunks: such a record must fill its length exactly
        with its fields and be followed by a plausible record head (or the end of the file).
        """
        if opcode == Opcode.CHUNK:
            data, _, _ = _chunk_data(self._read_at(pos, _RECORD.size + length), validate_crc=True)
            return parse_chunk_records(data)
        end = pos + _RECORD.size + length
        if end + _RECORD.size <= self.size:
            next_opcode, next_length = _RECORD.unpack(self._read_at(end, _RECORD.size))
            valid = Opcode.HEADER <= next_opcode <= Opcode.DATA_END or next_opcode >= 0x80
            if not valid:
                raise BadOpcode(f"no record follows it at byte {end}", end)
            if next_length > self.size - end - _RECORD.size:
                raise BadLength(f"no record follows it at byte {end}", end)
        if opcode in (Opcode.DATA_END, Opcode.FOOTER) and length != _FIXED_LENGTH[opcode]:
            raise BadLength(f"{Opcode(opcode).name} record of {length} bytes", pos)
        if opcode == Opcode.MESSAGE_INDEX:
            head = self._read_at(pos + _RECORD.size, 6)
            entries = struct.unpack_from("<I", head, 2)[0] if len(head) == 6 else -1
            if entries != length - 6 or entries % 16:
                raise BadLength("message index damaged", pos)
            return []
        if opcode in _SKIPPED or opcode >= 0x80:
            return []
        body = self._read_at(pos + _RECORD.size, length)
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.MESSAGE:
            record = _parsed(Message, stream, length)
        else:
            record = _parsed(_LONE_RECORDS[opcode], stream)
        if stream.count != length:
            raise BadLength(f"{type(record).__name__} record does not fill its length", pos)
        return [record]

    def _resync(self, start: int, budget: list[int]) -> int | None:
        """The offset of the next intact chunk record at or after ``start`` (its framing fits,
        its CRC checks out), or None. Checks at most ``budget[0]`` bytes in all."""
        pos = start
        while pos < self.size and budget[0] > 0:
            block = self._read_at(pos, _RESYNC_BLOCK + _RECORD.size)
            budget[0] -= len(block)
            for match in _CHUNK_START.finditer(block, 0, _RESYNC_BLOCK):
                at = pos + match.start()
                (length,) = _U64.unpack_from(block, match.start() + 1)
                if length > self.size - at - _RECORD.size or length < _CHUNK_HEAD.size + 8:
                    continue
                head = self._read_at(at + _RECORD.size, _CHUNK_HEAD.size + 8 + 8)
                _s, _e, size, crc, name_length = _CHUNK_HEAD.unpack_from(head, 0)
                if crc == 0 or name_length > 4 or size > MAX_CHUNK_BYTES:
                    continue
                if _CHUNK_HEAD.size + name_length + 8 > length:
                    continue  # (head holds at least ``length`` bytes, or 52)
                (records_length,) = _U64.unpack_from(head, _CHUNK_HEAD.size + name_length)
                if _CHUNK_HEAD.size + name_length + 8 + records_length != length:
                    continue
                budget[0] -= length
                if budget[0] < 0:
                    return None
                try:
                    record = self._read_at(at, _RECORD.size + length)
                    _chunk_data(record, validate_crc=True, require_crc=True)
                except DamageError:
                    continue
                return at
            pos += _RESYNC_BLOCK
        return None


def open_reader(path: str | os.PathLike[str], *, summary: Summary | None = None) -> RecordingReader:
    """Open an MCAP file for reading (the one way piflog reads one). ``summary``: the file's
    intact summary read before (spares reading it again), else it is read and checked here.
    Raises :class:`NotARecordingError` for a missing file or one that is not MCAP."""
    path = Path(path)
    if summary is None:  # else the file was opened and checked before
        check_magic(path)
    try:
        stream = open(path, "rb")  # noqa: SIM115 (the reader closes it)
    except OSError as exc:
        raise NotARecordingError(f"{path}: cannot read: {exc.strerror}") from None
    return RecordingReader(stream, path, summary=summary)


def _raw(schema: Schema | None, channel: Channel, message: Message, offset: int) -> RawMessage:
    # positional: a named tuple made with keywords costs twice as much
    return RawMessage(
        channel.topic,
        schema.name if schema else "",
        schema.encoding if schema else "",
        channel.message_encoding,
        message.log_time,
        message.sequence,
        message.data,
        offset,
    )


# -- the summary without its chunk indexes

_SUMMARY_OFFSET = struct.Struct("<BQBQQ")  # opcode, length 17, group opcode, start, length


@dataclass(frozen=True)
class SummaryParts:
    """What a finished file's summary says besides its chunk indexes: schemas, channels,
    statistics, attachment and metadata indexes (``summary.chunk_indexes`` stays empty)."""

    path: Path
    size: int
    summary: Summary


def read_summary_parts(path: Path) -> SummaryParts | None:
    """A finished file's summary read through its summary offsets, its chunk indexes left out:
    a recording has two or three chunks a trial, and parsing their indexes is what makes the
    usual summary read linear in trials. The whole summary is read once for its CRC (cheap:
    no parsing). None when the file has no intact summary, or no summary offsets: read it the
    usual way then (:func:`open_reader`), which also tells what is damaged."""
    with open(path, "rb") as stream:
        size = stream.seek(0, os.SEEK_END)
        footer_at = size - len(MAGIC) - _FOOTER.size
        if footer_at < len(MAGIC):
            return None
        stream.seek(footer_at)
        tail = stream.read(_FOOTER.size + len(MAGIC))
        if tail[-len(MAGIC) :] != MAGIC:
            return None
        opcode, length, summary_start, offsets_start, crc = _FOOTER.unpack(tail[: _FOOTER.size])
        if (
            opcode != Opcode.FOOTER
            or length != _FOOTER.size - 9
            or not len(MAGIC) <= summary_start <= offsets_start < footer_at
        ):
            return None
        stream.seek(summary_start)
        data = stream.read(footer_at - summary_start)
    if crc and crc32(tail[: _FOOTER.size - 4], crc32(data)) != crc:
        return None
    summary = Summary()
    pos, end = offsets_start - summary_start, len(data)
    try:
        while pos < end:
            op, length, group, group_start, group_length = _SUMMARY_OFFSET.unpack_from(data, pos)
            if op != Opcode.SUMMARY_OFFSET or length != _SUMMARY_OFFSET.size - 9:
                return None
            pos += _SUMMARY_OFFSET.size
            first = group_start - summary_start
            if group == Opcode.CHUNK_INDEX or group_start < summary_start:
                continue
            part = parse_summary(data[first : first + group_length])
            summary.schemas.update(part.schemas)
            summary.channels.update(part.channels)
            summary.statistics = part.statistics or summary.statistics
            summary.attachment_indexes += part.attachment_indexes
            summary.metadata_indexes += part.metadata_indexes
    except (DamageError, struct.error):
        return None
    return SummaryParts(path, size, summary)


def read_attachment(path: Path, index: AttachmentIndex) -> bytes:
    """The data of the attachment ``index`` points at, its CRC checked. Raises
    :class:`DamageError` (a bad opcode, length or CRC) at its offset."""
    with open(path, "rb") as stream:
        stream.seek(index.offset)
        raw = stream.read(index.length)
    where = index.offset
    if len(raw) != index.length or index.length < _RECORD.size + 4:
        raise BadLength(f"attachment {index.name!r} runs past the file", where)
    opcode, length = _head(raw, 0, len(raw), "attachment")
    if opcode != Opcode.ATTACHMENT:
        raise BadOpcode(f"attachment {index.name!r}: opcode {opcode:#04x}", where)
    if _RECORD.size + length != len(raw):
        raise BadLength(f"attachment {index.name!r}: length {length}", where)
    (stored,) = struct.unpack_from("<I", raw, len(raw) - 4)
    if stored and crc32(memoryview(raw)[_RECORD.size : -4]) != stored:
        raise CrcMismatch(f"attachment {index.name!r}: CRC mismatch", where)
    record = _mcap_record(Attachment, raw, _RECORD.size, len(raw))
    if record.name != index.name or len(record.data) != index.data_size:
        raise BadField(f"attachment {index.name!r} does not match its index", where)
    return bytes(record.data)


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
    if opcode != Opcode.CHUNK or name_length > 16:
        raise BadOpcode(f"no chunk at byte {offset} (opcode {opcode:#04x})", offset)
    name = stream.read(name_length).decode("ascii", errors="replace")
    (stored,) = _U64.unpack(stream.read(_U64.size))
    return ChunkIndex(
        message_start_time=start,
        message_end_time=end,
        chunk_start_offset=offset,
        chunk_length=_RECORD.size + length,
        message_index_offsets=dict.fromkeys(channel_ids, 0),
        message_index_length=0,
        compression=name,
        compressed_size=stored,
        uncompressed_size=size,
    )
