"""piflog's MCAP recording format: writing (:class:`Recorder`), reading (:func:`open_dataset`),
labels in a sidecar, the channel table (:mod:`piflog.recording.channels`) and one typed record
per JSON channel (:mod:`piflog.recording.messages`).

The names below are imported from their modules when first used, so that importing one module
of the package (``piflog info`` reads summaries only) does not load them all, and polars with
them.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

#: Each name the package offers -> the module that defines it.
_MODULE_OF = {
    **dict.fromkeys(["label_trials", "read_labels_csv"], "labels"),
    **dict.fromkeys(["Label", "add_labels", "sidecar_path"], "sidecar"),
    **dict.fromkeys(
        [
            "ContactForceRecord",
            "DetectedMarker",
            "LabelRecord",
            "LearnRoundRecord",
            "MarkerDetectionsRecord",
            "OutcomeRecord",
            "PathPoint",
            "PhaseRecord",
            "ServoStepRecord",
            "SessionRecord",
            "TrialStartRecord",
            "WrenchRecord",
        ],
        "messages",
    ),
    **dict.fromkeys(["Dataset", "DecodedMessage", "open_dataset"], "dataset"),
    **dict.fromkeys(["SessionInfo"], "session"),
    **dict.fromkeys(["Recorder", "TrialLog"], "recorder"),
}

if TYPE_CHECKING:
    from piflog.recording.dataset import Dataset as Dataset
    from piflog.recording.dataset import DecodedMessage as DecodedMessage
    from piflog.recording.dataset import open_dataset as open_dataset
    from piflog.recording.labels import label_trials as label_trials
    from piflog.recording.labels import read_labels_csv as read_labels_csv
    from piflog.recording.messages import ContactForceRecord as ContactForceRecord
    from piflog.recording.messages import DetectedMarker as DetectedMarker
    from piflog.recording.messages import LabelRecord as LabelRecord
    from piflog.recording.messages import LearnRoundRecord as LearnRoundRecord
    from piflog.recording.messages import MarkerDetectionsRecord as MarkerDetectionsRecord
    from piflog.recording.messages import OutcomeRecord as OutcomeRecord
    from piflog.recording.messages import PathPoint as PathPoint
    from piflog.recording.messages import PhaseRecord as PhaseRecord
    from piflog.recording.messages import ServoStepRecord as ServoStepRecord
    from piflog.recording.messages import SessionRecord as SessionRecord
    from piflog.recording.messages import TrialStartRecord as TrialStartRecord
    from piflog.recording.messages import WrenchRecord as WrenchRecord
    from piflog.recording.recorder import Recorder as Recorder
    from piflog.recording.recorder import TrialLog as TrialLog
    from piflog.recording.session import (
        SessionInfo as SessionInfo,
    )
    from piflog.recording.sidecar import Label as Label
    from piflog.recording.sidecar import add_labels as add_labels
    from piflog.recording.sidecar import sidecar_path as sidecar_path

__all__ = sorted(_MODULE_OF)


def __getattr__(name: str) -> object:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value  # once: later lookups find it without this function
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_MODULE_OF})
