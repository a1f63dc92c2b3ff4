"""``piflog doctor``'s checks of the records outside chunks: the footer's summary CRC, the
summary offsets, the statistics against the messages counted in the chunks, and the session
record's copy (a Metadata record) against the ``/piflog/session`` message.

The reader uses none of these to read a trial (the summary's CRC decides whether it reads
through the indexes or linearly), so none of them costs a trial; but a damaged one means the
file is not what its writer wrote, and the session copy is what a damaged first chunk is read
from. Each problem is named with its byte offset. The summary section is walked here record by
record, on its own bytes (the reader's parse gives the records, not where they lie).
"""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

from mcap.opcode import Opcode
from mcap.records import Metadata, Statistics

from piflog.recording.mcap.damage import DamageError
from piflog.recording.mcap.records import RECORD
from piflog.recording.mcap.summary import SummarySection, read_metadata_at, read_summary_section
from piflog.recording.session import SESSION_METADATA, session_from_copy

_SUMMARY_OFFSET = struct.Struct("<BQQ")  # group opcode, group start, group length
#: the records a summary section may hold (the spec's summary section)
_SUMMARY_OPCODES = frozenset(
    {
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.CHUNK_INDEX,
        Opcode.ATTACHMENT_INDEX,
        Opcode.METADATA_INDEX,
        Opcode.STATISTICS,
    }
)
#: the cost of a problem in the records checked here: none of them holds a trial
NO_TRIAL_LOST = "no trial lost"


class Problem(NamedTuple):
    where: str
    problem: str
    cost: str
    offset: int


@dataclass
class Counted:
    """What the chunks read held: messages per channel id, their time span, chunks."""

    messages: Counter[int]
    chunks: int = 0
    start_ns: int | None = None
    end_ns: int | None = None

    def add(self, channel_id: int, log_time: int) -> None:
        self.messages[channel_id] += 1
        self.start_ns = log_time if self.start_ns is None else min(self.start_ns, log_time)
        self.end_ns = log_time if self.end_ns is None else max(self.end_ns, log_time)


def summary_section(path: Path) -> SummarySection | None:
    """The summary section of a closed file (None: not closed, a damaged footer, no summary:
    the reader reports those)."""
    with open(path, "rb") as stream:
        try:
            return read_summary_section(stream, path.stat().st_size)
        except DamageError:
            return None


def check_crc(layout: SummarySection) -> list[Problem]:
    """A footer without a summary CRC: nothing would catch a damaged summary (a mismatch
    is the reader's finding: it reads the file linearly then)."""
    if layout.crc != 0:
        return []
    return [
        Problem(
            f"footer at byte {layout.footer_at}",
            "no summary CRC (0): the summary it points to cannot be checked",
            NO_TRIAL_LOST,
            layout.footer_at,
        )
    ]


def _walk(data: bytes, base: int, end: int) -> tuple[list[tuple[int, int, int]], Problem | None]:
    """The records (file offset, opcode, body length) of ``data[:end - base]``; a problem
    where one runs past ``end``."""
    records: list[tuple[int, int, int]] = []
    pos = 0
    while base + pos < end:
        if base + pos + RECORD.size > end:
            break
        opcode, length = RECORD.unpack_from(data, pos)
        if base + pos + RECORD.size + length > end:
            at = base + pos
            problem = f"record (opcode {opcode:#04x}) at byte {at} runs past the summary"
            return records, Problem(f"summary at byte {at}", problem, NO_TRIAL_LOST, at)
        records.append((base + pos, opcode, length))
        pos += RECORD.size + length
    return records, None


def check_offsets(layout: SummarySection) -> list[Problem]:
    """The summary offsets: every record between their start and the footer a Summary Offset,
    each group inside the summary, starting on a record, holding only records of its opcode
    and ending on a record's end."""
    start, offsets_start, footer_at = layout.start, layout.offsets_start, layout.footer_at
    if offsets_start == 0:
        return []  # a writer may leave them out
    if not start <= offsets_start <= footer_at:
        problem = f"the footer's summary offsets start at byte {offsets_start}, outside the summary"
        return [Problem(f"footer at byte {footer_at}", problem, NO_TRIAL_LOST, footer_at)]
    out: list[Problem] = []
    records, cut = _walk(layout.data, start, offsets_start)
    if cut is not None:
        out.append(cut)
    starts = {offset for offset, _, _ in records}
    ends = {offset + RECORD.size + length for offset, _, length in records}
    for offset, opcode, _ in records:
        if opcode not in _SUMMARY_OPCODES:
            problem = f"a record of opcode {opcode:#04x} in the summary"
            out.append(Problem(f"summary at byte {offset}", problem, NO_TRIAL_LOST, offset))
    offsets, cut = _walk(layout.data[offsets_start - start :], offsets_start, footer_at)
    if cut is not None:
        out.append(cut)
    for offset, opcode, length in offsets:
        where = f"summary offset at byte {offset}"
        if opcode != Opcode.SUMMARY_OFFSET or length != _SUMMARY_OFFSET.size:
            problem = f"not a Summary Offset record (opcode {opcode:#04x}, {length} bytes)"
            out.append(Problem(where, problem, NO_TRIAL_LOST, offset))
            continue
        body = layout.data[offset - start + RECORD.size : offset - start + RECORD.size + length]
        group_opcode, group_start, group_length = _SUMMARY_OFFSET.unpack(body)
        name = _opcode_name(group_opcode)
        group_end = group_start + group_length
        if not start <= group_start <= group_end <= offsets_start:
            problem = (f"its {name} group at bytes {group_start}..{group_end} lies outside the "
                       f"summary ({start}..{offsets_start})")  # fmt: skip
        elif group_length and group_start not in starts:
            problem = f"its {name} group starts at byte {group_start}, not on a record"
        elif group_length and group_end not in ends:
            problem = f"its {name} group ends at byte {group_end}, inside a record"
        else:
            wrong = [
                o for o, op, _ in records if group_start <= o < group_end and op != group_opcode
            ]
            if not wrong:
                continue
            problem = f"its {name} group holds another record at byte {wrong[0]}"
        out.append(Problem(where, problem, NO_TRIAL_LOST, offset))
    return out


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f"{opcode:#04x}"


def statistics_offset(layout: SummarySection) -> int | None:
    """The byte offset of the summary's Statistics record."""
    end = layout.offsets_start if layout.start <= layout.offsets_start else layout.footer_at
    records, _ = _walk(layout.data, layout.start, end or layout.footer_at)
    return next((o for o, op, _ in records if op == Opcode.STATISTICS), None)


def check_statistics(
    stats: Statistics,
    counted: Counted,
    *,
    offset: int,
    schemas: int,
    channels: int,
    metadata: int,
) -> list[Problem]:
    """The statistics against what the chunks hold (call it only when every chunk was read:
    a damaged chunk's messages cannot be counted)."""
    found: list[str] = []
    total = sum(counted.messages.values())
    if stats.message_count != total:
        found.append(f"{stats.message_count} messages, the chunks hold {total}")
    listed = {cid: n for cid, n in stats.channel_message_counts.items() if n}
    if listed != dict(counted.messages) and stats.message_count == total:
        wrong = sorted(set(listed) ^ set(counted.messages)) or sorted(
            cid for cid in listed if listed[cid] != counted.messages[cid]
        )
        cid = wrong[0]
        found.append(
            f"{listed.get(cid, 0)} messages on channel {cid}, the chunks hold "
            f"{counted.messages.get(cid, 0)}"
        )
    if stats.chunk_count != counted.chunks:
        found.append(f"{stats.chunk_count} chunks, the file holds {counted.chunks}")
    if total and (stats.message_start_time, stats.message_end_time) != (
        counted.start_ns,
        counted.end_ns,
    ):
        found.append(
            f"messages from {stats.message_start_time} to {stats.message_end_time} ns, the "
            f"chunks' span from {counted.start_ns} to {counted.end_ns} ns"
        )
    for what, said, there in (
        ("schemas", stats.schema_count, schemas),
        ("channels", stats.channel_count, channels),
        ("metadata records", stats.metadata_count, metadata),
    ):
        if said != there:
            found.append(f"{said} {what}, the summary lists {there}")
    return [
        Problem(f"statistics at byte {offset}", f"they count {text}", NO_TRIAL_LOST, offset)
        for text in found
    ]


def read_metadata(path: Path, offset: int, length: int) -> Metadata | str:
    """The Metadata record at ``offset`` (from a metadata index), or what is wrong there."""
    with open(path, "rb") as stream:
        try:
            return read_metadata_at(stream, path.stat().st_size, offset, length)
        except DamageError as exc:
            return exc.problem


def check_session_copy(
    copies: list[tuple[int, Metadata | str]], session: bytes | None
) -> list[Problem]:
    """The copies of the session record (offset, the record or what is wrong with it) against
    the ``/piflog/session`` message (None: lost)."""
    out: list[Problem] = []
    cost = NO_TRIAL_LOST if session is not None else "the session record"
    for offset, record in copies:
        where = f"metadata at byte {offset}"
        if isinstance(record, str):
            out.append(Problem(where, f"{SESSION_METADATA}: {record}", cost, offset))
            continue
        payload = session_from_copy(dict(record.metadata))
        if payload is None:
            problem = (f"the session record's copy ({SESSION_METADATA}) is damaged: its CRC32 "
                       "does not match its JSON")  # fmt: skip
            out.append(Problem(where, problem, cost, offset))
        elif session is not None and payload != session:
            problem = (f"the session record's copy ({SESSION_METADATA}) differs from the "
                       "/piflog/session message")  # fmt: skip
            out.append(Problem(where, problem, NO_TRIAL_LOST, offset))
    return out


__all__ = [
    "NO_TRIAL_LOST",
    "Counted",
    "Problem",
    "SummarySection",
    "check_crc",
    "check_offsets",
    "check_session_copy",
    "check_statistics",
    "read_metadata",
    "statistics_offset",
    "summary_section",
]
