"""What a real session recorded, counted: per trial and for the session (frames logged, seen
between trials, dropped; markers; wrench samples), and the checks of those counts at its end,
each a warning in :attr:`RealSessionResult.warnings`.

Frames: every frame the source delivered is either logged into a trial, seen between trials,
dropped, or read ahead when the session ended; for a file, the source's frame count is
compared too. Wrench samples: delivered = logged + between trials + late.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from piflog.model import ActionParams, OutcomeLabel
from piflog.recording.sidecar import Label
from piflog.sessions.plan import PlannedTrial
from piflog.sessions.wrench.stream import WrenchStream


@dataclass
class TrialReport:
    trial: int
    params: ActionParams
    rep: int
    frames: int = 0
    frames_with_markers: int = 0
    expected_frames: int | None = None
    dropped: int = 0
    d: OutcomeLabel | None = None
    complete: bool = False
    wrench_samples: int = 0
    peak_force_n: float | None = None  # the filtered |F| peak (max_contact_force_n)
    d_suggested: OutcomeLabel | None = None


@dataclass
class RealSessionResult:
    path: Path
    trials: list[TrialReport] = field(default_factory=list)
    frames_read: int = 0  # delivered by the source
    frames_logged: int = 0
    frames_idle: int = 0  # seen between trials
    frames_dropped: int = 0
    frames_discarded: int = 0  # read ahead when the session ended
    source_frame_count: int | None = None
    interrupted: bool = False
    source_ended: bool = False
    warnings: list[str] = field(default_factory=list)
    detect_s: float = 0.0  # time spent detecting and logging frames
    planned: int = 0  # trials in the plan
    not_recorded: list[int] = field(default_factory=list)  # plan positions (1-based) never begun
    labels_not_recorded: list[int] = field(default_factory=list)  # their labels, given but unused
    #: the wrench stream's counts (WrenchStream.counts) when the session had one
    wrench: dict[str, Any] | None = None

    @property
    def complete_trials(self) -> int:
        return sum(t.complete for t in self.trials)

    @property
    def frames_with_markers(self) -> int:
        return sum(t.frames_with_markers for t in self.trials)


def numbers(values: Sequence[int]) -> str:
    """``1-3, 5, 7-8``: sorted integers with their runs joined."""
    runs: list[list[int]] = []
    for v in sorted(values):
        if runs and v == runs[-1][-1] + 1:
            runs[-1].append(v)
        else:
            runs.append([v])
    return ", ".join(f"{r[0]}-{r[-1]}" if len(r) > 1 else f"{r[0]}" for r in runs)


def check_counts(result: RealSessionResult) -> None:
    """Warn when the frames do not add up (delivered = logged + between trials + dropped +
    read ahead at the end), about dropped frames, and when a file ended short of its count."""
    accounted = (
        result.frames_logged + result.frames_idle + result.frames_dropped + result.frames_discarded
    )
    if not result.interrupted and accounted != result.frames_read:
        result.warnings.append(
            f"frame count: the source delivered {result.frames_read} frames, "
            f"{accounted} are accounted for"
        )
    if result.frames_dropped:
        result.warnings.append(
            f"{result.frames_dropped} frames dropped: detection fell behind the source rate"
        )
    if (
        result.source_ended
        and result.source_frame_count is not None
        and result.frames_read != result.source_frame_count
    ):
        result.warnings.append(
            f"frame count: the source announced {result.source_frame_count} frames and "
            f"delivered {result.frames_read}"
        )


def wrench_warnings(stream: WrenchStream, result: RealSessionResult) -> list[str]:
    """What the stream itself said (stopped, resumed), then its dropped and late samples."""
    out = list(stream.warnings)
    c = stream.counts()
    accounted = c["logged"] + c["between_trials"] + c["late"]
    if not result.interrupted and accounted != c["delivered"]:
        out.append(
            f"wrench sample count: the source delivered {c['delivered']}, {accounted} are "
            "accounted for"
        )
    if c["dropped"]:
        out.append(f"wrench: the source missed {c['dropped']} samples (gaps in its timestamps)")
    if c["late"]:
        out.append(
            f"wrench: {c['late']} samples came after their trial had been closed (or out of "
            "time order) and are not recorded"
        )
    return out


def check_plan(
    result: RealSessionResult, plan: Sequence[PlannedTrial], labels: Mapping[int, Label]
) -> None:
    """Name the planned trials that were never begun (and the labels given for them), unless
    the operator stopped the session."""
    missing = list(range(len(result.trials) + 1, len(plan) + 1))
    result.not_recorded = missing
    result.labels_not_recorded = sorted(t for t in labels if t in missing)
    if not missing or result.interrupted:
        return
    why = "the source ended" if result.source_ended else "the cuts end"
    sets = sorted({str(plan[i - 1].params) for i in missing})
    shown = "; ".join(sets[:4]) + ("; ..." if len(sets) > 4 else "")
    label_note = (
        f"; their labels (trials {numbers(result.labels_not_recorded)}) are not recorded either"
        if result.labels_not_recorded
        else ""
    )
    result.warnings.append(
        f"{why} after {len(result.trials)} of the plan's {len(plan)} trials: trials "
        f"{numbers(missing)} ({shown}) were not recorded{label_note}"
    )


def check_markers(result: RealSessionResult) -> None:
    """Warn about trials in which no marker was seen (a wrong markers file, dictionary or
    size, a covered camera): one line for the session when none was seen at all."""
    if result.frames_logged and not result.frames_with_markers:
        result.warnings.append(
            f"no marker seen in any of the {result.frames_logged} frames logged: check the "
            "markers file (dictionary, ids) against the printed markers, and the camera's view"
        )
        return
    blind = [t for t in result.trials if t.frames and not t.frames_with_markers]
    for t in blind:
        result.warnings.append(f"trial {t.trial}: no marker seen in its {t.frames} frames")
