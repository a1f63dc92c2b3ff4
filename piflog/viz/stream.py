"""The one way piflog opens a Rerun stream: its own (:class:`rerun.RecordingStream`, no global
state), with Rerun's wall-clock timelines off (``log_time`` and ``log_tick``), since piflog
names its own ``log_time`` (the recording's clock). Every output uses it: a trial view, the
analysis and comparison ``.rrd``, the live views."""

from __future__ import annotations

import uuid

import rerun as rr


def new_stream(application_id: str) -> rr.RecordingStream:
    """A recording stream of its own, Rerun's own timelines off."""
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    return rec
