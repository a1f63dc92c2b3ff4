"""What a learning run writes down: each round's decision as a plain dict (the round record,
``schemas/LearnRound.json``) and the run's result (``learn.json``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from piflog.analysis import verify
from piflog.learn.bounds import BOUND
from piflog.learn.config import LearnConfig
from piflog.learn.posterior import Posterior
from piflog.learn.rounds import Counts, StopReason, TrialRequest
from piflog.model import ActionParams, Grid


def cell_entry(
    counts: Counts,
    flat: int,
    params: ActionParams,
    post: Posterior,
    bounds: tuple[float, float, float],
) -> dict[str, Any]:
    """A cell's entry of a round record: its place and counts, its certified (lower, upper)
    bounds and posterior upper bound (``bounds``), its own and pooled mean forces."""
    lower, upper, posterior_upper = bounds
    return {
        **counts.cell(flat, params, post),
        "lower_bound": lower,
        "upper_bound": upper,
        "mean_force_n": counts.mean_force_n(flat),
        "pooled_force_n": _finite(post.mean_force_n.ravel()[flat]),
        "posterior_upper": posterior_upper,
    }


def round_record(
    *,
    number: int,
    post: Posterior,
    leader: int | None,
    rivals: np.ndarray,
    bounds: dict[int, tuple[float, float, float]],
    separation: dict[str, Any] | None,
    requests: list[TrialRequest],
    stop: StopReason | None,
    rival: int | None,
    counts: Counts,
    params_of: Callable[[int], ActionParams],
    control: dict[str, Any] | None,
    verification: dict[str, Any] | None,
    config: LearnConfig,
    seed: int,
) -> dict[str, Any]:
    """The round's decision as a plain dict (``schemas/LearnRound.json``); ``params_of``: a
    flat cell's set; ``control``, ``verification``: their parts of the record (None: off, not
    verifying)."""

    def entry(flat: int) -> dict[str, Any]:
        return cell_entry(counts, flat, params_of(flat), post, bounds[flat])

    return {
        "round": number,
        "trials": int(counts.trials.sum()),
        "budget": config.budget,
        "leader": None if leader is None else entry(leader),
        "rivals": [entry(int(flat)) for flat in rivals],
        "separation": separation,
        "chosen": [r.to_dict() for r in requests],
        "race_rival": None if rival is None else counts.cell(rival, params_of(rival), post),
        "control_variate": control,
        "phase": "explore" if verification is None else "verify",
        "verification": verification,
        "stop": stop,
        "acquisition": config.acquisition,
        "bound": BOUND if config.verify_share is None else verify.BOUND,
        "confidence": config.confidence,
        "epsilon": config.epsilon,
        "target": config.target,
        "seed": seed,
    }


def verified_best(checked: dict[str, Any], mean_force_n: float | None) -> dict[str, Any]:
    """learn.json's ``best`` from the last record's verification: the fresh trials' counts and
    bounds at the pick, its own mean force, the exploring counts that chose it."""
    return {
        "x_mm": checked["x_mm"],
        "phi_deg": checked["phi_deg"],
        "trials": checked["trials"],
        "successes": checked["successes"],
        "success_rate": checked["successes"] / checked["trials"] if checked["trials"] else None,
        "lower_bound": checked["lower_bound"],
        "upper_bound": checked["upper_bound"],
        "mean_force_n": mean_force_n,
        "selection": checked["selection"],
    }


def leader_best(lead: dict[str, Any]) -> dict[str, Any]:
    """learn.json's ``best`` without verification: the leader's own counts in the bound over
    every cell."""
    return {
        "x_mm": lead["x_mm"],
        "phi_deg": lead["phi_deg"],
        "trials": lead["trials"],
        "successes": lead["successes"],
        "success_rate": lead["successes"] / lead["trials"],
        "lower_bound": lead["lower_bound"],
        "upper_bound": lead["upper_bound"],
        "mean_force_n": lead["mean_force_n"],
    }


def learn_json(
    last: dict[str, Any] | None,
    counts: Counts,
    cell_of: Callable[[ActionParams], int],
    *,
    done: bool,
    rounds: int,
    stopped: StopReason | None,
    config: LearnConfig,
    seed: int,
    grid: Grid,
) -> dict[str, Any]:
    """``learn.json`` from the last round record (``last``, None before any) and the counts
    (:meth:`piflog.learn.learner.Learner.result` says what it holds)."""
    lead = last["leader"] if last is not None else None
    checked = last.get("verification") if last is not None else None
    best = None
    runner_up = None
    refuted: list[dict[str, Any]] = []
    target_met: bool | None = None
    target = config.target
    if checked is not None:
        cell = cell_of(ActionParams(checked["x_mm"], checked["phi_deg"]))
        best = verified_best(checked, counts.mean_force_n(cell))
        runner_up = checked["runner_up"]
        refuted = checked["refuted"]
        if target is not None:
            if checked["lower_bound"] >= target:
                target_met = True
            elif checked["upper_bound"] < target:
                target_met = False
    elif lead is not None:
        best = leader_best(lead)
        if target is not None and done:
            target_met = lead["lower_bound"] >= target
    return {
        "best": best,
        "runner_up": runner_up,
        "refuted": refuted,
        "target": target,
        "target_met": target_met,
        "trials_used": int(counts.trials.sum()),
        "rounds": rounds,
        "stopped": stopped,
        "confidence": config.confidence,
        "bound": BOUND if config.verify_share is None else verify.BOUND,
        "seed": seed,
        "config": config.to_dict(),
        "grid": grid.to_dict(),
    }


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(float(v)) else None
