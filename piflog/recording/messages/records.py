"""Every typed record, and which one a topic's messages decode to."""

from __future__ import annotations

from typing import TypeAlias

from piflog.recording.messages.bulk import (
    ContactForceRecord,
    MarkerDetectionsRecord,
    ServoStepRecord,
    WrenchRecord,
)
from piflog.recording.messages.learn import LearnRoundRecord
from piflog.recording.messages.session import SessionRecord
from piflog.recording.messages.trial import (
    LabelRecord,
    OutcomeRecord,
    PhaseRecord,
    TrialStartRecord,
)

#: Any of piflog's typed records.
JsonRecord: TypeAlias = (
    SessionRecord
    | TrialStartRecord
    | PhaseRecord
    | OutcomeRecord
    | LabelRecord
    | ContactForceRecord
    | WrenchRecord
    | MarkerDetectionsRecord
    | ServoStepRecord
    | LearnRoundRecord
)

RECORD_TYPES: tuple[type[JsonRecord], ...] = (
    SessionRecord,
    TrialStartRecord,
    PhaseRecord,
    OutcomeRecord,
    LabelRecord,
    ContactForceRecord,
    WrenchRecord,
    MarkerDetectionsRecord,
    ServoStepRecord,
    LearnRoundRecord,
)
#: topic -> the record its messages decode to
RECORD_BY_TOPIC: dict[str, type[JsonRecord]] = {r.CHANNEL.topic: r for r in RECORD_TYPES}
