"""Reading recordings: :func:`open_dataset` over files, folders and globs.

::

    ds = open_dataset(["recordings/sweep-20261214T010203Z"])
    table = ds.trials()               # polars DataFrame, one row per complete trial
    for msg in ds.messages(table["file"][0], 1, topics=["/piflog/trial/contact_force"]):
        ...

The trial table of a closed file is read from its trial summary (an attachment indexed in the
summary: no chunk is read); of a file without one (made before piflog wrote it, or damaged
there), from the small ``table`` chunks only, through the MCAP indexes: image and bulk chunks
are never read. A file without a summary (its writer was killed) is read by a linear scan;
what was lost at its tail is reported in :attr:`Dataset.warnings`. So is damage: a damaged
chunk (or message) is skipped with one warning naming the file, the byte offset and the trials
it held; every other trial reads as usual.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeAlias, TypeVar

import polars as pl
from google.protobuf.message import DecodeError
from google.protobuf.message import Message as ProtobufMessage
from mcap.summary import Summary

from piflog.errors import InputError, NotARecordingError
from piflog.model import OutcomeLabel
from piflog.recording import channels as ch
from piflog.recording import trialcolumns
from piflog.recording.index import (
    RecordedTrials,
    RecordingIndex,
    file_warnings,
    no_trial,
    read_index,
    read_recorded,
)
from piflog.recording.mcap.chunks import chunk_index_at
from piflog.recording.mcap.damage import Damage, DamageError, UnreadableRecordingError
from piflog.recording.mcap.reader import RawMessage, ReadStats
from piflog.recording.messages import (
    RECORD_BY_TOPIC,
    RECORD_TYPES,
    JsonRecord,
    OutcomeRecord,
    SessionRecord,
    TrialStartRecord,
    Undecodable,
)
from piflog.recording.paths import expand_paths
from piflog.recording.recordfile import open_reader
from piflog.recording.sidecar import Sidecar, read_sidecar, sidecar_path
from piflog.recording.trialsummary import TRIAL_SCHEMA, TrialRow, trial_row
from piflog.recording.warnings import (
    DamageWarning,
    NoTrialSummaryWarning,
    PiflogWarning,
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
        #: a closed file's whole summary (its chunk indexes), read when a trial's messages are
        #: first asked for: its trial table needed none of it
        self._summaries: dict[Path, Summary | None] = {}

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
        """The start and outcome records of trial ``trial`` (1-based) of ``file``: for a file
        with a trial summary, read from the trial's own table chunk, else from the file's
        index (every table chunk)."""
        if self.recorded(file) is not None:
            start_ns, end_ns = self._span(file, trial)  # an unknown trial raises here
            found = self._trial_records(file, trial, start_ns, end_ns)
            if found is not None:
                return found
        idx = self.index(file)
        if trial not in idx.starts:
            raise no_trial(file, trial, idx.starts)
        return idx.starts[trial], idx.outcomes.get(trial)

    def _trial_records(
        self, file: str | Path, trial: int, start_ns: int, end_ns: int | None
    ) -> tuple[TrialStartRecord, OutcomeRecord | None] | None:
        """Trial ``trial``'s start and outcome records from the chunks of its time span; None
        when its start is not there or does not decode (the index then says what is wrong)."""
        topics = [ch.TRIAL_START.topic, ch.OUTCOME.topic]
        start, outcome = None, None
        try:
            for raw in self.raw_messages(file, topics, start_ns=start_ns, end_ns=end_ns):
                if raw.sequence != trial:
                    continue
                if raw.topic == ch.TRIAL_START.topic:
                    start = TrialStartRecord.decode(raw.data)
                else:
                    outcome = OutcomeRecord.decode(raw.data)
        except Undecodable:
            return None
        return None if start is None else (start, outcome)

    def _span(self, file: str | Path, trial: int) -> tuple[int, int | None]:
        """[start, end) of trial ``trial``'s log times (end None: it has no outcome)."""
        recorded = self.recorded(file)
        if recorded is None:
            start, outcome = self.trial_index(file, trial)
            return start.start_ns, None if outcome is None else outcome.end_ns + 1
        found = recorded.rows.filter(pl.col("trial") == trial).select("start_ns", "end_ns").rows()
        if not found:
            raise no_trial(file, trial, recorded.rows["trial"].to_list())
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
        path = Path(file).resolve()
        # a file read through its trial summary: its index is not read, its whole summary once
        summarised = self.recorded(path) is not None
        summary = self._summaries.get(path) if summarised else self.index(path).summary
        with open_reader(path, summary=summary) as rec:
            if summarised:
                self._summaries[path] = rec.summary
            try:
                yield from rec.messages(
                    topics, start_ns=start_ns, end_ns=end_ns, log_time_order=log_time_order
                )
            finally:
                for damage in rec.damage:  # what it cost: the index places the trials
                    self._warn(self.index(path).damage_warning(damage))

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
        offsets = trialcolumns.chunk_offsets(rows["chunks"])
        summary = recorded.parts.summary
        ids = list(summary.channels)
        indexes = []
        with open(recorded.path, "rb") as stream:
            for offset in offsets:
                try:
                    indexes.append(chunk_index_at(stream, offset, ids))
                except DamageError as exc:  # its trials' messages are lost, no other
                    damage = Damage.of(exc, offset, 0, "chunk")
                    self._warn(DamageWarning(recorded.path, damage, "some messages lost"))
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
        path = Path(file).resolve()
        raws = self.raw_messages(
            path, topics, start_ns=start_ns, end_ns=end_ns, log_time_order=True
        )
        for raw in raws:
            if raw.sequence != trial:
                continue
            try:
                data = decode(raw)
            except Undecodable as exc:
                what = f"trial {trial}" if trial else "outside any trial"
                offset = raw.chunk_offset
                self._warn(UndecodableWarning(path, offset, str(exc), what, "message(s)"))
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
