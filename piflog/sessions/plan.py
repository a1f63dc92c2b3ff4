"""What a real session is to record: the plan (parameter sets and repetitions) and, without an
operator, the cuts of the frames into trials (a number of frames per trial, or the segments
CSV). Read with the one CSV reader, :mod:`piflog.csvfiles`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from piflog.csvfiles import read_csv_rows
from piflog.errors import InputError
from piflog.model import ActionParams

#: What `piflog plan` writes beside each row (the simulator's prediction and the set's role,
#: piflog.analysis.plan.PLAN_COLUMNS): for the operator to read, not for the session.
PLAN_NOTES = ("sim_success", "sim_lower", "sim_upper", "role")


@dataclass(frozen=True)
class PlannedTrial:
    params: ActionParams
    rep: int


def read_plan(
    path: str | os.PathLike[str], *, shuffle_seed: int | None = None
) -> list[PlannedTrial]:
    """The plan CSV ``x_mm,phi_deg,trials``: each set ``trials`` times, in file order (the
    paper: 10 sets x 10 trials), or shuffled by ``shuffle_seed``. A set may have several rows
    (its trials are their sum); the columns `piflog plan` adds (:data:`PLAN_NOTES`) are read
    past."""
    trials: list[PlannedTrial] = []
    reps: dict[ActionParams, int] = {}
    _, rows = read_csv_rows(
        path, what="plan", required=("x_mm", "phi_deg", "trials"), optional=PLAN_NOTES
    )
    for row in rows:
        try:
            params = ActionParams(float(row.cells["x_mm"]), float(row.cells["phi_deg"]))
            count = int(row.cells["trials"])
        except ValueError:
            raise InputError(
                f"plan {path}:{row.line}: expected numbers x_mm, phi_deg and an integer trials"
            ) from None
        if not (np.isfinite(params.x_mm) and np.isfinite(params.phi_deg)) or count < 1:
            raise InputError(
                f"plan {path}:{row.line}: finite x_mm, phi_deg and trials >= 1 expected"
            )
        for _ in range(count):
            reps[params] = reps.get(params, 0) + 1
            trials.append(PlannedTrial(params, reps[params]))
    if shuffle_seed is not None:
        order = np.random.default_rng(shuffle_seed).permutation(len(trials))
        trials = [trials[i] for i in order]
    return trials


def read_segments(path: str | os.PathLike[str]) -> list[tuple[int, int]]:
    """The segments CSV ``trial,start_frame,end_frame`` (0-based, inclusive), trials 1, 2, ...
    in order, not overlapping."""
    out: list[tuple[int, int]] = []
    _, rows = read_csv_rows(path, what="segments", required=("trial", "start_frame", "end_frame"))
    for row in rows:
        line = row.line
        try:
            trial, start, end = (int(row.cells[k]) for k in ("trial", "start_frame", "end_frame"))
        except ValueError:
            raise InputError(f"segments {path}:{line}: expected three integers") from None
        if trial != len(out) + 1:
            raise InputError(f"segments {path}:{line}: trial {trial}, expected {len(out) + 1}")
        if start < 0 or end < start or (out and start <= out[-1][1]):
            raise InputError(
                f"segments {path}:{line}: frames {start}..{end} must be >= 0, in order and not "
                "overlap the trial before"
            )
        out.append((start, end))
    return out


def trial_cuts(
    plan: Sequence[PlannedTrial],
    frames_per_trial: int | None,
    segments: Sequence[tuple[int, int]] | None,
) -> list[tuple[int, int]]:
    """The frames (first, last; 0-based, inclusive) of each trial of a session without an
    operator: ``frames_per_trial`` consecutive frames each, or ``segments``."""
    if (frames_per_trial is None) == (segments is None):
        raise InputError(
            "without prompts, trials are cut by a number of frames per trial or by segments "
            "(one of them)"
        )
    if segments is not None:
        if len(segments) > len(plan):
            raise InputError(f"segments: {len(segments)} trials, the plan has {len(plan)}")
        return list(segments)
    assert frames_per_trial is not None
    if frames_per_trial < 1:
        raise InputError(f"frames per trial {frames_per_trial}: expected an integer >= 1")
    n = frames_per_trial
    return [(i * n, i * n + n - 1) for i in range(len(plan))]
