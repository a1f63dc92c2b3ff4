"""Select, then verify: the certificate from the fresh trials at the chosen set alone — its
coverage on a plateau of near-ties (where the exploring counts of the winner overstate it),
its exactness (the same bound as the stop rule on the same outcomes), the target stop, and a
refuted pick handing the rest of the budget to the runner-up."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from piflog.analysis.maps import clopper_pearson
from piflog.analysis.verify import BOUND, StopPriors, running_bounds
from piflog.learn import LearnConfig, Learner, TrialObservation, TrialRequest
from piflog.learn.landscape import Landscape, bernoulli_runner, synthetic
from piflog.model import ActionParams, Grid

#: A small grid and budget: 300 runs in seconds, and still a plateau of 35 near-tied cells.
GRID = Grid.parse("x=-30:30:10,phi=-40:40:8")
BUDGET = 160


def run(learner: Learner, landscape: Landscape, seed: int) -> Learner:
    trials = bernoulli_runner(landscape, seed)
    while (plan := learner.propose()).requests:
        learner.update(trials(plan.requests))
    return learner


def explored(learner: Learner) -> int:
    """The trials run before the choice: the first verifying round's count."""
    trials: int = next(r["trials"] for r in learner.records if r["phase"] == "verify")
    return trials


def test_the_certificate_covers_the_pick_at_its_level() -> None:
    """On a plateau of near-ties, over 300 runs, the pick's true success is at or above its
    certified lower bound in at least 95 % of them (tests/bench/bench_learn.py holds 1,000
    runs per landscape). The same check has power: a one-sided 95 % bound from the exploring
    counts at the pick (what the certificate would be without fresh trials and without a
    split over the cells) misses more often than its level, since the winner of a plateau is
    its luckiest cell."""
    landscape = synthetic("plateau", GRID)
    covered, naive = [], []
    for seed in range(300):
        learner = run(Learner(GRID, seed=seed, config=LearnConfig(budget=BUDGET)), landscape, seed)
        best = learner.result()["best"]
        truth = landscape.truth(ActionParams(best["x_mm"], best["phi_deg"]))
        covered.append(truth >= best["lower_bound"])
        chosen = best["selection"]
        low, _ = clopper_pearson(np.array(chosen["successes"]), np.array(chosen["trials"]), 0.9)
        naive.append(truth >= float(low))
    assert np.mean(covered) >= 0.95
    assert np.mean(naive) < 0.95


def test_the_certificate_is_the_stop_rule_on_the_fresh_trials() -> None:
    landscape = synthetic("logistic bump", GRID)
    learner = run(Learner(GRID, seed=3, config=LearnConfig(budget=BUDGET)), landscape, 3)
    result = learner.result()
    best = result["best"]
    assert result["bound"] == BOUND and result["stopped"] == "budget"
    assert result["trials_used"] == BUDGET
    assert best["trials"] == BUDGET - explored(learner)  # every trial after the choice
    config = LearnConfig(budget=BUDGET)
    assert config.explore_budget <= explored(learner) <= config.explore_limit
    assert best["selection"]["trials"] > 0
    # the same outcomes through the stop rule, with the prior the record names
    runner = bernoulli_runner(landscape, 3)
    cell = ActionParams(best["x_mm"], best["phi_deg"])
    first = best["selection"]["trials"]
    fresh = runner([TrialRequest(cell, first + k, 0, "") for k in range(1, best["trials"] + 1)])
    outcomes = [o.success for o in fresh]
    assert sum(outcomes) == best["successes"]
    prior = learner.records[-1]["verification"]["prior"]
    priors = StopPriors.around(best["selection"]["estimate"])
    assert prior == priors.to_dict()
    low, up = running_bounds(outcomes, 0.95, priors)
    assert best["lower_bound"] == pytest.approx(low[-1], abs=1e-12)
    assert best["upper_bound"] == pytest.approx(up[-1], abs=1e-12)
    assert result["runner_up"] is not None and result["target_met"] is None
    assert result["grid"] == GRID.to_dict()


def test_a_clear_set_stops_on_the_target_with_budget_left() -> None:
    # one 0.99 set among poor ones: verification certifies 0.9 long before the budget ends
    success = np.full(GRID.shape, 0.3)
    success[3, 5] = 0.99
    landscape = Landscape(GRID, success, np.full(GRID.shape, 40.0), "one clear set")
    config = LearnConfig(budget=400, target=0.9)
    learner = run(Learner(GRID, seed=1, config=config), landscape, 1)
    result = learner.result()
    assert result["stopped"] == "target" and result["target_met"] is True
    assert result["best"]["lower_bound"] >= 0.9
    assert result["trials_used"] < 400
    assert landscape.truth(ActionParams(result["best"]["x_mm"], result["best"]["phi_deg"])) == 0.99


def test_a_refuted_pick_hands_the_rest_to_the_runner_up() -> None:
    """A robot that fails every fresh trial at the first pick (drift after the choice): the
    pick's upper bound falls below the runner-up's lower estimate, the result says so, and the
    rest of the budget verifies the runner-up."""
    landscape = synthetic("two peaks", GRID)
    truth = bernoulli_runner(landscape, 5)
    first: list[ActionParams] = []

    def drifting(requests: Sequence[TrialRequest]) -> list[TrialObservation]:
        out = truth(requests)
        for k, r in enumerate(requests):
            if r.reason == "verification":
                first.append(first[0] if first else r.params)
                if r.params == first[0]:
                    out[k] = TrialObservation(r.params, r.rep, False, out[k].contact_force_n)
        return out

    learner = Learner(GRID, seed=5, config=LearnConfig(budget=BUDGET))
    while (plan := learner.propose()).requests:
        learner.update(drifting(plan.requests))
    result = learner.result()
    (refuted,) = result["refuted"]
    assert (refuted["x_mm"], refuted["phi_deg"]) == (first[0].x_mm, first[0].phi_deg)
    assert refuted["successes"] == 0 and refuted["against"] == "runner-up"
    best = result["best"]
    assert (best["x_mm"], best["phi_deg"]) != (first[0].x_mm, first[0].phi_deg)
    assert best["trials"] > 0 and best["trials"] + refuted["trials"] == BUDGET - explored(learner)


def test_without_a_verification_share_the_old_rule_replays() -> None:
    """A recording made before verification existed has no verify_share: the learner it
    describes certifies from the leader's own counts over every cell, as it did."""
    config = LearnConfig.from_dict({"budget": 80})
    assert config.verify_share is None and config.explore_budget == 80
    learner = run(Learner(GRID, seed=2, config=config), synthetic("two peaks", GRID), 2)
    result = learner.result()
    assert result["bound"] == "robbins-beta-binomial-mixture"
    assert "selection" not in result["best"] and result["runner_up"] is None


def test_the_live_view_shows_the_certificate_once_verifying(tmp_path) -> None:
    """`learn --rerun`: after the choice the view's bound is the verification's, and its log
    line says what is being verified (read back from a real .rrd)."""
    from rrd_helpers import column, rrd_chunks

    from piflog.viz.live import LiveLearn

    landscape = synthetic("logistic bump", GRID)
    learner = Learner(GRID, seed=4, config=LearnConfig(budget=BUDGET))
    trials = bernoulli_runner(landscape, 4)
    saved = tmp_path / "learn.rrd"
    with LiveLearn(GRID, spawn=False, save=saved) as live:
        while (plan := learner.propose()).requests:
            learner.update(trials(plan.requests))
            live.round_done(learner.records[-1], learner.posterior().mean)
        live.round_done(learner.records[-1], learner.posterior().mean)
    chunks = rrd_chunks(saved)
    bounds = [v[0] for v in column(chunks, "/live/learn/leader/lower_bound", "Scalars:scalars")]
    lines = [v for v in column(chunks, "/live/learn/log", "TextLog:text")]
    final = learner.result()["best"]
    assert bounds[-1] == pytest.approx(final["lower_bound"])
    assert any("verifying" in str(line) for line in lines)
    assert "stopped: budget" in str(lines[-1])
