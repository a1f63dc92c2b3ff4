"""Labelling a recording: check that it holds every labelled trial, then append the labels to
its sidecar. Above both the reader (which reads the sidecar) and the sidecar module."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from piflog.errors import InputError
from piflog.recording.labels import Label, LabelsWritten, add_labels
from piflog.recording.reader import read_index


def label_trials(recording: str | os.PathLike[str], labels: Sequence[Label]) -> LabelsWritten:
    """Check that ``recording`` is a piflog recording holding every labelled trial, then append
    the labels to its sidecar (:func:`add_labels`). Nothing is written if one is wrong."""
    recording = Path(recording)
    known = set(read_index(recording).starts)
    for label in labels:
        if label.trial not in known:
            span = f"1..{max(known)}" if known else "none readable"
            raise InputError(
                f"{recording}: no trial {label.trial} (the recording has trials {span})"
            )
    return add_labels(recording, labels)
