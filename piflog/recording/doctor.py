"""Checking and repairing recordings: the data behind ``piflog doctor``.

:func:`check_recording` looks at the file's magic, its summary and indexes, the CRC of every
chunk, and every JSON message against the JSON Schema registered for its channel (protobuf
messages must parse). A closed file is checked chunk by chunk through its chunk indexes, so one
bad chunk does not hide the ones after it; a file without a summary is scanned linearly up to
its torn tail.

:func:`recover_recording` writes a new, fully indexed file with every message of every intact
chunk, chunk for chunk (so the trial table stays as quick to read as in the original), and
never touches the input.
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jsonschema
from google.protobuf.message import DecodeError
from mcap.exceptions import McapError
from mcap.records import Channel, ChunkIndex, McapRecord, Message, Schema
from mcap.writer import CompressionType, Writer

import piflog
from piflog.errors import InputError, RecordingExistsError
from piflog.recording import channels as ch
from piflog.recording.channels import ChunkClass
from piflog.recording.mcapio import (
    ScanReport,
    check_magic,
    has_footer,
    iter_linear_records,
    read_chunk,
    read_summary,
    set_compression,
)
from piflog.recording.reader import _protobuf_class
from piflog.recording.writer import CHUNK_COMPRESSION

#: At most this many schema findings per channel are listed; the rest are counted.
MAX_FINDINGS_PER_CHANNEL = 5

_DAMAGE = (McapError, struct.error, ValueError, EOFError, OSError, KeyError)

Progress = Callable[[int], None]  # called with the bytes done so far


@dataclass(frozen=True)
class Finding:
    where: str  # "file", "summary", "chunk at byte N", "/topic trial N"
    problem: str

    def __str__(self) -> str:
        return f"{self.where}: {self.problem}"


@dataclass
class DoctorReport:
    path: Path
    size: int = 0
    indexed: bool = False
    chunks_checked: int = 0
    messages_checked: int = 0
    findings: list[Finding] = field(default_factory=list)
    #: not damage: e.g. trials that began and have no outcome in a closed file
    notes: list[str] = field(default_factory=list)

    @property
    def damaged(self) -> bool:
        return bool(self.findings)


@dataclass
class _Chunk:
    """An intact chunk (or a lone record) and what it holds, as found by the check."""

    records: list[McapRecord]


class _MessageChecker:
    """Validates messages against their schemas; one compiled validator per schema."""

    def __init__(self, report: DoctorReport) -> None:
        self.report = report
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self._validators: dict[int, jsonschema.protocols.Validator | None] = {}
        self._per_channel: dict[int, int] = {}
        self.starts: set[int] = set()
        self.outcomes: set[int] = set()

    def learn(self, record: McapRecord) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record

    def _validator(self, channel: Channel) -> jsonschema.protocols.Validator | None:
        if channel.schema_id in self._validators:
            return self._validators[channel.schema_id]
        schema = self.schemas.get(channel.schema_id)
        validator: jsonschema.protocols.Validator | None = None
        try:
            if schema is not None and schema.encoding == "jsonschema" and schema.data:
                document = json.loads(schema.data)
            elif channel.topic in ch.BY_TOPIC and ch.BY_TOPIC[channel.topic].is_json:
                document = ch.json_schema(ch.BY_TOPIC[channel.topic].schema)
            else:
                document = None
            if document is not None:
                cls = jsonschema.validators.validator_for(document)
                cls.check_schema(document)
                validator = cls(document)
        except (ValueError, jsonschema.SchemaError) as exc:
            self._find(channel, f"schema {schema.name if schema else '?'} is not valid: {exc}")
        self._validators[channel.schema_id] = validator
        return validator

    def _find(self, channel: Channel, problem: str, sequence: int | None = None) -> None:
        n = self._per_channel.get(channel.id, 0) + 1
        self._per_channel[channel.id] = n
        if n <= MAX_FINDINGS_PER_CHANNEL:
            where = channel.topic if sequence is None else f"{channel.topic} trial {sequence}"
            self.report.findings.append(Finding(where, problem))

    def check(self, message: Message) -> None:
        channel = self.channels.get(message.channel_id)
        self.report.messages_checked += 1
        if channel is None:
            self.report.findings.append(
                Finding("file", f"message on unknown channel id {message.channel_id}")
            )
            return
        if channel.message_encoding == "json":
            try:
                data = json.loads(message.data)
            except ValueError as exc:
                self._find(channel, f"not JSON: {exc}", message.sequence)
                return
            validator = self._validator(channel)
            if validator is not None:
                error = jsonschema.exceptions.best_match(validator.iter_errors(data))
                if error is not None:
                    at = "/".join(str(p) for p in error.absolute_path) or "message"
                    self._find(channel, f"{at}: {error.message}", message.sequence)
            if isinstance(data, dict) and isinstance(data.get("trial"), int):
                if data["trial"] != message.sequence and channel.topic != ch.LABEL.topic:
                    problem = f"trial field {data['trial']} but MCAP sequence {message.sequence}"
                    self._find(channel, problem, message.sequence)
                if channel.topic == ch.TRIAL_START.topic:
                    self.starts.add(data["trial"])
                elif channel.topic == ch.OUTCOME.topic:
                    self.outcomes.add(data["trial"])
        elif channel.message_encoding == "protobuf":
            schema = self.schemas.get(channel.schema_id)
            try:
                cls = _protobuf_class(schema.name if schema else "")
            except InputError:
                return  # not one of piflog's: nothing to check it against
            try:
                cls().ParseFromString(message.data)
            except DecodeError as exc:
                self._find(channel, f"protobuf {cls.__name__} does not parse: {exc}")

    def finish(self) -> None:
        for cid, n in self._per_channel.items():
            if n > MAX_FINDINGS_PER_CHANNEL:
                topic = self.channels[cid].topic if cid in self.channels else str(cid)
                self.report.findings.append(
                    Finding(topic, f"{n - MAX_FINDINGS_PER_CHANNEL} more messages with problems")
                )


def _iter_chunks(
    path: Path, report: DoctorReport, checker: _MessageChecker, progress: Progress | None
) -> Iterator[_Chunk]:
    """The intact chunks of ``path`` in file order, recording damage in ``report``."""
    with open(path, "rb") as stream:
        summary = read_summary(path, stream)
        if not has_footer(path):
            report.findings.append(
                Finding("file", "no footer: the writer did not close it (killed?)")
            )
        elif summary is None:
            report.findings.append(Finding("summary", "footer present but summary unreadable"))
        elif not summary.chunk_indexes and summary.statistics and summary.statistics.chunk_count:
            report.findings.append(Finding("summary", "no chunk indexes"))
        if summary is not None and summary.chunk_indexes:
            report.indexed = True
            for record in (*summary.schemas.values(), *summary.channels.values()):
                checker.learn(record)
            yield from _indexed_chunks(stream, summary.chunk_indexes, report, checker, progress)
            return
        scan = ScanReport()
        for group in iter_linear_records(stream, scan, validate_crcs=True):
            for record in group:
                checker.learn(record)
            report.chunks_checked = scan.chunks
            if progress is not None:
                progress(scan.end_of_complete)
            yield _Chunk(group)
        if scan.error is not None or scan.torn_bytes:
            why = f" ({scan.error})" if scan.error else ""
            report.findings.append(
                Finding(
                    f"byte {scan.end_of_complete}",
                    f"{scan.torn_bytes} bytes torn or damaged at the tail{why}; "
                    "everything before it is intact",
                )
            )


def _indexed_chunks(
    stream: Any,
    chunk_indexes: list[ChunkIndex],
    report: DoctorReport,
    checker: _MessageChecker,
    progress: Progress | None,
) -> Iterator[_Chunk]:
    for ci in sorted(chunk_indexes, key=lambda c: c.chunk_start_offset):
        report.chunks_checked += 1
        try:
            records = read_chunk(stream, ci, validate_crc=True)
        except _DAMAGE as exc:
            problem = f"{type(exc).__name__}: {exc}".rstrip(": ")
            report.findings.append(
                Finding(f"chunk at byte {ci.chunk_start_offset}", f"damaged ({problem})")
            )
            continue
        for record in records:
            checker.learn(record)
        if progress is not None:
            progress(ci.chunk_start_offset + ci.chunk_length)
        yield _Chunk(records)


class _Walk:
    """Runs the check once, handing each intact chunk to ``on_chunk`` (for recovery)."""

    def __init__(
        self, path: Path, report: DoctorReport, checker: _MessageChecker, progress: Progress | None
    ) -> None:
        self.path, self.report, self.checker, self.progress = path, report, checker, progress

    def run(self, on_chunk: Callable[[_Chunk, _MessageChecker], None] | None = None) -> None:
        for chunk in _iter_chunks(self.path, self.report, self.checker, self.progress):
            for record in chunk.records:
                if isinstance(record, Message):
                    self.checker.check(record)
            if on_chunk is not None:
                on_chunk(chunk, self.checker)
        self.checker.finish()
        unfinished = sorted(self.checker.starts - self.checker.outcomes)
        if unfinished:
            shown = ", ".join(map(str, unfinished[:10])) + (", ..." * (len(unfinished) > 10))
            self.report.notes.append(
                f"{len(unfinished)} trial(s) began and have no outcome (incomplete): {shown}"
            )


def check_recording(path: str | os.PathLike[str], progress: Progress | None = None) -> DoctorReport:
    """Check one recording; raises :class:`InputError` if it is missing or not MCAP at all."""
    path = Path(path)
    check_magic(path)
    report = DoctorReport(path=path, size=path.stat().st_size)
    _Walk(path, report, _MessageChecker(report), progress).run()
    return report


@dataclass(frozen=True)
class Recovery:
    out: Path
    chunks: int
    messages: int


def recover_recording(
    path: str | os.PathLike[str], out: str | os.PathLike[str], progress: Progress | None = None
) -> tuple[DoctorReport, Recovery]:
    """Check ``path`` and write everything intact to ``out``, a new fully indexed MCAP file.

    ``out`` must not exist (piflog never overwrites); the input is only read. A half-written
    ``out`` is removed if the recovery fails.
    """
    path, out = Path(path), Path(out)
    check_magic(path)
    if out.exists():
        raise RecordingExistsError(f"{out}: already exists; piflog never overwrites a file")
    if not out.parent.is_dir():
        raise InputError(f"{out}: folder {out.parent} does not exist")
    report = DoctorReport(path=path, size=path.stat().st_size)
    walk = _Walk(path, report, _MessageChecker(report), progress)
    counts = {"chunks": 0, "messages": 0}
    try:
        with open(out, "xb") as stream:
            writer = Writer(stream, compression=CompressionType.ZSTD)
            writer.start(profile="", library=f"piflog {piflog.__version__} (doctor --recover)")
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}

            def copy(chunk: _Chunk, checker: _MessageChecker) -> None:
                messages = [r for r in chunk.records if isinstance(r, Message)]
                if not messages:
                    return
                set_compression(writer, _compression(checker, messages))
                for m in messages:
                    cid = _channel_id(writer, checker, m.channel_id, schema_ids, channel_ids)
                    if cid is None:
                        continue
                    writer.add_message(cid, m.log_time, m.data, m.publish_time, m.sequence)
                    counts["messages"] += 1
                writer.flush()  # one chunk out for each chunk in: the layout stays as it was
                counts["chunks"] += 1

            walk.run(copy)
            writer.finish()
            stream.flush()
            os.fsync(stream.fileno())
    except BaseException:
        out.unlink(missing_ok=True)
        raise
    return report, Recovery(out, counts["chunks"], counts["messages"])


def _compression(checker: _MessageChecker, messages: list[Message]) -> CompressionType:
    """The recorder's compression for the chunk class these messages belong to."""
    classes = set()
    for m in messages:
        channel = checker.channels.get(m.channel_id)
        known = ch.BY_TOPIC.get(channel.topic) if channel else None
        classes.add(known.chunk if known else "bulk")
    chunk_class: ChunkClass = "image" if "image" in classes else "bulk"
    if classes == {"table"}:
        chunk_class = "table"
    return CHUNK_COMPRESSION[chunk_class]


def _channel_id(
    writer: Writer,
    checker: _MessageChecker,
    old_id: int,
    schema_ids: dict[int, int],
    channel_ids: dict[int, int],
) -> int | None:
    """The recovered file's id for an input channel, registering it (and its schema) once."""
    if old_id in channel_ids:
        return channel_ids[old_id]
    channel = checker.channels.get(old_id)
    if channel is None:
        return None
    sid = 0
    if channel.schema_id:
        if channel.schema_id not in schema_ids:
            schema = checker.schemas.get(channel.schema_id)
            if schema is None:
                return None
            schema_ids[channel.schema_id] = writer.register_schema(
                schema.name, schema.encoding, schema.data
            )
        sid = schema_ids[channel.schema_id]
    channel_ids[old_id] = writer.register_channel(
        channel.topic, channel.message_encoding, sid, dict(channel.metadata)
    )
    return channel_ids[old_id]
