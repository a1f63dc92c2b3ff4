"""The linear scan of a file without a usable summary (its writer was killed, or the summary
is damaged): every intact record in file order, a damaged one skipped and noted, the scan
resynchronised on the next chunk whose framing and CRC check out. The work is bounded: the
resynchronising scan checks at most a few times the file's bytes."""

from __future__ import annotations

import io
import re
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import IO, Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    Schema,
)
from mcap.writer import MCAP0_MAGIC as MAGIC

from piflog.recording.mcap.chunks import MAX_CHUNK_BYTES, ChunkRead, chunk_data, parse_chunk_records
from piflog.recording.mcap.damage import BadLength, BadOpcode, Damage, DamageError
from piflog.recording.mcap.records import CHUNK_HEAD, FOOTER, RECORD, U64, parsed


@dataclass
class ScanReport:
    """What a linear scan found: where the complete part ends, and what was torn off after it."""

    size: int = 0
    end_of_complete: int = 0
    footer: bool = False
    error: str | None = None
    chunks: int = 0  # intact chunks read
    torn_bytes: int = 0  # bytes at the tail that hold no complete record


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
_FIXED_LENGTH: dict[int, int] = {Opcode.DATA_END: 4, Opcode.FOOTER: FOOTER.size - 9}
# A chunk record's start as the resynchronising scan looks for it: the chunk opcode and a
# length below 2^40 (a damaged byte run rarely has the three high bytes zero).
_CHUNK_START = re.compile(rb"\x06(?=[\x00-\xff]{5}\x00\x00\x00)", re.DOTALL)
_RESYNC_BLOCK = 1 << 20


class LinearScan:
    """One linear scan of ``stream`` (a file of ``size`` bytes; ``footer``: it ends with the
    closing magic): :meth:`reads` gives its intact records, each damaged byte range is given
    to ``note``, and :attr:`report` says where the complete part ends."""

    def __init__(
        self, stream: IO[bytes], size: int, *, footer: bool, note: Callable[[Damage], None]
    ) -> None:
        self._stream = stream
        self.size = size
        self._note = note
        self.report = ScanReport(size=size, footer=footer)

    def _read_at(self, offset: int, length: int) -> bytes:
        self._stream.seek(offset)
        return self._stream.read(length)

    def reads(self) -> Iterator[ChunkRead]:
        """Every intact record in file order (a chunk as its records), up to the end of the
        data section; a damaged record is noted and the scan goes on at the next chunk whose
        framing and CRC check out, or ends at a torn tail."""
        report = self.report
        budget = [2 * self.size + (64 << 20)]  # bytes the resynchronising scan may check
        pos = len(MAGIC)
        while pos < self.size:
            error: DamageError | None = None
            head = self._read_at(pos, RECORD.size)
            length = 0
            if len(head) < RECORD.size:
                error = BadLength(f"record at byte {pos} cut short", pos)
            else:
                opcode, length = RECORD.unpack(head)
                if length > self.size - pos - RECORD.size:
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
                end = pos + RECORD.size + length
                report.end_of_complete = end
                report.chunks += opcode == Opcode.CHUNK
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
            data, _, _ = chunk_data(self._read_at(pos, RECORD.size + length), validate_crc=True)
            return parse_chunk_records(data)
        end = pos + RECORD.size + length
        if end + RECORD.size <= self.size:
            next_opcode, next_length = RECORD.unpack(self._read_at(end, RECORD.size))
            valid = Opcode.HEADER <= next_opcode <= Opcode.DATA_END or next_opcode >= 0x80
            if not valid:
                raise BadOpcode(f"no record follows it at byte {end}", end)
            if next_length > self.size - end - RECORD.size:
                raise BadLength(f"no record follows it at byte {end}", end)
        if opcode in (Opcode.DATA_END, Opcode.FOOTER) and length != _FIXED_LENGTH[opcode]:
            raise BadLength(f"{Opcode(opcode).name} record of {length} bytes", pos)
        if opcode == Opcode.MESSAGE_INDEX:
            head = self._read_at(pos + RECORD.size, 6)
            entries = struct.unpack_from("<I", head, 2)[0] if len(head) == 6 else -1
            if entries != length - 6 or entries % 16:
                raise BadLength("message index damaged", pos)
            return []
        if opcode in _SKIPPED or opcode >= 0x80:
            return []
        body = self._read_at(pos + RECORD.size, length)
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.MESSAGE:
            record = parsed(Message, stream, length)
        else:
            record = parsed(_LONE_RECORDS[opcode], stream)
        if stream.count != length:
            raise BadLength(f"{type(record).__name__} record does not fill its length", pos)
        return [record]

    def _resync(self, start: int, budget: list[int]) -> int | None:
        """The offset of the next intact chunk record at or after ``start`` (its framing fits,
        its CRC checks out), or None. Checks at most ``budget[0]`` bytes in all."""
        pos = start
        while pos < self.size and budget[0] > 0:
            block = self._read_at(pos, _RESYNC_BLOCK + RECORD.size)
            budget[0] -= len(block)
            for match in _CHUNK_START.finditer(block, 0, _RESYNC_BLOCK):
                at = pos + match.start()
                (length,) = U64.unpack_from(block, match.start() + 1)
                if length > self.size - at - RECORD.size or length < CHUNK_HEAD.size + 8:
                    continue
                head = self._read_at(at + RECORD.size, CHUNK_HEAD.size + 8 + 8)
                _s, _e, size, crc, name_length = CHUNK_HEAD.unpack_from(head, 0)
                if crc == 0 or name_length > 4 or size > MAX_CHUNK_BYTES:
                    continue
                if CHUNK_HEAD.size + name_length + 8 > length:
                    continue  # (head holds at least ``length`` bytes, or 52)
                (records_length,) = U64.unpack_from(head, CHUNK_HEAD.size + name_length)
                if CHUNK_HEAD.size + name_length + 8 + records_length != length:
                    continue
                budget[0] -= length
                if budget[0] < 0:
                    return None
                try:
                    record = self._read_at(at, RECORD.size + length)
                    chunk_data(record, validate_crc=True, require_crc=True)
                except DamageError:
                    continue
                return at
            pos += _RESYNC_BLOCK
        return None
