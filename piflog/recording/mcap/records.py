"""MCAP record framing: the opcode-and-length head, the fixed layouts piflog parses with
``struct``, the leading and closing magic, and the mcap package's parsers for the records
that are not hot (their failures on damaged bytes raised as damage)."""

from __future__ import annotations

import io
import os
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile
from mcap.writer import MCAP0_MAGIC as MAGIC

from piflog.errors import NotARecordingError
from piflog.recording.mcap.damage import BadField, BadLength, UnreadableRecordingError

# Record framing: opcode (u8) and length (u64); MCAP is little-endian throughout.
RECORD = struct.Struct("<BQ")
FOOTER = struct.Struct("<BQQQI")  # opcode, length 20, summary start, summary offset start, crc
CHUNK_HEAD = struct.Struct("<QQQII")  # start/end time, uncompressed size/crc, compression len
U64 = struct.Struct("<Q")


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


def mcap_record(cls: Any, data: bytes | memoryview, start: int, end: int) -> Any:
    """A record parsed by the mcap package (for the records that are not hot)."""
    return parsed(cls, ReadDataStream(io.BytesIO(data[start:end])))


def parsed(cls: Any, stream: ReadDataStream, *args: int) -> Any:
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


def records_in(data: bytes, where: str) -> Iterator[tuple[int, int, int, int]]:
    """(opcode, position, body start, body end) of each record laid end to end in ``data`` (a
    chunk's content, a summary section); raises :class:`BadLength` at one that runs past it."""
    pos, size = 0, len(data)
    while pos < size:
        opcode, length = record_head(data, pos, size, where)
        start = pos + RECORD.size
        end = start + length
        if end > size:
            raise BadLength(f"{where} record at {pos} runs past the {where}")
        yield opcode, pos, start, end
        pos = end


def record_head(data: bytes | memoryview, pos: int, size: int, where: str) -> tuple[int, int]:
    """The opcode and length of the record at ``pos`` of ``data`` (of ``size`` bytes)."""
    if pos + RECORD.size > size:
        raise BadLength(f"{where} record at {pos} cut short: {size - pos} bytes left")
    opcode, length = RECORD.unpack_from(data, pos)
    return int(opcode), int(length)
