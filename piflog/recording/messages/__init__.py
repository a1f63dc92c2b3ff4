"""One typed record per JSON channel: what piflog writes on it, its bytes and back.

- :mod:`~piflog.recording.messages.codec`: what every record shares (its bytes and back,
  :class:`Undecodable`) and the field readers;
- :mod:`~piflog.recording.messages.session`: the session record;
- :mod:`~piflog.recording.messages.trial`: a trial's table (start, phases, outcome, label);
- :mod:`~piflog.recording.messages.bulk`: the bulk channels (forces, wrench, markers, servo);
- :mod:`~piflog.recording.messages.learn`: the learner's round record;
- :mod:`~piflog.recording.messages.records`: every record type, by topic.

Each name is imported from here (``from piflog.recording.messages import SessionRecord``).
"""

from piflog.recording.messages.bulk import (
    ContactForceRecord,
    DetectedMarker,
    MarkerDetectionsRecord,
    ServoStepRecord,
    WrenchRecord,
)
from piflog.recording.messages.codec import Undecodable, plain_json
from piflog.recording.messages.learn import LearnRoundRecord
from piflog.recording.messages.records import RECORD_BY_TOPIC, RECORD_TYPES, JsonRecord
from piflog.recording.messages.session import SessionRecord
from piflog.recording.messages.trial import (
    LabelRecord,
    OutcomeRecord,
    PathPoint,
    PhaseRecord,
    TrialStartRecord,
)

__all__ = [
    "RECORD_BY_TOPIC",
    "RECORD_TYPES",
    "ContactForceRecord",
    "DetectedMarker",
    "JsonRecord",
    "LabelRecord",
    "LearnRoundRecord",
    "MarkerDetectionsRecord",
    "OutcomeRecord",
    "PathPoint",
    "PhaseRecord",
    "ServoStepRecord",
    "SessionRecord",
    "TrialStartRecord",
    "Undecodable",
    "WrenchRecord",
    "plain_json",
]
