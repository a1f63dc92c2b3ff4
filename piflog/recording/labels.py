"""The operator's labels: read from a CSV file, checked against the recording (it holds every
labelled trial), then appended to its sidecar (:mod:`piflog.recording.sidecar`). Above both
the index reader (which reads the sidecar) and the sidecar module."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from piflog.csvfiles import read_csv_rows
from piflog.errors import InputError
from piflog.model import OutcomeLabel
from piflog.recording.index import RecordingIndex, no_trial, read_index
from piflog.recording.sidecar import Label, LabelsWritten, add_labels


@dataclass(frozen=True)
class Labelled:
    """What :func:`label_recording` did: the sidecar written and, for a simulated recording,
    each labelled trial's d, which its label does not change (the simulator's verdict decides
    a simulated trial's d and success; the label is kept beside it, in ``label_d``)."""

    written: LabelsWritten
    simulated: bool = False
    #: trial -> the d the simulator gave it (None: the trial has no outcome)
    kept_d: dict[int, OutcomeLabel | None] = field(default_factory=dict)


def label_trials(recording: str | os.PathLike[str], labels: Sequence[Label]) -> LabelsWritten:
    """Check that ``recording`` is a piflog recording holding every labelled trial, then append
    the labels to its sidecar (:func:`add_labels`). Nothing is written if one is wrong."""
    return label_recording(recording, labels).written


def label_recording(recording: str | os.PathLike[str], labels: Sequence[Label]) -> Labelled:
    """:func:`label_trials`, saying also whether the recording is simulated, and then the d
    its labelled trials keep."""
    recording = Path(recording)
    index = read_index(recording)
    _check_trials(recording, index, labels)
    written = add_labels(recording, labels)
    if not is_simulated(index):
        return Labelled(written)
    kept = {label.trial: _recorded_d(index, label.trial) for label in labels}
    return Labelled(written, simulated=True, kept_d=kept)


def is_simulated(index: RecordingIndex) -> bool:
    """Whether the file's session is the simulator's (its trials keep the simulator's d)."""
    return index.session is not None and index.session.source == "sim"


def _check_trials(recording: Path, index: RecordingIndex, labels: Sequence[Label]) -> None:
    known = set(index.starts)
    for label in labels:
        if label.trial not in known:
            raise no_trial(recording, label.trial, known)


def _recorded_d(index: RecordingIndex, trial: int) -> OutcomeLabel | None:
    outcome = index.outcomes.get(trial)
    d = None if outcome is None else outcome.d
    try:
        return None if d is None else OutcomeLabel(d)
    except ValueError:  # a recorded d outside 0..5
        return None


def read_labels_csv(path: str | os.PathLike[str]) -> list[Label]:
    """Labels from a CSV file with the header ``trial,d[,note]`` (trial: 1-based position in
    the recording, d: 0..5). Every row is checked before any is returned."""
    path = Path(path)
    _, rows = read_csv_rows(path, what="", required=("trial", "d"), optional=("note",))
    labels: list[Label] = []
    for row in rows:
        trial = row.cells["trial"]
        if not trial.isdigit() or int(trial) < 1:
            raise InputError(f"{path}:{row.line}: trial {trial!r}: expected an integer >= 1")
        d = OutcomeLabel.parse(row.cells["d"], what=f"{path}:{row.line}: d")
        labels.append(Label(int(trial), d, row.cells.get("note", "")))
    return labels
