"""Reading MCAP files: :class:`RecordingReader` (opened by :func:`open_mcap`), indexed or
linear. piflog opens its files through :func:`piflog.recording.recordfile.open_reader`, which
adds what piflog's channels mean to the reading (which topics lead at a tie in time, which
channels of a summary failing its CRC can stand in for a damaged first chunk).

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
records with the mcap package's own record classes. The parts: :mod:`.damage`,
:mod:`.records`, :mod:`.summary`, :mod:`.chunks`, :mod:`.scan`.
"""

from __future__ import annotations

import heapq
import os
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, NamedTuple

from mcap.records import Channel, ChunkIndex, McapRecord, Message, Metadata, Schema
from mcap.summary import Summary
from mcap.writer import MCAP0_MAGIC as MAGIC

from piflog.closing import Closing
from piflog.errors import NotARecordingError
from piflog.recording.mcap.chunks import ChunkRead, chunk_topics, read_chunk
from piflog.recording.mcap.damage import DAMAGE_CAUSES, BadMagic, Damage, DamageError, MissingIndex
from piflog.recording.mcap.records import check_magic
from piflog.recording.mcap.scan import LinearScan, ScanReport
from piflog.recording.mcap.summary import (
    ChannelCount,
    Contents,
    read_metadata_at,
    read_summary,
    summary_contents,
)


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


@dataclass
class ReadStats:
    """What an indexed read fetched from the file: the proof that a read skipped chunks."""

    chunks: int = 0
    bytes: int = 0  # chunk records read, as stored (compressed)


class RecordingReader(Closing):
    """An open MCAP file, read through its summary and indexes when they are intact, else by a
    linear scan. Made by :func:`open_mcap`; a context manager.

    What the file's kind knows that MCAP does not: ``first_at_tie``, the topics whose messages
    come first at a tie in log time; ``stand_in``, what of a summary that parses but fails its
    CRC may stand in for the schemas and channels of a damaged first chunk (None: nothing)."""

    def __init__(
        self,
        stream: IO[bytes],
        path: Path,
        *,
        summary: Summary | None = None,
        first_at_tie: frozenset[str] = frozenset(),
        stand_in: Callable[[Summary], Summary] | None = None,
    ) -> None:
        self.path = path
        #: topics whose messages come first at a tie in log time
        self.first_at_tie = first_at_tie
        self._stream = stream
        self.size = stream.seek(0, os.SEEK_END)
        #: every byte range skipped so far, in the order found
        self.damage: list[Damage] = []
        self._seen: set[tuple[int, str]] = set()
        #: what the linear scan found (None: the file was read through its indexes)
        self.scan: ScanReport | None = None
        #: what of a summary that parses but fails its CRC (``stand_in`` of it; None without
        #: ``stand_in``) stands in for the schemas and channels of a damaged first chunk in a
        #: linear scan
        self.fallback: Summary | None = None
        self._metadata: dict[str, dict[str, str]] = {}
        self._scanned = False  # a linear scan ran to the end: every Metadata record is known
        self._stream.seek(0)
        if self._stream.read(len(MAGIC)) != MAGIC:
            self._note(Damage.of(BadMagic("leading magic damaged", 0), 0, len(MAGIC), "magic"))
        if summary is not None:
            self.summary: Summary | None = summary
        else:
            read = read_summary(self._stream, self.size)
            self.summary = read.summary
            if read.damaged is not None and stand_in is not None:
                self.fallback = stand_in(read.damaged)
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
                yield from sorted(
                    scanned, key=lambda r: (r.log_time, r.topic not in self.first_at_tie)
                )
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
                    rank = 0 if raw.topic in self.first_at_tie else 1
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
        found by a linear scan, run here if none has been (None: no such record, or it is
        damaged)."""
        if name in self._metadata:
            return self._metadata[name]
        summaries = [s for s in (self.summary, self.fallback) if s is not None]
        for summary in summaries:
            for index in summary.metadata_indexes:
                if index.name != name:
                    continue
                try:
                    record = read_metadata_at(self._stream, self.size, index.offset, index.length)
                except DamageError:
                    continue
                if record.name == name:
                    return dict(record.metadata)
        if self.summary is None and not self._scanned:  # only the linear scan meets it
            for _ in self._scan():
                pass
            return self._metadata.get(name)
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
        """The linear scan's intact records (:class:`~.scan.LinearScan`), the metadata
        records among them kept for :meth:`metadata`."""
        scan = LinearScan(self._stream, self.size, footer=self.footer, note=self._note)
        self.scan = scan.report
        for read in scan.reads():
            for record in read.records:
                if isinstance(record, Metadata):
                    self._metadata.setdefault(record.name, dict(record.metadata))
            yield read
        self._scanned = True


def open_mcap(
    path: str | os.PathLike[str],
    *,
    summary: Summary | None = None,
    first_at_tie: frozenset[str] = frozenset(),
    stand_in: Callable[[Summary], Summary] | None = None,
) -> RecordingReader:
    """Open an MCAP file for reading. ``summary``: the file's intact summary read before
    (spares reading it again), else it is read and checked here. ``first_at_tie`` and
    ``stand_in``: see :class:`RecordingReader`. Raises :class:`NotARecordingError` for a
    missing file or one that is not MCAP."""
    path = Path(path)
    if summary is None:  # else the file was opened and checked before
        check_magic(path)
    try:
        stream = open(path, "rb")  # noqa: SIM115 (the reader closes it)
    except OSError as exc:
        raise NotARecordingError(f"{path}: cannot read: {exc.strerror}") from None
    return RecordingReader(
        stream, path, summary=summary, first_at_tie=first_at_tie, stand_in=stand_in
    )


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
