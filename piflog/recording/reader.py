"""Reading recordings: :func:`open_dataset` over files, folders and globs.

::

    ds = open_dataset(["recordings/sweep-20261214T010203Z"])
    table = ds.trials()               # polars DataFrame, one row per complete trial
    for msg in ds.messages(table["file"][0], 1, topics=["/piflog/trial/contact_force"]):
        ...

The trial table is built from the small ``table`` chunks only, through the MCAP indexes: image
and bulk chunks are never read. A file without a summary (its writer was killed) is read by a
linear scan; what was lost at its tail is reported in :attr:`Dataset.warnings`.
"""

from __future__ import annotations

import glob
import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import polars as pl
from google.protobuf.message import Message as ProtobufMessage
from mcap.summary import Summary

from piflog.errors import InputError, NotARecordingError
from piflog.model import OutcomeLabel
from piflog.recording import channels as ch
from piflog.recording.labels import SIDECAR_SUFFIX, read_labels, sidecar_path
from piflog.recording.mcapio import (
    RawMessage,
    ReadStats,
    ScanReport,
    check_magic,
    iter_indexed,
    iter_linear,
    read_summary,
)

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


@dataclass(frozen=True)
class DecodedMessage:
    """One message of a recording, decoded: a dict for piflog's JSON channels, a protobuf
    message for the Foxglove ones."""

    topic: str
    schema: str
    log_time_ns: int
    trial: int
    data: Any


@dataclass
class RecordingIndex:
    """What the table channels of one file say: its session and its trials."""

    path: Path
    indexed: bool
    session: dict[str, Any] | None = None
    starts: dict[int, dict[str, Any]] = field(default_factory=dict)
    outcomes: dict[int, dict[str, Any]] = field(default_factory=dict)
    scan: ScanReport | None = None
    #: the file's summary (None: read linearly), kept for later reads of its trials: parsing
    #: it again was most of the time of reading one trial of a 2925-trial shard
    summary: Summary | None = field(default=None, repr=False)

    @property
    def complete_trials(self) -> int:
        return sum(1 for n in self.starts if n in self.outcomes)

    @property
    def incomplete_trials(self) -> int:
        return len(self.starts) - self.complete_trials


def decode(raw: RawMessage) -> Any:
    """Decode a message's payload: JSON to a dict, protobuf to its Foxglove message class."""
    if raw.message_encoding == "json":
        return json.loads(raw.data)
    if raw.message_encoding == "protobuf":
        cls = _protobuf_class(raw.schema_name)
        msg = cls()
        msg.ParseFromString(raw.data)
        return msg
    return raw.data


def _protobuf_class(schema_name: str) -> type[ProtobufMessage]:
    from piflog.recording.writer import _PROTOBUF_TYPES

    try:
        return _PROTOBUF_TYPES[schema_name]
    except KeyError:
        raise NotARecordingError(f"unknown protobuf schema {schema_name!r}") from None


def iter_file(
    path: Path,
    topics: Iterable[str] | None = None,
    *,
    start_ns: int | None = None,
    end_ns: int | None = None,
    report: ScanReport | None = None,
    summary: Summary | None = None,
) -> Iterator[RawMessage]:
    """Raw messages of one file: through the indexes when it has a summary (``summary``: the
    one read before, else it is read here), else linearly (then ``report`` says what was lost
    at the tail)."""
    check_magic(path)
    with open(path, "rb") as stream:
        if summary is None:
            summary = read_summary(path, stream)
        if summary is not None and summary.chunk_indexes:
            yield from iter_indexed(
                stream, summary, topics, start_ns=start_ns, end_ns=end_ns, log_time_order=True
            )
            return
        scan = report if report is not None else ScanReport()
        for raw in iter_linear(stream, scan, topics):
            if start_ns is not None and raw.log_time < start_ns:
                continue
            if end_ns is not None and raw.log_time >= end_ns:
                continue
            yield raw


def read_index(path: Path, stats: ReadStats | None = None) -> RecordingIndex:
    """Read a file's table channels (session, trial starts, outcomes); ``stats`` counts the
    chunks an indexed read fetched."""
    check_magic(path)
    with open(path, "rb") as stream:
        summary = read_summary(path, stream)
        index = RecordingIndex(path=path, indexed=summary is not None, summary=summary)
        if summary is not None and summary.chunk_indexes:
            raws: Iterable[RawMessage] = iter_indexed(stream, summary, ch.TABLE_TOPICS, stats=stats)
        elif summary is not None:
            raws = ()
        else:
            index.scan = ScanReport()
            raws = iter_linear(stream, index.scan, ch.TABLE_TOPICS)
        for raw in raws:
            data = json.loads(raw.data)
            if raw.topic == ch.SESSION.topic:
                if index.session is None:
                    index.session = data
            elif raw.topic == ch.TRIAL_START.topic:
                index.starts[int(data["trial"])] = data
            elif raw.topic == ch.OUTCOME.topic:
                index.outcomes[int(data["trial"])] = data
    if index.session is None:
        raise NotARecordingError(f"{path}: MCAP file without a piflog session record")
    return index


def torn_warning(index: RecordingIndex) -> str | None:
    """The one-line warning for a file read by linear scan, or None for a closed file."""
    scan = index.scan
    if scan is None:
        return None
    lost = (
        f"{scan.torn_bytes} bytes at the torn tail dropped" if scan.torn_bytes else "no tail lost"
    )
    incomplete = index.incomplete_trials
    unfinished = f", {incomplete} unfinished trial{'s' * (incomplete != 1)} left out" * bool(
        incomplete
    )
    return (
        f"{index.path}: recording was not closed (no summary; writer killed?): read by linear "
        f"scan, {index.complete_trials} complete trials kept{unfinished}, {lost}"
        f" (piflog doctor --recover repairs it)"
    )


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
        self.warnings: list[str] = []
        #: chunks and bytes the indexed reads of the trial table fetched (images: none)
        self.read_stats = ReadStats()
        self._indexes: dict[Path, RecordingIndex] = {}

    def index(self, file: str | Path) -> RecordingIndex:
        """What the table channels of ``file`` (one of :attr:`files`) say; read once."""
        path = Path(file).resolve()
        if path not in self._indexes:
            idx = read_index(path, self.read_stats)
            warning = torn_warning(idx)
            if warning:
                self.warnings.append(warning)
            self._indexes[path] = idx
        return self._indexes[path]

    def sessions(self) -> list[dict[str, Any]]:
        """The session record of each distinct session, in file order."""
        seen: dict[str, dict[str, Any]] = {}
        for f in self.files:
            session = self.index(f).session
            assert session is not None
            seen.setdefault(session["session_id"], session)
        return list(seen.values())

    def labels(self) -> pl.DataFrame:
        """Every label ever given (the history), oldest first, from the sidecar files."""
        rows: list[dict[str, Any]] = []
        for f in self.files:
            for label in read_labels(sidecar_path(f)):
                rows.append(
                    {
                        "file": str(f),
                        "trial": int(label["trial"]),
                        "d": int(label["d"]),
                        "note": label.get("note", ""),
                        "labelled_ns": int(label["labelled_ns"]),
                    }
                )
        return pl.DataFrame(rows, schema=LABEL_SCHEMA).sort(["file", "trial", "labelled_ns"])

    def trials(self, *, include_incomplete: bool = False) -> pl.DataFrame:
        """One row per complete trial (see :data:`TRIAL_SCHEMA`).

        ``d`` is the latest label if there is one, else the recorded d; ``success`` follows it.
        A trial of a session that appears in several files (a resumed sweep) appears once: the
        first complete copy in file order. With ``include_incomplete``, trials that never
        completed anywhere are added with ``complete`` false.
        """
        latest = _latest_labels(self.labels())
        complete: dict[tuple[str, str], dict[str, Any]] = {}
        incomplete: list[dict[str, Any]] = []
        for f in self.files:
            idx = self.index(f)
            assert idx.session is not None
            for number, start in sorted(idx.starts.items()):
                row = _trial_row(idx, number, start, idx.outcomes.get(number))
                label = latest.get((str(idx.path), number))
                if label is not None:
                    row["d"], row["label_note"], row["labels"] = label
                    row["success"] = OutcomeLabel(label[0]).is_success
                identity = (row["session"], row["key"])
                if row["complete"]:
                    complete.setdefault(identity, row)
                else:
                    incomplete.append(row)
        rows = list(complete.values())
        if include_incomplete:
            rows += [r for r in incomplete if (r["session"], r["key"]) not in complete]
        return pl.DataFrame(rows, schema=TRIAL_SCHEMA).sort(["file", "trial"])

    def trial_index(
        self, file: str | Path, trial: int
    ) -> tuple[dict[str, Any], dict[str, Any] | None]:
        """The start and outcome records of trial ``trial`` (1-based) of ``file``."""
        idx = self.index(file)
        if trial not in idx.starts:
            raise InputError(
                f"{file}: no trial {trial} (the recording has trials 1..{len(idx.starts)})"
            )
        return idx.starts[trial], idx.outcomes.get(trial)

    def messages(
        self, file: str | Path, trial: int, topics: Iterable[str] | None = None
    ) -> Iterator[DecodedMessage]:
        """One trial's messages in time order, decoded. Reads only the chunks that overlap the
        trial's time span and hold the topics asked for. Trial 0 gives the messages logged
        outside any trial (the session record, the camera calibration)."""
        if trial == 0:
            start_ns, end_ns = None, None
        else:
            start, outcome = self.trial_index(file, trial)
            start_ns = int(start["start_ns"])
            end_ns = None if outcome is None else int(outcome["end_ns"]) + 1
        idx = self.index(file)
        raws = iter_file(idx.path, topics, start_ns=start_ns, end_ns=end_ns, summary=idx.summary)
        for raw in raws:
            if raw.sequence != trial:
                continue
            yield DecodedMessage(
                raw.topic, raw.schema_name, raw.log_time, raw.sequence, decode(raw)
            )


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
    idx: RecordingIndex, number: int, start: dict[str, Any], outcome: dict[str, Any] | None
) -> dict[str, Any]:
    session = idx.session or {}
    o = outcome or {}
    row: dict[str, Any] = {
        "file": str(idx.path),
        "session": session.get("session_id"),
        "source": session.get("source"),
        "trial": number,
        "key": start["key"],
        "x_mm": float(start["x_mm"]),
        "phi_deg": float(start["phi_deg"]),
        "rep": int(start["rep"]),
        "seed": start.get("seed"),
        "blind": bool(start.get("blind", session.get("blind", False))),
        "complete": outcome is not None,
        "success": o.get("success"),
        "d": o.get("d"),
        "d_recorded": o.get("d"),
        "labels": 0,
        "label_note": "",
        "max_hole_force_n": o.get("max_hole_force_n"),
        "max_crate_force_n": o.get("max_crate_force_n"),
        "max_contact_force_n": o.get("max_contact_force_n"),
        "crate_disp_mm": o.get("crate_disp_mm"),
        "crate_rot_deg": o.get("crate_rot_deg"),
        "reason": o.get("reason", ""),
        "start_ns": int(start["start_ns"]),
        "end_ns": o.get("end_ns"),
    }
    noise = start.get("perturbation") or {}
    for body in _NOISE_BODIES:
        values = noise.get(body) or {}
        for name, _ in _NOISE_FIELDS:
            row[f"{body}_noise_{name}"] = values.get(name)
    return row


def open_dataset(paths: Iterable[str | Path] | str | Path) -> Dataset:
    """Open recordings: files, folders (every ``*.mcap`` below, label sidecars aside) and globs.

    Raises :class:`InputError` when nothing matches, and :class:`NotARecordingError` (an
    ``InputError``) when a file is not a piflog MCAP recording.
    """
    if isinstance(paths, str | Path):
        paths = [paths]
    files = expand_paths(paths)
    if not files:
        raise InputError("no recordings given")
    dataset = Dataset(files)
    for f in files:
        dataset.index(f)  # fail early on a bad file, collect warnings
    return dataset
