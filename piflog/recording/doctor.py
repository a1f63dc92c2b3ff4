"""Checking and repairing recordings: the data behind ``piflog doctor``.

:func:`check_recording` looks at the file's magic, its summary and indexes, the CRC of every
chunk, and every JSON message against the JSON Schema registered for its channel (protobuf
messages must parse). A closed file is checked chunk by chunk through its chunk indexes, so one
bad chunk does not hide the ones after it; a file without a summary is scanned linearly up to
its torn tail.

:func:`recover_recording` writes a new, fully indexed file with every message of every intact
chunk, chunk for chunk (so the trial table stays as quick to read as in the original), and
never touches the input.

A folder (a sweep's or a learning run's shards, a lab's sessions): :func:`check_folder` checks
every ``.mcap`` below it, one report each; :func:`recover_folder` writes each into an output
folder under the same relative name (and copies the folder's other files, such as
``learn.json`` and ``markers.yaml``), refusing before it writes anything if any of those files
exists.
"""

from __future__ import annotations

import functools
import json
import os
import shutil
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import jsonschema
from google.protobuf.message import DecodeError
from mcap.records import Channel, McapRecord, Message, Metadata, Schema
from mcap.summary import Summary
from mcap.writer import CompressionType
from mcap_protobuf.schema import build_file_descriptor_set

import piflog
from piflog.errors import InputError, NotARecordingError, RecordingExistsError
from piflog.recording import channels as ch
from piflog.recording import recordcheck, trialsummary
from piflog.recording.channels import ChunkClass
from piflog.recording.filewriter import CHUNK_COMPRESSION
from piflog.recording.mcapio import (
    ChunkRead,
    Damage,
    DamageError,
    RecordingReader,
    check_magic,
    open_reader,
    read_attachment,
)
from piflog.recording.mcapwrite import ChunkMessage, McapWriter
from piflog.recording.messages import SessionRecord, Undecodable
from piflog.recording.reader import TrialPlacement
from piflog.recording.recordcheck import NO_TRIAL_LOST, Counted, Problem
from piflog.recording.session import SESSION_METADATA, session_copy, session_from_copy
from piflog.recording.trialsummary import SummaryBuilder
from piflog.recording.wire import protobuf_class

#: At most this many schema findings per channel are listed; the rest are counted.
MAX_FINDINGS_PER_CHANNEL = 5

Progress = Callable[[int], None]  # called with the bytes done so far


@dataclass(frozen=True)
class Finding:
    where: str  # "file", "summary", "chunk at byte N", "/topic trial N"
    problem: str
    #: what it costs: the trials lost (for damaged bytes), else empty
    cost: str = ""
    offset: int | None = None  # byte offset, when the problem has one

    def __str__(self) -> str:
        return f"{self.where}: {self.problem}" + (f"; cost: {self.cost}" if self.cost else "")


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
    #: False: nothing in it reads as MCAP (in a folder: reported, not recovered)
    readable: bool = True

    @property
    def damaged(self) -> bool:
        return bool(self.findings)


@functools.lru_cache(maxsize=64)
def _compiled(document: bytes) -> jsonschema.protocols.Validator:
    """A checked, compiled validator for a JSON Schema document (made once per document:
    checking a schema against its metaschema cost more than validating a file's messages)."""
    schema = json.loads(document)
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


class _MessageChecker:
    """Validates messages against their schemas; one compiled validator per schema."""

    def __init__(self, report: DoctorReport) -> None:
        self.report = report
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        #: (topic, schema id, schema name) -> validator: a damaged file may reuse an id
        self._validators: dict[tuple[str, int, str], jsonschema.protocols.Validator | None] = {}
        self._per_channel: dict[int, int] = {}
        self.starts: set[int] = set()
        self.outcomes: set[int] = set()
        self.placement = TrialPlacement()
        self.offset = 0  # of the chunk being checked
        self.session: Message | None = None  # the first session record met
        self._unknown_channel = 0  # messages on channels no intact record describes
        #: schema ids known only from a damaged summary, or not valid JSON Schemas
        self.untrusted: set[int] = set()

    def learn(self, record: McapRecord, *, trusted: bool = True) -> None:
        """Know a schema or channel record; ``trusted`` False: from a summary that fails its
        CRC (a recovered file gets piflog's own schema for a piflog channel instead)."""
        if isinstance(record, Schema):
            self.schemas[record.id] = record
            (self.untrusted.discard if trusted else self.untrusted.add)(record.id)
        elif isinstance(record, Channel):
            self.channels[record.id] = record

    def _validator(self, channel: Channel) -> jsonschema.protocols.Validator | None:
        schema = self.schemas.get(channel.schema_id)
        key = (channel.topic, channel.schema_id, schema.name if schema else "")
        if key in self._validators:
            return self._validators[key]
        known = ch.BY_TOPIC.get(channel.topic)
        own = known is not None and known.is_json
        if own and schema is not None and known is not None and schema.name != known.schema:
            self.untrusted.add(channel.schema_id)  # a piflog channel with another's schema
        validator: jsonschema.protocols.Validator | None = None
        try:
            if own and (schema is None or channel.schema_id in self.untrusted):
                assert known is not None  # a damaged summary's copy: piflog's own instead
                validator = _compiled(ch.json_schema_bytes(known.schema))
            elif schema is not None and schema.encoding == "jsonschema" and schema.data:
                validator = _compiled(bytes(schema.data))
        except (ValueError, RecursionError, jsonschema.SchemaError) as exc:
            self._find(channel, f"schema {schema.name if schema else '?'} is not valid: {exc}")
            self.untrusted.add(channel.schema_id)
        self._validators[key] = validator
        return validator

    def _find(self, channel: Channel, problem: str, sequence: int | None = None) -> None:
        n = self._per_channel.get(channel.id, 0) + 1
        self._per_channel[channel.id] = n
        if n <= MAX_FINDINGS_PER_CHANNEL:
            where = channel.topic if sequence is None else f"{channel.topic} trial {sequence}"
            self.report.findings.append(Finding(where, problem))

    def check(self, message: Message) -> bool:
        """Check one message; True when it is intact (it goes into a recovered file)."""
        channel = self.channels.get(message.channel_id)
        self.report.messages_checked += 1
        if channel is None:
            self._unknown_channel += 1
            return False
        if channel.message_encoding == "json":
            try:
                data = json.loads(message.data)
            except (ValueError, RecursionError) as exc:
                self._find(channel, f"not JSON: {exc}", message.sequence)
                return False
            validator = self._validator(channel)
            if validator is not None:
                try:
                    error = jsonschema.exceptions.best_match(validator.iter_errors(data))
                except RecursionError:
                    self._find(channel, "JSON nested too deep to check", message.sequence)
                    return False
                if error is not None:
                    at = "/".join(str(p) for p in error.absolute_path) or "message"
                    self._find(channel, f"{at}: {error.message}", message.sequence)
                    return False
            if isinstance(data, dict) and isinstance(data.get("trial"), int):
                if data["trial"] != message.sequence and channel.topic != ch.LABEL.topic:
                    problem = f"trial field {data['trial']} but MCAP sequence {message.sequence}"
                    self._find(channel, problem, message.sequence)
                    return False
                self._learn_trial(channel.topic, data)
            if channel.topic == ch.SESSION.topic and self.session is None:
                self.session = message
        elif channel.message_encoding == "protobuf":
            schema = self.schemas.get(channel.schema_id)
            try:
                cls = protobuf_class(schema.name if schema else "")
            except InputError:
                return True  # not one of piflog's: nothing to check it against
            try:
                cls().ParseFromString(message.data)
            except (DecodeError, ValueError, RuntimeError) as exc:
                self._find(channel, f"protobuf {cls.__name__} does not parse: {exc}")
                return False
        return True

    def _learn_trial(self, topic: str, data: dict[str, object]) -> None:
        """Where the trials lie (for what damage costs) and which are complete."""
        trial = data["trial"]
        assert isinstance(trial, int)
        start_ns, end_ns = data.get("start_ns"), data.get("end_ns")
        span = self.placement.spans.get(trial, (0, None))
        if topic == ch.TRIAL_START.topic:
            self.starts.add(trial)
            self.placement.offsets[trial] = self.offset
            if isinstance(start_ns, int):
                self.placement.spans[trial] = (start_ns, span[1])
        elif topic == ch.OUTCOME.topic:
            self.outcomes.add(trial)
            self.placement.complete.add(trial)
            if isinstance(end_ns, int):
                self.placement.spans[trial] = (span[0], end_ns)

    def finish(self) -> None:
        if self._unknown_channel:
            n = self._unknown_channel
            problem = f"{n} message{'s' * (n != 1)} on channels no intact record describes"
            self.report.findings.append(Finding("file", problem))
        for cid, n in self._per_channel.items():
            if n > MAX_FINDINGS_PER_CHANNEL:
                topic = self.channels[cid].topic if cid in self.channels else str(cid)
                self.report.findings.append(
                    Finding(topic, f"{n - MAX_FINDINGS_PER_CHANNEL} more messages with problems")
                )


def _problem_findings(damage: list[Damage], placement: TrialPlacement) -> list[Finding]:
    """One finding per damaged byte range, with what it cost."""
    out = []
    for d in damage:
        if d.kind == "magic":
            out.append(Finding("byte 0", d.problem, offset=0))
        elif d.kind == "summary":  # read by linear scan instead: every chunk is still read
            where = f"summary at byte {d.offset}"
            out.append(Finding(where, d.problem, NO_TRIAL_LOST, d.offset))
        elif d.kind == "chunk":
            where = f"chunk at byte {d.offset}"
            out.append(Finding(where, f"damaged ({d.problem})", placement.cost(d), d.offset))
        else:
            where = f"bytes {d.offset}..{d.offset + d.length}"
            out.append(Finding(where, f"damaged ({d.problem})", placement.cost(d), d.offset))
    return out


class _Walk:
    """Runs the check once, handing each intact chunk to ``on_chunk`` (for recovery) with the
    messages in it that are intact."""

    def __init__(
        self, path: Path, report: DoctorReport, checker: _MessageChecker, progress: Progress | None
    ) -> None:
        self.path, self.report, self.checker, self.progress = path, report, checker, progress
        #: the session record's copy from the Metadata record (None: none readable)
        self.session_copy: dict[str, str] | None = None
        #: what the intact chunks hold (for the statistics)
        self.counted = Counted(Counter())
        #: Metadata records the linear scan met, with their offsets
        self.lone_metadata: list[tuple[int, Metadata]] = []
        #: the trial summary as the intact messages say it
        self.trial_rows = SummaryBuilder()

    def run(self, on_chunk: Callable[[ChunkRead, list[Message]], None] | None = None) -> None:
        report, checker = self.report, self.checker
        with open_reader(self.path) as rec:
            report.indexed = rec.indexed
            if not rec.footer:
                report.findings.append(
                    Finding("file", "no footer: the writer did not close it (killed?)")
                )
            summary = rec.summary or rec.fallback  # a linear scan: its records come first
            if summary is not None:
                for record in (*summary.schemas.values(), *summary.channels.values()):
                    checker.learn(record, trusted=summary is rec.summary)
            for chunk in rec.chunks():
                report.chunks_checked += chunk.chunk
                self.counted.chunks += chunk.chunk
                checker.offset = chunk.offset
                for record in chunk.records:
                    checker.learn(record)
                    if isinstance(record, Message):
                        self.counted.add(record.channel_id, record.log_time)
                    elif isinstance(record, Metadata) and not chunk.chunk:
                        self.lone_metadata.append((chunk.offset, record))
                intact = [r for r in chunk.records if isinstance(r, Message) and checker.check(r)]
                for m in intact:
                    topic = checker.channels[m.channel_id].topic
                    self.trial_rows.add(topic, m.sequence, m.log_time, m.data, chunk.offset)
                if on_chunk is not None:
                    on_chunk(chunk, intact)
                if self.progress is not None:
                    self.progress(chunk.offset + chunk.length)
            report.findings += _problem_findings(rec.damage, checker.placement)
            scan = rec.scan
            if scan is not None and not scan.footer and scan.torn_bytes:
                why = f" ({scan.error})" if scan.error else ""
                report.findings.append(
                    Finding(
                        f"byte {scan.end_of_complete}",
                        f"{scan.torn_bytes} bytes torn at the tail{why}; "
                        "everything before it is intact",
                        checker.placement.cost(Damage(scan.end_of_complete, scan.torn_bytes, "")),
                        scan.end_of_complete,
                    )
                )
            self.session_copy = rec.metadata(SESSION_METADATA)
            report.findings += [Finding(*p) for p in self._record_problems(rec)]
        if checker.session is None and session_from_copy(self.session_copy) is not None:
            report.findings.append(
                Finding("file", "the session record is damaged; its copy in the summary is intact")
            )
        checker.finish()
        unfinished = sorted(checker.starts - checker.outcomes)
        if unfinished:
            shown = ", ".join(map(str, unfinished[:10])) + (", ..." * (len(unfinished) > 10))
            report.notes.append(
                f"{len(unfinished)} trial(s) began and have no outcome (incomplete): {shown}"
            )

    def _record_problems(self, rec: RecordingReader) -> list[Problem]:
        """The records outside chunks: the summary's CRC and offsets and its statistics
        against the messages counted (when the summary is intact), the session copy against
        the session message."""
        problems: list[Problem] = []
        session = self.checker.session.data if self.checker.session is not None else None
        summary = rec.summary
        if summary is not None:
            layout = recordcheck.summary_layout(self.path)
            if layout is not None:
                problems += recordcheck.check_crc(layout)
                problems += recordcheck.check_offsets(layout)
                stats_at = recordcheck.statistics_offset(layout)
                every_chunk_read = not rec.damage
                if summary.statistics is not None and stats_at is not None and every_chunk_read:
                    problems += recordcheck.check_statistics(
                        summary.statistics,
                        self.counted,
                        offset=stats_at,
                        schemas=len(summary.schemas),
                        channels=len(summary.channels),
                        metadata=len(summary.metadata_indexes),
                    )
            copies = [
                (index.offset, recordcheck.read_metadata(self.path, index.offset, index.length))
                for index in summary.metadata_indexes
                if index.name == SESSION_METADATA
            ]
        else:
            copies = [(at, m) for at, m in self.lone_metadata if m.name == SESSION_METADATA]
        if session is not None or copies:
            problems += recordcheck.check_session_copy(list(copies), session)
        if summary is not None:
            problems += self._trial_summary_problems(summary, every_chunk_read=not rec.damage)
        return problems

    def _trial_summary_problems(self, summary: Summary, *, every_chunk_read: bool) -> list[Problem]:
        """The trial summary against the messages (when every chunk could be read)."""
        index = next(
            (a for a in summary.attachment_indexes if a.name == trialsummary.ATTACHMENT), None
        )
        if index is None:
            return []
        where = f"trial summary at byte {index.offset}"
        try:
            recorded = trialsummary.decode(read_attachment(self.path, index), index.offset)
        except DamageError as exc:
            why = f"{exc.problem}; the trial table is read from the messages"
            return [Problem(where, why, NO_TRIAL_LOST, index.offset)]
        session = self.checker.session
        if session is None or not every_chunk_read:
            return []
        try:
            rebuilt = self.trial_rows.rows(SessionRecord.decode(session.data))
        except Undecodable:
            return []
        return [
            Problem(where, f"disagrees with the messages: {text}", NO_TRIAL_LOST,
                    index.offset)
            for text in trialsummary.disagreements(recorded, rebuilt)
        ]  # fmt: skip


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
            writer = McapWriter(stream, library=f"piflog {piflog.__version__} (doctor --recover)")
            schema_ids: dict[tuple[str, str, bytes], int] = {}
            channel_ids: dict[int, tuple[Channel, int]] = {}

            checker = walk.checker
            rows = SummaryBuilder()  # the recovered file's trial summary, its own offsets

            def copy(chunk: ChunkRead, messages: list[Message]) -> None:
                batch: list[ChunkMessage] = []
                publish_times: list[int] = []
                for m in messages:
                    cid = _channel_id(writer, checker, m.channel_id, schema_ids, channel_ids)
                    if cid is None:
                        continue
                    batch.append((cid, m.log_time, (m.data,), m.sequence))
                    publish_times.append(m.publish_time)
                if not batch:
                    return
                # one chunk out for each chunk in: the layout stays as it was
                compression = _compression(checker, messages)
                offset = writer.write_chunk(batch, compression, publish_times=publish_times)
                for m in messages:
                    if offset is not None and m.channel_id in checker.channels:
                        topic = checker.channels[m.channel_id].topic
                        rows.add(topic, m.sequence, m.log_time, m.data, offset)
                counts["messages"] += len(batch)
                counts["chunks"] += 1

            walk.run(copy)
            session = _session_record(checker, walk.session_copy)
            if session is not None and checker.session is None:  # restored from its copy
                copy(ChunkRead(0, 0, [session]), [session])
            if session is not None:  # the trial summary and session copy, as the recorder keeps
                _add_trial_summary(writer, rows, session)
                writer.add_metadata(SESSION_METADATA, session_copy(session.data))
            writer.finish()
            stream.flush()
            os.fsync(stream.fileno())
    except BaseException:
        out.unlink(missing_ok=True)
        raise
    return report, Recovery(out, counts["chunks"], counts["messages"])


def _add_trial_summary(writer: McapWriter, rows: SummaryBuilder, session: Message) -> None:
    """A recovered file's trial summary, rebuilt from the messages it keeps."""
    try:
        record = SessionRecord.decode(session.data)
    except Undecodable:
        return  # its trial table is read from the messages then
    now = time.time_ns()
    data = trialsummary.encode(rows.rows(record))
    writer.add_attachment(
        trialsummary.ATTACHMENT, trialsummary.MEDIA_TYPE, data, log_time=now, create_time=now
    )


def _session_record(checker: _MessageChecker, copy: dict[str, str] | None) -> Message | None:
    """The session record to keep in a recovered file: the one in the file, else its copy."""
    if checker.session is not None:
        return checker.session
    payload = session_from_copy(copy)
    try:
        text = payload.decode() if payload is not None else ""
        created = json.loads(text).get("created_ns")
    except (ValueError, AttributeError, RecursionError):
        return None
    if not isinstance(created, int) or created < 0:
        return None
    channel = next((c for c in checker.channels.values() if c.topic == ch.SESSION.topic), None)
    if channel is None:  # its channel record is lost with the first chunk: piflog's own
        free = max(checker.channels, default=0) + 1
        channel = Channel(id=free, topic=ch.SESSION.topic, message_encoding="json",
                          schema_id=free, metadata={})  # fmt: skip
        checker.channels[free] = channel
        checker.untrusted.add(free)
    return Message(
        channel_id=channel.id,
        sequence=0,
        log_time=created,
        publish_time=created,
        data=text.encode(),
    )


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


def _own_schema(channel: ch.Channel) -> Schema:
    """piflog's own schema record for one of its channels."""
    if channel.is_json:
        return Schema(
            id=0,
            name=channel.schema,
            encoding="jsonschema",
            data=ch.json_schema_bytes(channel.schema),
        )
    descriptors = build_file_descriptor_set(protobuf_class(channel.schema))
    return Schema(
        id=0, name=channel.schema, encoding="protobuf", data=descriptors.SerializeToString()
    )


def _channel_id(
    writer: McapWriter,
    checker: _MessageChecker,
    old_id: int,
    schema_ids: dict[tuple[str, str, bytes], int],
    channel_ids: dict[int, tuple[Channel, int]],
) -> int | None:
    """The recovered file's id for an input channel, registering it (and its schema) once;
    again when the input defines the id anew (a damaged file may hold two files' records)."""
    channel = checker.channels.get(old_id)
    if channel is None:
        return None
    cached = channel_ids.get(old_id)
    if cached is not None and cached[0] == channel:
        return cached[1]
    sid = 0
    if channel.schema_id:
        schema = checker.schemas.get(channel.schema_id)
        known = ch.BY_TOPIC.get(channel.topic)
        if channel.schema_id in checker.untrusted and known is not None:
            schema = _own_schema(known)  # the damaged summary's copy may be damaged too
        if schema is None:
            return None
        key = (schema.name, schema.encoding, bytes(schema.data))
        if key not in schema_ids:
            schema_ids[key] = writer.add_schema(schema.name, schema.encoding, schema.data)
        sid = schema_ids[key]
    new_id = writer.add_channel(
        channel.topic, channel.message_encoding, sid, dict(channel.metadata)
    )
    channel_ids[old_id] = (channel, new_id)
    return new_id


# --------------------------------------------------------------------------- folders


@dataclass
class FolderReport:
    """:func:`check_folder` / :func:`recover_folder`: a report per recording, in path order;
    after a recovery what was written (``recoveries``, ``copied``: the folder's other files)
    and the recordings nothing could be read from (``skipped``: not written)."""

    folder: Path
    reports: list[DoctorReport] = field(default_factory=list)
    recoveries: list[Recovery] = field(default_factory=list)
    copied: list[Path] = field(default_factory=list)
    skipped: list[Path] = field(default_factory=list)

    @property
    def damaged(self) -> list[DoctorReport]:
        return [r for r in self.reports if r.damaged]

    @property
    def problems(self) -> int:
        return sum(len(r.findings) for r in self.reports)


def folder_recordings(folder: str | os.PathLike[str]) -> list[Path]:
    """Every ``.mcap`` below ``folder`` (shards, round records, label sidecars), in path
    order; :class:`InputError` for a folder that holds none."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError(f"{root}: no such folder")
    found = sorted(p for p in root.rglob("*.mcap") if p.is_file())
    if not found:
        raise InputError(f"{root}: folder holds no .mcap recording")
    return found


def _unreadable(path: Path, exc: InputError) -> DoctorReport:
    """The report of a file in a folder that is no MCAP at all (an empty shard of a killed
    run, a foreign file): damage, with nothing to recover."""
    problem = str(exc).removeprefix(f"{path}: ")
    size = path.stat().st_size if path.is_file() else 0
    return DoctorReport(path, size, findings=[Finding("file", problem)], readable=False)


def _folder_progress(progress: Progress | None, done_before: int) -> Progress | None:
    if progress is None:
        return None
    return lambda done: progress(done_before + done)


def check_folder(folder: str | os.PathLike[str], progress: Progress | None = None) -> FolderReport:
    """Check every recording below ``folder`` (:func:`check_recording`); ``progress`` gets the
    bytes done over all of them."""
    root = Path(folder)
    result = FolderReport(root)
    done = 0
    for path in folder_recordings(root):
        try:
            result.reports.append(check_recording(path, _folder_progress(progress, done)))
        except NotARecordingError as exc:
            result.reports.append(_unreadable(path, exc))
        done += result.reports[-1].size
    return result


def recover_folder(
    folder: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    progress: Progress | None = None,
) -> FolderReport:
    """Check every recording below ``folder`` and write everything intact of each to
    ``out_dir`` under the same relative name (:func:`recover_recording`); the folder's other
    files are copied as they are. ``out_dir`` may exist, but none of the files to write may:
    that is refused (:class:`RecordingExistsError`) before anything is written. The input
    is only read."""
    root, out = Path(folder), Path(out_dir)
    recordings = folder_recordings(root)
    if out.resolve() == root.resolve() or root.resolve() in out.resolve().parents:
        raise InputError(f"{out}: inside {root}; the repaired copies go to a folder of their own")
    if out.exists() and not out.is_dir():
        raise RecordingExistsError(f"{out}: already exists and is not a folder")
    if not out.exists() and not out.parent.is_dir():
        raise InputError(f"{out}: folder {out.parent} does not exist")
    others = sorted(
        p for p in root.rglob("*") if p.is_file() and p.suffix != ".mcap" and p not in recordings
    )
    taken = [out / p.relative_to(root) for p in (*recordings, *others)]
    taken = [p for p in taken if p.exists()]
    if taken:
        more = f" (and {len(taken) - 1} more)" if len(taken) > 1 else ""
        raise RecordingExistsError(
            f"{taken[0]}: already exists{more}; piflog never overwrites a file (give another "
            "--recover folder)"
        )
    result = FolderReport(root)
    done = 0
    for path in recordings:
        target = out / path.relative_to(root)
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            report, recovery = recover_recording(path, target, _folder_progress(progress, done))
        except NotARecordingError as exc:
            result.reports.append(_unreadable(path, exc))
            result.skipped.append(path)
        else:
            result.reports.append(report)
            result.recoveries.append(recovery)
        done += result.reports[-1].size
    for path in others:
        target = out / path.relative_to(root)
        target.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "rb") as source, open(target, "xb") as copy:
            shutil.copyfileobj(source, copy)
        shutil.copystat(path, target)
        result.copied.append(target)
    return result
