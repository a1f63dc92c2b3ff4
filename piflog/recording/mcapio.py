"""Low-level MCAP reading shared by the reader, ``info`` and ``doctor``.

A closed recording is read through its summary and indexes. A recording whose writer was killed
has no summary: it is read by a linear scan of its complete records, and what was lost at the
torn tail is reported, not raised.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary

from piflog.errors import NotARecordingError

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
        return SeekingReader(stream).get_summary()
    except (McapError, struct.error, ValueError, EOFError):
        return None


def iter_indexed(
    stream: IO[bytes],
    summary: Summary,
    topics: Iterable[str] | None = None,
    *,
    start_ns: int | None = None,
    end_ns: int | None = None,
    log_time_order: bool = False,
) -> Iterator[RawMessage]:
    """Messages of a finished file through its chunk indexes: chunks that hold none of
    ``topics`` (or lie outside the time window) are never read."""
    reader = SeekingReader(stream)
    reader._summary = summary  # already read once; do not read it again
    for schema, channel, message in reader.iter_messages(
        topics=None if topics is None else list(topics),
        start_time=start_ns,
        end_time=end_ns,
        log_time_order=log_time_order,
    ):
        yield _raw(schema, channel, message)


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


def iter_linear(
    stream: IO[bytes],
    report: ScanReport,
    topics: Iterable[str] | None = None,
    *,
    validate_crcs: bool = False,
) -> Iterator[RawMessage]:
    """Every message of every complete chunk, in file order, by a linear scan; stops quietly at
    a torn tail and records in ``report`` where the complete part ended and why it stopped."""
    wanted = None if topics is None else set(topics)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    stream.seek(0, os.SEEK_END)
    report.size = stream.tell()
    stream.seek(0)
    tell = _Tell(stream)
    reader = StreamReader(tell, emit_chunks=True, validate_crcs=validate_crcs)  # type: ignore[arg-type]
    records = reader.records
    while True:
        try:
            record = next(records)
            inner: list[object] = (
                list(breakup_chunk(record, validate_crc=validate_crcs))
                if isinstance(record, Chunk)
                else [record]
            )
        except StopIteration:
            break
        except (McapError, struct.error, ValueError, EOFError, OSError, KeyError) as exc:
            report.error = f"{type(exc).__name__}: {exc}".rstrip(": ")
            break
        report.end_of_complete = tell.pos
        for item in inner:
            if isinstance(item, Schema):
                schemas[item.id] = item
            elif isinstance(item, Channel):
                channels[item.id] = item
            elif isinstance(item, Message):
                channel = channels.get(item.channel_id)
                if channel is None or (wanted is not None and channel.topic not in wanted):
                    continue
                yield _raw(schemas.get(channel.schema_id), channel, item)
            elif isinstance(item, Footer):
                report.footer = True
