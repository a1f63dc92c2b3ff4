"""One recording file's trials, read without the dataset: through its trial summary
(:func:`read_recorded`, no chunk touched), or from its table channels (:func:`read_index`:
session, trial starts, outcomes), with where its trials lie (:class:`TrialPlacement`: what a
damaged byte range cost) and the warnings about the read."""

from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import polars as pl
from mcap.summary import Summary

from piflog.errors import InputError, NotARecordingError
from piflog.recording import channels as ch
from piflog.recording import trialsummary
from piflog.recording.mcap.damage import Damage, UnreadableRecordingError
from piflog.recording.mcap.reader import ReadStats
from piflog.recording.mcap.scan import ScanReport
from piflog.recording.mcap.summary import SummaryParts
from piflog.recording.messages import (
    OutcomeRecord,
    SessionRecord,
    TrialStartRecord,
    Undecodable,
)
from piflog.recording.recordfile import open_reader
from piflog.recording.session import SESSION_METADATA, session_record_from_copy
from piflog.recording.sidecar import SIDECAR_SUFFIX
from piflog.recording.summaryfile import TrialSummaryFile, read_trial_summary
from piflog.recording.warnings import (
    DamageWarning,
    NotClosedWarning,
    NoTrialSummaryWarning,
    PiflogWarning,
    SessionCopyWarning,
    UndecodableWarning,
)


def no_trial(file: str | Path, trial: int, known: Iterable[int]) -> InputError:
    """The error for a trial a recording does not hold, naming those it does: "trials 1..2,
    4..9" where damage left a gap (the one wording of the reader and the labels)."""
    numbers = sorted(set(known))
    if not numbers:
        return InputError(f"{file}: no trial {trial} (the recording has no readable trial)")
    runs: list[tuple[int, int]] = []
    for number in numbers:
        if runs and number == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], number)
        else:
            runs.append((number, number))
    text = ", ".join(f"{a}..{b}" if b > a else f"{a}" for a, b in runs[:6])
    more = f", ... ({len(runs)} runs)" if len(runs) > 6 else ""
    what = "trial" if len(numbers) == 1 else "trials"
    return InputError(f"{file}: no trial {trial} (the recording has {what} {text}{more})")


def _trials_text(numbers: list[int]) -> str:
    """ "trial 5", "trials 5-7", "trials 2, 5, 9"."""
    if len(numbers) == 1:
        return f"trial {numbers[0]}"
    if numbers == list(range(numbers[0], numbers[-1] + 1)):
        return f"trials {numbers[0]}-{numbers[-1]}"
    return "trials " + ", ".join(map(str, numbers))


@dataclass
class TrialPlacement:
    """Where a file's known trials lie in it: the byte offset of the chunk holding each trial's
    start (its table chunk, written when the trial ended, after all its other chunks) and each
    trial's time span. What a damaged byte range cost is read off it."""

    offsets: dict[int, int] = field(default_factory=dict)
    spans: dict[int, tuple[int, int | None]] = field(default_factory=dict)
    complete: set[int] = field(default_factory=set)

    def held(self, damage: Damage) -> tuple[list[int], bool]:
        """The trials whose messages ``damage`` held, and whether trials after them (not
        known to exist) may have been lost too (damage after the last known trial).

        By position: every chunk of trial N lies after trial N-1's table chunk and up to
        its own. Through an index the chunk's time span narrows it down to the trials it
        overlaps, or, when it overlaps none, to the trials not otherwise known (a lost table
        chunk)."""
        end = damage.offset + max(damage.length, 1)
        before = [t for t, off in self.offsets.items() if off < damage.offset]
        after = [t for t, off in self.offsets.items() if off >= end]
        first = max(before, default=0) + 1
        open_ended = not after
        candidates = list(range(first, min(after) + 1)) if after else [first]
        first_ns, last_ns = damage.start_ns, damage.end_ns
        if first_ns is None or last_ns is None:
            return candidates, open_ended
        overlapping = []
        for t in candidates:
            start_ns, end_ns = self.spans.get(t, (None, None))
            if (
                start_ns is not None
                and start_ns <= last_ns
                and (end_ns is None or first_ns <= end_ns)
            ):
                overlapping.append(t)
        if overlapping:
            return overlapping, False
        unknown = [t for t in candidates if t not in self.offsets]
        return unknown, open_ended and bool(unknown)

    def cost(self, damage: Damage) -> str:
        """What the damaged bytes cost, in words: the trials lost, and those kept in the trial
        table that lost some of their messages."""
        held, open_ended = self.held(damage)
        exact = damage.start_ns is not None
        lost = [t for t in held if t not in self.complete]
        kept = [t for t in held if t in self.complete]
        parts = []
        if ch.SESSION.topic in damage.topics:
            parts.append("the session record")
        if lost:
            parts.append(_trials_text(lost) + " and any after" * open_ended + " lost")
        if kept:
            whose = "its" if len(kept) == 1 else "their"
            miss = f"some of {whose} messages lost" if exact else f"may miss some of {whose} data"
            parts.append(f"{_trials_text(kept)} kept in the trial table, {miss}")
        return "; ".join(parts) if parts else "no trial's messages"


@dataclass
class RecordingIndex:
    """What the table channels of one file say: its session and its trials."""

    path: Path
    indexed: bool
    session: SessionRecord | None = None
    starts: dict[int, TrialStartRecord] = field(default_factory=dict)
    outcomes: dict[int, OutcomeRecord] = field(default_factory=dict)
    scan: ScanReport | None = None
    #: the file's intact summary (None: read linearly), kept for later reads of its trials:
    #: parsing it again was most of the time of reading one trial of a 2925-trial shard
    summary: Summary | None = field(default=None, repr=False)
    #: trial -> byte offset of the chunk holding its start record
    start_offsets: dict[int, int] = field(default_factory=dict, repr=False)
    #: the byte ranges skipped while reading the table channels
    damage: list[Damage] = field(default_factory=list)
    #: the session record came from its copy in the summary (the first chunk is damaged)
    session_from_copy: bool = False
    #: table messages that did not decode: (chunk offset, trial, problem)
    undecodable: list[tuple[int, int, str]] = field(default_factory=list)

    @functools.cached_property
    def placement(self) -> TrialPlacement:
        """Where the trials lie, for what damage costs (made when damage is met)."""
        spans: dict[int, tuple[int, int | None]] = {}
        for n, start in self.starts.items():
            outcome = self.outcomes.get(n)
            spans[n] = (start.start_ns, None if outcome is None else outcome.end_ns)
        complete = {n for n in self.starts if n in self.outcomes}
        return TrialPlacement(dict(self.start_offsets), spans, complete)

    @property
    def complete_trials(self) -> int:
        return sum(1 for n in self.starts if n in self.outcomes)

    @property
    def incomplete_trials(self) -> int:
        return len(self.starts) - self.complete_trials

    def damage_warning(self, damage: Damage) -> DamageWarning:
        """The warning for a skipped byte range of this file, with what it cost."""
        if damage.kind in ("magic", "summary"):
            return DamageWarning(self.path, damage)  # costs no trial: read on, or linearly
        return DamageWarning(self.path, damage, self.placement.cost(damage))


def read_index(path: Path, stats: ReadStats | None = None) -> RecordingIndex:
    """Read a file's table channels (session, trial starts, outcomes); ``stats`` counts the
    chunks an indexed read fetched. Damaged chunks are skipped (see ``damage``); raises
    :class:`NotARecordingError` when no piflog session record can be read."""
    session_topic, start_topic, outcome_topic = (
        ch.SESSION.topic,
        ch.TRIAL_START.topic,
        ch.OUTCOME.topic,
    )
    with open_reader(path) as rec:
        index = RecordingIndex(path=path, indexed=rec.indexed, summary=rec.summary)
        starts, outcomes, offsets = index.starts, index.outcomes, index.start_offsets
        for raw in rec.messages(ch.TABLE_TOPICS, stats=stats):
            topic = raw.topic
            try:
                if topic == start_topic:
                    start = TrialStartRecord.decode(raw.data)
                    starts[start.trial] = start
                    offsets[start.trial] = raw.chunk_offset
                elif topic == outcome_topic:
                    outcome = OutcomeRecord.decode(raw.data)
                    outcomes[outcome.trial] = outcome
                elif topic == session_topic and index.session is None:
                    index.session = SessionRecord.decode(raw.data)
            except Undecodable as exc:
                index.undecodable.append((raw.chunk_offset, raw.sequence, str(exc)))
        if index.session is None:
            session = session_record_from_copy(rec.metadata(SESSION_METADATA))
            if session is not None:
                index.session, index.session_from_copy = session, True
        index.damage = list(rec.damage)
        index.scan = rec.scan
    if index.session is None:
        raise _no_session(path, index)
    damaged = [d for d in index.damage if d.kind not in ("summary", "magic")]
    if damaged and not index.starts:
        raise UnreadableRecordingError(
            f"{path}: damaged beyond reading: no trial can be read (at byte "
            f"{damaged[0].offset}: {damaged[0].problem})"
        )
    return index


def _no_session(path: Path, index: RecordingIndex) -> NotARecordingError:
    """The error for a file without a readable session record: a labels sidecar, a damaged
    recording, or an MCAP file of some other program."""
    if path.name.endswith(SIDECAR_SUFFIX):
        recording = path.name.removesuffix(SIDECAR_SUFFIX) + ".mcap"
        return NotARecordingError(
            f"{path}: the labels of {recording} (a labels sidecar), not a recording; "
            f"give {path.with_name(recording)}"
        )
    damage = [d for d in index.damage if d.kind != "summary"]
    if not index.indexed and not damage and not index.undecodable:
        # not closed, and no session record in what was written: one being created
        return UnreadableRecordingError(
            f"{path}: no piflog session record yet (a recording being created, or one cut "
            "before its session record)"
        )
    if damage or index.undecodable:
        at = f"at byte {damage[0].offset}: {damage[0].problem}" if damage else "undecodable"
        return UnreadableRecordingError(
            f"{path}: damaged beyond reading: no piflog session record can be read ({at})"
        )
    return NotARecordingError(f"{path}: MCAP file without a piflog session record")


def torn_warning(index: RecordingIndex) -> NotClosedWarning | None:
    """The warning for a file whose writer was killed (read by linear scan, its torn tail
    dropped), or None for a closed file."""
    scan = index.scan
    if scan is None or scan.footer:
        return None
    return NotClosedWarning(
        index.path, index.complete_trials, index.incomplete_trials, scan.torn_bytes
    )


def file_warnings(index: RecordingIndex) -> list[PiflogWarning]:
    """Every warning about one file's table read: torn tail, damage, undecodable messages."""
    out: list[PiflogWarning] = [index.damage_warning(d) for d in index.damage]
    if index.session_from_copy:
        out.append(SessionCopyWarning(index.path))
    for offset, trial, problem in index.undecodable:
        damage = Damage(offset, 1, problem)
        what = "no trial's messages" if trial == 0 else index.placement.cost(damage)
        out.append(UndecodableWarning(index.path, offset, problem, what))
    torn = torn_warning(index)
    if torn:
        out.append(torn)
    return out


@dataclass(frozen=True)
class RecordedTrials:
    """A closed file's trial summary (:mod:`~piflog.recording.trialsummary`): its session
    record, one row a trial (:data:`~piflog.recording.trialsummary.SUMMARY_SCHEMA`) and its
    summary section without the chunk indexes; read without touching a chunk."""

    path: Path
    session: SessionRecord
    rows: pl.DataFrame
    parts: SummaryParts


def read_recorded(path: Path) -> RecordedTrials | NoTrialSummaryWarning | None:
    """The trial summary of ``path`` as a polars frame (see :func:`read_trial_summary`)."""
    found = read_trial_summary(path)
    if not isinstance(found, TrialSummaryFile):
        return found
    return RecordedTrials(path, found.session, trialsummary.frame(found.columns), found.parts)
