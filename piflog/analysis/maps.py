"""The maps of the paper's section 3.4: cell success rate and force, their KDEs, the combined map.

Conventions: a map over the fine grid is an array ``m[i, j]`` at ``(x[i], phi[j])`` (the
:class:`~piflog.analysis.kde.KDE2D` convention); a cell map is ``c[a, b]`` at
``(box.x_cells[a], box.phi_cells[b])``.

The search box. Both KDEs (and the real-label KDE) share the fine grid and the limits of the
:class:`SearchBox`: the tested cell values padded by half a cell step on each side, so every
cell owns an equal rectangle of the box and its samples sit inside it, not on an edge (for the
paper's grid this gives x in [-32.5, 32.5] mm and phi in [-45, 45] deg, the paper's stated phi
range). The diffusion estimator's cosine basis makes these limits reflecting boundaries: no
density leaks out of the physically searched box, and cells on the edge are not estimated low
as they would be with the reference's default quarter-range margin.

The combined map: with S and Q the success and force-score densities each divided by its own
maximum, ``product = S * Q`` (the decision, in [0, 1]) and ``sum = (S + Q) / 2`` (shown beside
it; the paper's text and its figure 7 caption disagree on which one it drew).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import polars as pl

from piflog.analysis.kde import KDE2D, Limits2D, kde2d
from piflog.model import FORCE_LIMIT_N

#: The trial-table column the force maps use: each trial's highest filtered total contact
#: force between the bottle and the crate (the paper's force, section 3.4). Chosen here only.
FORCE_COLUMN = "max_contact_force_n"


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


@dataclass(frozen=True)
class CellMaps:
    """Raw per-cell statistics of the simulated trials (NaN where a cell has no trial)."""

    box: SearchBox
    trials: np.ndarray
    successes: np.ndarray
    success_rate: np.ndarray
    mean_force_n: np.ndarray
    over_limit: np.ndarray
    force_trials: np.ndarray

    def at_cell(self, a: int, b: int) -> dict[str, float | int | None]:
        def num(v: float) -> float | None:
            return None if not np.isfinite(v) else float(v)

        return {
            "x_mm": float(self.box.x_cells[a]),
            "phi_deg": float(self.box.phi_cells[b]),
            "trials": int(self.trials[a, b]),
            "success_rate": num(self.success_rate[a, b]),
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


def force_score(force_n: np.ndarray) -> np.ndarray:
    """q = clip(1 - F / 150 N, 0, 1): 1 without contact force, 0 at or above the limit."""
    return np.clip(1.0 - np.asarray(force_n, dtype=float) / FORCE_LIMIT_N, 0.0, 1.0)


def cell_maps(sim: pl.DataFrame, box: SearchBox) -> CellMaps:
    """Success rate and mean force (the mean over repetitions of each trial's highest
    bottle-crate force, :data:`FORCE_COLUMN`) per cell; cells whose mean force exceeds the
    150 N limit are flagged."""
    shape = box.shape
    a = box.cell_index(sim["x_mm"].to_numpy(), 0)
    b = box.cell_index(sim["phi_deg"].to_numpy(), 1)
    flat = a * shape[1] + b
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
    return CellMaps(
        box=box,
        trials=trials,
        successes=successes.astype(int),
        success_rate=rate,
        mean_force_n=mean_force,
        over_limit=np.nan_to_num(mean_force, nan=0.0) > FORCE_LIMIT_N,
        force_trials=force_trials,
    )


@dataclass(frozen=True)
class SimMaps:
    """Everything drawn from the simulated trials."""

    cells: CellMaps
    success_kde: KDE2D | None
    force_kde: KDE2D | None
    x: np.ndarray
    y: np.ndarray
    product: np.ndarray
    sum: np.ndarray
    fallbacks: tuple[str, ...] = field(default=())  # a rule replaced the estimator's result
    warnings: tuple[str, ...] = field(default=())  # what a reader of the maps should know


def fine_axes(box: SearchBox, grid_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Bin centres of the fine grid over the box (what :func:`kde2d` uses)."""
    (x0, x1), (y0, y1) = box.limits
    g = int(2 ** np.ceil(np.log2(grid_size)))
    return x0 + (np.arange(g) + 0.5) * (x1 - x0) / g, y0 + (np.arange(g) + 0.5) * (y1 - y0) / g


@dataclass(frozen=True)
class MapKDE:
    """A KDE made for a map, with what the map's reader should know about it."""

    kde: KDE2D | None
    fallbacks: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()


def weighted_kde(
    points: np.ndarray,
    weights: np.ndarray,
    box: SearchBox,
    grid_size: int,
    what: str,
    *,
    lattice_fallback: bool = True,
) -> MapKDE:
    """The KDE of weighted samples over the box (None when no weight is positive).

    Lattice fallback: samples repeated on a lattice of tested sets can make the fixed point's
    only root the small one, and the estimate then resolves single cells (a bandwidth under
    half a cell step: a spike on each set). Repeated trials at one set say nothing about the
    density between sets, so the estimate is then redone with the number of distinct sets of
    positive weight as the sample size N (``sample_size``); that is recorded as a fallback.
    With ``lattice_fallback=False``, or when the redone estimate still resolves single cells,
    the estimate is kept with a warning."""
    positive = weights > 0
    if points.shape[0] == 0 or not positive.any():
        return MapKDE(None, (f"{what}: no sample with a positive weight; its map is zero",))
    k = kde2d(points, weights, grid_size=grid_size, limits=box.limits)
    fallbacks = [f"{what}: {w}" for w in k.warnings]
    spiky = lattice_warning(what, k, box)
    locations = len(np.unique(points[positive], axis=0))
    if spiky and lattice_fallback and locations < k.sample_size:
        redone = kde2d(
            points, weights, grid_size=grid_size, limits=box.limits, sample_size=locations
        )
        fallbacks = [f"{what}: {w}" for w in redone.warnings]
        fallbacks.append(
            f"{what}: the fixed point ({k.roots} root(s)) resolved single cells (bandwidth "
            f"{k.bandwidth[0]:.3g} mm x {k.bandwidth[1]:.3g} deg); re-estimated with N = "
            f"{locations} distinct sets as the sample size: bandwidth "
            f"{redone.bandwidth[0]:.3g} mm x {redone.bandwidth[1]:.3g} deg"
        )
        k, spiky = redone, lattice_warning(what, redone, box)
    return MapKDE(k, tuple(fallbacks), tuple(spiky))


def sim_maps(
    sim: pl.DataFrame, box: SearchBox, *, grid_size: int = 256, lattice_fallback: bool = True
) -> SimMaps:
    """Cell maps, the success KDE (weights 1/0), the force-score KDE (weights q), and the
    combined product and sum (module docstring); ``lattice_fallback``: :func:`weighted_kde`."""
    cells = cell_maps(sim, box)
    points = sim.select("x_mm", "phi_deg").to_numpy().astype(float)
    success = sim["success"].fill_null(False).to_numpy().astype(float)
    force = sim[FORCE_COLUMN].to_numpy().astype(float)
    has_force = np.isfinite(force)
    s_map = weighted_kde(
        points, success, box, grid_size, "success KDE", lattice_fallback=lattice_fallback
    )
    q_map = weighted_kde(
        points[has_force],
        force_score(force[has_force]),
        box,
        grid_size,
        "force-score KDE",
        lattice_fallback=lattice_fallback,
    )
    s_kde, q_kde = s_map.kde, q_map.kde
    fallbacks = [*s_map.fallbacks, *q_map.fallbacks]
    notes = [*s_map.warnings, *q_map.warnings]
    if (~has_force).any():
        notes.append(
            f"force-score KDE: {int((~has_force).sum())} trials without a recorded force left out"
        )
    x, y = fine_axes(box, grid_size)
    s = _unit(s_kde, x.size)
    q = _unit(q_kde, x.size)
    return SimMaps(cells, s_kde, q_kde, x, y, s * q, (s + q) / 2, tuple(fallbacks), tuple(notes))


def lattice_warning(name: str, k: KDE2D, box: SearchBox) -> list[str]:
    """A note when the bandwidth is under half a cell step: the estimate then resolves the
    lattice of tested cells (a spike on each) rather than a map between them. It happens when
    the fixed point's only root is the small one (few positive samples on a lattice)."""
    steps = [
        float(np.diff(c).min()) if len(c) > 1 else np.inf for c in (box.x_cells, box.phi_cells)
    ]
    if all(h >= s / 2 for h, s in zip(k.bandwidth, steps, strict=True)):
        return []
    return [
        f"{name}: bandwidth {k.bandwidth[0]:.3g} mm x {k.bandwidth[1]:.3g} deg is under half a "
        f"cell step ({steps[0]:g} mm, {steps[1]:g} deg): the estimate resolves single cells, "
        f"so the map has a spike on each tested set; read the cell maps beside it"
    ]


def _unit(k: KDE2D | None, g: int) -> np.ndarray:
    """A density divided by its maximum (zeros when there is none)."""
    if k is None or float(k.density.max()) <= 0:
        return np.zeros((g, g))
    return np.asarray(k.density / k.density.max())
