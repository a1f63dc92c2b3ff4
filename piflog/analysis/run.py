"""`piflog analyze` as a library call: logs in, every map, peak, agreement and displacement out.

::

    from piflog.analysis.run import analyze, write_outputs
    result = analyze(open_dataset(["recordings/"]))
    write_outputs(result, Path("recordings/analysis"))   # replaced as a whole, after success

Data flow: the trial table (``Dataset.trials()``) splits into simulated trials (cell maps,
success and force-score KDEs, combined product and sum, peaks) and labelled real trials (label
KDEs, per-set table, Spearman agreement with the simulated product); the marker-M3 poses of
every trial give the displacement series. :func:`summary` gathers the numbers as JSON (schema
``schemas/AnalysisSummary.json``).
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

import piflog
from piflog.analysis.agreement import RealAnalysis, analyze_real
from piflog.analysis.displacement import (
    K_SIGMA,
    MIN_FLOOR,
    QUIET_FRACTION,
    DisplacementSeries,
    peaks_table,
    read_series,
    set_distribution,
)
from piflog.analysis.kde import KDE2D, bilinear
from piflog.analysis.maps import FORCE_COLUMN, SearchBox, SimMaps, sim_maps
from piflog.analysis.peaks import Peak, find_peaks
from piflog.errors import InputError
from piflog.model import FORCE_LIMIT_N
from piflog.recording.reader import TRIAL_SCHEMA, Dataset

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
    """Everything `piflog analyze` computes; :func:`write_outputs` writes it."""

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

    @property
    def best(self) -> Peak | None:
        return self.peaks[0] if self.peaks else None

    @property
    def sim_trials(self) -> pl.DataFrame:
        return self.table.filter(pl.col("source") == "sim")

    @property
    def real_trials(self) -> pl.DataFrame:
        return self.table.filter(pl.col("source") == "real")

    def sim_value(self, name: str, x: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """The simulated ``product`` or ``sum`` map at points (bilinear on the fine grid)."""
        assert self.sim is not None
        values = self.sim.product if name == "product" else self.sim.sum
        return bilinear(values, self.sim.x, self.sim.y, x, phi)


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
    if maps is not None:
        fallbacks.extend(maps.fallbacks)
        warnings.extend(maps.warnings)
        peaks = find_peaks(maps.product, maps.x, maps.y, maps.cells)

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
            real, box, grid_size=grid_size, sim_at=sim_at, lattice_fallback=lattice_fallback
        )
        fallbacks.extend(real_result.fallbacks)
        warnings.extend(real_result.notes)

    series = read_series(dataset, table, on_file=on_file) if displacement else []
    disp = peaks_table(series, table)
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
        "t_star": _num(k.t_star),
        "roots": k.roots,
        "converged": k.converged,
        "sample_size": k.sample_size,
        "clipped": k.clipped,
    }


def kdes(result: Analysis) -> dict[str, KDE2D | None]:
    """Every KDE of the analysis by name (None where it could not be made)."""
    out: dict[str, KDE2D | None] = {}
    if result.sim is not None:
        out["success"] = result.sim.success_kde
        out["force_score"] = result.sim.force_kde
    if result.real is not None:
        out.update(result.real.kdes)
    return out


def summary(result: Analysis) -> dict[str, Any]:
    """The JSON summary (``summary.json``; schema ``schemas/AnalysisSummary.json``)."""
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
                    "labels": [row[f"d_{d}"] for d in range(6)],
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
    return {
        "piflog_version": piflog.__version__,
        "inputs": result.inputs,
        "best": None if best is None else _peak_dict(best),
        "peaks": [_peak_dict(p) for p in result.peaks],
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
        "displacement": displacement,
        "fallbacks": list(result.fallbacks),
        "warnings": list(result.warnings),
    }


def _peak_dict(p: Peak) -> dict[str, Any]:
    return {
        "x_mm": p.x_mm,
        "phi_deg": p.phi_deg,
        "value": p.value,
        "rank": p.rank,
        "cell": p.cell,
    }


# --------------------------------------------------------------------------- outputs


def default_outdir(paths: list[str | Path]) -> Path:
    """``DIR/analysis/`` for a folder, ``NAME.analysis/`` beside a file (the first input)."""
    first = Path(paths[0])
    if first.is_dir():
        return first / "analysis"
    return first.with_name(first.stem + ".analysis")


def check_outdir(outdir: Path) -> None:
    """An existing OUTDIR may only be an earlier analysis (or empty): never a user's folder."""
    if not outdir.exists():
        if not outdir.parent.is_dir():
            raise InputError(f"{outdir}: folder {outdir.parent} does not exist")
        return
    if not outdir.is_dir():
        raise InputError(f"{outdir}: exists and is not a folder; choose another -o OUTDIR")
    entries = list(outdir.iterdir())
    if not entries:
        return
    marker = outdir / "summary.json"
    try:
        is_ours = "piflog_version" in json.loads(marker.read_text("utf-8"))
    except (OSError, ValueError):
        is_ours = False
    if not is_ours:
        raise InputError(
            f"{outdir}: exists and is not a piflog analysis folder (no summary.json of "
            f"piflog); choose another -o OUTDIR"
        )


def write_outputs(result: Analysis, outdir: Path) -> dict[str, Path]:
    """Write analysis.rrd, summary.json, trials.parquet, displacement.parquet (one row per
    trial with M3 poses) and displacement_sets.parquet (per set) and the PNG maps
    into a temporary folder beside ``outdir``, then put it in place of ``outdir`` as a whole.
    On any failure nothing is left behind and an earlier ``outdir`` is untouched."""
    from piflog.analysis.figures import write_images
    from piflog.viz.analysis import write_rrd

    outdir = Path(outdir)
    check_outdir(outdir)
    parent = outdir.parent
    if not parent.is_dir():
        raise InputError(f"{outdir}: folder {parent} does not exist")
    tmp = parent / f".{outdir.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        data = summary(result)
        validate_summary(data)
        files = {
            "summary": tmp / "summary.json",
            "trials": tmp / "trials.parquet",
            "rrd": tmp / "analysis.rrd",
        }
        files["summary"].write_text(
            json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8"
        )
        result.table.select(list(TRIAL_SCHEMA)).write_parquet(files["trials"])
        if result.displacement.height:
            files["displacement"] = tmp / "displacement.parquet"
            result.displacement.write_parquet(files["displacement"])
            files["displacement_sets"] = tmp / "displacement_sets.parquet"
            result.displacement_sets.write_parquet(files["displacement_sets"])
        write_rrd(result, files["rrd"], summary=data)
        for name, path in write_images(result, tmp).items():
            files[name] = path
        old = None
        if outdir.exists():
            old = parent / f".{outdir.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(outdir, old)
        os.replace(tmp, outdir)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {name: outdir / path.name for name, path in files.items()}


def validate_summary(data: dict[str, Any]) -> None:
    """Check the summary against its JSON Schema when ``jsonschema`` is installed (a test
    dependency); a summary that breaks the schema is a bug, not bad input."""
    try:
        import jsonschema
    except ImportError:  # pragma: no cover - the test environment has it
        return
    from piflog.recording.channels import json_schema

    jsonschema.validate(data, json_schema(SUMMARY_SCHEMA))
