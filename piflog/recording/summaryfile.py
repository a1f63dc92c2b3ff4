"""A closed file's trial summary and session record, read without touching a chunk and
without polars (``piflog info`` reads nothing else; the reader makes a polars frame of it)."""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Metadata

from piflog.recording.mcap.damage import DamageError
from piflog.recording.mcap.summary import SummaryParts, read_attachment, read_summary_parts
from piflog.recording.messages import SessionRecord
from piflog.recording.recordcheck import read_metadata
from piflog.recording.session import SESSION_METADATA, session_record_from_copy
from piflog.recording.trialcolumns import ATTACHMENT, Column, decode
from piflog.recording.warnings import NoTrialSummaryWarning


@dataclass(frozen=True)
class TrialSummaryFile:
    """A closed file's trial summary: its session record, its columns (one row a trial, see
    :data:`~piflog.recording.trialcolumns.SUMMARY_COLUMNS`) and its summary section without
    the chunk indexes."""

    path: Path
    session: SessionRecord
    columns: dict[str, Column]
    parts: SummaryParts


def read_trial_summary(
    path: Path, columns: Collection[str] | None = None
) -> TrialSummaryFile | NoTrialSummaryWarning | None:
    """The trial summary of ``path`` (every column, or those in ``columns``); a warning when
    the file is closed but has none that can be used (made before piflog wrote it, or
    damaged); None when the file has no intact summary section at all (not closed, or damaged
    there: its usual read says what)."""
    parts = read_summary_parts(path)
    if parts is None:
        return None
    summary = parts.summary
    index = next((a for a in summary.attachment_indexes if a.name == ATTACHMENT), None)
    if index is None:
        return NoTrialSummaryWarning(
            path, "recorded without a trial summary (made before piflog wrote one)"
        )
    try:
        decoded = decode(read_attachment(path, index), index.offset, columns)
    except DamageError as exc:
        return NoTrialSummaryWarning(path, f"trial summary damaged at byte {index.offset} ({exc})")
    copy = next((m for m in summary.metadata_indexes if m.name == SESSION_METADATA), None)
    found = None if copy is None else read_metadata(path, copy.offset, copy.length)
    session = session_record_from_copy(
        dict(found.metadata) if isinstance(found, Metadata) else None
    )
    if session is None:
        return NoTrialSummaryWarning(path, "session copy missing or damaged")
    return TrialSummaryFile(path, session, decoded, parts)
