"""The certificate's bound (piflog.learn.bounds): Robbins' beta-binomial mixture confidence
sequence solves its defining equation and holds at every n at once."""

from __future__ import annotations

import math

import numpy as np
import pytest

from piflog.learn.bounds import certified_bounds, confidence_sequence, log_mixture


def test_the_confidence_sequence_solves_its_defining_equation() -> None:
    s, n, alpha = np.array([0, 3, 7, 10, 150]), np.array([10, 10, 10, 10, 160]), 0.01
    lower, upper = confidence_sequence(s, n, alpha)
    rate = s / n
    assert (lower <= rate).all() and (rate <= upper).all()
    assert lower[0] == 0.0 and upper[3] == 1.0  # 0/10 and 10/10 reach the ends
    for k in range(len(s)):  # log M_n = log(1/alpha) exactly at the inner ends
        for end in (lower[k], upper[k]):
            if 0 < end < 1:
                assert log_mixture(end, s[k], n[k]) == pytest.approx(math.log(1 / alpha), 1e-9)
    # no trials: nothing known; more trials at the same rate: narrower
    lower0, upper0 = confidence_sequence(0, 0, 0.05)
    assert lower0 == 0.0 and upper0 == 1.0
    lo_small, _ = confidence_sequence(9, 10, alpha)
    lo_big, _ = confidence_sequence(90, 100, alpha)
    assert lo_big[0] > lo_small[0]
    # the union bound over the grid: a 5/5 set, 95 % over 585 sets (the 0.15 is the
    # fixed-n bound; the anytime-valid one pays a little more)
    lo, up = certified_bounds(np.array([5]), np.array([5]), 0.95, 585)
    assert 0.09 < lo[0] < 0.15 and up[0] == 1.0


def test_the_confidence_sequence_holds_at_every_n_at_once() -> None:
    """Ville: over 2000 sequences of 300 Bernoulli(0.9) trials, the truth leaves the 90 %
    sequence at some n in at most 10 % of them; a fixed-n interval read at every n does not."""
    rng = np.random.default_rng(1)
    p, alpha = 0.9, 0.1
    wins = np.cumsum(rng.random((2000, 300)) < p, axis=1)
    n = np.broadcast_to(np.arange(1, 301), wins.shape)
    lower, upper = confidence_sequence(wins.ravel(), n.ravel(), alpha)
    left = ((lower > p) | (upper < p)).reshape(wins.shape).any(axis=1)
    assert left.mean() <= alpha
    # the same check has power: the normal-approximation interval at each n leaves far more often
    rate = wins / n
    half = 1.645 * np.sqrt(np.maximum(rate * (1 - rate), 1e-12) / n)
    assert (np.abs(rate - p) > half).any(axis=1).mean() > 3 * alpha
