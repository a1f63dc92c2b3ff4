"""What the learner and its runner exchange: a round's trial requests (:class:`TrialRequest`),
the :class:`TrialObservation` of each trial run, the :class:`Round` that holds a decision; and
the per-cell :class:`Counts` the observations add up to.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from piflog.learn.posterior import Posterior
from piflog.model import ActionParams, Perturbation

StopReason = Literal["target", "separated", "budget", "refuted"]
Phase = Literal["explore", "verify"]


@dataclass(frozen=True)
class TrialRequest:
    """Run set ``params`` once more: ``rep`` = the set's trials so far + 1 (so the noise seed
    ``trial_seed(session seed, params, rep)`` is a sweep's), chosen in ``round`` for ``reason``."""

    params: ActionParams
    rep: int
    round: int
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "x_mm": self.params.x_mm,
            "phi_deg": self.params.phi_deg,
            "rep": self.rep,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class TrialObservation:
    """What came back from one trial: its set, repetition, verdict, highest bottle-crate
    contact force (the trial table's ``max_contact_force_n``; None when not recorded) and the
    pose perturbation it ran under (None when unknown: then no control variate)."""

    params: ActionParams
    rep: int
    success: bool
    contact_force_n: float | None = None
    perturbation: Perturbation | None = None


@dataclass(frozen=True)
class Round:
    """One round's decision: its number (0 = the initial design), the trials to run (empty
    once the learner stops), the plain record of the decision (schema
    ``schemas/LearnRound.json``), and the stop reason when it stopped."""

    number: int
    requests: tuple[TrialRequest, ...]
    record: dict[str, Any]
    stop: StopReason | None = None


@dataclass
class Counts:
    """Per cell (grid-shaped): trials, successes, the sum of measured contact forces and the
    trials that measured one."""

    trials: np.ndarray
    successes: np.ndarray
    force_sum: np.ndarray
    force_trials: np.ndarray

    def selection(self, flat: int, post: Posterior) -> dict[str, Any]:
        """A cell's own counts and posterior mean (how it stood when chosen for verification)."""
        return {
            "trials": int(self.trials.ravel()[flat]),
            "successes": int(self.successes.ravel()[flat]),
            "estimate": float(post.mean.ravel()[flat]),
        }

    def cell(self, flat: int, params: ActionParams, post: Posterior) -> dict[str, Any]:
        """A cell's place (``params``), own counts and posterior mean (the race rival's whole
        entry)."""
        return {"x_mm": params.x_mm, "phi_deg": params.phi_deg, **self.selection(flat, post)}

    def mean_force_n(self, flat: int) -> float | None:
        """The cell's own mean measured contact force (None: none measured)."""
        nf = int(self.force_trials.ravel()[flat])
        return float(self.force_sum.ravel()[flat]) / nf if nf else None
