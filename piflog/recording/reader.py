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
from mcap.summary import Summary

from piflog.errors import InputError, NotARecordingError
from piflog.model import OutcomeLabel
from piflog.recording import channels as ch
from piflog.recording.labels import SIDECAR_SUFFIX, Sidecar, read_sidecar, sidecar_path
from piflog.recording.mcapio import (
    Damage,
    RawMessage,
    ReadStats,
    ScanReport,
    UnreadableRecordingError,
    open_reader,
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
from piflog.recording.session import SESSION_METADATA, session_from_copy
from piflog.recording.warnings import (
    DamageWarning,
    NotClosedWarning,
    PiflogWarning,
    SessionCopyWarning,
    SidecarDamageWarning,
    TrialLeftOutWarning,
    UndecodableWarning,
    UnreadableFileWarning,
)
from piflog.recording.wire import protobuf_class

_NOISE_BODIES = ("crate", "bottle")
_NOISE_FIELDS = (
    ("pos_axis", pl.Utf8),
    ("pos_mm", pl.Float64),
    ("rot_axis", pl.Utf8),
    ("rot_deg", pl.Float64),
)

#: The trial table's columns and types (also the columns of ``trials.parquet``).
TRIAL_SCHEMA: dict[str, pl.DataType | type[pl.DataType]] = {
    "file": pl.Utf8,
    "session": pl.Utf8,
    "source": pl.Utf8,
    "trial": pl.Int64,
    "key": pl.Utf8,
    "x_mm": pl.Float64,
    "phi_deg": pl.Float64,
    "rep": pl.Int64,
    "seed": pl.Int64,
    "blind": pl.Boolean,
    "complete": pl.Boolean,
    "success": pl.Boolean,
    "d": pl.Int64,
    "d_recorded": pl.Int64,
    "d_suggested": pl.Int64,
    "label_d": pl.Int64,
    "labels": pl.Int64,
    "label_note": pl.Utf8,
    "max_hole_force_n": pl.Float64,
    "max_crate_force_n": pl.Float64,
    "max_contact_force_n": pl.Float64,
    "crate_disp_mm": pl.Float64,
    "crate_rot_deg": pl.Float64,
    "reason": pl.Utf8,
    "start_ns": pl.Int64,
    "end_ns": pl.Int64,
    **{f"{body}_noise_{name}": dtype for body in _NOISE_BODIES for name, dtype in _NOISE_FIELDS},
}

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

#: A row of the trial table as polars takes it (:data:`TRIAL_SCHEMA`'s columns).
TrialRow: TypeAlias = dict[str, Any]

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


class Dataset:
    """A set of recording files read as one. Made by :func:`open_dataset`."""

    def __init__(self, files: list[Path]) -> None:
        self.files = tuple(files)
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

    def sessions(self) -> list[SessionRecord]:
        """The session record of each distinct session, in file order."""
        seen: dict[str, SessionRecord] = {}
        for f in self.files:
            session = self.index(f).session
            assert session is not None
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
        latest = _latest_labels(self.labels())
        complete: dict[tuple[str, str], TrialRow] = {}
        incomplete: list[TrialRow] = []
        for f in self.files:
            idx = self.index(f)
            session = idx.session
            assert session is not None
            file = str(idx.path)
            for number, start in sorted(idx.starts.items()):
                row = _trial_row(file, session, number, start, idx.outcomes.get(number))
                label = latest.get((str(idx.path), number))
                if label is not None:
                    row["label_d"], row["label_note"], row["labels"] = label
                    if row["source"] != "sim":  # the simulator's verdict stays its own
                        row["d"] = label[0]
                        row["success"] = OutcomeLabel(label[0]).is_success
                identity = (row["session"], row["key"])
                if row["complete"]:
                    complete.setdefault(identity, row)
                else:
                    incomplete.append(row)
        rows = list(complete.values())
        if include_incomplete:
            rows += [r for r in incomplete if (r["session"], r["key"]) not in complete]
        try:
            table = pl.DataFrame(rows, schema=TRIAL_SCHEMA)
        except (pl.exceptions.PolarsError, TypeError, ValueError, OverflowError):
            table = pl.DataFrame(self._rows_that_fit(rows), schema=TRIAL_SCHEMA)
        return table.sort(["file", "trial"])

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

    def messages(
        self, file: str | Path, trial: int, topics: Iterable[str] | None = None
    ) -> Iterator[DecodedMessage]:
        """One trial's messages in time order, decoded. Reads only the chunks that overlap the
        trial's time span and hold the topics asked for. Trial 0 gives the messages logged
        outside any trial (the session record, the camera calibration). A damaged chunk or
        an undecodable message is skipped with a warning (:attr:`warnings`)."""
        if trial == 0:
            start_ns, end_ns = None, None
        else:
            start, outcome = self.trial_index(file, trial)
            start_ns = start.start_ns
            end_ns = None if outcome is None else outcome.end_ns + 1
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


def _latest_labels(labels: pl.DataFrame) -> dict[tuple[str, int], tuple[int, str, int]]:
    """(file, trial) -> (d, note, number of labels) of the latest label."""
    out: dict[tuple[str, int], tuple[int, str, int]] = {}
    counts: dict[tuple[str, int], int] = {}
    for row in labels.iter_rows(named=True):  # sorted oldest first: the last one wins
        k = (row["file"], row["trial"])
        counts[k] = counts.get(k, 0) + 1
        out[k] = (row["d"], row["note"], counts[k])
    return out


def _trial_row(
    file: str,
    session: SessionRecord,
    number: int,
    start: TrialStartRecord,
    outcome: OutcomeRecord | None,
) -> TrialRow:
    """A trial's row of the trial table: its start, its outcome (None: incomplete) and its
    file's session record."""
    row: TrialRow = {
        "file": file,
        "session": session.session_id,
        "source": session.source,
        "trial": number,
        "key": start.key,
        "x_mm": float(start.x_mm),
        "phi_deg": float(start.phi_deg),
        "rep": start.rep,
        "seed": start.seed,
        "blind": start.blind,
        "complete": outcome is not None,
    }
    if outcome is None:
        row.update(_NO_OUTCOME)
    else:
        row.update(
            success=outcome.success,
            d=outcome.d,
            d_recorded=outcome.d,
            d_suggested=outcome.d_suggested,
            label_d=None,
            labels=0,
            label_note="",
            max_hole_force_n=outcome.max_hole_force_n,
            max_crate_force_n=outcome.max_crate_force_n,
            max_contact_force_n=outcome.max_contact_force_n,
            crate_disp_mm=outcome.crate_disp_mm,
            crate_rot_deg=outcome.crate_rot_deg,
            reason=outcome.reason,
        )
    row["start_ns"] = start.start_ns
    row["end_ns"] = None if outcome is None else outcome.end_ns
    noise = start.perturbation
    if noise is None:
        row.update(_NO_NOISE)
    else:
        for body, values in (("crate", noise.crate), ("bottle", noise.bottle)):
            row[f"{body}_noise_pos_axis"] = values.pos_axis
            row[f"{body}_noise_pos_mm"] = values.pos_mm
            row[f"{body}_noise_rot_axis"] = values.rot_axis
            row[f"{body}_noise_rot_deg"] = values.rot_deg
    return row


#: the columns of an incomplete trial's row that its outcome would fill
_NO_OUTCOME: TrialRow = {
    "success": None,
    "d": None,
    "d_recorded": None,
    "d_suggested": None,
    "label_d": None,
    "labels": 0,
    "label_note": "",
    "max_hole_force_n": None,
    "max_crate_force_n": None,
    "max_contact_force_n": None,
    "crate_disp_mm": None,
    "crate_rot_deg": None,
    "reason": "",
}
_NO_NOISE: TrialRow = {
    f"{body}_noise_{name}": None for body in _NOISE_BODIES for name, _ in _NOISE_FIELDS
}


def open_dataset(paths: Iterable[str | Path] | str | Path) -> Dataset:
    """Open recordings: files, folders (every ``*.mcap`` below, label sidecars aside) and globs.

    Raises :class:`InputError` when nothing matches, and :class:`NotARecordingError` (an
    ``InputError``) when a file is not a piflog MCAP recording. A file damaged beyond reading
    is left out with a warning when others can be read; when none can, that is the error.
    """
    if isinstance(paths, str | Path):
        paths = [paths]
    files = expand_paths(paths)
    if not files:
        raise InputError("no recordings given")
    probe = Dataset(files)
    unreadable: list[tuple[UnreadableRecordingError, Path]] = []
    for f in files:
        try:
            probe.index(f)  # fail early on a bad file, collect warnings
        except UnreadableRecordingError as exc:
            unreadable.append((exc, f))
    if not unreadable:
        return probe
    if len(unreadable) == len(files):
        raise unreadable[0][0]
    dataset = Dataset([f for f in files if f in probe._indexes])
    dataset._indexes = probe._indexes
    dataset.read_stats = probe.read_stats
    for warning in probe.warnings:
        dataset._warn(warning)
    for error, path in unreadable:
        dataset._warn(UnreadableFileWarning(path, str(error).removeprefix(f"{path}: ")))
    return dataset
