"""The learner's decision rule and the rivals it weighs.

The decision rule, everywhere (the leader, each posterior draw): the highest success
probability (for the leader: the posterior mean, among cells with trials of their own); cells
within ``tie_margin`` (default 0.02) of it are tied, and among tied cells the one with the
lowest pooled mean force wins (the paper's second criterion); equal forces fall to the first
cell in x-major order. For the leader a tie is a claim of equal success, so it needs
comparable evidence: a cell ties with the best only if it has at least ``tie_evidence``
(default 3/4) of the best cell's own trials. Without that, a thinly tried cell whose pooled
mean sat just inside the margin won on a newton of force (on the simulator a 12/14 cell beat a
37/37 one).

The far rival: the best tried cell (by the leader's rule) more than :data:`RACE_FAR` kernel
widths from the leader, the endgame race's rival and verification's runner-up.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from scipy.special import betainc

from piflog.learn.posterior import Pooling, Posterior

#: The endgame race's rival lies more than this many kernel widths from the leader (outside
#: the leader's pooling: its kernel weight there is under exp(-4.5) = 0.011).
RACE_FAR = 3.0


class DecisionRule(Protocol):
    """The decision rule on rows of per-cell success values (:func:`decide`, settings bound)."""

    def __call__(
        self, values: np.ndarray, rank: np.ndarray, own: np.ndarray | None = None
    ) -> np.ndarray: ...


def force_rank(post: Posterior) -> np.ndarray:
    """Each cell's rank by pooled mean force (no force: last), ties by cell index."""
    force = np.nan_to_num(post.mean_force_n.ravel(), nan=np.inf)
    size = force.size
    order = np.lexsort((np.arange(size), force))
    rank = np.empty(size, dtype=int)
    rank[order] = np.arange(size)
    return rank


def decide(
    values: np.ndarray,
    rank: np.ndarray,
    own: np.ndarray | None,
    *,
    tie_margin: float,
    tie_evidence: float | None,
) -> np.ndarray:
    """The decision rule on rows of per-cell success values (-inf: not eligible): the
    lowest force rank among the cells within ``tie_margin`` of the row's best. With
    ``own`` (each cell's own trials: the leader's rule) a cell ties with the row's best
    (its first highest) only with ``tie_evidence`` of that cell's own trials as well."""
    top = values.max(axis=-1, keepdims=True)
    tied = values >= top - tie_margin
    if own is not None and tie_evidence is not None:
        best = values.argmax(axis=-1)
        tied &= own >= tie_evidence * own[best][:, None]
        tied[np.arange(best.size), best] = True
    return np.asarray(np.where(tied, rank, rank.size).argmin(axis=-1))


def far_rival(
    post: Posterior,
    rank: np.ndarray,
    leader: int,
    *,
    pooling: Pooling,
    own: np.ndarray,
    rule: DecisionRule,
) -> int | None:
    """The best tried cell (by the leader's decision ``rule``; ``own``: each cell's own
    trials) more than :data:`RACE_FAR` kernel widths from the leader: the race's rival and
    verification's runner-up."""
    lx, lp = divmod(leader, pooling.kp.shape[0])
    weight = np.outer(pooling.kx[:, lx], pooling.kp[lp, :])  # the leader's kernel
    far = (weight < math.exp(-0.5 * RACE_FAR**2)).ravel() & (own > 0)
    if not far.any():
        return None
    mean = post.mean.ravel()
    return int(rule(np.where(far, mean, -np.inf)[None, :], rank, own)[0])


def rival_chance(post: Posterior, leader: int, rival: int | None) -> float:
    """The posterior probability that ``rival`` beats the leader's pooled mean (0 without
    one)."""
    if rival is None:
        return 0.0
    a, b = post.alpha.ravel()[rival], post.beta.ravel()[rival]
    return float(1 - betainc(a, b, post.mean.ravel()[leader]))
