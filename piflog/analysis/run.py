"""`piflog analyze` as a library call: logs in, every map, peak, agreement and displacement out.

::

    from piflog.analysis.run import analyze, summary
    result = analyze(open_dataset(["recordings/"]))
    data = summary(result)                     # the numbers of summary.json
    # writing them (summary.json, parquet, .rrd, PNGs): piflog.outputs.analysis.write_outputs

Data flow: the trial table (``Dataset.trials()``) splits into simulated trials (cell maps with
intervals, success and force-score maps by kernel regression, combined product and sum, peaks
inside the tested range) and labelled real trials (label KDEs, per-set table, the robot's
counts beside the simulator's per set, Spearman agreement with the simulated product); the
marker-M3 poses of every trial give the
displacement series. :func:`summary` gathers the numbers as JSON (schema
``schemas/AnalysisSummary.json``), :func:`cells_table` the per-cell table. Nothing here draws
or writes files.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import polars as pl

import piflog
from piflog.analysis.agreement import (
    SIM_INTERVAL_TEXT,
    RealAnalysis,
    analyze_real,
)
from piflog.analysis.displacement import (
    K_SIGMA,
    MIN_FLOOR,
    QUIET_FRACTION,
    DisplacementSeries,
    peaks_table,
    read_series,
    set_distribution,
)
from piflog.analysis.forces import ForceAnalysis, analyze_forces
from piflog.analysis.kde import KDE2D, bilinear
from piflog.analysis.maps import (
    CONFIDENCE,
    FORCE_COLUMN,
    INTERVAL,
    METHOD,
    METHOD_TEXT,
    SearchBox,
    SimMaps,
    sim_maps,
)
from piflog.analysis.peaks import (
    Peak,
    Range,
    Undecided,
    find_peaks,
    range_of_tested_values,
    undecided,
)
from piflog.errors import InputError
from piflog.model import FORCE_LIMIT_N
from piflog.recording.reader import Dataset

SUMMARY_SCHEMA = "AnalysisSummary"
LIMITS_RULE = (
    "the tested cell values padded by half a cell step on each side (the KDEs' reflecting "
    "boundaries sit at the searched box); real sets outside it widen it"
)
TRACKING_NOTE = (
    "marker tracking is only millimetre-precise: detection floors are never under "
    f"{MIN_FLOOR['detections'][0]:g} mm / {MIN_FLOOR['detections'][1]:g} deg"
)


@dataclass
class Analysis:
    """Everything `piflog analyze` computes (``piflog.outputs.analysis`` writes it).
    ``tested``: min..max of the tested values per axis, where the best set is searched."""

    inputs: list[str]
    table: pl.DataFrame
    box: SearchBox
    grid_size: int
    sim: SimMaps | None
    peaks: list[Peak]
    real: RealAnalysis | None
    series: list[DisplacementSeries]
    displacement: pl.DataFrame
    displacement_sets: pl.DataFrame
    warnings: list[str] = field(default_factory=list)
    fallbacks: list[str] = field(default_factory=list)
    tested: Range | None = None
    forces: ForceAnalysis | None = None  # real trials with a measured force
    undecided: Undecided | None = None  # the trials do not tell the two best peaks apart

    @property
    def best(self) -> Peak | None:
        return self.peaks[0] if self.peaks else None

    @property
    def sim_trials(self) -> pl.DataFrame:
        return self.table.filter(pl.col("source") == "sim")

    @property
    def real_trials(self) -> pl.DataFrame:
        return self.table.filter(pl.col("source") == "real")


def check_inputs(dataset: Dataset, table: pl.DataFrame) -> None:
    """Refuse input that cannot be analysed: no complete trial, a real session without labels."""
    if table.height == 0:
        names = ", ".join(str(f) for f in dataset.files)
        raise InputError(
            f"{names}: no complete trial (expected recordings with at least one trial that "
            f"has an outcome)"
        )
    real = table.filter(pl.col("source") == "real")
    for (session, file), part in real.group_by("session", "file", maintain_order=True):
        if part["d"].is_null().all():
            raise InputError(
                f"{file}: real session {str(session)[:12]} has no labelled trial (expected "
                f"labels d 0..5; add them with 'piflog label {file}')"
            )


def analyze(
    dataset: Dataset,
    *,
    grid_size: int = 256,
    displacement: bool = True,
    lattice_fallback: bool = True,
    table: pl.DataFrame | None = None,
    on_file: Callable[[str, int], None] | None = None,
) -> Analysis:
    """Analyse every complete trial of ``dataset`` (``table``: its trial table, if already
    read); ``on_file(file, trials)`` reports the progress of the marker reads;
    ``lattice_fallback``: see :func:`piflog.analysis.maps.weighted_kde`. Raises
    :class:`InputError` on input it cannot analyse."""
    table = dataset.trials() if table is None else table
    check_inputs(dataset, table)
    warnings = list(dataset.warnings)
    fallbacks: list[str] = []

    sim = table.filter(pl.col("source") == "sim")
    no_verdict = sim.filter(pl.col("success").is_null())
    if no_verdict.height:
        warnings.append(f"{no_verdict.height} simulated trials without a success verdict left out")
        sim = sim.filter(pl.col("success").is_not_null())
    real = table.filter(pl.col("source") == "real")
    unlabelled = real.filter(pl.col("d").is_null()).height
    if unlabelled:
        warnings.append(f"{unlabelled} real trials without a label d left out of the real maps")

    box = _search_box(dataset, sim, real)
    maps = (
        sim_maps(sim, box, grid_size=grid_size, lattice_fallback=lattice_fallback)
        if sim.height
        else None
    )
    peaks: list[Peak] = []
    tested: Range | None = None
    tie: Undecided | None = None
    if maps is not None:
        fallbacks.extend(maps.fallbacks)
        warnings.extend(maps.warnings)
        tested = range_of_tested_values(maps.cells)
        peaks = find_peaks(maps.product, maps.x, maps.y, maps.cells, within=tested)
        if peaks and peaks[0].on_boundary:
            warnings.append(boundary_warning(peaks[0], tested))
        tie = undecided(peaks, maps)
        if tie is not None:
            warnings.append(tie.text())

    real_result = None
    if real.filter(pl.col("d").is_not_null()).height:
        sim_at = None
        if maps is not None:
            product, summed, xs, ys = maps.product, maps.sum, maps.x, maps.y
            sim_at = {
                "product": lambda x, p: bilinear(product, xs, ys, x, p),
                "sum": lambda x, p: bilinear(summed, xs, ys, x, p),
            }
        real_result = analyze_real(
            real,
            box,
            grid_size=grid_size,
            sim_at=sim_at,
            sim_cells=None if maps is None else maps.cells,
            lattice_fallback=lattice_fallback,
        )
        fallbacks.extend(real_result.fallbacks)
        warnings.extend(real_result.notes)

    series = read_series(dataset, table, on_file=on_file) if displacement else []
    disp = peaks_table(series, table)
    forces = analyze_forces(
        real,
        sim,
        maps,
        box,
        grid_size=grid_size,
        displacement=disp,
        lattice_fallback=lattice_fallback,
    )
    if forces is not None:
        warnings.extend(forces.notes)
        if forces.real_bandwidth is not None:
            fallbacks.extend(forces.real_bandwidth.fallbacks)
    return Analysis(
        inputs=[str(f) for f in dataset.files],
        table=table,
        box=box,
        grid_size=int(2 ** np.ceil(np.log2(grid_size))),
        sim=maps,
        peaks=peaks,
        real=real_result,
        series=series,
        displacement=disp,
        displacement_sets=set_distribution(disp),
        warnings=warnings,
        fallbacks=fallbacks,
        tested=tested,
        forces=forces,
        undecided=tie,
    )


def boundary_warning(best: Peak, tested: Range) -> str:
    (x0, x1), (p0, p1) = tested
    return (
        f"the best set [{best.x_mm:.2f} mm, {best.phi_deg:.2f} deg] is on the edge of the "
        f"tested range (x {x0:g}..{x1:g} mm, phi {p0:g}..{p1:g} deg): the combined map still "
        f"rises towards that edge, so a better set may lie outside what was tested"
    )


def _search_box(dataset: Dataset, sim: pl.DataFrame, real: pl.DataFrame) -> SearchBox:
    """Cells: the simulated trials' values and their sessions' declared grids (or, without
    simulated trials, the real sets); real sets outside widen the limits."""
    base = sim if sim.height else real.filter(pl.col("d").is_not_null())
    xs = list(base["x_mm"].to_list())
    ps = list(base["phi_deg"].to_list())
    if sim.height:
        sim_sessions = set(sim["session"].unique().to_list())
        for session in dataset.sessions():
            grid = session.get("grid")
            if session.get("session_id") in sim_sessions and grid:
                xs += list(grid.get("x_mm", []))
                ps += list(grid.get("phi_deg", []))
    box = SearchBox.from_values(xs, ps)
    if sim.height and real.height:
        (x0, x1), (p0, p1) = box.limits
        half_x = (x1 - x0) / (2 * len(box.x_cells))
        half_p = (p1 - p0) / (2 * len(box.phi_cells))
        rx, rp = real["x_mm"].to_numpy(), real["phi_deg"].to_numpy()
        limits = (
            (min(x0, float(rx.min()) - half_x), max(x1, float(rx.max()) + half_x)),
            (min(p0, float(rp.min()) - half_p), max(p1, float(rp.max()) + half_p)),
        )
        box = SearchBox(box.x_cells, box.phi_cells, limits)
    return box


def sim_at_set(result: Analysis, x_mm: float, phi_deg: float) -> dict[str, Any] | None:
    """What the simulated analysis estimates at one set: ``success_map`` (the kernel
    regression, bilinear at the set; no interval) and ``cell`` (the tested cell nearest to
    the set, as for the peaks, as :meth:`~piflog.analysis.maps.CellMaps.at_cell` gives it,
    with its Clopper-Pearson interval). None without simulated trials."""
    m = result.sim
    if m is None:
        return None
    success = m.success.values
    value = None
    if success is not None:
        value = float(bilinear(success, m.x, m.y, np.array([x_mm]), np.array([phi_deg]))[0])
    return {"success_map": value, "cell": m.cells.at_cell(*m.cells.nearest_tested(x_mm, phi_deg))}


# --------------------------------------------------------------------------- summary


def _num(value: Any) -> float | None:
    if value is None:
        return None
    v = float(value)
    return v if np.isfinite(v) else None


def _kde_entry(k: KDE2D | None) -> dict[str, Any] | None:
    if k is None:
        return None
    return {
        "bandwidth": {"x_mm": k.bandwidth[0], "phi_deg": k.bandwidth[1]},
        "rule": k.rule,
        "t_star": _num(k.t_star),
        "roots": k.roots,
        "converged": k.converged,
        "sample_size": k.sample_size,
        "clipped": k.clipped,
    }


def kdes(result: Analysis) -> dict[str, KDE2D | None]:
    """The KDE that chose each map's bandwidth, by map name (None where there is no map):
    for the sim maps the design-corrected sample's KDE, for the real labels the labels' own."""
    out: dict[str, KDE2D | None] = {}
    if result.sim is not None:
        out["success"] = result.sim.success.bandwidth.kde
        out["force_score"] = result.sim.force.bandwidth.kde
    if result.real is not None:
        out.update(result.real.kdes)
    return out


def drawn_maps(result: Analysis) -> dict[str, np.ndarray | None]:
    """Each smoothed map on the fine grid as it is drawn, by name: ``success`` and
    ``force_score`` are the kernel regressions (probability, mean score), the real labels
    their KDE densities."""
    out: dict[str, np.ndarray | None] = {}
    if result.sim is not None:
        out["success"] = result.sim.success.values
        out["force_score"] = result.sim.force.values
    if result.real is not None:
        out.update({name: k.density for name, k in result.real.kdes.items()})
    return out


def cells_table(result: Analysis) -> pl.DataFrame:
    """One row per cell of the search box (x-major): the raw counts, the 95 % Clopper-Pearson
    interval of the success rate, mean force, and the smoothed maps at the cell's centre
    (bilinear on the fine grid). Empty without simulated trials."""
    if result.sim is None:
        return pl.DataFrame()
    m = result.sim
    c = m.cells
    xs = np.repeat(c.box.x_cells, c.box.shape[1])
    ps = np.tile(c.box.phi_cells, c.box.shape[0])

    def at(values: np.ndarray | None) -> np.ndarray:
        if values is None:
            return np.zeros(xs.size)
        return bilinear(values, m.x, m.y, xs, ps)

    def finite_or_null(values: np.ndarray) -> pl.Series:
        return pl.Series([float(v) if np.isfinite(v) else None for v in values.ravel()])

    return pl.DataFrame(
        {
            "x_mm": xs,
            "phi_deg": ps,
            "trials": c.trials.ravel(),
            "successes": c.successes.ravel(),
            "success_rate": finite_or_null(c.success_rate),
            "lower_bound": c.lower_bound.ravel(),
            "upper_bound": c.upper_bound.ravel(),
            "force_trials": c.force_trials.ravel(),
            "mean_force_n": finite_or_null(c.mean_force_n),
            "over_limit": c.over_limit.ravel(),
            "success_map": at(m.success.values),
            "force_score_map": at(m.force.values),
            "product": at(m.product),
        },
        schema_overrides={"success_rate": pl.Float64, "mean_force_n": pl.Float64},
    )


def beside_sim_entries(result: Analysis) -> list[dict[str, Any]]:
    """``real.sets`` of summary.json: the robot beside the simulator per set and blind / not
    (:func:`~piflog.analysis.agreement.sets_beside_sim`)."""
    if result.real is None:
        return []
    return [
        {
            "x_mm": row["x_mm"],
            "phi_deg": row["phi_deg"],
            "blind": bool(row["blind"]),
            "trials": row["trials"],
            "successes": row["successes"],
            "lower_bound": row["lower_bound"],
            "upper_bound": row["upper_bound"],
            "sim_success": _num(row["sim_success"]),
            "sim_lower": _num(row["sim_lower"]),
            "sim_upper": _num(row["sim_upper"]),
            "disagree": row["disagree"],
        }
        for row in result.real.beside_sim.iter_rows(named=True)
    ]


def summary(result: Analysis, *, learn: dict[str, Any] | None = None) -> dict[str, Any]:
    """The JSON summary (``summary.json``; schema ``schemas/AnalysisSummary.json``).
    ``learn``: the ``learn`` part, learn's certificate beside this analysis (composed above
    analysis, which does not read piflog.learn's files: ``piflog.outputs.analysis``)."""
    sim, real = result.sim_trials, result.real_trials
    cells = result.sim.cells if result.sim is not None else None
    best = result.best
    every = kdes(result)
    real_sets: list[dict[str, Any]] = []
    if result.real is not None:
        for row in result.real.sets.iter_rows(named=True):
            real_sets.append(
                {
                    "x_mm": row["x_mm"],
                    "phi_deg": row["phi_deg"],
                    "blind": bool(row["blind"]),
                    "trials": row["trials"],
                    "success_rate": _num(row["success_rate"]),
                    "mean_d": _num(row["mean_d"]),
                    "d_counts": [row[f"d_{d}"] for d in range(6)],
                    "sim_product": _num(row.get("sim_product")),
                    "sim_sum": _num(row.get("sim_sum")),
                }
            )
    disp = result.displacement
    displacement: dict[str, Any] | None = None
    if disp.height:
        sources = disp["marker_source"].value_counts().rows()
        displacement = {
            "trials": disp.height,
            "sources": {str(k): int(v) for k, v in sources},
            "quiet_fraction": QUIET_FRACTION,
            "noise_floor": (
                f"max({K_SIGMA:g} x robust std of the quiet first {QUIET_FRACTION:.0%} of "
                f"each trial, {MIN_FLOOR['detections'][0]:g} mm / "
                f"{MIN_FLOOR['detections'][1]:g} deg for detections, "
                f"{MIN_FLOOR['ground_truth'][0]:g} mm / {MIN_FLOOR['ground_truth'][1]:g} deg "
                f"for ground truth)"
            ),
            "tracking_note": TRACKING_NOTE,
            "peak_mm_median": _num(disp["peak_mm"].median()),
            "peak_deg_median": _num(disp["peak_deg"].median()),
            "trials_with_spikes": int(((disp["spikes_mm"] > 0) | (disp["spikes_deg"] > 0)).sum()),
            "sets": result.displacement_sets.height,
        }
    (x0, x1), (p0, p1) = result.box.limits
    real_kdes = result.real.kdes if result.real is not None else {}
    return {
        "piflog_version": piflog.__version__,
        "inputs": result.inputs,
        "method": {
            "success": METHOD if result.sim is not None else None,
            "force_score": METHOD if result.sim is not None else None,
            "real_labels": "kde" if real_kdes else None,
            "description": METHOD_TEXT,
        },
        "intervals": {
            "kind": INTERVAL,
            "confidence": CONFIDENCE,
            "description": (
                "exact binomial (Clopper-Pearson) two-sided interval of each cell's success "
                "rate from its own trials; not adjusted for picking the best among many cells"
            ),
        },
        "best": None if best is None else peak_dict(best),
        "peaks": [peak_dict(p) for p in result.peaks],
        "undecided": None if result.undecided is None else result.undecided.to_dict(),
        "tested_range": None
        if result.tested is None
        else {"x_mm": list(result.tested[0]), "phi_deg": list(result.tested[1])},
        "bandwidth": {
            name: None if k is None else {"x_mm": k.bandwidth[0], "phi_deg": k.bandwidth[1]}
            for name, k in every.items()
        },
        "kde": {name: _kde_entry(k) for name, k in every.items()},
        "limits": {
            "x_mm": [x0, x1],
            "phi_deg": [p0, p1],
            "grid_size": result.grid_size,
            "rule": LIMITS_RULE,
        },
        "combined": {
            "decision": "product",
            "product": "S * Q, S and Q the success and force-score KDEs each divided by its max",
            "sum": "(S + Q) / 2, shown beside the product",
        },
        "force_limit_n": FORCE_LIMIT_N,
        "force_column": FORCE_COLUMN,
        "counts": {
            "files": len(result.inputs),
            "trials": result.table.height,
            "sim_trials": sim.height,
            "real_trials": real.height,
            "real_labelled": real.filter(pl.col("d").is_not_null()).height,
            "successes": int(sim["success"].fill_null(False).sum()),
            "cells": 0 if cells is None else int((cells.trials > 0).sum()),
            "cells_over_force_limit": 0 if cells is None else int(cells.over_limit.sum()),
            "real_sets": len({(s["x_mm"], s["phi_deg"]) for s in real_sets}),
        },
        "agreement": None if result.real is None else result.real.agreement,
        "real_sets": real_sets,
        "real": None
        if result.real is None
        else {
            "interval": INTERVAL,
            "confidence": CONFIDENCE,
            "sim_interval": SIM_INTERVAL_TEXT,
            "sets": beside_sim_entries(result),
        },
        "learn": learn,
        "displacement": displacement,
        "forces": forces_summary(result.forces),
        "fallbacks": list(result.fallbacks),
        "warnings": list(result.warnings),
    }


def forces_summary(forces: ForceAnalysis | None) -> dict[str, Any] | None:
    """The ``forces`` part of summary.json: the real trials' measured peak forces."""
    if forces is None:
        return None
    real_kde = None if forces.real_bandwidth is None else forces.real_bandwidth.kde

    def bandwidth(h: tuple[float, float] | None) -> dict[str, float] | None:
        return None if h is None else {"x_mm": float(h[0]), "phi_deg": float(h[1])}

    return {
        "column": FORCE_COLUMN,
        "trials": forces.trials.height,
        "sets": [
            {
                "x_mm": row["x_mm"],
                "phi_deg": row["phi_deg"],
                "blind": bool(row["blind"]),
                "trials": row["trials"],
                **{k: _num(row[k]) for k in ("mean_n", "median_n", "p90_n", "max_n", "std_n")},
                "over_limit": row["over_limit"],
                "sim_n": _num(row["sim_n"]),
            }
            for row in forces.sets.iter_rows(named=True)
        ],
        "agreement": forces.agreement,
        "displacement_vs_force": forces.displacement,
        "maps": {
            "real": {
                "method": METHOD,
                "bandwidth": bandwidth(None if real_kde is None else real_kde.bandwidth),
                "rule": None if real_kde is None else real_kde.rule,
            },
            "sim": None
            if forces.sim_map is None
            else {"method": METHOD, "bandwidth": bandwidth(forces.sim_bandwidth)},
        },
    }


def peak_dict(p: Peak) -> dict[str, Any]:
    """A peak as summary.json holds it (``best``, ``peaks``)."""
    return {
        "x_mm": p.x_mm,
        "phi_deg": p.phi_deg,
        "value": p.value,
        "rank": p.rank,
        "cell": p.cell,
        "on_boundary": p.on_boundary,
    }
