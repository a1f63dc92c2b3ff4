"""The summary section of a finished file: its footer and CRC (:func:`read_summary_section`,
the one place they are read), its records (:func:`parse_summary`), and what it indexes: the
file's contents by its statistics, its summary parts without the chunk indexes, and its
attachments."""

from __future__ import annotations

import io
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, NamedTuple

from isal.isal_zlib import crc32
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.summary import Summary
from mcap.writer import MCAP0_MAGIC as MAGIC

from piflog.recording.mcap.damage import (
    BadField,
    BadLength,
    BadOpcode,
    CrcMismatch,
    DamageError,
)
from piflog.recording.mcap.records import (
    FOOTER,
    RECORD,
    U64,
    mcap_record,
    parsed,
    record_head,
    records_in,
)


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


_CHUNK_INDEX_HEAD = struct.Struct("<QQQQI")  # start/end time, chunk offset/length, map bytes
_SUMMARY_RECORDS: dict[int, Any] = {
    Opcode.SCHEMA: Schema,
    Opcode.CHANNEL: Channel,
    Opcode.STATISTICS: Statistics,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex,
    Opcode.METADATA_INDEX: MetadataIndex,
}


def parse_summary(data: bytes) -> Summary:
    """The records of a summary section (raises on a damaged one).

    Same result as the mcap package's reader, ~10x faster on chunk indexes: a recording has
    two or three chunks a trial, and the trial table of a 2925-trial sweep begins by reading
    all their indexes.
    """
    summary = Summary()
    for opcode, _, start, end in records_in(data, "summary"):
        if opcode == Opcode.CHUNK_INDEX:
            summary.chunk_indexes.append(_chunk_index(data, start, end))
        elif opcode in _SUMMARY_RECORDS:
            record = mcap_record(_SUMMARY_RECORDS[opcode], data, start, end)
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
    (index_length,) = U64.unpack_from(data, pos)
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


@dataclass(frozen=True)
class SummarySection:
    """A finished file's summary section as its footer points at it, its CRC checked."""

    data: bytes
    #: the byte offsets of the summary, of its summary offsets (0: none) and of the footer
    start: int
    offsets_start: int
    footer_at: int
    #: True when the footer's CRC matches the summary and footer (or it records none)
    intact: bool
    #: the CRC the footer records (0: none, so nothing can check the summary)
    crc: int


def read_summary_section(stream: IO[bytes], size: int) -> SummarySection | None:
    """The summary section of a file of ``size`` bytes, read through its footer. None when
    there is none: the file is not closed (no closing magic), or its writer left the summary
    out. Raises :class:`DamageError` (at the footer) for a damaged footer or one that points
    outside the file; a CRC that does not match is :attr:`SummarySection.intact` False."""
    footer_at = size - len(MAGIC) - FOOTER.size
    if footer_at < len(MAGIC):
        return None
    stream.seek(footer_at)
    tail = stream.read(FOOTER.size + len(MAGIC))
    if tail[-len(MAGIC) :] != MAGIC:
        return None  # not closed: no summary, and nothing damaged about that
    footer = tail[: FOOTER.size]
    opcode, length, summary_start, offsets_start, crc = FOOTER.unpack(footer)
    if opcode != Opcode.FOOTER or length != FOOTER.size - 9:
        bad = BadOpcode if opcode != Opcode.FOOTER else BadLength
        raise bad("footer damaged", footer_at)
    if summary_start == 0:
        return None  # a writer may leave the summary out
    if not len(MAGIC) <= summary_start <= footer_at:
        problem = f"footer points at a summary at byte {summary_start}, outside the file"
        raise BadField(problem, footer_at)
    stream.seek(summary_start)
    data = stream.read(footer_at - summary_start)
    intact = crc == 0 or crc32(footer[:-4], crc32(data)) == crc
    return SummarySection(data, summary_start, offsets_start, footer_at, intact, crc)


@dataclass
class SummaryRead:
    summary: Summary | None = None  # intact (its CRC checks out, every record parses)
    damaged: Summary | None = None  # parsed, but its CRC does not check out
    error: DamageError | None = None  # what is damaged about it
    offset: int = 0
    length: int = 0


def read_summary(stream: IO[bytes], size: int) -> SummaryRead:
    """The summary of a finished file, checked against the footer's CRC."""
    try:
        section = read_summary_section(stream, size)
    except DamageError as exc:
        assert exc.offset is not None
        return SummaryRead(error=exc, offset=exc.offset, length=FOOTER.size)
    if section is None:
        return SummaryRead()
    at, length = section.start, section.footer_at - section.start + FOOTER.size
    try:
        summary = parse_summary(section.data)
    except DamageError as exc:
        error = type(exc)(f"summary damaged ({exc.problem})", at)
        return SummaryRead(error=error, offset=at, length=length)
    if not section.intact:
        error = CrcMismatch("summary CRC mismatch", at)
        return SummaryRead(damaged=summary, error=error, offset=at, length=length)
    return SummaryRead(summary=summary)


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
        try:
            section = read_summary_section(stream, size)
        except DamageError:
            return None
    if section is None or not section.intact:
        return None
    if not section.start <= section.offsets_start < section.footer_at:
        return None
    data, summary_start = section.data, section.start
    summary = Summary()
    pos, end = section.offsets_start - summary_start, len(data)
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
    if len(raw) != index.length or index.length < RECORD.size + 4:
        raise BadLength(f"attachment {index.name!r} runs past the file", where)
    opcode, length = record_head(raw, 0, len(raw), "attachment")
    if opcode != Opcode.ATTACHMENT:
        raise BadOpcode(f"attachment {index.name!r}: opcode {opcode:#04x}", where)
    if RECORD.size + length != len(raw):
        raise BadLength(f"attachment {index.name!r}: length {length}", where)
    (stored,) = struct.unpack_from("<I", raw, len(raw) - 4)
    if stored and crc32(memoryview(raw)[RECORD.size : -4]) != stored:
        raise CrcMismatch(f"attachment {index.name!r}: CRC mismatch", where)
    record = mcap_record(Attachment, raw, RECORD.size, len(raw))
    if record.name != index.name or len(record.data) != index.data_size:
        raise BadField(f"attachment {index.name!r} does not match its index", where)
    return bytes(record.data)


def read_metadata_at(stream: IO[bytes], size: int, offset: int, length: int) -> Metadata:
    """The Metadata record a metadata index points at (``offset``, ``length``) in a file of
    ``size`` bytes. Raises :class:`DamageError` at ``offset`` when the index points outside
    the file, at another record, or at one whose fields do not parse or do not fill it."""
    if offset < len(MAGIC) or length < RECORD.size or offset + length > size:
        problem = (
            f"the metadata index points at bytes {offset}..{offset + length}, outside the file"
        )
        raise BadLength(problem, offset)
    stream.seek(offset)
    raw = stream.read(length)
    opcode, body = RECORD.unpack_from(raw, 0)
    if opcode != Opcode.METADATA or RECORD.size + body != length:
        raise BadOpcode(f"no Metadata record there (opcode {opcode:#04x}, {body} bytes)", offset)
    fields = ReadDataStream(io.BytesIO(raw[RECORD.size :]))
    try:
        record: Metadata = parsed(Metadata, fields)
    except DamageError as exc:
        raise type(exc)(f"the Metadata record does not parse ({exc.problem})", offset) from None
    if fields.count != body:
        problem = f"the Metadata record's fields fill {fields.count} of its {body} bytes"
        raise BadLength(problem, offset)
    return record
