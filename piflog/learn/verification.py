"""Select, then verify (``verify_share``, default 0.3 of the budget). The rounds
(:mod:`piflog.learn.acquisition`) explore until the exploring share of the budget is spent, or
earlier once the pick is clear (no rival's model-based upper bound reaches the leader's bound
over every cell, the ``separated`` stop rule of :mod:`piflog.learn.learner`). Then the leader is
the pick, and every later round runs fresh trials at the pick only. The certificate comes from
those fresh trials alone, at the full level: the choice was made before them, so no split over
the cells is needed, and the winner's luck in exploring (on a plateau of near-ties the winner is
its luckiest cell) does not reach it. The bound is the stop rule's
(:mod:`piflog.analysis.verify`): an anytime-valid one-sided confidence sequence, so the run may
stop on ``target`` after any round and a resume is exact; its lower end's prior is centred on
the pick's exploring estimate (made before the fresh trials, so allowed). If the fresh trials
refute the pick (its upper bound below ``target``, or below the runner-up's model-based lower
estimate; the runner-up is the best tried cell far from the pick, the race's rival), the record
says so and the rest of the budget verifies the runner-up.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.special import betaincinv

from piflog.analysis import verify
from piflog.learn.posterior import Posterior
from piflog.learn.rounds import Counts, StopReason
from piflog.model import ActionParams


@dataclass
class Verification:
    """The verification phase's state: the chosen cell, its exploring counts when chosen,
    the certificate's priors (centred on its exploring estimate, made before the fresh
    trials), the runner-up (the best far rival) with its model-based lower estimate, the
    fresh outcomes in order, and the picks verification refuted before this one."""

    cell: int
    selection: dict[str, Any]
    priors: verify.StopPriors
    runner_up: int | None
    runner_up_entry: dict[str, Any] | None
    outcomes: list[bool] = field(default_factory=list)
    refuted: list[dict[str, Any]] = field(default_factory=list)
    _memo: tuple[int, float, float] = (0, 0.0, 1.0)  # (trials, running lower, running upper)

    def bounds(self, confidence: float) -> tuple[float, float]:
        """The certificate's running (lower, upper) after the fresh trials so far (each
        round extends the memo by its own trials' bounds only)."""
        done, low, up = self._memo
        n = len(self.outcomes)
        if n > done:
            s = np.cumsum(self.outcomes)[done:]
            k = np.arange(done + 1, n + 1)
            alpha = 1 - confidence
            low = max(low, float(verify.lower_bound(s, k, alpha, self.priors.lower).max()))
            up = min(up, float(verify.upper_bound(s, k, alpha, self.priors.upper).min()))
            self._memo = (n, low, up)
        return low, up


def start_verification(
    post: Posterior,
    counts: Counts,
    leader: int,
    runner_up: tuple[int, ActionParams] | None,
    confidence: float,
) -> Verification:
    """The choice is made: the leader, its exploring counts, and the runner-up (its cell and
    set, None without one)."""
    selection = counts.selection(leader, post)
    runner = None
    entry = None
    if runner_up is not None:
        runner, runner_params = runner_up
        a, b = post.alpha.ravel()[runner], post.beta.ravel()[runner]
        lower = float(betaincinv(a, b, 1 - confidence))
        entry = {**counts.cell(runner, runner_params, post), "lower_estimate": lower}
    priors = verify.StopPriors.around(selection["estimate"])
    return Verification(leader, selection, priors, runner, entry)


def verify_step(
    v: Verification,
    post: Posterior,
    counts: Counts,
    params: ActionParams,
    *,
    target: float | None,
    confidence: float,
    budget_spent: bool,
) -> tuple[StopReason | None, Verification]:
    """The certificate after the fresh trials so far (``params``: the pick's set): stop on the
    target, or refute the pick (its upper bound below the target or the runner-up's lower
    estimate) and move the rest of the budget to the runner-up; with no runner-up left (or
    ``budget_spent``) a pick refuted by the target stops the run. Returns the stop and the
    verification from here on."""
    lower, upper = v.bounds(confidence)
    if target is not None and lower >= target:
        return "target", v
    against = None
    if target is not None and upper < target:
        against = "target"
    elif v.runner_up_entry is not None and upper < v.runner_up_entry["lower_estimate"]:
        against = "runner-up"
    if against is None:
        return None, v
    refuted = {
        **certificate_counts(v, params),
        "lower_bound": lower,
        "upper_bound": upper,
        "against": against,
        "selection": v.selection,
    }
    if v.runner_up is None or budget_spent:
        v.refuted.append(refuted)
        return ("refuted" if against == "target" else None), v
    runner = v.runner_up
    selection = counts.selection(runner, post)
    priors = verify.StopPriors.around(selection["estimate"])
    return None, Verification(runner, selection, priors, None, None, refuted=[*v.refuted, refuted])


def certificate_counts(v: Verification, params: ActionParams) -> dict[str, Any]:
    """The pick's set (``params``) and its fresh trials' counts."""
    return {
        "x_mm": params.x_mm,
        "phi_deg": params.phi_deg,
        "trials": len(v.outcomes),
        "successes": int(sum(v.outcomes)),
    }


def verification_record(v: Verification, params: ActionParams, confidence: float) -> dict[str, Any]:
    """The verification's part of a round record (``params``: the pick's set)."""
    lower, upper = v.bounds(confidence)
    return {
        **certificate_counts(v, params),
        "lower_bound": lower,
        "upper_bound": upper,
        "selection": v.selection,
        "prior": v.priors.to_dict(),
        "runner_up": v.runner_up_entry,
        "refuted": v.refuted,
    }
