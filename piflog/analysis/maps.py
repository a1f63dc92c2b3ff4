"""The maps of the paper's section 3.4, for any design: per-cell counts with intervals, the
success and force-score maps by kernel regression, the combined map.

Conventions: a map over the fine grid is an array ``m[i, j]`` at ``(x[i], phi[j])`` (the
:class:`~piflog.analysis.kde.KDE2D` convention); a cell map is ``c[a, b]`` at
``(box.x_cells[a], box.phi_cells[b])``.

The search box. Every map shares the fine grid and the limits of the :class:`SearchBox`: the
tested cell values padded by half a cell step on each side, so every cell owns an equal
rectangle of the box and its samples sit inside it, not on an edge (for the paper's grid
x in [-32.5, 32.5] mm and phi in [-45, 45] deg, the paper's stated phi range). The diffusion
estimator's cosine basis makes these limits reflecting boundaries: nothing leaks out of the
searched box, and edge cells are not estimated low. The *tested range* is narrower: min..max
of the tested values per axis; the best set is searched only there (:mod:`piflog.analysis.peaks`).

The estimator (``METHOD``). The paper's success map is the diffusion KDE of the trials
weighted by success. That counts successes: a set tried 150 times shows 150 trials' worth of
mass, so with cells holding different numbers of trials more trials read as more success.
The maps here are kernel (Nadaraya-Watson) regressions instead::

    m(z) = sum_i K(z - z_i) y_i / sum_i K(z - z_i)     (smoothed successes / smoothed trials)

with one Gaussian kernel K for both sides, applied by :func:`~piflog.analysis.kde.kde2d` on the
fine grid. Its bandwidth comes from the same diffusion rules as the paper's KDE (the fixed
point, the normal-reference fallback, the lattice fallback), run on the *design-corrected*
sample: each trial weighted y_i * n_mean / n_cell (n_cell its cell's trials, n_mean their
mean over tested cells), i.e. the successes a uniform design with the same per-cell rates
would have had. On a uniform design those weights are y_i, so the bandwidth is the paper's and
the numerator is the paper's success KDE exactly; the denominator is then flat up to the
lattice's ripple (under 0.3 % for the paper sweep's kernels), so the map is the paper's KDE
times a constant. The map's values are success probabilities (force scores), in [0, 1].

The combined map: with S and Q the success and force-score maps each divided by its own
maximum, ``product = S * Q`` (the decision, in [0, 1]) and ``sum = (S + Q) / 2`` (shown beside
it; the paper's text and its figure 7 caption disagree on which one it drew).

Intervals: per cell the exact (Clopper-Pearson) two-sided 95 % interval of the success rate
from the cell's own counts (:data:`INTERVAL`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import polars as pl
from scipy.special import betaincinv

from piflog.analysis.kde import KDE2D, NORMAL_REFERENCE, Limits2D, kde2d
from piflog.model import FORCE_LIMIT_N

#: The trial-table column the force maps use: each trial's highest filtered total contact
#: force between the bottle and the crate (the paper's force, section 3.4). Chosen here only.
FORCE_COLUMN = "max_contact_force_n"

#: What the sim maps are (``summary.json`` ``method``).
METHOD = "kernel_regression"
METHOD_TEXT = (
    "kernel (Nadaraya-Watson) regression: smoothed successes (force scores) over smoothed "
    "trials, one Gaussian kernel whose bandwidth the diffusion rules choose on the "
    "design-corrected sample (each trial weighted by its cell's mean trials / its cell's "
    "trials); on a uniform design it is the paper's KDE up to a constant"
)

#: The per-cell interval of the success rate.
CONFIDENCE = 0.95
INTERVAL = "clopper_pearson"
INTERVAL_TEXT = "Clopper-Pearson"


@dataclass(frozen=True)
class SearchBox:
    """The searched parameter box: cell values per axis and the KDE limits around them."""

    x_cells: np.ndarray
    phi_cells: np.ndarray
    limits: Limits2D

    @classmethod
    def from_values(cls, x_mm: Iterable[float], phi_deg: Iterable[float]) -> SearchBox:
        xs = np.unique(np.asarray(list(x_mm), dtype=float))
        ps = np.unique(np.asarray(list(phi_deg), dtype=float))
        if xs.size == 0 or ps.size == 0:
            raise ValueError("search box: no parameter values")
        return cls(xs, ps, (_padded(xs), _padded(ps)))

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.x_cells), len(self.phi_cells))

    @property
    def steps(self) -> tuple[float, float]:
        """The smallest cell step per axis (inf for one value)."""
        return tuple(  # type: ignore[return-value]
            float(np.diff(c).min()) if len(c) > 1 else float("inf")
            for c in (self.x_cells, self.phi_cells)
        )

    def nearest_cell(self, x_mm: float, phi_deg: float) -> tuple[int, int]:
        """Indices of the cell nearest to a point (per axis: the nearest value)."""
        return (
            int(np.abs(self.x_cells - x_mm).argmin()),
            int(np.abs(self.phi_cells - phi_deg).argmin()),
        )

    def cell_index(self, values: np.ndarray, axis: int) -> np.ndarray:
        """For each value, the index of the nearest cell value along ``axis`` (0 = x)."""
        cells = self.x_cells if axis == 0 else self.phi_cells
        if len(cells) == 1:
            return np.zeros(len(values), dtype=int)
        mids = (cells[1:] + cells[:-1]) / 2
        return np.searchsorted(mids, np.asarray(values, dtype=float))

    def normalised(self, x_mm: np.ndarray, phi_deg: np.ndarray) -> np.ndarray:
        """Points as fractions of the box (for separations that weigh both axes alike)."""
        (x0, x1), (p0, p1) = self.limits
        return np.stack(
            [(np.asarray(x_mm) - x0) / (x1 - x0), (np.asarray(phi_deg) - p0) / (p1 - p0)], -1
        )


def _padded(values: np.ndarray) -> tuple[float, float]:
    """The span of the cell values padded by half the smallest step (1 unit for one value)."""
    step = float(np.diff(values).min()) if values.size > 1 else 2.0
    return float(values[0] - step / 2), float(values[-1] + step / 2)


def clopper_pearson(
    successes: np.ndarray, trials: np.ndarray, confidence: float = CONFIDENCE
) -> tuple[np.ndarray, np.ndarray]:
    """Exact two-sided binomial interval per cell: (lower, upper); [0, 1] without trials."""
    s = np.asarray(successes, dtype=float)
    n = np.asarray(trials, dtype=float)
    alpha = 1 - confidence
    with np.errstate(invalid="ignore", divide="ignore"):
        lower = np.where(s > 0, betaincinv(np.maximum(s, 1), n - s + 1, alpha / 2), 0.0)
        upper = np.where(s < n, betaincinv(s + 1, np.maximum(n - s, 1), 1 - alpha / 2), 1.0)
    return np.nan_to_num(lower, nan=0.0), np.nan_to_num(upper, nan=1.0)


def counts_text(cell: dict[str, float | int | None]) -> str:
    """A cell's counts and interval in words, e.g. ``5/5, 95 % CI 0.48-1.00 (Clopper-Pearson)``
    (``cell`` as :meth:`CellMaps.at_cell` gives it)."""
    if not cell["trials"]:
        return "no trial"
    return (
        f"{cell['successes']}/{cell['trials']}, {CONFIDENCE:.0%} CI "
        f"{cell['lower_bound']:.2f}-{cell['upper_bound']:.2f} ({INTERVAL_TEXT})"
    ).replace("%", " %", 1)


@dataclass(frozen=True)
class CellMaps:
    """Raw per-cell statistics of the simulated trials (NaN where a cell has no trial);
    ``lower_bound`` / ``upper_bound``: the 95 % Clopper-Pearson interval of the success rate
    ([0, 1] without trials)."""

    box: SearchBox
    trials: np.ndarray
    successes: np.ndarray
    success_rate: np.ndarray
    mean_force_n: np.ndarray
    over_limit: np.ndarray
    force_trials: np.ndarray
    lower_bound: np.ndarray
    upper_bound: np.ndarray

    def at_cell(self, a: int, b: int) -> dict[str, float | int | None]:
        def num(v: float) -> float | None:
            return None if not np.isfinite(v) else float(v)

        return {
            "x_mm": float(self.box.x_cells[a]),
            "phi_deg": float(self.box.phi_cells[b]),
            "trials": int(self.trials[a, b]),
            "successes": int(self.successes[a, b]),
            "success_rate": num(self.success_rate[a, b]),
            "lower_bound": float(self.lower_bound[a, b]),
            "upper_bound": float(self.upper_bound[a, b]),
            "mean_force_n": num(self.mean_force_n[a, b]),
        }

    def nearest_tested(self, x_mm: float, phi_deg: float) -> tuple[int, int]:
        """The cell with trials nearest to a point, distances in box fractions."""
        a, b = np.nonzero(self.trials > 0)
        if a.size == 0:
            return self.box.nearest_cell(x_mm, phi_deg)
        cells = self.box.normalised(self.box.x_cells[a], self.box.phi_cells[b])
        here = self.box.normalised(np.array(x_mm), np.array(phi_deg))
        k = int(np.hypot(*(cells - here).T).argmin())
        return int(a[k]), int(b[k])

    def on_grid(self, values: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """A cell map drawn on a fine grid: each fine bin shows its nearest cell's value."""
        ia = self.box.cell_index(x, 0)
        ib = self.box.cell_index(y, 1)
        return np.asarray(values[np.ix_(ia, ib)])

    @property
    def uniform(self) -> bool:
        """Every cell of the box holds the same number of trials."""
        return bool(self.trials.min() == self.trials.max())


def force_score(force_n: np.ndarray) -> np.ndarray:
    """q = clip(1 - F / 150 N, 0, 1): 1 without contact force, 0 at or above the limit."""
    score: np.ndarray = np.clip(1.0 - np.asarray(force_n, dtype=float) / FORCE_LIMIT_N, 0.0, 1.0)
    return score


def cell_maps(sim: pl.DataFrame, box: SearchBox) -> CellMaps:
    """Success rate, its interval, and mean force (the mean over repetitions of each trial's
    highest bottle-crate force, :data:`FORCE_COLUMN`) per cell; cells whose mean force exceeds
    the 150 N limit are flagged."""
    shape = box.shape
    flat = _cell_of(sim.select("x_mm", "phi_deg").to_numpy().astype(float), box)
    size = shape[0] * shape[1]
    success = sim["success"].fill_null(False).to_numpy().astype(float)
    trials = np.bincount(flat, minlength=size).reshape(shape)
    successes = np.bincount(flat, weights=success, minlength=size).reshape(shape)
    force = sim[FORCE_COLUMN].to_numpy().astype(float)
    has_force = np.isfinite(force)
    force_trials = np.bincount(flat[has_force], minlength=size).reshape(shape)
    force_sum = np.bincount(flat[has_force], weights=force[has_force], minlength=size)
    with np.errstate(invalid="ignore", divide="ignore"):
        rate = np.where(trials > 0, successes / trials, np.nan)
        mean_force = np.where(force_trials > 0, force_sum.reshape(shape) / force_trials, np.nan)
    lower, upper = clopper_pearson(successes, trials)
    return CellMaps(
        box=box,
        trials=trials,
        successes=successes.astype(int),
        success_rate=rate,
        mean_force_n=mean_force,
        over_limit=np.nan_to_num(mean_force, nan=0.0) > FORCE_LIMIT_N,
        force_trials=force_trials,
        lower_bound=lower,
        upper_bound=upper,
    )


def _cell_of(points: np.ndarray, box: SearchBox) -> np.ndarray:
    """The flat cell index (x-major) of each point's nearest cell."""
    a = box.cell_index(points[:, 0], 0)
    b = box.cell_index(points[:, 1], 1)
    return np.asarray(a * box.shape[1] + b)


def fine_axes(box: SearchBox, grid_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Bin centres of the fine grid over the box (what :func:`kde2d` uses)."""
    (x0, x1), (y0, y1) = box.limits
    g = int(2 ** np.ceil(np.log2(grid_size)))
    return x0 + (np.arange(g) + 0.5) * (x1 - x0) / g, y0 + (np.arange(g) + 0.5) * (y1 - y0) / g


# --------------------------------------------------------------------------- bandwidths


def _describe(k: KDE2D) -> str:
    """How a bandwidth came about, in words."""
    bw = f"{k.bandwidth[0]:.3g} mm x {k.bandwidth[1]:.3g} deg"
    if k.rule == NORMAL_REFERENCE:
        return (
            f"the diffusion fixed point had no solution, so the normal-reference (Scott) rule "
            f"gave {bw}"
        )
    return f"the diffusion fixed point gave {bw}"


def resolves_single_cells(k: KDE2D, box: SearchBox) -> bool:
    """The bandwidth is under half a cell step on some axis: the estimate then resolves the
    lattice of tested cells (a spike on each) rather than a map between them."""
    return any(h < s / 2 for h, s in zip(k.bandwidth, box.steps, strict=True))


def spike_warning(what: str, steps: str) -> str:
    """The one plain line for a map that cannot smooth between the tested sets (the numbers of
    the bandwidth choice are in the fallbacks and ``summary.json`` ``kde``)."""
    return (
        f"{what}: too few trials between the tested sets to smooth across them (the kernel is "
        f"narrower than {steps}), so the map shows a spike on each tested set; read the "
        f"per-cell rates instead"
    )


@dataclass(frozen=True)
class Bandwidth:
    """The KDE whose bandwidth a map uses, with what its reader should know about the choice:
    ``fallbacks`` (a documented rule replaced the fixed point's answer) and ``warnings``."""

    kde: KDE2D | None
    fallbacks: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()


def _samples(k: KDE2D, trials: int) -> str:
    """The fixed point's sample size in words, counted in trials first: ``N = 40 trials`` when
    every trial weighs 1, else the trials and the sum of their weights (successes, scores,
    labels d: 4 trials labelled 5, 4, 4, 0 give N = 13), to three digits for design-corrected
    weights (module docstring), not 11.6415 "samples"."""
    n = k.sample_size
    if n == trials:
        return f"N = {trials} trials"
    if float(n).is_integer():
        return f"{trials} trials (weights summing to N = {n:g})"
    return f"{trials} trials (weights summing to N = {n:.3g}, weighted to an even design)"


def choose_bandwidth(
    points: np.ndarray,
    weights: np.ndarray,
    box: SearchBox,
    grid_size: int,
    what: str,
    *,
    lattice_fallback: bool = True,
) -> Bandwidth:
    """The diffusion bandwidth of weighted samples over the box (no KDE when no weight is
    positive), with one plain message per rule that replaced the fixed point's answer.

    Lattice fallback: samples repeated on a lattice of tested sets can make the fixed point's
    only root the small one, and the estimate then resolves single cells (a bandwidth under
    half a cell step: a spike on each set). Repeated trials at one set say nothing about the
    density between sets, so the bandwidth is then chosen again with the number of distinct
    sets of positive weight as the sample size N (``sample_size``). With
    ``lattice_fallback=False``, or when the second choice still resolves single cells, the
    first is kept with a warning."""
    positive = weights > 0
    if points.shape[0] == 0 or not positive.any():
        return Bandwidth(None, (f"{what}: no sample with a positive weight; the map is zero",))
    k = kde2d(points, weights, grid_size=grid_size, limits=box.limits, exact=True)
    trials = int(points.shape[0])
    spiky = resolves_single_cells(k, box)
    locations = len(np.unique(points[positive], axis=0))
    steps = f"half a cell step ({box.steps[0]:g} mm, {box.steps[1]:g} deg)"
    if spiky and lattice_fallback and locations < k.sample_size:
        redone = kde2d(
            points,
            weights,
            grid_size=grid_size,
            limits=box.limits,
            sample_size=locations,
            exact=True,
        )
        message = (
            f"{what}: with {_samples(k, trials)} {_describe(k)}, under {steps}, which "
            f"would put a spike on each tested set; chosen again with N = {locations} distinct "
            f"set{'' if locations == 1 else 's'} as the sample size: {_describe(redone)}"
        )
        if not resolves_single_cells(redone, box):
            return Bandwidth(redone, (message,))
        return Bandwidth(
            redone,
            (message,),
            (spike_warning(what, steps),),
        )
    fallbacks = (
        (f"{what}: with {_samples(k, trials)} {_describe(k)}",)
        if k.rule == NORMAL_REFERENCE
        else ()
    )
    notes = (spike_warning(what, steps),) if spiky else ()
    return Bandwidth(k, fallbacks, notes)


# --------------------------------------------------------------------------- kernel regression


@dataclass(frozen=True)
class Regression:
    """A kernel regression on the fine grid: ``values[i, j]`` at ``(x[i], y[j])``, the
    smoothed values over the smoothed trials (0 where no trial is within reach of the kernel).
    ``numerator`` and ``denominator`` are the two KDEs (weights y and 1, one bandwidth);
    ``bandwidth`` is how that bandwidth was chosen (its ``kde``: the design-corrected
    sample's KDE). ``values`` is None when no value is positive (the map is zero)."""

    values: np.ndarray | None
    numerator: KDE2D | None
    denominator: KDE2D | None
    bandwidth: Bandwidth

    def unit(self, g: int) -> np.ndarray:
        """The map divided by its maximum (zeros when there is none)."""
        if self.values is None or float(self.values.max()) <= 0:
            return np.zeros((g, g))
        return np.asarray(self.values / self.values.max())


#: Below this share of its maximum the smoothed trial density counts as no data: the ratio
#: there would be noise of the kernels' far tails.
MIN_DENSITY_SHARE = 1e-9


def design_weights(points: np.ndarray, box: SearchBox) -> np.ndarray:
    """Per sample: its cell's mean trials over tested cells / its cell's trials (1 on a
    uniform design): what makes a sample's KDE the one of a uniform design with the same
    per-cell means."""
    flat = _cell_of(points, box)
    counts = np.bincount(flat, minlength=box.shape[0] * box.shape[1]).astype(float)
    tested = counts[counts > 0]
    return np.asarray(tested.mean() / counts[flat])


def kernel_regression(
    points: np.ndarray,
    values: np.ndarray,
    box: SearchBox,
    grid_size: int,
    what: str,
    *,
    lattice_fallback: bool = True,
) -> Regression:
    """The kernel regression of ``values`` (>= 0) at ``points`` over the box (module
    docstring): bandwidth from the design-corrected sample, then the two KDEs with it."""
    v = np.asarray(values, dtype=float)
    chosen = choose_bandwidth(
        points,
        v * design_weights(points, box) if len(v) else v,
        box,
        grid_size,
        what,
        lattice_fallback=lattice_fallback,
    )
    if chosen.kde is None:
        return Regression(None, None, None, chosen)
    values_map, num, den = regression_with(points, v, box, grid_size, chosen.kde.bandwidth)
    return Regression(values_map, num, den, chosen)


def regression_with(
    points: np.ndarray,
    values: np.ndarray,
    box: SearchBox,
    grid_size: int,
    bandwidth: tuple[float, float],
) -> tuple[np.ndarray, KDE2D, KDE2D]:
    """The kernel regression of ``values`` with a given kernel ``bandwidth`` (stds): the map
    (0 where no trial is within the kernel's reach), and its numerator and denominator KDEs."""
    v = np.asarray(values, dtype=float)
    h = bandwidth
    num = kde2d(points, v, grid_size=grid_size, limits=box.limits, bandwidth=h, exact=True)
    den = kde2d(points, None, grid_size=grid_size, limits=box.limits, bandwidth=h, exact=True)
    scale = float(v.sum()) / len(v)
    reach = den.density > MIN_DENSITY_SHARE * float(den.density.max())
    ratio = np.zeros_like(den.density)
    np.divide(num.density * scale, den.density, out=ratio, where=reach)
    return np.clip(ratio, 0.0, float(v.max())), num, den


# --------------------------------------------------------------------------- sim maps


@dataclass(frozen=True)
class SimMaps:
    """Everything drawn from the simulated trials."""

    cells: CellMaps
    success: Regression
    force: Regression
    x: np.ndarray
    y: np.ndarray
    product: np.ndarray
    sum: np.ndarray
    fallbacks: tuple[str, ...] = field(default=())  # a rule replaced the estimator's result
    warnings: tuple[str, ...] = field(default=())  # what a reader of the maps should know

    @property
    def method(self) -> str:
        return METHOD


def sim_maps(
    sim: pl.DataFrame, box: SearchBox, *, grid_size: int = 256, lattice_fallback: bool = True
) -> SimMaps:
    """Cell maps, the success map (kernel regression of 1/0), the force-score map (of q), and
    the combined product and sum (module docstring); ``lattice_fallback``:
    :func:`choose_bandwidth`."""
    cells = cell_maps(sim, box)
    points = sim.select("x_mm", "phi_deg").to_numpy().astype(float)
    success = sim["success"].fill_null(False).to_numpy().astype(float)
    force = sim[FORCE_COLUMN].to_numpy().astype(float)
    has_force = np.isfinite(force)
    s_map = kernel_regression(
        points, success, box, grid_size, "success map", lattice_fallback=lattice_fallback
    )
    q_map = kernel_regression(
        points[has_force],
        force_score(force[has_force]),
        box,
        grid_size,
        "force-score map",
        lattice_fallback=lattice_fallback,
    )
    fallbacks = [*s_map.bandwidth.fallbacks, *q_map.bandwidth.fallbacks]
    notes = [*s_map.bandwidth.warnings, *q_map.bandwidth.warnings]
    if (~has_force).any():
        notes.append(
            f"force-score map: {int((~has_force).sum())} trials without a recorded force left out"
        )
    x, y = fine_axes(box, grid_size)
    s = s_map.unit(x.size)
    q = q_map.unit(x.size)
    return SimMaps(cells, s_map, q_map, x, y, s * q, (s + q) / 2, tuple(fallbacks), tuple(notes))
