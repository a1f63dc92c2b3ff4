"""The numbers of summary.json (schema ``schemas/AnalysisSummary.json``) from an
:class:`~piflog.analysis.run.Analysis`: :func:`summary`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import polars as pl

import piflog
from piflog.analysis.agreement import SIM_INTERVAL_TEXT
from piflog.analysis.design import tested_sets
from piflog.analysis.forces import ForceAnalysis
from piflog.analysis.kde import KDE2D
from piflog.analysis.maps import CONFIDENCE, FORCE_COLUMN, INTERVAL, METHOD, METHOD_TEXT
from piflog.analysis.peaks import Peak
from piflog.analysis.run import Analysis, design_parts, kdes
from piflog.displacement import K_SIGMA, MIN_FLOOR, QUIET_FRACTION
from piflog.model import FORCE_LIMIT_N

SUMMARY_SCHEMA = "AnalysisSummary"
LIMITS_RULE = (
    "the tested cell values padded by half a cell step on each side (the KDEs' reflecting "
    "boundaries sit at the searched box); real sets outside it widen it"
)
TRACKING_NOTE = (
    "marker tracking is only millimetre-precise: detection floors are never under "
    f"{MIN_FLOOR['detections'][0]:g} mm / {MIN_FLOOR['detections'][1]:g} deg"
)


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
            "mean_d": _num(row["mean_d"]),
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
    cells = result.cells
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
    sim_design = result.design.get("sim")
    return {
        "piflog_version": piflog.__version__,
        "inputs": result.inputs,
        "sessions": [s.to_dict() for s in result.sessions],
        "pooled": [g.to_dict() for g in result.pooled] or None,
        "design": {k: None if d is None else d.to_dict() for k, d in design_parts(result).items()},
        "sets": []
        if cells is None or sim_design is None or sim_design.maps
        else tested_sets(cells, sim_design.axis),
        "notes": list(result.notes),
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
