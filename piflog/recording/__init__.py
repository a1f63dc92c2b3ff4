"""piflog's MCAP recording format: writing (:class:`Recorder`), reading (:func:`open_dataset`),
labels in a sidecar, the channel table (:mod:`piflog.recording.channels`) and one typed record
per JSON channel (:mod:`piflog.recording.messages`)."""

from piflog.recording.labelling import label_trials
from piflog.recording.labels import (
    Label,
    add_labels,
    read_labels_csv,
    sidecar_path,
)
from piflog.recording.messages import (
    ContactForceRecord,
    DetectedMarker,
    LabelRecord,
    LearnRoundRecord,
    MarkerDetectionsRecord,
    OutcomeRecord,
    PathPoint,
    PhaseRecord,
    ServoStepRecord,
    SessionRecord,
    TrialStartRecord,
    WrenchRecord,
)
from piflog.recording.reader import Dataset, DecodedMessage, open_dataset
from piflog.recording.session import SessionInfo
from piflog.recording.writer import Recorder, TrialLog

__all__ = [
    "ContactForceRecord",
    "Dataset",
    "DecodedMessage",
    "DetectedMarker",
    "Label",
    "LabelRecord",
    "LearnRoundRecord",
    "MarkerDetectionsRecord",
    "OutcomeRecord",
    "PathPoint",
    "PhaseRecord",
    "Recorder",
    "ServoStepRecord",
    "SessionInfo",
    "SessionRecord",
    "TrialLog",
    "TrialStartRecord",
    "WrenchRecord",
    "add_labels",
    "label_trials",
    "open_dataset",
    "read_labels_csv",
    "sidecar_path",
]
