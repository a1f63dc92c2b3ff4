"""The stop rule at the robot: an anytime-valid interval on one set's success probability, and
the decision it supports (certified, refuted, continue).

The operator labels a trial, looks at the bound, and decides whether to go on; they will look
after every trial. A fixed-sample interval (Clopper-Pearson) checked that often is wrong far
more often than its level says, so each end of the interval here is a *confidence sequence*:
a bound that holds at every trial count at once, so that it may be checked after every trial
and the session stopped whenever it says so.

Each end is a one-sided mixture of likelihood ratios (Robbins 1970; Howard, Ramdas, McAuliffe
& Sekhon 2021, sec. 3). For the lower end, the hypothesis "p <= q" is tested by

    M_n(q) = int_{p1 > q} (p1 / q)^S ((1 - p1) / (1 - q))^F dpi(p1)  +  pi(p1 <= q),

S successes and F failures in n trials and pi a Beta prior over the alternatives: a mixture of
likelihood ratios, each a nonnegative supermartingale under any p <= q (the second term is the
trivial bet), so by Ville's inequality P(exists n: M_n(q) >= 1 / alpha) <= alpha. M_n(q)
decreases in q up to S / n and stays below 1 past it, so the rejected q form an interval [0,
L_n), and L_n is a lower bound on p at every n at once with probability >= 1 - alpha. The
upper end is the same test mirrored (failures for successes). The running maximum of L_n (the
running minimum of U_n) is still valid and never moves back: the operator never sees a
certificate withdrawn.

Why this bound: the prior puts the test's power where the decision is. For a target t the
lower end's prior is Beta(4 / (1 - t), 1): its mass sits on failure rates about a quarter of
the target's, the sets worth certifying (measured in tests/analysis/test_verify.py on 10,000
Bernoulli sequences per case, target 0.90 at 95 %: true rate 0.99 certified after a median of
35 trials, 0.97 after 60; the uniform prior needs 94 and 153). The upper end's prior is
uniform: a set far below the target (0.70) is refuted after a median of 20 trials. Each end
is a one-sided bound at the full level 1 - confidence; only one of the two decisions can be
wrong for any true p (certified is wrong only when p < t, refuted only when p >= t), so the
error rate of the decision is at most 1 - confidence however often it is checked. (The two
ends together cover p with probability >= 1 - 2 (1 - confidence).)

``piflog learn``'s verification phase uses the same bound, the lower end's prior centred on
its exploring estimate of the chosen set (:meth:`StopPriors.around`): that estimate comes
from trials made before the verification's, so the prior may depend on it, and the
certificate still rests on the verification trials alone. Measured against the uniform prior
at 300 trials of a 0.93 set (one-sided 95 %, 4,000 draws): the median distance from the
truth to the bound is 0.049 with the centred prior (strength 100, its centre off by
0.015 +- 0.02, as a winner's exploring estimate is) against 0.064 with the uniform one.
"""

from __future__ import annotations

import functools
import math
import shlex
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import polars as pl
from scipy.special import betainc, betaln

from piflog.analysis.sets import at_set, nearest_sets
from piflog.errors import InputError
from piflog.model import ActionParams

Decision = Literal["certified", "refuted", "continue"]

#: The bound's name (learn.json ``bound``, verify's output).
BOUND = "one-sided-beta-mixture-confidence-sequence"
#: The lower end's prior for a target t is Beta(LOWER_PRIOR_SCALE / (1 - t), 1).
LOWER_PRIOR_SCALE = 4.0
#: Prior strength (a + b) of the prior centred on an estimate (:meth:`StopPriors.around`).
AROUND_STRENGTH = 100.0
#: more_trials() and trials_to_certify() look this far ahead before they say no decision is
#: in sight.
HORIZON = 5000
_BISECTIONS = 48


@dataclass(frozen=True)
class BetaPrior:
    """Beta(a, b) over the alternative success probabilities of one end's test."""

    a: float
    b: float

    def mirrored(self) -> BetaPrior:
        return BetaPrior(self.b, self.a)


@dataclass(frozen=True)
class StopPriors:
    """The priors of the lower and the upper end (module docstring)."""

    lower: BetaPrior
    upper: BetaPrior

    @classmethod
    def for_target(cls, target: float) -> StopPriors:
        """The verify command's priors for a target: the lower end's mass on failure rates
        about a quarter of the target's, the upper end's uniform."""
        _check_probability("target", target)
        return cls(BetaPrior(LOWER_PRIOR_SCALE / (1 - target), 1.0), BetaPrior(1.0, 1.0))

    @classmethod
    def around(cls, estimate: float, strength: float = AROUND_STRENGTH) -> StopPriors:
        """The lower end's prior centred on an estimate made before the trials it is applied
        to (learn's exploring estimate of its pick, clipped to [0.02, 0.98]): the certificate
        is tightest where the set is expected to be. The upper end's is uniform: it is there to
        refute, and a centred prior would hold it up when the fresh trials contradict the
        estimate (0 of 48 left a prior centred on 0.84 at an upper bound of 0.72)."""
        m = min(max(float(estimate), 0.02), 0.98)
        return cls(BetaPrior(strength * m, strength * (1 - m)), BetaPrior(1.0, 1.0))

    def to_dict(self) -> dict[str, list[float]]:
        return {"lower": [self.lower.a, self.lower.b], "upper": [self.upper.a, self.upper.b]}


def _check_probability(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and 0 < value < 1):
        raise InputError(f"{name} {value}: expected a probability strictly between 0 and 1")


def log_mixture_lower(
    successes: np.ndarray | float, failures: np.ndarray | float, q: np.ndarray | float,
    prior: BetaPrior,
) -> np.ndarray:  # fmt: skip
    """log M_n(q) of the lower end's test of "p <= q" (module docstring), broadcast."""
    s = np.asarray(successes, dtype=float)
    f = np.asarray(failures, dtype=float)
    qq = np.clip(np.asarray(q, dtype=float), 1e-300, 1 - 1e-16)
    a, b = prior.a, prior.b
    with np.errstate(divide="ignore"):
        # int_q^1 p^S (1-p)^F dpi = B(a+S, b+F) / B(a, b) * (1 - I_q(a+S, b+F))
        tail = np.log(betainc(b + f, a + s, 1 - qq))
        mixed = betaln(a + s, b + f) - betaln(a, b) + tail - s * np.log(qq) - f * np.log1p(-qq)
        rest = np.log(betainc(a, b, qq))
    return np.asarray(np.logaddexp(mixed, rest))


def lower_bound(
    successes: np.ndarray | float, trials: np.ndarray | float, alpha: float, prior: BetaPrior
) -> np.ndarray:
    """L_n: the largest q the lower end's test rejects at level ``alpha`` (0 without a
    success), by bisection on (0, S / n) where log M_n(q) decreases."""
    s = np.atleast_1d(np.asarray(successes, dtype=float))
    n = np.atleast_1d(np.asarray(trials, dtype=float))
    s, n = np.broadcast_arrays(s, n)
    f = n - s
    level = math.log(1 / alpha)
    lo = np.zeros(s.shape)
    hi = np.where(n > 0, s / np.maximum(n, 1), 0.0)
    for _ in range(_BISECTIONS):
        mid = (lo + hi) / 2
        rejected = log_mixture_lower(s, f, mid, prior) >= level
        lo = np.where(rejected, mid, lo)
        hi = np.where(rejected, hi, mid)
    return np.where(s > 0, lo, 0.0)


def upper_bound(
    successes: np.ndarray | float, trials: np.ndarray | float, alpha: float, prior: BetaPrior
) -> np.ndarray:
    """U_n: the lower end's rule mirrored (failures as successes)."""
    s = np.asarray(successes, dtype=float)
    n = np.asarray(trials, dtype=float)
    # numpy's stubs type this Any
    upper: np.ndarray = 1 - lower_bound(n - s, n, alpha, prior.mirrored())
    return upper


@dataclass(frozen=True)
class Verdict:
    """The stop rule's answer for one set after its trials in order (:func:`verify_sequence`):
    the running bounds at the last trial, the decision against ``target`` (None: no target,
    so ``continue``), the first trial count at which the sequence reached that decision
    (None for ``continue``) and about how many more trials a decision needs at the current
    rate (None once decided, or when none is in sight within :data:`HORIZON`)."""

    trials: int
    successes: int
    lower_bound: float
    upper_bound: float
    target: float | None
    confidence: float
    decision: Decision
    decided_after: int | None
    more_trials: int | None


def running_bounds(
    outcomes: Sequence[bool] | np.ndarray, confidence: float, priors: StopPriors
) -> tuple[np.ndarray, np.ndarray]:
    """The bounds after each trial of ``outcomes`` (in order): the running maximum of L_n and
    the running minimum of U_n, each end at level 1 - ``confidence``."""
    _check_probability("confidence", confidence)
    x = np.asarray(outcomes, dtype=bool)
    if x.size == 0:
        return np.zeros(0), np.zeros(0)
    s = np.cumsum(x)
    n = np.arange(1, x.size + 1)
    alpha = 1 - confidence
    low = np.maximum.accumulate(lower_bound(s, n, alpha, priors.lower))
    up = np.minimum.accumulate(upper_bound(s, n, alpha, priors.upper))
    return low, up


def decide(lower: float, upper: float, target: float | None) -> Decision:
    """certified (lower >= target), refuted (upper < target), else continue."""
    if target is None:
        return "continue"
    if lower >= target:
        return "certified"
    if upper < target:
        return "refuted"
    return "continue"


def verify_sequence(
    outcomes: Sequence[bool] | np.ndarray,
    target: float | None,
    confidence: float = 0.95,
    priors: StopPriors | None = None,
) -> Verdict:
    """The stop rule on one set's labelled trials in recorded order (module docstring).
    ``priors`` default to :meth:`StopPriors.for_target` (uniform on both ends without a
    target)."""
    if target is not None:
        _check_probability("target", target)
    _check_probability("confidence", confidence)
    if priors is None:
        flat = BetaPrior(1.0, 1.0)
        priors = StopPriors.for_target(target) if target is not None else StopPriors(flat, flat)
    x = np.asarray(outcomes, dtype=bool)
    low, up = running_bounds(x, confidence, priors)
    n, s = int(x.size), int(x.sum())
    lower = float(low[-1]) if n else 0.0
    upper = float(up[-1]) if n else 1.0
    decision = decide(lower, upper, target)
    decided_after = None
    if decision != "continue":
        steps = [decide(float(a), float(b), target) for a, b in zip(low, up, strict=True)]
        decided_after = steps.index(decision) + 1
    more = None
    if decision == "continue" and target is not None:
        more = more_trials(s, n, target, confidence, priors)
    return Verdict(n, s, lower, upper, target, confidence, decision, decided_after, more)


def more_trials(
    successes: int, trials: int, target: float, confidence: float, priors: StopPriors
) -> int | None:
    """About how many more trials reach a decision if the set goes on at its current rate
    (S + 1/2) / (n + 1): the median, over 2,000 simulated continuations (a fixed seed), of
    the trials until either bound crosses the target; None when that median lies beyond
    :data:`HORIZON` trials (a rate at the target: no decision in sight)."""
    rate = (successes + 0.5) / (trials + 1)
    return _decision_quantile(successes, trials, rate, target, confidence, priors, 0.5, True)


def trials_to_certify(
    rate: float,
    target: float,
    confidence: float = 0.95,
    *,
    quantile: float = 0.5,
) -> int | None:
    """The ``quantile`` of the trial count at which a set of true success ``rate`` is
    certified against ``target`` by :func:`verify_sequence`'s rule (2,000 simulated Bernoulli
    sequences, a fixed seed); None if that quantile lies beyond :data:`HORIZON` trials (a
    rate at or below the target)."""
    _check_probability("rate", rate)
    priors = StopPriors.for_target(target)
    return _decision_quantile(0, 0, rate, target, confidence, priors, quantile, False)


#: Simulated continuations behind more_trials and trials_to_certify.
RUNS = 2000
#: Continuations are simulated in blocks of this many trials, until the quantile is decided.
_BLOCK = 250


def _decision_quantile(
    successes: int,
    trials: int,
    rate: float,
    target: float,
    confidence: float,
    priors: StopPriors,
    quantile: float,
    refute: bool,
) -> int | None:
    """The ``quantile`` of the further trials until the bound certifies (or, with
    ``refute``, either certifies or refutes), starting from (successes, trials) and going on
    at ``rate``: each continuation's cumulative counts against the critical counts."""
    rng = np.random.default_rng(20261223)
    alpha = 1 - confidence
    certify = _critical_counts(target, priors.lower, alpha)
    refuting = _critical_counts(1 - target, priors.upper.mirrored(), alpha)
    first = np.full(RUNS, HORIZON + 1)
    s = np.full(RUNS, successes)
    for start in range(0, HORIZON - trials, _BLOCK):
        open_ = first > HORIZON
        if np.quantile(first, quantile, method="higher") <= HORIZON or not open_.any():
            break
        width = min(_BLOCK, HORIZON - trials - start)
        x = rng.random((int(open_.sum()), width)) < rate
        cs = s[open_, None] + np.cumsum(x, axis=1)
        n = trials + start + np.arange(1, width + 1)
        hit = cs >= certify[n - 1]
        if refute:
            hit |= n - cs >= refuting[n - 1]
        found = hit.any(axis=1)
        rows = np.nonzero(open_)[0]
        first[rows[found]] = start + hit[found].argmax(axis=1) + 1
        s[open_] = cs[:, -1]
    value = int(np.quantile(first, quantile, method="higher"))
    return value if value <= HORIZON else None


@functools.lru_cache(maxsize=32)
def _critical_counts(target: float, prior: BetaPrior, alpha: float) -> np.ndarray:
    """For n = 1..HORIZON, the fewest successes whose lower end's test at ``target``
    rejects at level ``alpha`` (n + 1: none do). log M_n(target) rises with the successes at
    a fixed n, so a bisection over them finds it for every n at once."""
    n = np.arange(1, HORIZON + 1)
    level = math.log(1 / alpha)
    lo = np.zeros(HORIZON, dtype=np.int64)  # known not to reject (or 0)
    hi = n + 1  # known to reject (n + 1: a sentinel)
    while (hi - lo > 1).any():
        mid = (lo + hi) // 2
        step = hi - lo > 1
        rejects = log_mixture_lower(mid, n - mid, target, prior) >= level
        hi = np.where(step & rejects, mid, hi)
        lo = np.where(step & ~rejects, mid, lo)
    full = log_mixture_lower(n, 0, target, prior) >= level
    return np.where(full, hi, n + 1)


def set_outcomes(table: pl.DataFrame, params: ActionParams) -> np.ndarray:
    """The outcomes (True = success) of the trials at ``params`` in a trial table
    (:meth:`piflog.recording.Dataset.trials`), in recorded order: start time, then trial
    number. A real trial's success is its latest label's (d >= 2), a simulated trial's the
    simulator's verdict: the table's ``success`` column holds both.

    Raises :class:`InputError` when no trial is at ``params`` (naming the nearest sets that
    are), when a real trial there has no label (naming it and the ``piflog label`` command
    that gives one), or when simulated and real trials are mixed there (one bound is about
    one kind of trial)."""
    at = table.filter(at_set(params)).sort(["start_ns", "trial", "file"])
    if at.is_empty():
        if table.is_empty():
            raise InputError(f"set {params}: the recordings hold no complete trial")
        tested = table.select("x_mm", "phi_deg").unique().height
        shown = ", ".join(str(p) for p in nearest_sets(table, params, 4))
        more = f" (of {tested})" if tested > 4 else ""
        raise InputError(
            f"set {params}: no trial at it in the recordings; the nearest sets there: {shown}{more}"
        )
    kinds = set(at["source"].to_list())
    if "sim" in kinds and len(kinds) > 1:
        sim = int((at["source"] == "sim").sum())
        raise InputError(
            f"set {params}: {sim} simulated and {at.height - sim} real trials in the recordings; "
            "the bound is about one kind of trial: give the simulated or the real recordings"
        )
    unlabelled = at.filter(pl.col("success").is_null())
    if not unlabelled.is_empty():
        first = unlabelled.row(0, named=True)
        others = unlabelled.height - 1
        also = f" (and {others} more unlabelled there)" if others else ""
        raise InputError(
            f"set {params}: trial {first['trial']} of {first['file']} has no label d{also}; "
            f"label it: piflog label {shlex.quote(str(first['file']))} --trial "
            f"{first['trial']} --d D"
        )
    return at["success"].to_numpy().astype(bool)
