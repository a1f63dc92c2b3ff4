"""The control variate: the trials' perturbations correct the decision's counts without bias
and with less noise; the learner uses it only when every trial carries its perturbation."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import jsonschema
import numpy as np
from scipy.special import ndtr

from piflog.learn import LearnConfig, Learner, TrialObservation
from piflog.learn.control import MIN_FAILURES, MIN_TRIALS, corrected_counts, perturbation_vector
from piflog.learn.landscape import Runner
from piflog.learn.rounds import TrialRequest
from piflog.model import ActionParams, Grid, Perturbation, trial_seed
from piflog.scene import NoiseModel

ROUND_SCHEMA = json.loads((Path(__file__).parents[2] / "schemas" / "LearnRound.json").read_text())
GRID = Grid.parse("x=-15:15:5,phi=-40:40:10")
NOISE = NoiseModel()


def succeeds(params: ActionParams, p: Perturbation, luck: float) -> bool:
    """A simulator in miniature: the crate shifted too far along -x (how far depends on the
    set) or +y fails the trial, and 3 % of the rest fail anyway."""
    c = p.crate
    if c.pos_axis == "x" and c.pos_mm < -(3.0 + 0.1 * params.x_mm + 0.02 * params.phi_deg):
        return False
    if c.pos_axis == "y" and c.pos_mm > 4.0:
        return False
    return luck >= 0.03


def true_rate(params: ActionParams) -> float:
    """:func:`succeeds`' success probability, exactly: each axis is drawn with chance 1/3."""
    limit = 3.0 + 0.1 * params.x_mm + 0.02 * params.phi_deg
    sigma = NOISE.crate_pos_sigma_mm
    shifted_off = (ndtr(-limit / sigma) + ndtr(-4.0 / sigma)) / 3
    return float((1 - shifted_off) * 0.97)


def trials(seed: int, reps: int) -> tuple[list[ActionParams], list[Perturbation], np.ndarray]:
    rng = np.random.default_rng(seed)
    cells = [p for p in GRID.cells() for _ in range(reps)]
    perts = [NOISE.sample(rng) for _ in cells]
    y = np.array([succeeds(c, p, rng.random()) for c, p in zip(cells, perts, strict=True)])
    return cells, perts, y


def test_the_corrected_counts_are_unbiased_and_less_noisy() -> None:
    flat = {p: i for i, p in enumerate(GRID.cells())}
    xs = np.array([p.x_mm for p in GRID.cells()])
    phis = np.array([p.phi_deg for p in GRID.cells()])
    truth = np.array([true_rate(p) for p in GRID.cells()])
    raw_err, fixed_err = [], []
    for seed in range(40):
        cells, perts, y = trials(seed, reps=8)
        index = np.array([flat[c] for c in cells])
        vectors = np.array([perturbation_vector(p) for p in perts])
        fixed = corrected_counts(index, vectors, y, xs, phis)
        assert fixed is not None
        n = np.bincount(index, minlength=len(flat))
        raw_err.append(np.bincount(index, weights=y, minlength=len(flat)) / n - truth)
        fixed_err.append(fixed.successes / fixed.weight / n - truth)
        assert np.all(fixed.weight >= 1) and np.all(fixed.weight <= 3)
    raw, fixed_e = np.array(raw_err), np.array(fixed_err)
    assert abs(fixed_e.mean()) < 0.01  # no bias to speak of, over 40 x 63 cells (module docstring)
    ratio = np.sqrt((fixed_e**2).mean() / (raw**2).mean())
    assert ratio < 0.7, ratio  # the perturbation explains most failures here


def test_too_few_trials_or_failures_leave_the_counts_raw() -> None:
    cells, perts, y = trials(1, reps=2)
    index = np.arange(len(cells)) % len(GRID)
    vectors = np.array([perturbation_vector(p) for p in perts])
    xs = np.array([p.x_mm for p in GRID.cells()])
    phis = np.array([p.phi_deg for p in GRID.cells()])
    few = MIN_TRIALS - 1
    assert corrected_counts(index[:few], vectors[:few], y[:few], xs, phis) is None
    all_good = np.ones(len(cells))
    all_good[: MIN_FAILURES - 1] = 0
    assert corrected_counts(index, vectors, all_good, xs, phis) is None


def observations(seed: int, reps: int, with_noise: bool) -> list[TrialObservation]:
    cells, perts, y = trials(seed, reps)
    rep: dict[ActionParams, int] = {}
    out = []
    for c, p, ok in zip(cells, perts, y, strict=True):
        rep[c] = rep.get(c, 0) + 1
        out.append(TrialObservation(c, rep[c], bool(ok), 5.0, p if with_noise else None))
    return out


def test_the_learner_corrects_only_when_every_trial_has_its_perturbation() -> None:
    config = LearnConfig(budget=1000, initial_share=len(GRID) * 4 / 1000)
    learner = Learner(GRID, seed=1, config=config)
    learner._apply(observations(2, reps=4, with_noise=True))
    fixed = learner.corrected()
    assert fixed is not None
    plain = Learner(GRID, seed=1, config=LearnConfig(budget=1000, control_variate=False))
    plain._apply(observations(2, reps=4, with_noise=True))
    assert plain.corrected() is None
    assert not np.allclose(learner.posterior().mean, plain.posterior().mean)
    blind = Learner(GRID, seed=1, config=config)
    blind._apply(observations(2, reps=4, with_noise=False))
    assert blind.corrected() is None
    assert np.array_equal(blind.posterior().mean, plain.posterior().mean)
    # the round's record says so, within the schema
    record = learner.propose().record
    jsonschema.validate(record, ROUND_SCHEMA)
    assert record["control_variate"]["trials"] == len(GRID) * 4
    assert 1 <= record["control_variate"]["median_weight"] <= 3


def test_recordings_made_before_it_resume_with_raw_counts() -> None:
    old = LearnConfig().to_dict()
    del old["control_variate"]
    assert LearnConfig.from_dict(old).control_variate is False
    assert LearnConfig().control_variate is True


def miniature_runner(seed: int) -> Runner:
    """The miniature simulator as a learner's runner: each trial's perturbation and luck come
    from its own seed, as the simulator's do."""

    def run(requests: Sequence[TrialRequest]) -> list[TrialObservation]:
        out = []
        for r in requests:
            rng = np.random.default_rng(trial_seed(seed, r.params, r.rep))
            p = NOISE.sample(rng)
            out.append(
                TrialObservation(r.params, r.rep, succeeds(r.params, p, rng.random()), 5.0, p)
            )
        return out

    return run


def test_with_the_control_variate_a_replay_still_continues_as_the_uninterrupted_run() -> None:
    config = LearnConfig(budget=400)
    run = miniature_runner(11)
    whole = Learner(GRID, seed=11, config=config)
    while (plan := whole.propose()).requests:
        whole.update(run(plan.requests)[::-1])  # any order
    assert any(r["control_variate"] for r in whole.records)
    partial = Learner(GRID, seed=11, config=config)
    recorded: list[TrialObservation] = []
    for _ in range(9):
        results = run(partial.propose().requests)
        partial.update(results)
        recorded += results
    resumed = Learner.replay(GRID, recorded, seed=11, config=config)
    while (plan := resumed.propose()).requests:
        resumed.update(run(plan.requests))
    assert resumed.records == whole.records
    assert resumed.result() == whole.result()
