"""The likelihood of the robot's counts under the simulator, and its maximum: numbers only.

The simulator's success at a set is a function of the scene's parameters. It is estimated
from one batch of simulated trials at the observed sets (:class:`SimBatch`):

- **noise sigmas by reweighting.** Every trial's four noise values (crate position and
  rotation, bottle position and rotation) were drawn from a *proposal*: per value a mixture
  of normals with scales :data:`PROPOSAL_SCALES` times the base sigma. The success a scene
  with sigmas ``s`` predicts at set j is the self-normalised importance-weighted mean of the
  batch's outcomes there, each trial weighted by ``prod_d N(v_d; 0, s_d) / q_d(v_d)``. The
  axis each value lies on is drawn uniformly whatever the sigma, so it carries no weight.
  One batch serves every candidate, and since the same draws serve all of them (common
  random numbers), the likelihood is a smooth function of the sigmas: its maximum and its
  profile do not jump with the simulator's noise.
- **other numeric keys** (a clearance, a stiffness) cannot be reweighted: the batch is run
  at every point of a grid of their values with the *same* draws, and the prediction is
  interpolated between grid points (linearly in each key).

Predictions are shrunk by half a pseudo-trial each way, (sum w s + 1/2) / (sum w + 1) in
effective trials, so that a set where the batch saw no failure predicts a small chance of one
instead of a log-likelihood of minus infinity.

The fit (:func:`fit`) maximises the binomial log-likelihood of the robot's counts over the
keys in their search ranges, profiles each key for its 95 % interval (the keys not profiled
re-maximised at every point), calls a key *not identified* when its interval reaches either
end of its range, and keeps such a key at its base value in the fitted scene (the labels did
not pin it down, so it is not changed) unless the interval leaves the base out and the
likelihood-ratio test rejects the base scene: such a key, bounded on one side, takes the
fitted value, since the base would contradict the labels. The likelihood-ratio test of the
base scene against the joint maximum has one degree of freedom per key.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from scipy import optimize, stats

from piflog.analysis.maps import clopper_pearson

#: The scene keys of the four noise sigmas, in :attr:`SimBatch.noise`'s column order.
NOISE_KEYS = (
    "noise.crate_pos_sigma_mm",
    "noise.crate_rot_sigma_deg",
    "noise.bottle_pos_sigma_mm",
    "noise.bottle_rot_sigma_deg",
)
#: A fitted sigma's proposal: an equal mixture of normals at these multiples of its base value.
#: The wide one reaches sigmas up to twice the base; the others keep the effective sample size
#: high near the base and below it, where the paper's robot is (section 4.1: the simulator
#: is more conservative than the robot).
PROPOSAL_SCALES = (0.5, 1.0, 2.0)
#: A fitted sigma's search range, in multiples of its base value.
SIGMA_RANGE = (0.2, 2.0)
#: 95 % profile-likelihood intervals: twice the log-likelihood drop of chi2(1)'s 0.95 quantile.
CONFIDENCE = 0.95
#: Points per key on its profile.
PROFILE_POINTS = 25


@dataclass(frozen=True)
class Observed:
    """The robot's labelled trials, counted per set."""

    x_mm: np.ndarray  # (J,)
    phi_deg: np.ndarray  # (J,)
    trials: np.ndarray  # (J,) int
    successes: np.ndarray  # (J,) int

    @property
    def sets(self) -> int:
        return len(self.trials)


@dataclass(frozen=True)
class SimBatch:
    """Simulated trials at the observed sets: trial i ran at set ``set_index[i]`` with the noise
    values ``noise[i]`` (drawn from :func:`proposal_density`'s mixture around ``base_sigmas``),
    at every point g of the grid of the other keys (``success[g, i]``; ``axes`` one array of
    values per other key, the grid their product in C order)."""

    set_index: np.ndarray  # (N,) int
    noise: np.ndarray  # (N, 4): crate mm, crate deg, bottle mm, bottle deg
    proposal_sigmas: np.ndarray  # (4, S): per noise value, the mixture's sigmas
    success: np.ndarray  # (G, N) bool
    axes: tuple[np.ndarray, ...] = ()

    @property
    def trials(self) -> int:
        return int(self.success.shape[1])


def proposal_sigmas(base: Sequence[float], fitted: Sequence[bool]) -> np.ndarray:
    """Per noise value, the sigmas of its proposal mixture: :data:`PROPOSAL_SCALES` times the
    base for a fitted sigma, the base alone (repeated) for a fixed one."""
    scales = np.asarray(PROPOSAL_SCALES)
    return np.array(
        [b * scales if f else np.full(len(scales), b) for b, f in zip(base, fitted, strict=True)]
    )


def draw_noise(rng: np.random.Generator, sigmas: np.ndarray, trials: int) -> np.ndarray:
    """``trials`` rows of the four noise values, each from its mixture (``sigmas`` (4, S))."""
    pick = rng.integers(sigmas.shape[1], size=(trials, sigmas.shape[0]))
    scale = sigmas[np.arange(sigmas.shape[0])[None, :], pick]
    # numpy's stubs type this Any
    noise: np.ndarray = rng.standard_normal((trials, sigmas.shape[0])) * scale
    return noise


def _log_normal(values: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """log N(v; 0, sigma) elementwise, broadcast; a zero sigma puts all mass at 0."""
    with np.errstate(divide="ignore", invalid="ignore"):
        out = -0.5 * (values / sigma) ** 2 - np.log(sigma) - 0.5 * math.log(2 * math.pi)
    return np.where(sigma > 0, out, np.where(values == 0, 0.0, -np.inf))


def proposal_log_density(noise: np.ndarray, sigmas: np.ndarray) -> np.ndarray:
    """log q(v) per trial and value (N, 4): the mixture's density of each drawn value."""
    parts = _log_normal(noise[:, :, None], sigmas[None, :, :])  # (N, 4, S)
    # numpy's stubs type this Any
    log_q: np.ndarray = np.logaddexp.reduce(parts, axis=2) - math.log(sigmas.shape[1])
    return log_q


class Model:
    """The simulator's predicted success at the observed sets as a function of the keys.

    ``keys`` are the fitted keys; ``base`` the base scene's value of every key in ``keys``
    and of the four sigmas (the sigmas not fitted stay at base)."""

    def __init__(
        self,
        batch: SimBatch,
        observed: Observed,
        keys: Sequence[str],
        base: dict[str, float],
    ) -> None:
        self.batch, self.observed, self.keys = batch, observed, tuple(keys)
        self.base = dict(base)
        self.sigma_keys = [k for k in self.keys if k in NOISE_KEYS]
        self.grid_keys = [k for k in self.keys if k not in NOISE_KEYS]
        if len(self.grid_keys) != len(batch.axes):
            raise ValueError("one grid axis per fitted key that is not a noise sigma")
        self._sets = observed.sets
        log_q = proposal_log_density(batch.noise, batch.proposal_sigmas)  # (N, 4)
        self._fitted_dims = [d for d, k in enumerate(NOISE_KEYS) if k in self.sigma_keys]
        fixed = [d for d in range(len(NOISE_KEYS)) if d not in self._fitted_dims]
        sigmas = self.sigmas({})
        # the weight's part from the sigmas held at base: the same for every candidate
        self._fixed_log_w = (
            _log_normal(batch.noise[:, fixed], sigmas[fixed][None, :]) - log_q[:, fixed]
        ).sum(axis=1)
        self._log_q_fitted = log_q[:, self._fitted_dims]

    # --- predictions

    def sigmas(self, values: dict[str, float]) -> np.ndarray:
        return np.array([values.get(k, self.base[k]) for k in NOISE_KEYS])

    def weights(self, values: dict[str, float]) -> np.ndarray:
        """The importance weight of every simulated trial under ``values`` (N,), up to a
        common factor (self-normalised estimates do not need it)."""
        dims = self._fitted_dims
        sigmas = self.sigmas(values)[dims]
        noise = self.batch.noise[:, dims]
        log_w = self._fixed_log_w + (_log_normal(noise, sigmas[None, :]) - self._log_q_fitted).sum(
            axis=1
        )
        top = np.max(log_w)
        # numpy's stubs type this Any
        w: np.ndarray = np.exp(log_w - top) if np.isfinite(top) else np.zeros_like(log_w)
        return w

    def _grid_weights(self, values: dict[str, float]) -> np.ndarray:
        """Multilinear interpolation weights over the grid points (G,)."""
        weights = np.ones(1)
        for key, axis in zip(self.grid_keys, self.batch.axes, strict=True):
            v = float(np.clip(values.get(key, self.base[key]), axis[0], axis[-1]))
            k = int(np.clip(np.searchsorted(axis, v, side="right") - 1, 0, len(axis) - 2))
            t = (v - axis[k]) / (axis[k + 1] - axis[k])
            along = np.zeros(len(axis))
            along[k], along[k + 1] = 1 - t, t
            weights = np.outer(weights, along).ravel()
        return weights

    def predict(self, values: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
        """(success, effective trials) per observed set under ``values``."""
        w = self.weights(values)
        index, sets = self.batch.set_index, self._sets
        total = np.bincount(index, w, sets)
        squares = np.bincount(index, w * w, sets)
        with np.errstate(invalid="ignore", divide="ignore"):
            ess = np.where(squares > 0, total**2 / squares, 0.0)
        grid = self._grid_weights(values)
        hits = np.zeros(sets)
        for g in np.flatnonzero(grid):
            hits += grid[g] * np.bincount(index, w * self.batch.success[g], sets)
        with np.errstate(invalid="ignore", divide="ignore"):
            share = np.where(total > 0, hits / total, 0.5)
        return (share * ess + 0.5) / (ess + 1.0), ess

    def loglik(self, values: dict[str, float]) -> float:
        p, _ = self.predict(values)
        k, n = self.observed.successes, self.observed.trials
        return float(np.sum(k * np.log(p) + (n - k) * np.log1p(-p)))


# --------------------------------------------------------------------------- the fit


@dataclass(frozen=True)
class KeyFit:
    """One fitted key: its base value, the maximum-likelihood value, its 95 % profile interval
    (an end at the search range's edge is censored there), whether the labels pin it down,
    and the value the fitted scene takes (the base when not identified, unless the interval
    leaves the base out)."""

    key: str
    start: float
    fitted: float
    lower: float
    upper: float
    identified: bool
    low_edge: float
    high_edge: float

    #: whether the fitted scene takes the fitted value (:func:`fit`): the key is identified,
    #: or its one-sided interval leaves the base out while the likelihood-ratio test rejects
    #: the base scene (then the base would contradict the labels)
    changed: bool = False

    @property
    def base_rejected(self) -> bool:
        """The interval leaves out the base value, even where it bounds one side only."""
        return not self.lower <= self.start <= self.upper

    @property
    def scene_value(self) -> float:
        return self.fitted if self.changed else self.start


@dataclass(frozen=True)
class SetPrediction:
    x_mm: float
    phi_deg: float
    trials: int
    successes: int
    robot_lower: float
    robot_upper: float
    base: float
    base_lower: float
    base_upper: float
    fitted: float
    fitted_lower: float
    fitted_upper: float


@dataclass(frozen=True)
class FitResult:
    keys: tuple[KeyFit, ...]
    loglik_base: float
    loglik_max: float  # the joint maximum over every key
    loglik_fitted: float  # the fitted scene's (not-identified keys at base)
    p_value: float  # the base scene against the joint maximum, chi2 with one df per key
    sets: tuple[SetPrediction, ...]

    def scene_values(self) -> dict[str, float]:
        return {k.key: k.scene_value for k in self.keys}


def search_range(key: str, base: float, axes: dict[str, np.ndarray]) -> tuple[float, float]:
    if key in NOISE_KEYS:
        return base * SIGMA_RANGE[0], base * SIGMA_RANGE[1]
    axis = axes[key]
    return float(axis[0]), float(axis[-1])


class _Objective:
    """Minus the log-likelihood over the free keys, each mapped to [0, 1] of its range (log
    scale for sigmas: a sigma's effect is multiplicative)."""

    def __init__(self, model: Model, free: Sequence[str], fixed: dict[str, float]) -> None:
        self.model, self.free, self.fixed = model, list(free), dict(fixed)
        self.ranges = {
            k: search_range(
                k, model.base[k], dict(zip(model.grid_keys, model.batch.axes, strict=True))
            )
            for k in self.free
        }

    def values(self, u: np.ndarray) -> dict[str, float]:
        out = dict(self.fixed)
        for key, t in zip(self.free, np.clip(u, 0.0, 1.0), strict=True):
            lo, hi = self.ranges[key]
            out[key] = float(lo * (hi / lo) ** t) if key in NOISE_KEYS else lo + (hi - lo) * t
        return out

    def unit(self, values: dict[str, float]) -> np.ndarray:
        u = []
        for key in self.free:
            lo, hi = self.ranges[key]
            v = values[key]
            u.append(
                math.log(v / lo) / math.log(hi / lo) if key in NOISE_KEYS else (v - lo) / (hi - lo)
            )
        unit: np.ndarray = np.clip(np.array(u), 0.0, 1.0)  # numpy's stubs type this Any
        return unit

    def __call__(self, u: np.ndarray) -> float:
        return -self.model.loglik(self.values(u))

    def maximise(self, starts: Sequence[dict[str, float]]) -> tuple[dict[str, float], float]:
        """The best of a bounded local search from each start: (values, log-likelihood)."""
        if not self.free:
            return dict(self.fixed), self.model.loglik(self.fixed)
        if len(self.free) == 1:  # one key: a bounded scalar search, no starts needed
            res = optimize.minimize_scalar(
                lambda t: self(np.array([t])), bounds=(0.0, 1.0), method="bounded",
                options={"xatol": 1e-4},
            )  # fmt: skip
            edges = [(self(np.array([t])), t) for t in (0.0, 1.0)]  # a maximum at an end
            value, t = min([(float(res.fun), float(res.x)), *edges])
            return self.values(np.array([t])), -value
        best: tuple[dict[str, float], float] | None = None
        for start in starts:
            res = optimize.minimize(
                self, self.unit(start), method="L-BFGS-B", bounds=[(0.0, 1.0)] * len(self.free)
            )
            found = (self.values(res.x), -float(res.fun))
            if best is None or found[1] > best[1]:
                best = found
        assert best is not None
        return best


def fit(model: Model) -> FitResult:
    """Maximise, profile, and report (module docstring)."""
    base = {k: model.base[k] for k in model.keys}
    axes = dict(zip(model.grid_keys, model.batch.axes, strict=True))
    objective = _Objective(model, model.keys, {})
    starts = [base, *_corner_starts(objective)]
    joint, loglik_max = objective.maximise(starts)
    loglik_base = model.loglik(base)
    limit = stats.chi2.ppf(CONFIDENCE, 1) / 2
    region: list[dict[str, float]] = [joint]
    key_fits = []
    for key in model.keys:
        lo, hi = search_range(key, base[key], axes)
        points = _profile_points(key, lo, hi, joint[key])
        inner = _Objective(model, [k for k in model.keys if k != key], {})
        drops = []
        warm = joint
        for value in points:
            inner.fixed = {key: value}
            values, ll = inner.maximise([{**warm, key: value}])
            warm = values
            drops.append(loglik_max - ll)
            if loglik_max - ll <= limit:
                region.append(values)
        lower, upper = _crossings(points, np.array(drops), limit)
        identified = lower > lo and upper < hi
        key_fits.append(KeyFit(key, base[key], joint[key], lower, upper, identified, lo, hi))
    statistic = max(0.0, 2 * (loglik_max - loglik_base))
    p_value = float(stats.chi2.sf(statistic, len(model.keys))) if model.keys else 1.0
    rejected = p_value < 1 - CONFIDENCE
    key_fits = [
        replace(k, changed=k.identified or (k.base_rejected and rejected)) for k in key_fits
    ]
    # The fitted scene: the changed keys re-fitted with the others at base.
    kept = {k.key: k.start for k in key_fits if not k.changed}
    refit = _Objective(model, [k.key for k in key_fits if k.changed], kept)
    scene, loglik_fitted = refit.maximise([joint])
    key_fits = [replace(k, fitted=scene[k.key]) if k.changed else k for k in key_fits]
    sets = _set_table(model, base, scene, region)
    return FitResult(tuple(key_fits), loglik_base, loglik_max, loglik_fitted, p_value, sets)


def _corner_starts(objective: _Objective) -> list[dict[str, float]]:
    """A few spread starts (the likelihood of few labels can have more than one hill)."""
    n = len(objective.free)
    return [objective.values(np.full(n, t)) for t in (0.2, 0.8)]


def _profile_points(key: str, lo: float, hi: float, at: float) -> np.ndarray:
    if key in NOISE_KEYS:
        grid = np.geomspace(lo, hi, PROFILE_POINTS)
    else:
        grid = np.linspace(lo, hi, PROFILE_POINTS)
    return np.unique(np.concatenate([grid, [at]]))


def _crossings(points: np.ndarray, drops: np.ndarray, limit: float) -> tuple[float, float]:
    """Where the profile's drop crosses ``limit`` on each side of its minimum (linear between
    points); the range's end where it never does."""
    best = int(np.argmin(drops))
    lower, upper = float(points[0]), float(points[-1])
    for i in range(best, 0, -1):
        if drops[i - 1] > limit >= drops[i]:
            t = (limit - drops[i]) / (drops[i - 1] - drops[i])
            lower = float(points[i] + t * (points[i - 1] - points[i]))
            break
    for i in range(best, len(points) - 1):
        if drops[i + 1] > limit >= drops[i]:
            t = (limit - drops[i]) / (drops[i + 1] - drops[i])
            upper = float(points[i] + t * (points[i + 1] - points[i]))
            break
    return lower, upper


def _set_table(
    model: Model,
    base: dict[str, float],
    scene: dict[str, float],
    region: Sequence[dict[str, float]],
) -> tuple[SetPrediction, ...]:
    """Per set: the robot's counts with their exact interval; the base scene's prediction with
    its simulation interval (Wilson on the effective trials); the fitted scene's with the
    spread of the predictions over the confidence region (the profiles' points inside it),
    widened by the same simulation interval."""
    obs = model.observed
    robot_lo, robot_hi = clopper_pearson(obs.successes, obs.trials)
    p_base, ess_base = model.predict(base)
    p_fit, ess_fit = model.predict(scene)
    spread = np.array([model.predict(values)[0] for values in region])
    base_lo, base_hi = _wilson(p_base, ess_base)
    fit_lo, fit_hi = _wilson(p_fit, ess_fit)
    fit_lo = np.minimum(fit_lo, spread.min(axis=0))
    fit_hi = np.maximum(fit_hi, spread.max(axis=0))
    return tuple(
        SetPrediction(
            float(obs.x_mm[j]),
            float(obs.phi_deg[j]),
            int(obs.trials[j]),
            int(obs.successes[j]),
            float(robot_lo[j]),
            float(robot_hi[j]),
            float(p_base[j]),
            float(base_lo[j]),
            float(base_hi[j]),
            float(p_fit[j]),
            float(fit_lo[j]),
            float(fit_hi[j]),
        )
        for j in range(obs.sets)
    )


def _wilson(p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    z = stats.norm.ppf(0.5 + CONFIDENCE / 2)
    n = np.maximum(n, 1e-9)
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return np.clip(centre - half, 0, 1), np.clip(centre + half, 0, 1)
