"""The stop rule's figures on synthetic Bernoulli sequences (target 0.90 at 95 %, checked after
every trial), its bound against a brute-force search, and the trial table it reads.

The sequences are checked through critical counts: at a fixed q the lower end's test statistic
log M_n(q) grows with the successes at each n, so "the running lower bound reaches the target by
trial n" is "S_k >= the fewest successes rejecting q = target at some k <= n" (likewise the
upper end with failures). That table costs one evaluation per (n, S) pair, and then 10,000
sequences of 1,000 trials are integer comparisons. The table is checked against
``verify_sequence`` itself on sequences of every kind."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import polars as pl
import pytest

from piflog.analysis.verify import (
    BetaPrior,
    StopPriors,
    log_mixture_lower,
    lower_bound,
    more_trials,
    running_bounds,
    set_outcomes,
    upper_bound,
    verify_sequence,
)
from piflog.errors import InputError
from piflog.model import ActionParams
from piflog.recording.trialsummary import TRIAL_SCHEMA

TARGET = 0.90
CONFIDENCE = 0.95
PRIORS = StopPriors.for_target(TARGET)
LEVEL = math.log(1 / (1 - CONFIDENCE))
HORIZON = 1000
RUNS = 10_000
ERROR_RUNS = 20_000


def critical_counts(q: float, prior: BetaPrior, horizon: int) -> np.ndarray:
    """crit[n - 1]: the fewest successes in n trials whose lower-end test rejects "p <= q"
    (horizon + 1: none does)."""
    n = np.arange(1, horizon + 1)[:, None]
    s = np.arange(0, horizon + 1)[None, :]
    valid = s <= n
    rejects = valid & (log_mixture_lower(np.minimum(s, n), n - np.minimum(s, n), q, prior) >= LEVEL)
    return np.where(rejects.any(axis=1), rejects.argmax(axis=1), horizon + 1)


CERTIFY = critical_counts(TARGET, PRIORS.lower, HORIZON)  # successes that certify
REFUTE = critical_counts(1 - TARGET, PRIORS.upper.mirrored(), HORIZON)  # failures that refute


def first_decisions(rate: float, runs: int, horizon: int, seed: int) -> tuple[np.ndarray, ...]:
    """The trial count at which each of ``runs`` sequences of true ``rate`` is first certified
    and first refuted (horizon + 1: not within ``horizon``)."""
    x = np.random.default_rng(seed).random((runs, horizon)) < rate
    s = np.cumsum(x, axis=1, dtype=np.int32)
    f = np.arange(1, horizon + 1, dtype=np.int32) - s
    out = []
    for hit in (s >= CERTIFY[:horizon], f >= REFUTE[:horizon]):
        out.append(np.where(hit.any(axis=1), hit.argmax(axis=1) + 1, horizon + 1))
    return tuple(out)


def test_the_critical_counts_are_verify_sequences_decisions():
    rng = np.random.default_rng(11)
    for rate in (0.99, 0.95, 0.90, 0.80, 0.60):
        for _ in range(4):
            x = rng.random(150) < rate
            verdict = verify_sequence(x, TARGET, CONFIDENCE)
            s = np.cumsum(x)
            f = np.arange(1, 151) - s
            certified = np.flatnonzero(s >= CERTIFY[:150])
            refuted = np.flatnonzero(f >= REFUTE[:150])
            first = {
                "certified": int(certified[0]) + 1 if certified.size else None,
                "refuted": int(refuted[0]) + 1 if refuted.size else None,
            }
            if verdict.decision == "continue":
                assert first == {"certified": None, "refuted": None}, rate
            else:
                assert verdict.decided_after == first[verdict.decision], (rate, verdict)


MEDIAN_CASES = [(0.99, "certified", 50), (0.97, "certified", 100), (0.70, "refuted", 30)]


@pytest.mark.parametrize(("rate", "decision", "within"), MEDIAN_CASES)
def test_median_trials_to_a_decision(rate, decision, within):
    certified, refuted = first_decisions(rate, RUNS, 300, seed=int(rate * 100))
    first = certified if decision == "certified" else refuted
    median = float(np.median(first))
    print(f"true rate {rate}: {decision} after a median of {median:g} trials")
    assert median <= within
    wrong = float(((refuted if decision == "certified" else certified) <= 300).mean())
    print(f"true rate {rate}: the other decision (wrong) within 300 trials in {wrong:.4f}")
    assert wrong <= 1 - CONFIDENCE


@pytest.mark.parametrize(
    ("rate", "wrong"), [(0.89, "certified"), (0.90, "refuted"), (0.91, "refuted")]
)
def test_a_wrong_decision_is_rare_however_often_it_is_checked(rate, wrong):
    """Checked after each of 1,000 trials: certified although p < 0.9, or refuted although
    p >= 0.9, at most 1 - confidence of the time."""
    certified, refuted = first_decisions(rate, ERROR_RUNS, HORIZON, seed=int(rate * 1000))
    errors = float(((certified if wrong == "certified" else refuted) <= HORIZON).mean())
    print(f"true rate {rate}: {wrong} within {HORIZON} trials in {errors:.4f} of {ERROR_RUNS}")
    assert errors <= 1 - CONFIDENCE


def test_clopper_pearson_checked_as_often_is_wrong_more_often():
    """Why a confidence sequence: the one-sided 95 % Clopper-Pearson lower bound, looked at
    after each of 1,000 trials of a 0.89 set, reaches 0.9 in far more than 5 % of the
    sequences (the same sequences as the wrongly-certified case above)."""
    from scipy.stats import binom

    n = np.arange(1, HORIZON + 1)
    # Clopper-Pearson's lower bound reaches q once P(Bin(n, q) >= S) <= alpha
    crit = binom.ppf(CONFIDENCE, n, TARGET) + 1
    x = np.random.default_rng(890).random((ERROR_RUNS, HORIZON)) < 0.89
    s = np.cumsum(x, axis=1)
    wrong = float((s >= crit).any(axis=1).mean())
    once = float((s[:, -1] >= crit[-1]).mean())
    print(f"Clopper-Pearson at 0.89: certified within {HORIZON} trials in {wrong:.4f}")
    print(f"Clopper-Pearson at 0.89: certified at trial {HORIZON} alone in {once:.4f}")
    assert wrong > 2 * (1 - CONFIDENCE) and once <= 1 - CONFIDENCE


def test_at_the_target_itself_ville_holds_with_little_slack():
    """At p = target exactly, "p >= target" is true, and the lower end's test of "p <= target"
    still rejects at most 1 - confidence of the time (Ville): nearly all of it within 1,000
    trials, so the bound is not loose. Three binomial standard errors of slack."""
    certified, _ = first_decisions(TARGET, ERROR_RUNS, HORIZON, seed=900)
    rate = float((certified <= HORIZON).mean())
    print(f"true rate {TARGET}: certified within {HORIZON} trials in {rate:.4f}")
    alpha = 1 - CONFIDENCE
    assert 0.02 < rate <= alpha + 3 * math.sqrt(alpha * (1 - alpha) / ERROR_RUNS)


@pytest.mark.parametrize(("s", "n"), [(1, 1), (9, 9), (18, 20), (47, 50), (30, 60), (300, 310)])
def test_lower_bound_is_the_edge_of_the_rejected_set(s, n):
    """A grid search: every q below L_n is rejected, none above it (to the grid's step)."""
    alpha = 1 - CONFIDENCE
    for prior in (PRIORS.lower, BetaPrior(1, 1), BetaPrior(30, 5)):
        q = np.linspace(1e-6, 1 - 1e-6, 200_001)
        rejected = log_mixture_lower(s, n - s, q, prior) >= math.log(1 / alpha)
        edge = float(q[np.argmin(rejected)]) if not rejected.all() else 1.0
        assert rejected[q < edge].all()  # the rejected set is an interval [0, L)
        found = float(lower_bound(s, n, alpha, prior)[0])
        assert abs(found - edge) <= 1e-5, (prior, found, edge)
        # the upper end is the same rule on failures
        up = float(upper_bound(s, n, alpha, prior.mirrored())[0])
        mirrored = float(lower_bound(n - s, n, alpha, prior)[0])
        assert up == pytest.approx(1 - mirrored)


def test_running_bounds_never_move_back_and_hold_the_verdict():
    rng = np.random.default_rng(3)
    for rate in (0.5, 0.9, 0.99):
        x = rng.random(400) < rate
        low, up = running_bounds(x, CONFIDENCE, PRIORS)
        assert (np.diff(low) >= 0).all() and (np.diff(up) <= 0).all()
        assert (low <= up).all()
        verdict = verify_sequence(x, TARGET, CONFIDENCE)
        assert (verdict.lower_bound, verdict.upper_bound) == (low[-1], up[-1])
        assert verdict.trials == 400 and verdict.successes == int(x.sum())


@pytest.mark.parametrize(
    ("s", "n"), [(1, 1), (10, 10), (20, 20), (30, 30), (14, 20), (16, 20), (40, 50)]
)
def test_more_trials_is_the_median_time_to_a_decision(s, n):
    """Go on at the rate more_trials assumes, 4,000 times with other draws than its own:
    its figure is the simulated median time to a decision (either): about half of the
    sequences are decided within it. (The time is lumpy, a run of successes certifies at
    once, so the share, not the distance to another sample's median, is what holds.)"""
    predicted = more_trials(s, n, TARGET, CONFIDENCE, PRIORS)
    assert predicted is not None
    rate = (s + 0.5) / (n + 1)
    horizon = HORIZON - n
    x = np.random.default_rng(n + s).random((4000, horizon)) < rate
    cs = s + np.cumsum(x, axis=1, dtype=np.int32)
    cn = n + np.arange(1, horizon + 1)
    decided = (cs >= CERTIFY[cn - 1]) | (cn - cs >= REFUTE[cn - 1])
    assert decided.any(axis=1).all()
    first = decided.argmax(axis=1) + 1
    median = float(np.median(first))
    within = float((first <= predicted).mean())
    print(f"{s}/{n}: more_trials {predicted}, simulated median {median:g}, {within:.2f} within")
    assert within >= 0.45 and float((first < predicted).mean()) <= 0.55


def test_no_decision_in_sight_at_the_target_rate():
    assert more_trials(899, 999, TARGET, CONFIDENCE, PRIORS) is None
    verdict = verify_sequence([True] * 9 + [False], TARGET, CONFIDENCE)
    assert verdict.decision == "continue" and verdict.decided_after is None


@pytest.mark.parametrize("bad", [0.0, 1.0, 1.5, -0.1])
def test_probabilities_outside_zero_one_are_input_errors(bad):
    with pytest.raises(InputError, match="strictly between 0 and 1"):
        verify_sequence([True], bad, CONFIDENCE)
    with pytest.raises(InputError, match="strictly between 0 and 1"):
        verify_sequence([True], TARGET, bad)
    with pytest.raises(InputError, match="target"):
        StopPriors.for_target(bad)


def trial_table(rows: list[dict[str, Any]]) -> pl.DataFrame:
    defaults = {"file": "/r/a.mcap", "session": "s", "source": "real", "complete": True}
    full = [
        {**defaults, "key": f"k{i}", "rep": 1, "start_ns": i, **row} for i, row in enumerate(rows)
    ]
    return pl.DataFrame(full, schema=TRIAL_SCHEMA)


def test_set_outcomes_in_recorded_order():
    table = trial_table(
        [
            {"trial": 2, "x_mm": 3.5, "phi_deg": 5.0, "success": False, "start_ns": 20},
            {"trial": 1, "x_mm": 3.5, "phi_deg": 5.0, "success": True, "start_ns": 10},
            {"trial": 3, "x_mm": 0.0, "phi_deg": 5.0, "success": True, "start_ns": 30},
            {"trial": 4, "x_mm": 3.5, "phi_deg": 5.0, "success": True, "start_ns": 40},
        ]
    )
    got = set_outcomes(table, ActionParams(3.5, 5))
    assert got.dtype == bool and got.tolist() == [True, False, True]


def test_set_outcomes_refuses_what_it_cannot_bound():
    cells = [(float(x), 5.0) for x in range(8)]
    table = trial_table(
        [
            {"trial": i + 1, "x_mm": x, "phi_deg": p, "success": True}
            for i, (x, p) in enumerate(cells)
        ]
    )
    with pytest.raises(InputError, match=r"x=20,phi=5: no trial .* x=7,phi=5, x=6,phi=5, .*of 8"):
        set_outcomes(table, ActionParams(20, 5))
    unlabelled = trial_table(
        [
            {"trial": 1, "x_mm": 3.5, "phi_deg": 5.0, "success": True},
            {"trial": 2, "x_mm": 3.5, "phi_deg": 5.0, "success": None},
        ]
    )
    needle = r"trial 2 of /r/a.mcap has no label d; label it: piflog label /r/a.mcap --trial 2"
    with pytest.raises(InputError, match=needle):
        set_outcomes(unlabelled, ActionParams(3.5, 5))
    mixed = trial_table(
        [
            {"trial": 1, "x_mm": 3.5, "phi_deg": 5.0, "success": True, "source": "sim"},
            {"trial": 2, "x_mm": 3.5, "phi_deg": 5.0, "success": True},
        ]
    )
    with pytest.raises(InputError, match="1 simulated and 1 real trials"):
        set_outcomes(mixed, ActionParams(3.5, 5))
    with pytest.raises(InputError, match="no complete trial"):
        set_outcomes(trial_table([]), ActionParams(3.5, 5))
