"""The trial's perturbation as a control variate: sharper success estimates for the decision.

On the simulator every trial's pose perturbation (paper 3.3) is drawn fresh and is known, and
it decides most outcomes: at the best sets a crate shifted a few millimetres one way along x
or y fails the trial, and a logistic model of success given the cell and the perturbation,
fitted to one 731-trial run, explains about half of the outcomes' variance (docs/parts/
learn.md). So for the learner's *decision* (the leader, the posterior draws, the race; never
the certificate, which stays on raw counts) a cell's success count is corrected for how kind
its trials' perturbations were:

    s*_c = s_c - sum_{i in c} g(c, z_i) + n_c m_c,    m_c = (1 / N) sum_{j <= N} g(c, z_j)

with g(c, z) the model's success probability and m_c its mean over the perturbations of all
N trials so far. For any fixed g, s*_c estimates the cell's expected successes without bias:
a trial's perturbation comes from its noise seed, a function of (session, cell, repetition)
alone, so it is independent of everything the learner saw before choosing the trial, and the
z_j of all trials are draws from the same noise model. The model here is fitted to the same
trials (splitting them to fit it would halve its data), which leaves a small upward bias,
largest where a cell has few trials: on tests/learn/test_control.py's miniature simulator
+0.006 against the raw rate with 4 trials a cell, +0.001 with 12. The better g predicts,
the smaller the variance: each of the cell's trials then counts as

    f_c = m_c (1 - m_c) / mean_j g(c, z_j) (1 - g(c, z_j))

trials (the ratio of a plain trial's variance to the corrected one's, as the model sees it),
at most :data:`WEIGHT_CAP`.

The model: logistic regression on the perturbation's twelve signed values (crate, bottle;
position along and rotation about x, y, z, zero off the drawn axis), each split into its
positive and negative part (a trial fails on one side: the crate shifted -x on the plateau at
phi < 0, +x on the ridge at phi > 0) and scaled by its RMS, each times (1, x, phi, phi^2) of
the cell (scaled to the grid's extent), plus (1, x, phi, x^2, phi^2, x phi): 102 weights, a
ridge penalty :data:`RIDGE` on the perturbation's, fitted by Newton's method from zero (the
same trials give the same fit, whatever came before). Under :data:`MIN_TRIALS` trials or
:data:`MIN_FAILURES` failures there is too little to fit and the counts stay raw.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import expit

from piflog.model import AXES, Perturbation

#: Trials and failures needed before the model is fitted.
MIN_TRIALS = 150
MIN_FAILURES = 15
#: A corrected trial counts as at most this many plain ones.
WEIGHT_CAP = 3.0
#: The ridge penalty on the perturbation's weights (on standardized features); the cell's own
#: terms get a token one so that a region without failures cannot push them to infinity.
RIDGE = 1.0
CELL_RIDGE = 1e-3
_NEWTON_STEPS = 50


def perturbation_vector(p: Perturbation) -> np.ndarray:
    """The perturbation's twelve signed values: crate position along x, y, z, crate rotation
    about x, y, z, then the same for the bottle (zero off each drawn axis)."""
    values: list[float] = []
    for body in (p.crate, p.bottle):
        values += [body.pos_mm if body.pos_axis == a else 0.0 for a in AXES]
        values += [body.rot_deg if body.rot_axis == a else 0.0 for a in AXES]
    return np.asarray(values, dtype=float)


@dataclass(frozen=True)
class Corrected:
    """Per flat cell: the weighted trials f_c n_c and successes f_c s*_c for the posterior,
    and the weight f_c of one trial."""

    trials: np.ndarray
    successes: np.ndarray
    weight: np.ndarray


def _cell_terms(cx: np.ndarray, cp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cell's own terms and the multipliers of the perturbation terms."""
    one = np.ones_like(cx)
    own = np.column_stack([one, cx, cp, cx * cx, cp * cp, cx * cp])
    return own, np.column_stack([one, cx, cp, cp * cp])


def _fit(design: np.ndarray, y: np.ndarray, penalty: np.ndarray) -> np.ndarray:
    """Ridge-penalized logistic regression by damped Newton steps from zero."""
    w = np.zeros(design.shape[1])

    def loss(v: np.ndarray) -> float:
        t = design @ v
        return float(np.sum(np.logaddexp(0.0, t) - y * t) + 0.5 * np.sum(penalty * v * v))

    current = loss(w)
    for _ in range(_NEWTON_STEPS):
        p = expit(design @ w)
        grad = design.T @ (p - y) + penalty * w
        hess = (design * (p * (1 - p))[:, None]).T @ design + np.diag(penalty)
        step = np.linalg.solve(hess, grad)
        size = 1.0
        while size > 1e-4:
            trial = w - size * step
            value = loss(trial)
            if value <= current:
                break
            size /= 2
        else:
            break
        w, previous, current = trial, current, value
        if previous - current < 1e-9 * (1 + abs(current)):
            break
    return w


def corrected_counts(
    cells: np.ndarray,
    vectors: np.ndarray,
    outcomes: np.ndarray,
    cell_x: np.ndarray,
    cell_phi: np.ndarray,
) -> Corrected | None:
    """The corrected counts of every cell (module docstring) from the trials so far: their
    flat cells, perturbation vectors (N, 12) and outcomes (1 = success); ``cell_x``,
    ``cell_phi``: every flat cell's coordinates. None when too few trials or failures."""
    y = np.asarray(outcomes, dtype=float)
    if y.size < MIN_TRIALS or float((1 - y).sum()) < MIN_FAILURES:
        return None
    z = np.asarray(vectors, dtype=float)
    signed = np.hstack([np.maximum(z, 0.0), np.maximum(-z, 0.0)])
    nonzero = np.maximum((signed > 0).sum(axis=0), 1)
    rms = np.sqrt((signed * signed).sum(axis=0) / nonzero)
    features = signed / np.where(rms > 0, rms, 1.0)
    cx = np.asarray(cell_x, float) / max(float(np.abs(cell_x).max()), 1e-9)
    cp = np.asarray(cell_phi, float) / max(float(np.abs(cell_phi).max()), 1e-9)
    own, scale = _cell_terms(cx[cells], cp[cells])
    design = np.hstack([own] + [features * scale[:, j : j + 1] for j in range(scale.shape[1])])
    penalty = np.r_[
        np.full(own.shape[1], CELL_RIDGE), np.full(design.shape[1] - own.shape[1], RIDGE)
    ]
    w = _fit(design, y, penalty)
    fitted = expit(design @ w)
    own_w = w[: own.shape[1]]
    pert_w = w[own.shape[1] :].reshape(scale.shape[1], -1)
    every_own, every_scale = _cell_terms(cx, cp)
    # the model at every cell under every trial's perturbation: (N, cells)
    prob = expit((every_own @ own_w)[None, :] + (features @ pert_w.T) @ every_scale.T)
    mean = prob.mean(axis=0)
    spread = (prob * (1 - prob)).mean(axis=0)
    weight = np.clip(mean * (1 - mean) / np.maximum(spread, 1e-9), 1.0, WEIGHT_CAP)
    n = np.bincount(cells, minlength=cx.size).astype(float)
    s = np.bincount(cells, weights=y, minlength=cx.size)
    expected = np.bincount(cells, weights=fitted, minlength=cx.size)
    corrected = np.clip(s - expected + n * mean, 0.0, n)
    return Corrected(weight * n, weight * corrected, weight)
