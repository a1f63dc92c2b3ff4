"""The learner's posterior over the grid: kernel-pooled per-cell success estimates.

Each cell's evidence is its own trials plus its neighbours' trials discounted by a Gaussian
kernel over the parameters (pseudo-counts, as in kernel regression):

    n~_c = sum_c' K(c, c') n_c',   s~_c = sum_c' K(c, c') s_c',   K(c, c) = 1,
    K(c, c') = exp(-((x - x') / h_x)^2 / 2 - ((phi - phi') / h_phi)^2 / 2)

and the posterior of the cell's success probability is Beta(a0 + s~_c, b0 + n~_c - s~_c).
Capping the neighbours' share (at 5 or 20 trials, so that a well-tried cell is judged by its
own) raised the pick's certified bound from ~0.70 to ~0.75 but let lucky streaks win: a 12/12
cell of true 0.82 became the pick (worst regret 0.11-0.14 of 100 seeds instead of <= 0.03);
so it is not capped.

The bandwidth rule: h = :data:`BANDWIDTH` = (5 mm, 2 deg), fixed, the paper grid's steps: a
trial says most about its own set and something about the next one (weight 0.61 one paper
step away, 0.14 two steps away); on coarser grids the pooling thins out by itself instead of
smearing a narrow plateau into its failing neighbours (with a kernel of one grid step, 10 mm
on a grid of 10 mm x steps, the worst of 100 seeds settled on the second peak: regret 0.11).

The prior Beta(a0, b0) is local: :data:`PRIOR_TRIALS` trials' weight at the rate a kernel
:data:`PRIOR_WIDTH` times as wide sees (with the overall rate of all trials as one more
pseudo-trial), so an untried cell in a region of failures is believed poor, one beside
successes promising, and nothing is believed as good as a coin.

Force, the paper's second criterion, is pooled the same way: the kernel-weighted mean of each
trial's highest contact force. These are model-based estimates: they drive the choice of the
next trials and the leader, never a certificate (:mod:`piflog.learn.bounds` is that).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import betaincinv

#: Kernel standard deviations (mm, deg).
BANDWIDTH = (5.0, 2.0)
#: Weight of the local prior, in trials, and its kernel's width in units of the pooling kernel.
PRIOR_TRIALS = 2.0
PRIOR_WIDTH = 3.0


def kernel_1d(values: np.ndarray, h: float) -> np.ndarray:
    """K[a, a'] = exp(-((v_a - v_a') / h)^2 / 2) over one axis' cell values."""
    d = (values[:, None] - values[None, :]) / h
    return np.asarray(np.exp(-0.5 * d * d))


@dataclass(frozen=True)
class Pooling:
    """The separable kernel of a grid: pooled(M) = Kx @ M @ Kp for a cell map M."""

    kx: np.ndarray
    kp: np.ndarray

    @classmethod
    def for_axes(
        cls, x_mm: np.ndarray, phi_deg: np.ndarray, bandwidth: tuple[float, float] = BANDWIDTH
    ) -> Pooling:
        return cls(
            kernel_1d(np.asarray(x_mm, float), bandwidth[0]),
            kernel_1d(np.asarray(phi_deg, float), bandwidth[1]),
        )

    def __call__(self, cell_map: np.ndarray) -> np.ndarray:
        return np.asarray(self.kx @ cell_map @ self.kp)


@dataclass(frozen=True)
class Posterior:
    """Per cell (arrays of the grid's shape): Beta(alpha, beta) of the success probability,
    its mean, the pooled pseudo-counts, and the pooled mean force (NaN where no force is
    within reach)."""

    alpha: np.ndarray
    beta: np.ndarray
    pooled_trials: np.ndarray
    mean_force_n: np.ndarray

    @property
    def mean(self) -> np.ndarray:
        return np.asarray(self.alpha / (self.alpha + self.beta))

    def quantile(self, q: float) -> np.ndarray:
        """The posterior q-quantile of each cell's success probability."""
        return np.asarray(betaincinv(self.alpha, self.beta, q))

    def sample(self, rng: np.random.Generator, draws: int) -> np.ndarray:
        """``draws`` joint posterior samples, shape (draws, cells) over the flat cells."""
        a, b = self.alpha.ravel(), self.beta.ravel()
        return np.asarray(rng.beta(a, b, size=(draws, a.size)))


def posterior(
    pooling: Pooling,
    trials: np.ndarray,
    successes: np.ndarray,
    force_sum: np.ndarray,
    force_trials: np.ndarray,
    prior_pooling: Pooling | None = None,
) -> Posterior:
    """The posterior from the raw per-cell counts (module docstring)."""
    n_all = float(trials.sum())
    rate = (float(successes.sum()) + 0.5) / (n_all + 1.0)  # the overall rate, kept off 0 and 1
    pooled_n = pooling(trials.astype(float))
    pooled_s = np.minimum(pooling(successes.astype(float)), pooled_n)
    if prior_pooling is not None:  # the local prior: a wide kernel's regression of the rate
        wide_n = prior_pooling(trials.astype(float))
        wide_s = prior_pooling(successes.astype(float))
        prior_mean = (wide_s + rate) / (wide_n + 1.0)
    else:
        prior_mean = np.full(trials.shape, rate)
    a0, b0 = PRIOR_TRIALS * prior_mean, PRIOR_TRIALS * (1 - prior_mean)
    pf_n = pooling(force_trials.astype(float))
    pf_sum = pooling(force_sum)
    with np.errstate(invalid="ignore", divide="ignore"):
        force = np.where(pf_n > 1e-9, pf_sum / pf_n, np.nan)
    return Posterior(a0 + pooled_s, b0 + pooled_n - pooled_s, pooled_n, force)
