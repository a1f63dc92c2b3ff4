"""The settings of a learning run (:class:`LearnConfig`), checked when made and recorded with
the session (``to_dict`` / ``from_dict``: a setting recorded before it existed takes the rule
of its time).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from piflog.errors import InputError
from piflog.learn.posterior import BANDWIDTH

ACQUISITIONS = ("ttts", "lucb", "elimination")

#: A quarter of the paper's 13 x 45 x 5 = 2925 trials.
DEFAULT_BUDGET = 731


@dataclass(frozen=True)
class LearnConfig:
    """Settings of a learning run (all but ``target`` have defaults the acceptance run uses).

    ``budget``: trials at most; ``target``: stop once the leader's certified lower bound reaches it
    (None: never); ``confidence``: of the certificate; ``epsilon``: the separation rule's slack;
    ``round_size``: trials per round after the initial design (fixed, so that the decisions do
    not depend on the number of workers); ``initial_share``: of the budget spent on the initial
    sub-grid; ``bandwidth``: the posterior's kernel (mm, deg); ``tie_margin``: success
    probabilities this close are tied (then force decides); ``tie_evidence``: for the leader, a
    cell within ``tie_margin`` is tied only if it has at least this share of the best cell's own
    trials (None: any, the rule of recordings made before this setting existed);
    ``acquisition``: ``ttts`` (top-two Thompson sampling), ``lucb`` or ``elimination``;
    ``race_share``: the last share of the budget spent on the endgame race
    (:mod:`piflog.learn.acquisition`; ``ttts`` only; None: no race, the rule of recordings made
    before it existed); ``control_variate``: correct the decision's counts by the trials'
    perturbations (:mod:`piflog.learn.control`; only when every trial carries one; False is the
    rule of recordings made before it existed); ``rivals``: how many rivals a round record
    lists; ``verify_share``: the share of the budget kept for verification, fresh trials at the
    chosen set whose certificate needs no split over the cells
    (:mod:`piflog.learn.verification`; None: no verification, the certificate from the leader's
    exploring counts over every cell, the rule of recordings made before it existed);
    ``verify_min_share``: while the pick is not clear (the best far rival has
    :data:`~piflog.learn.learner.UNCLEAR_CHANCE` of beating it) exploring goes on until only
    this share of the budget is left."""

    budget: int = DEFAULT_BUDGET
    target: float | None = None
    confidence: float = 0.95
    epsilon: float = 0.02
    round_size: int = 16
    initial_share: float = 0.15
    bandwidth: tuple[float, float] = BANDWIDTH
    tie_margin: float = 0.02
    tie_evidence: float | None = 0.75
    acquisition: str = "ttts"
    race_share: float | None = 0.3
    control_variate: bool = True
    rivals: int = 5
    verify_share: float | None = 0.3
    verify_min_share: float = 0.25

    def __post_init__(self) -> None:
        if not isinstance(self.budget, int) or self.budget < 1:
            raise InputError(f"budget {self.budget}: expected a whole number of trials >= 1")
        if self.target is not None and not 0 < self.target < 1:
            raise InputError(
                f"target {self.target}: expected a success probability strictly between 0 and 1"
            )
        if not 0 < self.confidence < 1:
            raise InputError(
                f"confidence {self.confidence}: expected a probability strictly between 0 and 1"
            )
        if not 0 <= self.epsilon < 1:
            raise InputError(f"epsilon {self.epsilon}: expected 0 <= epsilon < 1")
        if not isinstance(self.round_size, int) or self.round_size < 1:
            raise InputError(f"round size {self.round_size}: expected a whole number >= 1")
        if not 0 < self.initial_share <= 1:
            raise InputError(f"initial share {self.initial_share}: expected 0 < share <= 1")
        if self.tie_evidence is not None and not 0 <= self.tie_evidence <= 1:
            raise InputError(
                f"tie evidence {self.tie_evidence}: expected a share of trials from 0 to 1"
            )
        if self.race_share is not None and not 0 <= self.race_share <= 1:
            raise InputError(f"race share {self.race_share}: expected a share of the budget, 0..1")
        if self.verify_share is not None and not 0 < self.verify_share < 1:
            raise InputError(
                f"verify share {self.verify_share}: expected a share of the budget, 0 < s < 1"
            )
        if self.verify_share is not None and not 0 < self.verify_min_share <= self.verify_share:
            raise InputError(
                f"verify min share {self.verify_min_share}: expected 0 < it <= the verify "
                f"share {self.verify_share}"
            )
        if len(self.bandwidth) != 2 or min(self.bandwidth) <= 0:
            raise InputError(f"bandwidth {self.bandwidth}: expected (mm, deg), both > 0")
        if self.acquisition not in ACQUISITIONS:
            raise InputError(
                f"acquisition {self.acquisition!r}: expected one of {', '.join(ACQUISITIONS)}"
            )

    def to_dict(self) -> dict[str, Any]:
        return {
            "budget": self.budget,
            "target": self.target,
            "confidence": self.confidence,
            "epsilon": self.epsilon,
            "round_size": self.round_size,
            "initial_share": self.initial_share,
            "bandwidth": list(self.bandwidth),
            "tie_margin": self.tie_margin,
            "tie_evidence": self.tie_evidence,
            "acquisition": self.acquisition,
            "race_share": self.race_share,
            "control_variate": self.control_variate,
            "rivals": self.rivals,
            "verify_share": self.verify_share,
            "verify_min_share": self.verify_min_share,
        }

    @property
    def explore_budget(self) -> int:
        """The trials of the exploring phase: all of the budget without verification, else
        the budget less its verification share (at least one trial each)."""
        if self.verify_share is None:
            return self.budget
        return max(1, min(self.budget - 1, round((1 - self.verify_share) * self.budget)))

    @property
    def explore_limit(self) -> int:
        """The most trials exploring may take while the pick is not clear."""
        if self.verify_share is None:
            return self.budget
        share = self.verify_min_share
        return max(self.explore_budget, min(self.budget - 1, round((1 - share) * self.budget)))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LearnConfig:
        """The settings :meth:`to_dict` wrote (a learning session's record)."""
        values = dict(data)
        values.setdefault("tie_evidence", None)  # recorded before it existed: the old rule
        values.setdefault("race_share", None)  # likewise: no endgame race
        values.setdefault("control_variate", False)  # likewise: raw counts
        values.setdefault("verify_share", None)  # likewise: no verification phase
        if "bandwidth" in values:
            values["bandwidth"] = tuple(values["bandwidth"])
        return cls(**values)
