"""piflog's MCAP recording format: writing (:class:`Recorder`), reading (:func:`open_dataset`),
labels in a sidecar, and the channel table (:mod:`piflog.recording.channels`)."""

from piflog.recording.labelling import label_trials
from piflog.recording.labels import (
    Label,
    add_labels,
    read_labels_csv,
    sidecar_path,
)
from piflog.recording.reader import Dataset, DecodedMessage, open_dataset
from piflog.recording.session import SessionInfo
from piflog.recording.writer import Recorder, TrialLog

__all__ = [
    "Dataset",
    "DecodedMessage",
    "Label",
    "Recorder",
    "SessionInfo",
    "TrialLog",
    "add_labels",
    "label_trials",
    "open_dataset",
    "read_labels_csv",
    "sidecar_path",
]
