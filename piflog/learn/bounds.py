"""Anytime-valid bounds on a success probability from a set's own raw counts.

Robbins' beta-binomial mixture (Robbins 1970; Howard, Ramdas, McAuliffe & Sekhon 2021, "Time-
uniform, nonparametric, nonasymptotic confidence sequences", sec. 3): for Bernoulli(p) outcomes
with S successes in n trials and a Beta(a, b) mixing prior,

    M_n(p) = B(a + S, b + n - S) / B(a, b) / (p^S (1 - p)^(n - S))

is a nonnegative martingale with M_0 = 1 under the true p, so by Ville's inequality
P(exists n: M_n(p) >= 1/alpha) <= alpha. The set {p : M_n(p) < 1/alpha} is an interval (log M is
convex in p, smallest at S/n) that holds the true p at every n at once with probability >=
1 - alpha: a *confidence sequence*. It stays valid when the trials were chosen adaptively (when
to try a set may depend on everything seen before; the set's own outcomes are still i.i.d.
given the past) and when the learner stops at a time of its choosing.

Selection among many sets: a bound at level alpha / K for each of the K sets of the grid holds
for all of them at once with probability >= 1 - alpha (a union bound), so it also holds for
whichever set a rule picks from the data, the leader included. :func:`certified_bounds` is
that, for the grid's cells; never apply it to smoothed pseudo-counts, only to a set's own trials.

The prior is the uniform Beta(1, 1) (the classic choice; a prior centred near 0.9 tightens a
0.93 set's bound after 200 trials by 0.01, not worth the argument).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import betaln

from piflog.errors import InputError

#: The bound's name (learn.json ``bound``, the round records).
BOUND = "robbins-beta-binomial-mixture"
PRIOR = (1.0, 1.0)
_NEWTON_STEPS = 8


def log_mixture(p: np.ndarray, successes: np.ndarray, trials: np.ndarray) -> np.ndarray:
    """log M_n(p) for each (p, S, n) (broadcast), with the uniform prior."""
    s = np.asarray(successes, dtype=float)
    n = np.asarray(trials, dtype=float)
    return np.asarray(_log_marginal(s, n) - _log_likelihood(np.asarray(p, dtype=float), s, n - s))


def _log_marginal(s: np.ndarray, n: np.ndarray) -> np.ndarray:
    a, b = PRIOR
    return np.asarray(betaln(a + s, b + n - s) - betaln(a, b))


def _log_likelihood(p: np.ndarray, s: np.ndarray, fail: np.ndarray) -> np.ndarray:
    """S log p + (n - S) log(1 - p), with 0 log 0 = 0 (p kept inside (0, 1))."""
    q = np.clip(p, 1e-300, 1 - 1e-16)
    return np.asarray(s * np.log(q) + fail * np.log1p(-q))


def confidence_sequence(
    successes: np.ndarray | int, trials: np.ndarray | int, alpha: float
) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) of the level-``alpha`` confidence sequence per set: the interval of p
    with log M_n(p) < log(1 / alpha); [0, 1] without trials. With the uniform prior the upper
    end for (S, F) failures is 1 - the lower end for (F, S), so one solver serves both."""
    if not 0 < alpha < 1:
        raise InputError(f"alpha {alpha}: expected 0 < alpha < 1")
    s = np.atleast_1d(np.asarray(successes, dtype=float))
    n = np.atleast_1d(np.asarray(trials, dtype=float))
    s, n = np.broadcast_arrays(s, n)
    # log M(p) < log(1/alpha)  <=>  log-likelihood(p) > log-marginal - log(1/alpha)
    floor = _log_marginal(s, n) - math.log(1 / alpha)
    return _lower_end(s, n - s, floor), 1 - _lower_end(n - s, s, floor)


def _lower_end(s: np.ndarray, fail: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """The p < S / n where S log p + F log(1 - p) = floor, 0 when S = 0.

    Newton's method in u = log p: g(u) = S u + F log(1 - e^u) - floor is concave and
    increasing left of the maximum, so from u0 = floor / S (where g <= 0) the steps rise
    monotonically to the root, quadratically at the end; 8 steps reach ~1e-12 (checked against
    bisection in the tests). With F = 0 the first step is already exact."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        u = np.minimum(floor / s, -1e-12)
        for _ in range(_NEWTON_STEPS):
            e = np.exp(u)
            g = s * u + fail * np.log1p(-e) - floor
            slope = s - fail * e / (1 - e)
            u = np.where(g < 0, u - g / slope, u)
        out = np.where(s > 0, np.exp(u), 0.0)
    return np.asarray(np.nan_to_num(out, nan=0.0))


def certified_bounds(
    successes: np.ndarray, trials: np.ndarray, confidence: float, sets: int
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds that hold for every one of ``sets`` sets, at every number of trials, with
    probability >= ``confidence``: each set's confidence sequence at level (1 - confidence) /
    sets, from its own raw counts."""
    if sets < 1:
        raise InputError(f"sets {sets}: expected >= 1")
    return confidence_sequence(successes, trials, (1 - confidence) / sets)
