"""Checking recordings: the data behind ``piflog doctor``.

:func:`check_recording` looks at the file's magic, its summary and indexes, the CRC of every
chunk, and every JSON message against the JSON Schema registered for its channel (protobuf
messages must parse). A closed file is checked chunk by chunk through its chunk indexes, so one
bad chunk does not hide the ones after it; a file without a summary is scanned linearly up to
its torn tail.

Repairing is :mod:`piflog.recording.recover`; a folder of recordings,
:mod:`piflog.recording.folders`.
"""

from __future__ import annotations

import functools
import json
import os
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jsonschema
from google.protobuf.message import DecodeError
from mcap.records import Channel, McapRecord, Message, Metadata, Schema
from mcap.summary import Summary

from piflog.errors import InputError
from piflog.recording import channels as ch
from piflog.recording import recordcheck, trialcolumns, trialsummary
from piflog.recording.index import TrialPlacement
from piflog.recording.mcap.chunks import ChunkRead
from piflog.recording.mcap.damage import Damage, DamageError
from piflog.recording.mcap.reader import RecordingReader
from piflog.recording.mcap.records import check_magic
from piflog.recording.mcap.summary import read_attachment
from piflog.recording.messages import SessionRecord, Undecodable
from piflog.recording.recordcheck import NO_TRIAL_LOST, Counted, Problem
from piflog.recording.recordfile import open_reader
from piflog.recording.session import SESSION_METADATA, session_from_copy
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
    items = cls.VALIDATORS.get("items")
    if items is None:
        return cls(schema)
    return jsonschema.validators.extend(cls, {"items": _series_first(items)})(schema)


#: A jsonschema keyword: (validator, the keyword's value, the instance, the schema) -> errors
_Keyword = Callable[
    [jsonschema.protocols.Validator, Any, Any, Any], Iterator[jsonschema.ValidationError]
]

#: What an item schema may say for :func:`_plain_numbers` to check its list in one pass
_NUMBER_ITEM_KEYWORDS = frozenset({"type", "minimum", "description"})


def _series_first(items: _Keyword) -> _Keyword:
    """The ``items`` keyword with a fast path for lists of plain numbers: jsonschema validates
    each item through a validator of its own, which cost 94 % of doctor's time on the force
    and wrench series. Only a list found valid takes the fast path; any other goes the
    keyword's own way, so the verdicts and the error messages are jsonschema's."""

    def series_items(
        validator: jsonschema.protocols.Validator, item: Any, instance: Any, schema: Any
    ) -> Iterator[jsonschema.ValidationError]:
        if type(instance) is list and _plain_numbers(item, instance):
            return
        yield from items(validator, item, instance, schema)

    return series_items


def _plain_numbers(item: Any, values: list[Any]) -> bool:
    """True when every value is valid under ``item``, an item schema of a type ``number`` or
    ``integer`` and at most a ``minimum``; False when a value is not or the schema says more."""
    if type(item) is not dict or not item.keys() <= _NUMBER_ITEM_KEYWORDS:
        return False
    kind, low = item.get("type"), item.get("minimum")
    if kind == "number":
        plain = all(type(v) is float or type(v) is int for v in values)
    elif kind == "integer":  # 1.0 is an integer to JSON Schema
        plain = all(type(v) is int or (type(v) is float and v.is_integer()) for v in values)
    else:
        return False
    if not plain:
        return False
    if low is None:
        return True
    return type(low) in (int, float) and all(v >= low for v in values)


class MessageChecker:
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


class Walk:
    """Runs the check once, handing each intact chunk to ``on_chunk`` (for recovery) with the
    messages in it that are intact."""

    def __init__(
        self, path: Path, report: DoctorReport, checker: MessageChecker, progress: Progress | None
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
            layout = recordcheck.summary_section(self.path)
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
            (a for a in summary.attachment_indexes if a.name == trialcolumns.ATTACHMENT), None
        )
        if index is None:
            return []
        where = f"trial summary at byte {index.offset}"
        try:
            data = read_attachment(self.path, index)
            recorded = trialsummary.frame(trialcolumns.decode(data, index.offset))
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
    Walk(path, report, MessageChecker(report), progress).run()
    return report
