"""Reading recordings: :func:`open_dataset` over files, folders and globs.

::

    ds = open_dataset(["recordings/sweep-20261214T010203Z"])
    table = ds.trials()               # polars DataFrame, one row per complete trial
    for msg in ds.messages(table["file"][0], 1, topics=["/piflog/trial/contact_force"]):
        ...

The trial table is built from the small ``table`` chunks only, through the MCAP indexes: image
and bulk chunks are never read. A file without a summary (its writer was killed) is read by a
linear scan; what was lost at its tail is reported in :attr:`Dataset.warnings`. So is damage:
a damaged chunk (or message) is skipped with one warning naming the file, the byte offset and
the trials it held; every other trial reads as usual.
"""

from __future__ import annotations

import functools
import glob
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeAlias, TypeVar

import polars as pl
from google.protobuf.message import DecodeError
from google.protobuf.message import Message as ProtobufMessage
from mcap.records import Metadata
from mcap.summary import Summary

from piflog.errors import InputError, NotARecordingError
from piflog.model import OutcomeLabel
from piflog.recording import channels as ch
from piflog.recording import trialsummary
from piflog.recording.labels import SIDECAR_SUFFIX, Sidecar, read_sidecar, sidecar_path
from piflog.recording.mcapio import (
    Damage,
    DamageError,
    RawMessage,
    ReadStats,
    ScanReport,
    SummaryParts,
    UnreadableRecordingError,
    chunk_index_at,
    open_reader,
    read_attachment,
    read_summary_parts,
)
from piflog.recording.messages import (
    RECORD_BY_TOPIC,
    RECORD_TYPES,
    JsonRecord,
    OutcomeRecord,
    SessionRecord,
    TrialStartRecord,
    Undecodable,
)
from piflog.recording.recordcheck import read_metadata
from piflog.recording.session import SESSION_METADATA, session_from_copy
from piflog.recording.trialsummary import TRIAL_SCHEMA, TrialRow, trial_row
from piflog.recording.warnings import (
    DamageWarning,
    NotClosedWarning,
    NoTrialSummaryWarning,
    PiflogWarning,
    SessionCopyWarning,
    SidecarDamageWarning,
    TrialLeftOutWarning,
    UndecodableWarning,
    UnreadableFileWarning,
)
from piflog.recording.wire import protobuf_class

LABEL_SCHEMA: dict[str, pl.DataType | type[pl.DataType]] = {
    "file": pl.Utf8,
    "trial": pl.Int64,
    "d": pl.Int64,
    "note": pl.Utf8,
    "labelled_ns": pl.Int64,
}


#: A decoded message's content: piflog's record for its JSON channels
#: (:mod:`piflog.recording.messages`), the Foxglove protobuf message for the others, the
#: payload's bytes for a channel piflog does not know.
MessageData: TypeAlias = JsonRecord | ProtobufMessage | bytes


R = TypeVar("R", bound=JsonRecord)


@dataclass(frozen=True)
class DecodedMessage:
    """One message of a recording, decoded (:data:`MessageData`)."""

    topic: str
    schema: str
    log_time_ns: int
    trial: int
    data: MessageData

    @property
    def foxglove(self) -> Any:
        """``data`` as the Foxglove protobuf message it is (protobuf's classes are untyped
        here); a TypeError for a piflog record or raw bytes."""
        if isinstance(self.data, (*RECORD_TYPES, bytes)):
            raise TypeError(f"{self.topic} message is not a Foxglove protobuf message")
        return self.data


def _trials_text(numbers: list[int]) -> str:
    """ "trial 5", "trials 5-7", "trials 2, 5, 9"."""
    if len(numbers) == 1:
        return f"trial {numbers[0]}"
    if numbers == list(range(numbers[0], numbers[-1] + 1)):
        return f"trials {numbers[0]}-{numbers[-1]}"
    return "trials " + ", ".join(map(str, numbers))


@dataclass
class TrialPlacement:
    """Where a file's known trials lie in it: the byte offset of the chunk holding each trial's
    start (its table chunk, written when the trial ended, after all its other chunks) and each
    trial's time span. What a damaged byte range cost is read off it."""

    offsets: dict[int, int] = field(default_factory=dict)
    spans: dict[int, tuple[int, int | None]] = field(default_factory=dict)
    complete: set[int] = field(default_factory=set)

    def held(self, damage: Damage) -> tuple[list[int], bool]:
        """The trials whose messages ``damage`` held, and whether trials after them (not
        known to exist) may have been lost too (damage after the last known trial).

        By position: every chunk of trial N lies after trial N-1's table chunk and up to
        its own. Through an index the chunk's time span narrows it down to the trials it
        overlaps, or, when it overlaps none, to the trials not otherwise known (a lost table
        chunk)."""
        end = damage.offset + max(damage.length, 1)
        before = [t for t, off in self.offsets.items() if off < damage.offset]
        after = [t for t, off in self.offsets.items() if off >= end]
        first = max(before, default=0) + 1
        open_ended = not after
        candidates = list(range(first, min(after) + 1)) if after else [first]
        first_ns, last_ns = damage.start_ns, damage.end_ns
        if first_ns is None or last_ns is None:
            return candidates, open_ended
        overlapping = []
        for t in candidates:
            start_ns, end_ns = self.spans.get(t, (None, None))
            if (
                start_ns is not None
                and start_ns <= last_ns
                and (end_ns is None or first_ns <= end_ns)
            ):
                overlapping.append(t)
        if overlapping:
            return overlapping, False
        unknown = [t for t in candidates if t not in self.offsets]
        return unknown, open_ended and bool(unknown)

    def cost(self, damage: Damage) -> str:
        """What the damaged bytes cost, in words: the trials lost, and those kept in the trial
        table that lost some of their messages."""
        held, open_ended = self.held(damage)
        exact = damage.start_ns is not None
        lost = [t for t in held if t not in self.complete]
        kept = [t for t in held if t in self.complete]
        parts = []
        if ch.SESSION.topic in damage.topics:
            parts.append("the session record")
        if lost:
            parts.append(_trials_text(lost) + " and any after" * open_ended + " lost")
        if kept:
            whose = "its" if len(kept) == 1 else "their"
            miss = f"some of {whose} messages lost" if exact else f"may miss some of {whose} data"
            parts.append(f"{_trials_text(kept)} kept in the trial table, {miss}")
        return "; ".join(parts) if parts else "no trial's messages"


@dataclass
class RecordingIndex:
    """What the table channels of one file say: its session and its trials."""

    path: Path
    indexed: bool
    session: SessionRecord | None = None
    starts: dict[int, TrialStartRecord] = field(default_factory=dict)
    outcomes: dict[int, OutcomeRecord] = field(default_factory=dict)
    scan: ScanReport | None = None
    #: the file's intact summary (None: read linearly), kept for later reads of its trials:
    #: parsing it again was most of the time of reading one trial of a 2925-trial shard
    summary: Summary | None = field(default=None, repr=False)
    #: trial -> byte offset of the chunk holding its start record
    start_offsets: dict[int, int] = field(default_factory=dict, repr=False)
    #: the byte ranges skipped while reading the table channels
    damage: list[Damage] = field(default_factory=list)
    #: the session record came from its copy in the summary (the first chunk is damaged)
    session_from_copy: bool = False
    #: table messages that did not decode: (chunk offset, trial, problem)
    undecodable: list[tuple[int, int, str]] = field(default_factory=list)

    @functools.cached_property
    def placement(self) -> TrialPlacement:
        """Where the trials lie, for what damage costs (made when damage is met)."""
        spans: dict[int, tuple[int, int | None]] = {}
        for n, start in self.starts.items():
            outcome = self.outcomes.get(n)
            spans[n] = (start.start_ns, None if outcome is None else outcome.end_ns)
        complete = {n for n in self.starts if n in self.outcomes}
        return TrialPlacement(dict(self.start_offsets), spans, complete)

    @property
    def complete_trials(self) -> int:
        return sum(1 for n in self.starts if n in self.outcomes)

    @property
    def incomplete_trials(self) -> int:
        return len(self.starts) - self.complete_trials

    def damage_warning(self, damage: Damage) -> DamageWarning:
        """The warning for a skipped byte range of this file, with what it cost."""
        if damage.kind in ("magic", "summary"):
            return DamageWarning(self.path, damage)  # costs no trial: read on, or linearly
        return DamageWarning(self.path, damage, self.placement.cost(damage))


def decode(raw: RawMessage) -> MessageData:
    """Decode a message's payload: a piflog JSON channel's to its record, protobuf to its
    Foxglove message class. Raises :class:`Undecodable` when the payload does not decode."""
    if raw.message_encoding == "json":
        record_type = RECORD_BY_TOPIC.get(raw.topic)
        return raw.data if record_type is None else record_type.decode(raw.data)
    if raw.message_encoding == "protobuf":
        try:
            cls = protobuf_class(raw.schema_name)
        except NotARecordingError as exc:
            raise Undecodable(str(exc)) from None
        msg = cls()
        try:
            msg.ParseFromString(raw.data)
        except (DecodeError, ValueError, RuntimeError) as exc:
            problem = f"{raw.topic} message does not parse as {raw.schema_name} ({exc})"
            raise Undecodable(problem) from None
        return msg
    return raw.data


def read_index(path: Path, stats: ReadStats | None = None) -> RecordingIndex:
    """Read a file's table channels (session, trial starts, outcomes); ``stats`` counts the
    chunks an indexed read fetched. Damaged chunks are skipped (see ``damage``); raises
    :class:`NotARecordingError` when no piflog session record can be read."""
    session_topic, start_topic, outcome_topic = (
        ch.SESSION.topic,
        ch.TRIAL_START.topic,
        ch.OUTCOME.topic,
    )
    with open_reader(path) as rec:
        index = RecordingIndex(path=path, indexed=rec.indexed, summary=rec.summary)
        starts, outcomes, offsets = index.starts, index.outcomes, index.start_offsets
        for raw in rec.messages(ch.TABLE_TOPICS, stats=stats):
            topic = raw.topic
            try:
                if topic == start_topic:
                    start = TrialStartRecord.decode(raw.data)
                    starts[start.trial] = start
                    offsets[start.trial] = raw.chunk_offset
                elif topic == outcome_topic:
                    outcome = OutcomeRecord.decode(raw.data)
                    outcomes[outcome.trial] = outcome
                elif topic == session_topic and index.session is None:
                    index.session = SessionRecord.decode(raw.data)
            except Undecodable as exc:
                index.undecodable.append((raw.chunk_offset, raw.sequence, str(exc)))
        if index.session is None:
            copy = session_from_copy(rec.metadata(SESSION_METADATA))
            try:
                session = SessionRecord.decode(copy) if copy is not None else None
            except Undecodable:
                session = None
            if session is not None:
                index.session, index.session_from_copy = session, True
        index.damage = list(rec.damage)
        index.scan = rec.scan
    if index.session is None:
        raise _no_session(path, index)
    damaged = [d for d in index.damage if d.kind not in ("summary", "magic")]
    if damaged and not index.starts:
        raise UnreadableRecordingError(
            f"{path}: damaged beyond reading: no trial can be read (at byte "
            f"{damaged[0].offset}: {damaged[0].problem})"
        )
    return index


def _no_session(path: Path, index: RecordingIndex) -> NotARecordingError:
    """The error for a file without a readable session record: a labels sidecar, a damaged
    recording, or an MCAP file of some other program."""
    if path.name.endswith(SIDECAR_SUFFIX):
        recording = path.name.removesuffix(SIDECAR_SUFFIX) + ".mcap"
        return NotARecordingError(
            f"{path}: the labels of {recording} (a labels sidecar), not a recording; "
            f"give {path.with_name(recording)}"
        )
    damage = [d for d in index.damage if d.kind != "summary"]
    if not index.indexed and not damage and not index.undecodable:
        # not closed, and no session record in what was written: one being created
        return UnreadableRecordingError(
            f"{path}: no piflog session record yet (a recording being created, or one cut "
            "before its session record)"
        )
    if damage or index.undecodable:
        at = f"at byte {damage[0].offset}: {damage[0].problem}" if damage else "undecodable"
        return UnreadableRecordingError(
            f"{path}: damaged beyond reading: no piflog session record can be read ({at})"
        )
    return NotARecordingError(f"{path}: MCAP file without a piflog session record")


def torn_warning(index: RecordingIndex) -> NotClosedWarning | None:
    """The warning for a file whose writer was killed (read by linear scan, its torn tail
    dropped), or None for a closed file."""
    scan = index.scan
    if scan is None or scan.footer:
        return None
    return NotClosedWarning(
        index.path, index.complete_trials, index.incomplete_trials, scan.torn_bytes
    )


def file_warnings(index: RecordingIndex) -> list[PiflogWarning]:
    """Every warning about one file's table read: torn tail, damage, undecodable messages."""
    out: list[PiflogWarning] = [index.damage_warning(d) for d in index.damage]
    if index.session_from_copy:
        out.append(SessionCopyWarning(index.path))
    for offset, trial, problem in index.undecodable:
        damage = Damage(offset, 1, problem)
        what = "no trial's messages" if trial == 0 else index.placement.cost(damage)
        out.append(UndecodableWarning(index.path, offset, problem, what))
    torn = torn_warning(index)
    if torn:
        out.append(torn)
    return out


def expand_paths(paths: Iterable[str | Path]) -> list[Path]:
    """Files, folders (their ``*.mcap``, recursively, without label sidecars) and globs."""
    out: list[Path] = []
    for item in paths:
        text = str(item)
        matches = sorted(glob.glob(text, recursive=True)) if glob.has_magic(text) else [text]
        if glob.has_magic(text):  # a glob like *.mcap also matches the label sidecars
            matches = [m for m in matches if not m.endswith(SIDECAR_SUFFIX)]
        if not matches:
            raise InputError(f"{text}: no file matches (expected .mcap recordings or a folder)")
        for match in matches:
            p = Path(match)
            if p.is_dir():
                found = sorted(f for f in p.rglob("*.mcap") if not f.name.endswith(SIDECAR_SUFFIX))
                if not found:
                    raise InputError(f"{p}: folder holds no .mcap recording")
                out.extend(found)
            elif p.exists():
                out.append(p)
            else:
                raise InputError(f"{p}: no such file or folder")
    unique: dict[Path, None] = {}
    for p in out:
        unique.setdefault(p.resolve(), None)
    return list(unique)


@dataclass(frozen=True)
class RecordedTrials:
    """A closed file's trial summary (:mod:`~piflog.recording.trialsummary`): its session
    record, one row a trial (:data:`~piflog.recording.trialsummary.SUMMARY_SCHEMA`) and its
    summary section without the chunk indexes; read without touching a chunk."""

    path: Path
    session: SessionRecord
    rows: pl.DataFrame
    parts: SummaryParts


def read_recorded(path: Path) -> RecordedTrials | NoTrialSummaryWarning | None:
    """The trial summary of ``path``; a warning when the file is closed but has none that can
    be used (made before piflog wrote it, or damaged); None when the file has no intact
    summary section at all (not closed, or damaged there: its usual read says what)."""
    parts = read_summary_parts(path)
    if parts is None:
        return None
    summary = parts.summary
    index = next((a for a in summary.attachment_indexes if a.name == trialsummary.ATTACHMENT), None)
    if index is None:
        return NoTrialSummaryWarning(
            path, "recorded without a trial summary (made before piflog wrote one)"
        )
    try:
        rows = trialsummary.decode(read_attachment(path, index), index.offset)
    except DamageError as exc:
        return NoTrialSummaryWarning(path, f"trial summary damaged at byte {index.offset} ({exc})")
    copy = next((m for m in summary.metadata_indexes if m.name == SESSION_METADATA), None)
    found = None if copy is None else read_metadata(path, copy.offset, copy.length)
    payload = session_from_copy(dict(found.metadata) if isinstance(found, Metadata) else None)
    try:
        session = None if payload is None else SessionRecord.decode(payload)
    except Undecodable:
        session = None
    if session is None:
        return NoTrialSummaryWarning(path, "session copy missing or damaged")
    return RecordedTrials(path, session, rows, parts)


#: The trial table's columns for a file read from its summary: the recording's own, then where
#: it is and no labels yet (the sidecar's are joined on).
def _table_from_summary(recorded: RecordedTrials) -> pl.DataFrame:
    return recorded.rows.with_columns(
        pl.lit(str(recorded.path)).alias("file"),
        pl.lit(None, pl.Int64).alias("label_d"),
        pl.lit(0, pl.Int64).alias("labels"),
        pl.lit("").alias("label_note"),
    ).select(list(TRIAL_SCHEMA))


class Dataset:
    """A set of recording files read as one. Made by :func:`open_dataset`.

    ``summaries``: read each closed file's trial table from its trial summary (the default);
    False reads every file from its messages, as files without one are read."""

    def __init__(self, files: list[Path], *, summaries: bool = True) -> None:
        self.files = tuple(files)
        self.summaries = summaries
        self._recorded: dict[Path, RecordedTrials | None] = {}
        #: torn tails, damaged chunks skipped (with the trials they held), damaged label
        #: sidecars, ... (each once); reads of trials add to it as they meet damage
        self.warnings: list[PiflogWarning] = []
        #: chunks and bytes the indexed reads of the trial table fetched (images: none)
        self.read_stats = ReadStats()
        self._indexes: dict[Path, RecordingIndex] = {}
        self._warned: set[str] = set()
        self._sidecars: dict[Path, Sidecar] = {}

    def _warn(self, warning: PiflogWarning) -> None:
        if warning.text not in self._warned:
            self._warned.add(warning.text)
            self.warnings.append(warning)

    def index(self, file: str | Path) -> RecordingIndex:
        """What the table channels of ``file`` (one of :attr:`files`) say; read once."""
        known = self._indexes.get(file) if isinstance(file, Path) else None
        if known is not None:
            return known
        path = Path(file).resolve()
        if path not in self._indexes:
            idx = read_index(path, self.read_stats)
            for warning in file_warnings(idx):
                self._warn(warning)
            self._indexes[path] = idx
        return self._indexes[path]

    def recorded(self, file: str | Path) -> RecordedTrials | None:
        """The trial summary of ``file`` (read once), or None: the file is read from its
        messages (a warning says why when it is closed but has no usable summary)."""
        path = Path(file).resolve()
        if not self.summaries:
            return None
        if path not in self._recorded:
            found = read_recorded(path)
            if isinstance(found, NoTrialSummaryWarning):
                self._warn(found)
                found = None
            self._recorded[path] = found
        return self._recorded[path]

    def session(self, file: str | Path) -> SessionRecord:
        """The session record of ``file``."""
        recorded = self.recorded(file)
        if recorded is not None:
            return recorded.session
        session = self.index(file).session
        assert session is not None  # read_index raises without one
        return session

    def sessions(self) -> list[SessionRecord]:
        """The session record of each distinct session, in file order."""
        seen: dict[str, SessionRecord] = {}
        for f in self.files:
            session = self.session(f)
            seen.setdefault(session.session_id, session)
        return list(seen.values())

    def sidecar(self, file: str | Path) -> Sidecar:
        """The labels sidecar of ``file`` as read (once); a damaged one adds a warning."""
        path = Path(file).resolve()
        if path not in self._sidecars:
            sidecar = read_sidecar(sidecar_path(path))
            if sidecar.damage is not None:
                self._warn(SidecarDamageWarning(sidecar.path, sidecar.damage))
            self._sidecars[path] = sidecar
        return self._sidecars[path]

    def labels(self) -> pl.DataFrame:
        """Every label ever given (the history), oldest first, from the sidecar files."""
        rows: list[TrialRow] = []
        for f in self.files:
            for label in self.sidecar(f).labels:
                rows.append(
                    {
                        "file": str(f),
                        "trial": label.trial,
                        "d": label.d,
                        "note": label.note,
                        "labelled_ns": label.labelled_ns,
                    }
                )
        return pl.DataFrame(rows, schema=LABEL_SCHEMA).sort(["file", "trial", "labelled_ns"])

    def trials(self, *, include_incomplete: bool = False) -> pl.DataFrame:
        """One row per complete trial (see :data:`TRIAL_SCHEMA`).

        A label shows in ``label_d`` (the latest), ``label_note`` and ``labels`` (how many).
        For a real trial the latest label also decides ``d`` and ``success``; a simulated
        trial keeps the simulator's verdict there (``d_recorded`` is the recorded d either
        way). A trial of a session that appears in several files (a resumed sweep) appears
        once: the first complete copy in file order. With ``include_incomplete``, trials that
        never completed anywhere are added with ``complete`` false.
        """
        frames = []
        for order, f in enumerate(self.files):
            recorded = self.recorded(f)
            frame = self._message_rows(f) if recorded is None else _table_from_summary(recorded)
            frames.append(frame.sort("trial").with_columns(pl.lit(order).alias("_order")))
        table = (
            pl.concat(frames)
            if frames
            else pl.DataFrame(schema={**TRIAL_SCHEMA, "_order": pl.Int32})
        )
        table = _with_labels(table.sort("_order", "trial", maintain_order=True), self.labels())
        complete = table.filter(pl.col("complete")).unique(
            ["session", "key"], keep="first", maintain_order=True
        )
        if include_incomplete:
            never = table.filter(~pl.col("complete")).join(
                complete.select("session", "key"),
                on=["session", "key"],
                how="anti",
                nulls_equal=True,
            )
            complete = pl.concat([complete, never])
        return complete.drop("_order").sort(["file", "trial"])

    def _message_rows(self, file: Path) -> pl.DataFrame:
        """The trial table's rows of ``file`` built from its start and outcome messages (a file
        without a trial summary), no labels yet."""
        idx = self.index(file)
        session = idx.session
        assert session is not None
        path = str(idx.path)
        rows = [
            trial_row(path, session, number, start, idx.outcomes.get(number))
            for number, start in sorted(idx.starts.items())
        ]
        try:
            return pl.DataFrame(rows, schema=TRIAL_SCHEMA)
        except (pl.exceptions.PolarsError, TypeError, ValueError, OverflowError):
            return pl.DataFrame(self._rows_that_fit(rows), schema=TRIAL_SCHEMA)

    def _rows_that_fit(self, rows: list[TrialRow]) -> list[TrialRow]:
        """The rows whose values fit the trial table's types; a warning for each other one (a
        record that decodes as JSON but holds values of the wrong type)."""
        out = []
        for row in rows:
            try:
                pl.DataFrame([row], schema=TRIAL_SCHEMA)
            except (pl.exceptions.PolarsError, TypeError, ValueError, OverflowError):
                self._warn(TrialLeftOutWarning(Path(row["file"]), row["trial"]))
                continue
            out.append(row)
        return out

    def trial_index(
        self, file: str | Path, trial: int
    ) -> tuple[TrialStartRecord, OutcomeRecord | None]:
        """The start and outcome records of trial ``trial`` (1-based) of ``file``."""
        idx = self.index(file)
        if trial not in idx.starts:
            known = sorted(idx.starts)
            span = f"1..{known[-1]}" if known else "none"
            raise InputError(f"{file}: no trial {trial} (the recording has trials {span})")
        return idx.starts[trial], idx.outcomes.get(trial)

    def _span(self, file: str | Path, trial: int) -> tuple[int, int | None]:
        """[start, end) of trial ``trial``'s log times (end None: it has no outcome)."""
        recorded = self.recorded(file)
        if recorded is None:
            start, outcome = self.trial_index(file, trial)
            return start.start_ns, None if outcome is None else outcome.end_ns + 1
        found = recorded.rows.filter(pl.col("trial") == trial).select("start_ns", "end_ns").rows()
        if not found:
            known = recorded.rows["trial"]
            span = f"1..{max(known.to_list())}" if len(known) else "none"
            raise InputError(f"{file}: no trial {trial} (the recording has trials {span})")
        start_ns, end_ns = found[0]
        return start_ns, None if end_ns is None else end_ns + 1

    def raw_messages(
        self,
        file: str | Path,
        topics: Iterable[str] | None = None,
        *,
        start_ns: int | None = None,
        end_ns: int | None = None,
        log_time_order: bool = False,
    ) -> Iterator[RawMessage]:
        """The raw messages of ``file`` on ``topics`` in ``[start_ns, end_ns)``, undecoded:
        through the indexes (only the chunks holding them), else by the linear scan. A
        damaged chunk is skipped with a warning naming the trials it held."""
        idx = self.index(file)
        with open_reader(idx.path, summary=idx.summary) as rec:
            try:
                yield from rec.messages(
                    topics, start_ns=start_ns, end_ns=end_ns, log_time_order=log_time_order
                )
            finally:
                for damage in rec.damage:
                    self._warn(idx.damage_warning(damage))

    def trial_raw_messages(
        self, file: str | Path, trials: Iterable[int], topics: Iterable[str]
    ) -> Iterator[RawMessage]:
        """The raw messages of ``trials`` of ``file`` on the bulk channels ``topics``, in file
        order, undecoded: only their chunks are read. Through the trial summary's chunk
        offsets when the file has one (the summary's chunk indexes are not read), else as
        :meth:`raw_messages` reads."""
        wanted = set(trials)
        recorded = self.recorded(file)
        if recorded is None:
            for raw in self.raw_messages(file, topics):
                if raw.sequence in wanted:
                    yield raw
            return
        rows = recorded.rows.filter(pl.col("trial").is_in(list(wanted)))
        offsets = sorted({int(o) for text in rows["chunks"] if text for o in text.split()})
        summary = recorded.parts.summary
        ids = list(summary.channels)
        with open(recorded.path, "rb") as stream:
            indexes = [chunk_index_at(stream, offset, ids) for offset in offsets]
        part = Summary()
        part.schemas, part.channels = summary.schemas, summary.channels
        part.chunk_indexes = indexes
        with open_reader(recorded.path, summary=part) as rec:
            try:
                for raw in rec.messages(topics):
                    if raw.sequence in wanted:
                        yield raw
            finally:
                for damage in rec.damage:
                    self._warn(DamageWarning(recorded.path, damage, "some messages lost"))

    def messages(
        self, file: str | Path, trial: int, topics: Iterable[str] | None = None
    ) -> Iterator[DecodedMessage]:
        """One trial's messages in time order, decoded. Reads only the chunks that overlap the
        trial's time span and hold the topics asked for. Trial 0 gives the messages logged
        outside any trial (the session record, the camera calibration). A damaged chunk or
        an undecodable message is skipped with a warning (:attr:`warnings`)."""
        start_ns, end_ns = (None, None) if trial == 0 else self._span(file, trial)
        idx = self.index(file)
        raws = self.raw_messages(
            idx.path, topics, start_ns=start_ns, end_ns=end_ns, log_time_order=True
        )
        for raw in raws:
            if raw.sequence != trial:
                continue
            try:
                data = decode(raw)
            except Undecodable as exc:
                what = f"trial {trial}" if trial else "outside any trial"
                offset = raw.chunk_offset
                self._warn(UndecodableWarning(idx.path, offset, str(exc), what, "message(s)"))
                continue
            yield DecodedMessage(raw.topic, raw.schema_name, raw.log_time, raw.sequence, data)

    def records(self, file: str | Path, trial: int, record_type: type[R]) -> Iterator[R]:
        """One trial's records of one JSON channel (``record_type``'s), in time order: as
        :meth:`messages` reads them, typed."""
        for msg in self.messages(file, trial, [record_type.CHANNEL.topic]):
            if isinstance(msg.data, record_type):
                yield msg.data


def _with_labels(table: pl.DataFrame, labels: pl.DataFrame) -> pl.DataFrame:
    """``table`` with the latest label of each trial (``labels``: the history, oldest first) in
    ``label_d``, ``label_note`` and ``labels`` (how many); a real trial's ``d`` and ``success``
    follow its latest label, a simulated trial keeps the simulator's verdict."""
    if labels.is_empty():
        return table
    latest = labels.group_by("file", "trial", maintain_order=True).agg(
        pl.col("d").last().alias("_d"),
        pl.col("note").last().alias("_note"),
        pl.len().cast(pl.Int64).alias("_labels"),
    )
    labelled = pl.col("_d").is_not_null()
    relabel = labelled & (pl.col("source") != "sim")
    return (
        table.join(latest, on=["file", "trial"], how="left", maintain_order="left")
        .with_columns(
            pl.when(labelled).then(pl.col("_d")).otherwise(pl.col("label_d")).alias("label_d"),
            pl.when(labelled)
            .then(pl.col("_note"))
            .otherwise(pl.col("label_note"))
            .alias("label_note"),
            pl.when(labelled).then(pl.col("_labels")).otherwise(pl.col("labels")).alias("labels"),
            pl.when(relabel).then(pl.col("_d")).otherwise(pl.col("d")).alias("d"),
            pl.when(relabel)
            .then(pl.col("_d") >= int(OutcomeLabel.SUCCESS_BIG_FORCE))
            .otherwise(pl.col("success"))
            .alias("success"),
        )
        .drop("_d", "_note", "_labels")
    )


def open_dataset(paths: Iterable[str | Path] | str | Path, *, summaries: bool = True) -> Dataset:
    """Open recordings: files, folders (every ``*.mcap`` below, label sidecars aside) and globs.
    ``summaries``: see :class:`Dataset`.

    Raises :class:`InputError` when nothing matches, and :class:`NotARecordingError` (an
    ``InputError``) when a file is not a piflog MCAP recording. A file damaged beyond reading
    is left out with a warning when others can be read; when none can, that is the error.
    """
    if isinstance(paths, str | Path):
        paths = [paths]
    files = expand_paths(paths)
    if not files:
        raise InputError("no recordings given")
    probe = Dataset(files, summaries=summaries)
    unreadable: list[tuple[UnreadableRecordingError, Path]] = []
    for f in files:
        try:
            if probe.recorded(f) is None:
                probe.index(f)  # fail early on a bad file, collect warnings
        except UnreadableRecordingError as exc:
            unreadable.append((exc, f))
    if not unreadable:
        return probe
    if len(unreadable) == len(files):
        raise unreadable[0][0]
    readable = [f for f in files if f in probe._indexes or probe._recorded.get(f) is not None]
    dataset = Dataset(readable, summaries=summaries)
    dataset._indexes = probe._indexes
    dataset._recorded = probe._recorded
    dataset.read_stats = probe.read_stats
    for warning in probe.warnings:
        dataset._warn(warning)
    for error, path in unreadable:
        dataset._warn(UnreadableFileWarning(path, str(error).removeprefix(f"{path}: ")))
    return dataset
