"""Measured forces of real trials against the simulation (issue 14).

Real trials recorded with a wrench carry their peak force in ``max_contact_force_n`` (the
filtered |F| peak, :data:`~piflog.analysis.maps.FORCE_COLUMN`, as the simulator's total
bottle-crate force). From them:

- per tested set (and blind / not blind): trials with a force, mean, median, 90th percentile,
  max and std of the peak force, trials over the 150 N limit, and the simulated force there;
- a real force map beside the simulated one, both in newtons: kernel regressions of the
  trials' peak forces (smoothed forces over smoothed trials, :func:`maps.regression_with`).
  The simulated one uses the force-score map's kernel; the real one's kernel is chosen from
  the real trials alone over the real sets' own box (as the label KDE's), so the same real
  data gives the same map whatever simulated trials came along;
- the agreement between measured and simulated force per set: Spearman's rank correlation
  between the real mean peak force and the simulated force map at the set (n, rho, p-value;
  all, not blind, blind);
- the paper's proxy beside the measurement: per trial, the crate displacement peaks from
  marker M3 and the measured peak force, and their rank correlation over the trials (does
  displacement track force?).

Numbers only: nothing here draws or writes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import polars as pl

from piflog.analysis.agreement import spearman
from piflog.analysis.kde import bilinear
from piflog.analysis.maps import (
    FORCE_COLUMN,
    Bandwidth,
    SearchBox,
    SimMaps,
    choose_bandwidth,
    design_weights,
    fine_axes,
    regression_with,
)
from piflog.model import FORCE_LIMIT_N

SET_KEYS = ("x_mm", "phi_deg", "blind")

#: The columns of the per-trial table (``forces_trials.parquet``).
TRIAL_COLUMNS = (
    "file",
    "trial",
    "x_mm",
    "phi_deg",
    "blind",
    "d",
    "d_suggested",
    FORCE_COLUMN,
    "peak_mm",
    "peak_deg",
)


@dataclass(frozen=True)
class ForceAnalysis:
    """Everything measured about the real trials' forces (module docstring)."""

    sets: pl.DataFrame  # per (x_mm, phi_deg, blind)
    trials: pl.DataFrame  # per real trial with a force: TRIAL_COLUMNS
    real_map: np.ndarray | None  # measured peak force (N) on the fine grid
    sim_map: np.ndarray | None  # simulated peak force (N) on the same grid
    real_bandwidth: Bandwidth | None
    sim_bandwidth: tuple[float, float] | None
    agreement: dict[str, Any] | None
    displacement: dict[str, Any] | None
    notes: tuple[str, ...] = ()


def force_sets(measured: pl.DataFrame, *, by_blind: bool = True) -> pl.DataFrame:
    """Per tested set: trials with a force and their peak-force statistics (N)."""
    keys = list(SET_KEYS if by_blind else SET_KEYS[:2])
    f = pl.col(FORCE_COLUMN)
    return (
        measured.group_by(keys)
        .agg(
            pl.len().alias("trials"),
            f.mean().alias("mean_n"),
            f.median().alias("median_n"),
            f.quantile(0.9, "linear").alias("p90_n"),
            f.max().alias("max_n"),
            f.std().alias("std_n"),
            (f > FORCE_LIMIT_N).sum().alias("over_limit"),
        )
        .sort(keys)
    )


def _sim_force_map(
    sim: pl.DataFrame, maps: SimMaps, box: SearchBox, grid_size: int
) -> tuple[np.ndarray | None, tuple[float, float] | None]:
    """The simulated peak force (N) by kernel regression with the force-score map's kernel."""
    k = maps.force.bandwidth.kde
    if k is None:
        return None, None
    has = sim.filter(pl.col(FORCE_COLUMN).is_not_null())
    if not has.height:
        return None, None
    points = has.select("x_mm", "phi_deg").to_numpy().astype(float)
    forces = has[FORCE_COLUMN].to_numpy().astype(float)
    if not (forces > 0).any():
        return np.zeros((maps.x.size, maps.y.size)), k.bandwidth
    values, _, _ = regression_with(points, forces, box, grid_size, k.bandwidth)
    return values, k.bandwidth


def _real_force_map(
    measured: pl.DataFrame, box: SearchBox, grid_size: int, lattice_fallback: bool
) -> tuple[np.ndarray | None, Bandwidth]:
    points = measured.select("x_mm", "phi_deg").to_numpy().astype(float)
    forces = measured[FORCE_COLUMN].to_numpy().astype(float)
    own = SearchBox.from_values(points[:, 0], points[:, 1])
    chosen = choose_bandwidth(
        points,
        forces * design_weights(points, own),
        own,
        grid_size,
        "real force map",
        lattice_fallback=lattice_fallback,
    )
    if chosen.kde is None:
        return None, chosen
    values, _, _ = regression_with(points, forces, box, grid_size, chosen.kde.bandwidth)
    return values, chosen


def analyze_forces(
    real: pl.DataFrame,
    sim: pl.DataFrame,
    maps: SimMaps | None,
    box: SearchBox,
    *,
    grid_size: int,
    displacement: pl.DataFrame,
    lattice_fallback: bool = True,
) -> ForceAnalysis | None:
    """The real trials' measured forces (module docstring); None when no real trial has one."""
    measured = real.filter(pl.col(FORCE_COLUMN).is_not_null())
    if not measured.height:
        return None
    notes: list[str] = []
    sets = force_sets(measured)
    real_map, real_bw = _real_force_map(measured, box, grid_size, lattice_fallback)
    notes.extend(real_bw.warnings)
    sim_map, sim_bw = (None, None)
    if maps is not None:
        sim_map, sim_bw = _sim_force_map(sim, maps, box, grid_size)
    x, y = fine_axes(box, grid_size)
    agreement: dict[str, Any] | None = None
    if sim_map is not None:
        sets = sets.with_columns(
            pl.Series(
                "sim_n",
                bilinear(sim_map, x, y, sets["x_mm"].to_numpy(), sets["phi_deg"].to_numpy()),
            )
        )
        blind = measured["blind"].fill_null(False)
        agreement = {}
        for split, part in (
            ("all", measured),
            ("not_blind", measured.filter(~blind)),
            ("blind", measured.filter(blind)),
        ):
            if split != "all" and not part.height:
                agreement[split] = None
                continue
            per_set = force_sets(part, by_blind=False)
            fx, fp = per_set["x_mm"].to_numpy(), per_set["phi_deg"].to_numpy()
            agreement[split] = spearman(
                bilinear(sim_map, x, y, fx, fp), per_set["mean_n"].to_numpy()
            )
    else:
        sets = sets.with_columns(pl.lit(None, dtype=pl.Float64).alias("sim_n"))
        notes.append("forces: no simulated force map; measured forces are not compared")
    trials = measured.join(
        displacement.select("file", "trial", "peak_mm", "peak_deg"),
        on=["file", "trial"],
        how="left",
    ).select(TRIAL_COLUMNS)
    both = trials.filter(pl.col("peak_mm").is_not_null())
    disp: dict[str, Any] | None = None
    if both.height:
        f = both[FORCE_COLUMN].to_numpy().astype(float)
        disp = {
            "translation": spearman(both["peak_mm"].to_numpy(), f, unit="trials"),
            "rotation": spearman(both["peak_deg"].to_numpy(), f, unit="trials"),
        }
    return ForceAnalysis(
        sets=sets,
        trials=trials.sort("file", "trial"),
        real_map=real_map,
        sim_map=sim_map,
        real_bandwidth=real_bw,
        sim_bandwidth=sim_bw,
        agreement=agreement,
        displacement=disp,
        notes=tuple(notes),
    )
