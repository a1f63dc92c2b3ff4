"""What recordings hold, at a glance: the data behind ``piflog info``.

A closed file is summed up from its summary (channel counts, time span, chunks) and its trial
summary (session, trials): no chunk is read, and when every file has both, neither is the
reader (nor polars, whose import alone would take half the command's second). A file whose
writer was killed (or whose summary is damaged) is read by a linear scan that counts its
messages, and the reader's warnings say what was lost. A recording's labels sidecar is summed
up with it; a sidecar given by itself is shown as the labels of its recording.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from piflog.recording.channels import JsonObject
from piflog.recording.mcap.summary import SummaryParts, summary_contents
from piflog.recording.messages import LabelRecord, SessionRecord
from piflog.recording.paths import expand_paths
from piflog.recording.recordfile import open_reader
from piflog.recording.sidecar import SIDECAR_SUFFIX, Sidecar, read_sidecar, sidecar_path
from piflog.recording.summaryfile import TrialSummaryFile, read_trial_summary
from piflog.recording.warnings import PiflogWarning, SidecarDamageWarning

if TYPE_CHECKING:
    from piflog.recording.dataset import Dataset


@dataclass(frozen=True)
class LabelsInfo:
    """A labels sidecar: how many labels (the history), of how many trials, and the history."""

    sidecar: str
    recording: str
    labels: int
    trials: int
    history: tuple[LabelRecord, ...]
    damage: str | None = None

    @staticmethod
    def of(sidecar: Sidecar, recording: Path) -> LabelsInfo:
        history = tuple(sidecar.labels)
        return LabelsInfo(
            sidecar=str(sidecar.path),
            recording=str(recording),
            labels=len(history),
            trials=len({h.trial for h in history}),
            history=history,
            damage=sidecar.damage,
        )


@dataclass(frozen=True)
class ChannelInfo:
    topic: str
    schema: str
    schema_encoding: str
    message_encoding: str
    messages: int


@dataclass(frozen=True)
class FileInfo:
    path: str
    bytes: int
    indexed: bool  # has a summary and indexes (its writer closed it)
    session: str
    source: str
    trials_complete: int
    trials_incomplete: int
    channels: tuple[ChannelInfo, ...]
    start_ns: int | None
    end_ns: int | None
    chunks: int
    warning: str | None = None
    labels: LabelsInfo | None = None  # its sidecar, when there is one

    @property
    def messages(self) -> int:
        return sum(c.messages for c in self.channels)

    @property
    def duration_s(self) -> float | None:
        if self.start_ns is None or self.end_ns is None:
            return None
        return (self.end_ns - self.start_ns) / 1e9


@dataclass(frozen=True)
class Info:
    files: tuple[FileInfo, ...]
    sessions: tuple[str, ...]
    #: rows of the trial table: complete trials, a resumed trial counted once
    trials_in_table: int
    warnings: tuple[PiflogWarning, ...] = field(default_factory=tuple)
    #: label sidecars given by themselves (``piflog info NAME.labels.mcap``)
    sidecars: tuple[LabelsInfo, ...] = field(default_factory=tuple)
    #: each session's record (source, seed, grid, noise, the whole scene of a sim session, ...)
    session_records: tuple[SessionRecord, ...] = field(default_factory=tuple)

    @property
    def bytes(self) -> int:
        return sum(f.bytes for f in self.files)

    @property
    def trials_complete(self) -> int:
        return sum(f.trials_complete for f in self.files)

    @property
    def trials_incomplete(self) -> int:
        return sum(f.trials_incomplete for f in self.files)

    @property
    def start_ns(self) -> int | None:
        starts = [f.start_ns for f in self.files if f.start_ns is not None]
        return min(starts) if starts else None

    @property
    def end_ns(self) -> int | None:
        ends = [f.end_ns for f in self.files if f.end_ns is not None]
        return max(ends) if ends else None

    def channels(self) -> list[ChannelInfo]:
        """Every channel over all files, message counts summed."""
        merged: dict[tuple[str, str, str, str], int] = {}
        for f in self.files:
            for c in f.channels:
                k = (c.topic, c.schema, c.schema_encoding, c.message_encoding)
                merged[k] = merged.get(k, 0) + c.messages
        return [ChannelInfo(*k, messages=n) for k, n in sorted(merged.items())]

    def to_dict(self) -> JsonObject:
        """Plain JSON types, for ``piflog info --json``."""

        def file_dict(f: FileInfo) -> JsonObject:
            d = asdict(f)
            if f.labels is not None:
                d["labels"] = _sidecar_dict(f.labels)
            d["messages"] = f.messages
            d["duration_s"] = f.duration_s
            return d

        return {
            "files": [file_dict(f) for f in self.files],
            "sessions": [s.to_json() for s in self.session_records],
            "sidecars": [_sidecar_dict(s) for s in self.sidecars],
            "total": {
                "files": len(self.files),
                "bytes": self.bytes,
                "sessions": list(self.sessions),
                "trials_complete": self.trials_complete,
                "trials_incomplete": self.trials_incomplete,
                "trials_in_table": self.trials_in_table,
                "labels": sum(f.labels.labels for f in self.files if f.labels is not None),
                "messages": sum(f.messages for f in self.files),
                "start_ns": self.start_ns,
                "end_ns": self.end_ns,
                "channels": [asdict(c) for c in self.channels()],
            },
            "warnings": [w.text for w in self.warnings],
        }


def _sidecar_dict(labels: LabelsInfo) -> JsonObject:
    """A sidecar's summary as plain JSON: each label of the history without its recording's
    name (the sidecar's ``recording`` says it)."""
    d = asdict(labels)
    d["history"] = [
        {"trial": h.trial, "d": h.d, "note": h.note, "labelled_ns": h.labelled_ns}
        for h in labels.history
    ]
    return d


def file_info(dataset: Dataset, path: Path) -> FileInfo:
    """The summary of one file of ``dataset``."""
    from piflog.recording.index import torn_warning

    recorded = dataset.recorded(path)
    sidecar = dataset.sidecar(path)
    if recorded is not None:  # its trial summary and statistics: no chunk read
        complete = int(recorded.rows["complete"].sum())
        trials = (complete, recorded.rows.height - complete)
        return _summed_up(recorded.path, recorded.session, recorded.parts, trials, sidecar)
    index = dataset.index(path)
    session = index.session
    with open_reader(index.path, summary=index.summary) as rec:
        contents = rec.contents()
    torn = torn_warning(index)
    return FileInfo(
        path=str(path),
        bytes=index.path.stat().st_size,
        indexed=index.indexed,
        session="" if session is None else session.session_id,
        source="" if session is None else session.source,
        trials_complete=index.complete_trials,
        trials_incomplete=index.incomplete_trials,
        channels=tuple(ChannelInfo(*c) for c in contents.channels),
        start_ns=contents.start_ns,
        end_ns=contents.end_ns,
        chunks=contents.chunks,
        warning=None if torn is None else torn.text,
        labels=LabelsInfo.of(sidecar, index.path) if sidecar.path.exists() else None,
    )


def _summed_up(
    path: Path,
    session: SessionRecord,
    parts: SummaryParts,
    trials: tuple[int, int],
    sidecar: Sidecar,
) -> FileInfo:
    """A closed file's summary from its summary section and the (complete, incomplete) trials
    of its trial summary."""
    stats = parts.summary.statistics
    contents = summary_contents(parts.summary, stats.chunk_count if stats else 0)
    return FileInfo(
        path=str(path),
        bytes=parts.size,
        indexed=True,
        session=session.session_id,
        source=session.source,
        trials_complete=trials[0],
        trials_incomplete=trials[1],
        channels=tuple(ChannelInfo(*c) for c in contents.channels),
        start_ns=contents.start_ns,
        end_ns=contents.end_ns,
        chunks=contents.chunks,
        warning=None,
        labels=LabelsInfo.of(sidecar, path) if sidecar.path.exists() else None,
    )


#: The trial summary's columns ``info`` reads: what counts the trials and the table's rows.
_COUNTED = ("key", "complete")


def _from_summaries(files: list[Path]) -> tuple[list[FileInfo], list[SessionRecord], int] | None:
    """Each file's summary, the distinct sessions and the trial table's rows, from the trial
    summaries alone; None when any file lacks one or has a damaged sidecar (then the reader
    reads it, and its warnings say what is wrong)."""
    infos: list[FileInfo] = []
    sessions: dict[str, SessionRecord] = {}
    keys: dict[str, set[str]] = {}  # session -> the keys of its complete trials
    for path in files:
        found = read_trial_summary(path, _COUNTED)
        sidecar = read_sidecar(sidecar_path(path))
        if not isinstance(found, TrialSummaryFile) or sidecar.damage is not None:
            return None
        complete = np.asarray(found.columns["complete"].values, dtype=bool)
        done = int(complete.sum())
        infos.append(_summed_up(path, found.session, found.parts, (done, len(complete) - done),
                                sidecar))  # fmt: skip
        session = sessions.setdefault(found.session.session_id, found.session)
        # the table holds each complete trial of a session once (a resumed sweep's files
        # share the session), as Dataset.trials keeps them
        found_keys = found.columns["key"].values
        keys.setdefault(session.session_id, set()).update(itertools.compress(found_keys, complete))
    return infos, list(sessions.values()), sum(map(len, keys.values()))


def _is_sidecar(item: str | Path) -> bool:
    """A labels sidecar named by itself (not through a folder or glob)."""
    path = Path(item)
    return path.name.endswith(SIDECAR_SUFFIX) and path.is_file()


def recording_info(paths: Iterable[str | Path] | str | Path) -> Info:
    """Sum up recordings given as files, folders or globs (see :func:`open_dataset`); a labels
    sidecar given by itself is summed up as the labels of its recording."""
    items = [paths] if isinstance(paths, str | Path) else list(paths)
    sidecars = []
    for item in (i for i in items if _is_sidecar(i)):
        sidecar = read_sidecar(Path(item))
        recording = Path(item).with_name(Path(item).name.removesuffix(SIDECAR_SUFFIX) + ".mcap")
        sidecars.append(LabelsInfo.of(sidecar, recording))
    rest = [i for i in items if not _is_sidecar(i)]
    warnings = tuple(
        SidecarDamageWarning(Path(s.sidecar), s.damage) for s in sidecars if s.damage is not None
    )
    if not rest:
        expand_paths(items)  # the same errors for what does not exist
        return Info(files=(), sessions=(), trials_in_table=0, warnings=warnings,
                    sidecars=tuple(sidecars))  # fmt: skip
    files = expand_paths(rest)
    summed = _from_summaries(files)
    if summed is not None:
        infos, records, rows = summed
        return Info(
            files=tuple(infos),
            sessions=tuple(s.session_id for s in records),
            session_records=tuple(records),
            trials_in_table=rows,
            warnings=warnings,
            sidecars=tuple(sidecars),
        )
    from piflog.recording.dataset import open_dataset  # polars: only for what needs reading

    dataset = open_dataset(files)
    file_infos = tuple(file_info(dataset, f) for f in dataset.files)
    table = dataset.trials()
    sessions = dataset.sessions()
    return Info(
        files=file_infos,
        sessions=tuple(s.session_id for s in sessions),
        session_records=tuple(sessions),
        trials_in_table=table.height,
        warnings=(*warnings, *dataset.warnings),
        sidecars=tuple(sidecars),
    )
