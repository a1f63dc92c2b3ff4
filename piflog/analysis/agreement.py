"""Real trials against the simulation (paper, sections 4.2-4.3).

Per tested parameter set (and per blind / not blind): trials, success rate, mean label d and
the label histogram. The KDE of the labels d over the tested sets (each trial one sample,
weight d) shares the simulated maps' box and grid. Agreement is the Spearman rank correlation,
over the tested sets, between the simulated combined value (the product map, bilinear at the
set) and the real mean d; the same over the blind and the not-blind trials alone. A
correlation needs at least 3 sets with varying values on both sides, else it is null with the
reason.

Simulator and robot side by side (:func:`sets_beside_sim`): per tested set and blind / not,
the robot's counts with their exact 95 % interval (Clopper-Pearson) and the simulator's at the
same set. The simulator's success map has no interval (a kernel regression's pooled estimate
has no exact one), so the simulator's side is what the analysis reports at a set everywhere
else (the peaks' ``cell``, the plan's ``sim_`` columns): the tested cell nearest to it
(:meth:`~piflog.analysis.maps.CellMaps.nearest_tested`), its counts and their Clopper-Pearson
interval. That is the set's own cell when the set is a tested cell, as planned sets mostly
are; for a set that is not (a peak between cells, a set outside the grid) a note names the cell
used. ``disagree`` marks the sets whose two intervals do not overlap.

The label KDE's bandwidth is chosen from the real trials alone, over the real sets' own box
(their values padded by half a step), and the density is then drawn over the analysis box with
that bandwidth: the same real data gives the same kernel whether simulated trials came along
(which widen the box) or not.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import polars as pl

from piflog.analysis.kde import KDE2D, kde2d
from piflog.analysis.maps import (
    Bandwidth,
    CellMaps,
    SearchBox,
    choose_bandwidth,
    clopper_pearson,
)

LABELS = tuple(range(6))
#: The note of real trials analysed without simulated ones (`piflog compare` analyses a real
#: run alone on purpose, and leaves it out).
NO_SIMULATION_NOTE = "agreement: no simulated trials in the input; nothing to compare with"


def real_sets(real: pl.DataFrame, *, by_blind: bool = False) -> pl.DataFrame:
    """One row per tested set (x_mm, phi_deg[, blind]) of labelled real trials: trials,
    successes, success_rate, mean_d, and d_0..d_5 (label counts)."""
    keys = ["x_mm", "phi_deg", *(["blind"] if by_blind else [])]
    labelled = real.filter(pl.col("d").is_not_null())
    return (
        labelled.group_by(keys)
        .agg(
            pl.len().alias("trials"),
            pl.col("success").fill_null(False).sum().alias("successes"),
            pl.col("d").mean().alias("mean_d"),
            *[(pl.col("d") == d).sum().alias(f"d_{d}") for d in LABELS],
        )
        .with_columns((pl.col("successes") / pl.col("trials")).alias("success_rate"))
        .sort(keys)
    )


#: Up to this many pairs the p-value is exact (every pairing of the ranks); above it, scipy's
#: t approximation, which is poor for few pairs (it gives p = 0 for any perfect ranking).
EXACT_MAX_N = 8
#: Fewer pairs than this cannot reach p < 0.05 whatever they show: a perfect ranking of n pairs
#: has the exact two-sided p = 2 / n!, 0.083 for 4.
MIN_SIGNIFICANT_N = 5


def _exact_p(ranks_a: np.ndarray, ranks_b: np.ndarray, rho: float) -> float:
    """Two-sided permutation p of a rank correlation: the share of all pairings of the ranks
    whose |rho| is at least the observed one."""
    n = len(ranks_a)
    a = ranks_a - ranks_a.mean()
    b = ranks_b - ranks_b.mean()
    pairings = np.array(list(itertools.permutations(range(n))))
    rhos = (b[pairings] @ a) / np.sqrt((a @ a) * (b @ b))
    return float(np.mean(np.abs(rhos) >= abs(rho) - 1e-12))


def spearman(
    sim_values: np.ndarray, real_values: np.ndarray, *, unit: str = "sets"
) -> dict[str, Any]:
    """{n_<unit>, rho, p_value, p_method, caution, reason}: rho and p null when they cannot be
    computed (``reason`` says why); ``caution`` when too few pairs for any rho to be
    significant (``unit``: what the pairs are, ``sets`` or ``trials``)."""
    n = len(sim_values)
    out: dict[str, Any] = {
        f"n_{unit}": n,
        "rho": None,
        "p_value": None,
        "p_method": None,
        "caution": None,
        "reason": None,
    }
    what = "tested sets" if unit == "sets" else unit
    if n < 3:
        out["reason"] = f"{n} {what}; a rank correlation needs at least 3"
    elif np.ptp(sim_values) == 0 or np.ptp(real_values) == 0:
        out["reason"] = "constant values on one side; no ranking to compare"
    else:
        from scipy.stats import rankdata, spearmanr  # ~1 s to import: only when used

        result = spearmanr(sim_values, real_values)
        out["rho"] = float(result.statistic)
        if n <= EXACT_MAX_N:
            ranks = rankdata(sim_values), rankdata(real_values)
            out["p_value"] = _exact_p(*ranks, out["rho"])
            out["p_method"] = "exact"
        else:
            out["p_value"] = float(result.pvalue)
            out["p_method"] = "t approximation"
        if n < MIN_SIGNIFICANT_N:
            out["caution"] = (
                f"only {n} {what}: with fewer than {MIN_SIGNIFICANT_N}, no rank correlation "
                f"reaches p < 0.05, whatever its rho"
            )
    return out


def correlation_text(entry: dict[str, Any] | None, unit: str = "sets") -> str:
    """A :func:`spearman` entry in words: ``rho = 0.800 over 5 sets (p = 0.1, exact)``, the
    caution after it, or why there is no rho."""
    if entry is None:
        return "n/a"
    if entry["rho"] is None:
        return f"n/a ({entry['reason']})"
    text = (
        f"rho = {entry['rho']:.3f} over {entry[f'n_{unit}']} {unit} "
        f"(p = {entry['p_value']:.2g}, {entry['p_method']})"
    )
    return text if entry["caution"] is None else f"{text}; caution: {entry['caution']}"


#: How near (mm, deg) a set must lie to a cell's values to be that cell: a plan's values are
#: the grid's, written and read back as decimals.
CELL_TOLERANCE = 1e-6

#: The simulator's side of :func:`sets_beside_sim` in words (summary.json ``real.sim_interval``).
SIM_INTERVAL_TEXT = (
    "the tested simulated cell nearest to the set (the set's own cell when it is one; as for "
    "the peaks and the plan's sim_ columns): its successes / trials and their 95 % "
    "Clopper-Pearson interval (the success map, a kernel regression pooling neighbouring cells, "
    "has no exact interval); null without simulated trials"
)

#: The simulator's side of :func:`sets_beside_sim`: its cell, counts, rate and interval.
SIM_COLUMNS = (
    "sim_x_mm",
    "sim_phi_deg",
    "sim_trials",
    "sim_successes",
    "sim_success",
    "sim_lower",
    "sim_upper",
)


def intervals_disjoint(lo_a: float, hi_a: float, lo_b: float, hi_b: float) -> bool:
    """Two intervals do not overlap: the house's test of "they disagree" for two counts (the
    simulator's and the robot's here, two runs' in :mod:`piflog.analysis.compare`)."""
    return bool(hi_a < lo_b or lo_a > hi_b)


def sets_beside_sim(sets: pl.DataFrame, cells: CellMaps | None) -> pl.DataFrame:
    """Per row of ``sets`` (:func:`real_sets` by blind): x_mm, phi_deg, blind, the robot's
    trials, successes and Clopper-Pearson lower_bound / upper_bound, its mean label d, the
    simulator's tested cell
    nearest to the set (sim_x_mm, sim_phi_deg, sim_trials, sim_successes, sim_success, sim_lower,
    sim_upper; null without simulation), ``at_cell``: that cell is the set itself, and
    ``disagree``: the two intervals do not overlap (null without simulation)."""
    trials = sets["trials"].to_numpy()
    successes = sets["successes"].to_numpy()
    lower, upper = clopper_pearson(successes, trials)
    sim: dict[str, list[Any]] = {k: [] for k in SIM_COLUMNS}
    disagree: list[bool | None] = []
    at_cell: list[bool | None] = []
    for x, p, lo, hi in zip(sets["x_mm"], sets["phi_deg"], lower, upper, strict=True):
        if cells is None:
            for column in sim.values():
                column.append(None)
            disagree.append(None)
            at_cell.append(None)
            continue
        at = cells.at_cell(*cells.nearest_tested(float(x), float(p)))
        n, s = int(at["trials"] or 0), int(at["successes"] or 0)
        sim_lo, sim_hi = at["lower_bound"], at["upper_bound"]
        values = (at["x_mm"], at["phi_deg"], n, s, at["success_rate"], sim_lo, sim_hi)
        for key, value in zip(SIM_COLUMNS, values, strict=True):
            sim[key].append(value)
        disagree.append(intervals_disjoint(lo, hi, float(sim_lo or 0), float(sim_hi or 1)))
        at_cell.append(
            abs(float(at["x_mm"] or 0) - x) <= CELL_TOLERANCE
            and abs(float(at["phi_deg"] or 0) - p) <= CELL_TOLERANCE
        )
    return pl.DataFrame(
        {
            "x_mm": sets["x_mm"],
            "phi_deg": sets["phi_deg"],
            "blind": sets["blind"].fill_null(False),
            "trials": sets["trials"],
            "successes": sets["successes"],
            "lower_bound": lower,
            "upper_bound": upper,
            "mean_d": sets["mean_d"].cast(pl.Float64)
            if "mean_d" in sets.columns
            else pl.Series([None] * len(sets), dtype=pl.Float64),
            "sim_x_mm": pl.Series(sim["sim_x_mm"], dtype=pl.Float64),
            "sim_phi_deg": pl.Series(sim["sim_phi_deg"], dtype=pl.Float64),
            "sim_trials": pl.Series(sim["sim_trials"], dtype=pl.Int64),
            "sim_successes": pl.Series(sim["sim_successes"], dtype=pl.Int64),
            "sim_success": pl.Series(sim["sim_success"], dtype=pl.Float64),
            "sim_lower": pl.Series(sim["sim_lower"], dtype=pl.Float64),
            "sim_upper": pl.Series(sim["sim_upper"], dtype=pl.Float64),
            "at_cell": pl.Series(at_cell, dtype=pl.Boolean),
            "disagree": pl.Series(disagree, dtype=pl.Boolean),
        }
    )


@dataclass(frozen=True)
class RealAnalysis:
    sets: pl.DataFrame  # per (x_mm, phi_deg, blind), plus sim_product / sim_sum columns
    beside_sim: pl.DataFrame  # sets_beside_sim: the robot and the simulator per set
    kdes: dict[str, KDE2D]  # "real_labels", and "real_labels_blind" / "_not_blind" when mixed
    agreement: dict[str, Any] | None
    fallbacks: tuple[str, ...]
    notes: tuple[str, ...]


def label_bandwidth(
    points: np.ndarray, d: np.ndarray, grid_size: int, what: str, lattice_fallback: bool
) -> Bandwidth:
    """The bandwidth of the labels' KDE from the real trials alone (module docstring)."""
    own = SearchBox.from_values(points[:, 0], points[:, 1])
    return choose_bandwidth(points, d, own, grid_size, what, lattice_fallback=lattice_fallback)


def analyze_real(
    real: pl.DataFrame,
    box: SearchBox,
    *,
    grid_size: int,
    sim_at: dict[str, Callable[[np.ndarray, np.ndarray], np.ndarray]] | None,
    sim_cells: CellMaps | None = None,
    lattice_fallback: bool = True,
    label_maps: bool = True,
) -> RealAnalysis:
    """The labelled real trials: per-set table, label KDEs (none with ``label_maps=False``:
    sets that span no map, ``piflog.analysis.design.Design``), agreement with ``sim_at`` (map
    name -> interpolator over (x_mm, phi_deg); None without simulated maps), the robot beside
    the simulator's cells ``sim_cells`` per set (:func:`sets_beside_sim`)."""
    labelled = real.filter(pl.col("d").is_not_null())
    notes: list[str] = []
    fallbacks: list[str] = []
    kdes: dict[str, KDE2D] = {}
    subsets = {"real_labels": labelled}
    blind = labelled["blind"].fill_null(False)
    if blind.any() and not blind.all():
        subsets["real_labels_not_blind"] = labelled.filter(~blind)
        subsets["real_labels_blind"] = labelled.filter(blind)
    for name, part in subsets.items() if label_maps else ():
        points = part.select("x_mm", "phi_deg").to_numpy().astype(float)
        d = part["d"].to_numpy().astype(float)
        chosen = label_bandwidth(
            points, d, grid_size, f"{name.replace('_', ' ')} KDE", lattice_fallback
        )
        if chosen.kde is not None:
            kdes[name] = kde2d(
                points,
                d,
                grid_size=grid_size,
                limits=box.limits,
                bandwidth=chosen.kde.bandwidth,
                exact=True,
            )
        fallbacks.extend(chosen.fallbacks)
        notes.extend(chosen.warnings)

    sets = real_sets(labelled, by_blind=True)
    beside = sets_beside_sim(sets, sim_cells)
    if sim_cells is not None:
        nearby = beside.filter(~pl.col("at_cell")).select(
            "x_mm", "phi_deg", "sim_x_mm", "sim_phi_deg"
        )
        for x, p, cx, cp in nearby.unique(maintain_order=True).rows():
            notes.append(
                f"simulator beside robot: the real set [{x:g} mm, {p:g} deg] is no tested "
                f"simulated cell; the simulator's side there is the nearest tested cell "
                f"[{cx:g} mm, {cp:g} deg]"
            )
    agreement: dict[str, Any] | None = None
    if sim_at is not None and len(sets):
        xs, ps = sets["x_mm"].to_numpy(), sets["phi_deg"].to_numpy()
        sets = sets.with_columns(
            *[pl.Series(f"sim_{name}", f(xs, ps)) for name, f in sim_at.items()]
        )
        agreement = {}
        for split, frame in (
            ("all", real_sets(labelled)),
            ("not_blind", real_sets(labelled.filter(~blind))),
            ("blind", real_sets(labelled.filter(blind))),
        ):
            if split != "all" and len(frame) == 0:
                agreement[split] = None
                continue
            fx, fp = frame["x_mm"].to_numpy(), frame["phi_deg"].to_numpy()
            mean_d = frame["mean_d"].to_numpy()
            entry = spearman(sim_at["product"](fx, fp), mean_d)
            entry["rho_sum"] = spearman(sim_at["sum"](fx, fp), mean_d)["rho"]
            agreement[split] = entry
    elif sim_at is None and sim_cells is None:
        notes.append(NO_SIMULATION_NOTE)
    return RealAnalysis(sets, beside, kdes, agreement, tuple(fallbacks), tuple(notes))
