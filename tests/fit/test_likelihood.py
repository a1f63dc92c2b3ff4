"""The fit's statistics on a simulator whose answer is known: a trial succeeds when its crate
position error is within a set's tolerance, so the success at sigma s is P(|N(0, s)| < t) =
2 Phi(t / s) - 1. Reweighting, the maximum, the intervals' coverage over many synthetic
robots, identification, and the likelihood-ratio test's level, all without physics."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from piflog.fit.likelihood import (
    NOISE_KEYS,
    Model,
    Observed,
    SimBatch,
    draw_noise,
    fit,
    proposal_sigmas,
)

BASE = {
    "noise.crate_pos_sigma_mm": 3.5,
    "noise.crate_rot_sigma_deg": 3.0,
    "noise.bottle_pos_sigma_mm": 1.0,
    "noise.bottle_rot_sigma_deg": 0.5,
}
CRATE = "noise.crate_pos_sigma_mm"
#: per set, the crate position tolerance (mm): success when |error| < t
TOLERANCE = np.array([1.0, 2.0, 3.0, 4.0, 6.0, 8.0])


def true_success(sigma: float) -> np.ndarray:
    p: np.ndarray = 2 * stats.norm.cdf(TOLERANCE / sigma) - 1  # scipy is Any to mypy
    return p


def toy_batch(per_set: int, keys: tuple[str, ...], seed: int) -> SimBatch:
    rng = np.random.default_rng(seed)
    fitted = [k in keys for k in NOISE_KEYS]
    sigmas = proposal_sigmas(list(BASE.values()), fitted)
    set_index = np.repeat(np.arange(len(TOLERANCE)), per_set)
    noise = draw_noise(rng, sigmas, len(set_index))
    success = np.abs(noise[:, 0]) < TOLERANCE[set_index]
    return SimBatch(set_index, noise, sigmas, success[None, :])


def robot(sigma: float, trials: int, rng: np.random.Generator) -> Observed:
    k = rng.binomial(trials, true_success(sigma))
    n = np.full(len(TOLERANCE), trials)
    return Observed(TOLERANCE.copy(), np.zeros(len(TOLERANCE)), n, k)


def test_reweighting_predicts_the_success_of_any_sigma() -> None:
    batch = toy_batch(4000, (CRATE,), seed=1)
    model = Model(batch, robot(3.5, 10, np.random.default_rng(0)), (CRATE,), BASE)
    for sigma in (1.0, 2.0, 3.5, 6.0):
        p, ess = model.predict({CRATE: sigma})
        # within 4 simulation standard errors of the exact answer, at every set
        se = np.sqrt(true_success(sigma) * (1 - true_success(sigma)) / ess) + 1 / ess
        assert np.all(np.abs(p - true_success(sigma)) < 4 * se + 1e-3), (sigma, p)
        assert ess.min() > 400  # the mixture keeps the batch useful from 0.2x to 2x


def test_the_drawn_values_follow_the_mixture() -> None:
    sigmas = proposal_sigmas(list(BASE.values()), [True, False, True, False])
    values = draw_noise(np.random.default_rng(3), sigmas, 60_000)
    # a fitted value: the mixture of 0.5x, 1x, 2x; a fixed one: its base sigma
    expected = np.mean(np.square(sigmas), axis=1)
    assert np.allclose(values.var(axis=0), expected, rtol=0.03)


def test_the_interval_covers_the_truth_and_the_fit_recovers_it() -> None:
    """Over 40 synthetic robots (102 trials each) at sigma 2.0: the 95 % profile interval
    covers 2.0 in at least 90 %, and the fitted sigma is within 30 % in at least 80 %."""
    batch = toy_batch(800, (CRATE,), seed=2)
    rng = np.random.default_rng(4)
    covered = within = 0
    runs = 40
    for _ in range(runs):
        result = fit(Model(batch, robot(2.0, 17, rng), (CRATE,), BASE))
        (key,) = result.keys
        covered += key.lower <= 2.0 <= key.upper
        within += abs(key.scene_value / 2.0 - 1) <= 0.3
    assert covered / runs >= 0.9
    assert within / runs >= 0.8


def test_the_likelihood_ratio_test_keeps_its_level() -> None:
    """A robot identical to the base scene: rejected at 5 % in about 5 % of 60 runs (at most
    7: a test at its level exceeds that 1 % of the time)."""
    batch = toy_batch(800, (CRATE,), seed=5)
    rng = np.random.default_rng(6)
    rejected = sum(
        fit(Model(batch, robot(3.5, 17, rng), (CRATE,), BASE)).p_value < 0.05 for _ in range(60)
    )
    assert rejected <= 7


def test_a_sigma_the_labels_cannot_see_is_not_identified() -> None:
    """The toy's success does not depend on the bottle: its sigma's profile is flat, its
    interval spans the search range, and the fitted scene keeps its base value."""
    keys = (CRATE, "noise.bottle_pos_sigma_mm")
    batch = toy_batch(800, keys, seed=7)
    result = fit(Model(batch, robot(2.0, 17, np.random.default_rng(8)), keys, BASE))
    bottle = next(k for k in result.keys if k.key == "noise.bottle_pos_sigma_mm")
    assert not bottle.identified
    assert bottle.lower == pytest.approx(bottle.low_edge) and bottle.upper == pytest.approx(
        bottle.high_edge
    )
    assert result.scene_values()["noise.bottle_pos_sigma_mm"] == BASE["noise.bottle_pos_sigma_mm"]
    crate = next(k for k in result.keys if k.key == CRATE)
    assert crate.identified and crate.lower < 2.0 < crate.upper


def test_all_successes_at_one_set_pin_nothing_down() -> None:
    batch = toy_batch(800, (CRATE,), seed=9)
    one = Observed(np.array([8.0]), np.array([0.0]), np.array([10]), np.array([10]))
    only = SimBatch(batch.set_index[batch.set_index == 5] * 0, batch.noise[batch.set_index == 5],
                    batch.proposal_sigmas, batch.success[:, batch.set_index == 5])  # fmt: skip
    result = fit(Model(only, one, (CRATE,), BASE))
    assert not result.keys[0].identified
    assert result.p_value > 0.05


def test_a_key_on_a_grid_is_interpolated_between_its_points() -> None:
    """A key that is not a sigma: its batch holds the outcomes at each grid value (here the
    tolerance itself scales with the key); the fit finds the robot's value between points."""
    rng = np.random.default_rng(10)
    sigmas = proposal_sigmas(list(BASE.values()), [False] * 4)
    set_index = np.repeat(np.arange(len(TOLERANCE)), 1500)
    noise = draw_noise(rng, sigmas, len(set_index))
    axis = np.linspace(0.5, 1.5, 5)
    success = np.stack([np.abs(noise[:, 0]) < g * TOLERANCE[set_index] for g in axis])
    batch = SimBatch(set_index, noise, sigmas, success, (axis,))
    key = "geometry.hole_clearance_mm"
    truth = 2 * stats.norm.cdf(0.8 * TOLERANCE / 3.5) - 1
    k = rng.binomial(40, truth)
    obs = Observed(TOLERANCE.copy(), np.zeros(6), np.full(6, 40), k)
    result = fit(Model(batch, obs, (key,), {**BASE, key: 1.0}))
    (fitted,) = result.keys
    assert fitted.identified and fitted.lower < 0.8 < fitted.upper
    assert abs(fitted.fitted - 0.8) < 0.15


def test_a_one_sided_interval_that_leaves_the_base_out_takes_the_fitted_value() -> None:
    """A robot at sigma 0.75, next to the search range's low end (0.7): the interval reaches
    that end, so the key is not identified, but it leaves the base 3.5 out, and keeping the
    base would contradict the labels: the fitted scene takes the fitted value."""
    batch = toy_batch(800, (CRATE,), seed=11)
    result = fit(Model(batch, robot(0.75, 17, np.random.default_rng(12)), (CRATE,), BASE))
    (key,) = result.keys
    assert key.lower == pytest.approx(key.low_edge) and not key.identified
    assert key.upper < BASE[CRATE] and key.base_rejected and key.changed
    assert result.scene_values()[CRATE] == key.fitted < 1.5
