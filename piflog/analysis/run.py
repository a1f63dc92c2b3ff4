"""`piflog analyze` as a library call: logs in, every map, peak, agreement and displacement out.

::

    from piflog.analysis.run import analyze
    from piflog.analysis.summary import summary
    result = analyze(open_dataset(["recordings/"]))
    data = summary(result)                     # the numbers of summary.json
    # writing them (summary.json, parquet, .rrd, PNGs): piflog.outputs.analysis.write_outputs

Data flow: the trial table (``Dataset.trials()``) splits into simulated trials (cell maps with
intervals, success and force-score maps by kernel regression, combined product and sum, peaks
inside the tested range) and labelled real trials (label KDEs, per-set table, the robot's
counts beside the simulator's per set, Spearman agreement with the simulated product); the
marker-M3 poses of every trial give the
displacement series. :func:`piflog.analysis.summary.summary` gathers the numbers as JSON
(schema ``schemas/AnalysisSummary.json``), :func:`cells_table` the per-cell table. The sessions
and their scenes are :mod:`piflog.analysis.session_groups`'s, what the tested sets span
:mod:`piflog.analysis.design`'s. Nothing here draws or writes files.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import polars as pl

from piflog.analysis.agreement import (
    RealAnalysis,
    analyze_real,
    real_sets,
)
from piflog.analysis.design import Curve, Design, best_tested, design_of, tested_sets
from piflog.analysis.displacement import (
    SetKey,
    drawn_trials,
    read_series,
    recorded_peaks,
    set_distribution,
    tab_sets,
)
from piflog.analysis.forces import ForceAnalysis, analyze_forces
from piflog.analysis.kde import KDE2D, bilinear
from piflog.analysis.maps import (
    CellMaps,
    SearchBox,
    SimMaps,
    cell_maps,
    clopper_pearson,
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
from piflog.analysis.session_groups import (
    SceneGroup,
    ScenesDiffer,
    SessionEntry,
    list_sessions,
    pooled_text,
    scene_groups,
)
from piflog.displacement import DisplacementSeries
from piflog.errors import InputError
from piflog.recording.dataset import Dataset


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
    #: the sets that get a displacement tab (every real set, the cells nearest the peaks)
    displacement_tabs: list[SetKey] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    fallbacks: list[str] = field(default_factory=list)
    tested: Range | None = None
    forces: ForceAnalysis | None = None  # real trials with a measured force
    undecided: Undecided | None = None  # the trials do not tell the two best peaks apart
    #: the simulated trials' per-cell counts (also without maps: ``sim`` is None then)
    cells: CellMaps | None = None
    sessions: list[SessionEntry] = field(default_factory=list)
    #: the simulated sessions per recorded scene (one group unless pooled)
    scenes: list[SceneGroup] = field(default_factory=list)
    pooled: list[SceneGroup] = field(default_factory=list)  # --pool: the scenes pooled
    #: what the tested sets span, per source ("sim", "real"): maps, a line, or a few sets
    design: dict[str, Design | None] = field(default_factory=dict)
    #: what a reader should know that is no warning: why maps were skipped, what was pooled
    notes: list[str] = field(default_factory=list)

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
    pool: bool = False,
) -> Analysis:
    """Analyse every complete trial of ``dataset`` (``table``: its trial table, if already
    read); ``on_file(file, trials)`` reports the progress of the marker reads;
    ``lattice_fallback``: see :func:`piflog.analysis.maps.choose_bandwidth`. Simulated sessions
    of different scenes raise :class:`ScenesDiffer` unless ``pool``. Sets that span no map
    (:class:`Design`) get their own counts (and the line's curve) instead of the maps. Raises
    :class:`InputError` on input it cannot analyse."""
    table = dataset.trials() if table is None else table
    check_inputs(dataset, table)
    sessions = list_sessions(dataset, table)
    groups = scene_groups(dataset, sessions)
    if len(groups) > 1 and not pool:
        raise ScenesDiffer(groups)
    pooled = groups if len(groups) > 1 else []
    notes = [pooled_text(pooled)] if pooled else []
    warnings = [w.text for w in dataset.warnings]  # the analysis's words are lines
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

    labelled = real.filter(pl.col("d").is_not_null())
    design = {"sim": design_of(sim), "real": design_of(labelled)}
    for source, what in (("sim", "simulated trials"), ("real", "real trials")):
        d = design[source]
        note = None if d is None else d.note(what)
        if note is not None:
            notes.append(note)
    box = _search_box(dataset, sim, real)
    sim_design = design["sim"]
    maps = (
        sim_maps(sim, box, grid_size=grid_size, lattice_fallback=lattice_fallback)
        if sim_design is not None and sim_design.maps
        else None
    )
    cells = maps.cells if maps is not None else (cell_maps(sim, box) if sim.height else None)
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
    elif cells is not None:
        tested = range_of_tested_values(cells)
        top = best_tested(cells)
        peaks = [] if top is None else [top]

    real_result = None
    if labelled.height:
        sim_at = None
        if maps is not None:
            product, summed, xs, ys = maps.product, maps.sum, maps.x, maps.y
            sim_at = {
                "product": lambda x, p: bilinear(product, xs, ys, x, p),
                "sum": lambda x, p: bilinear(summed, xs, ys, x, p),
            }
        real_design = design["real"]
        real_result = analyze_real(
            real,
            box,
            grid_size=grid_size,
            sim_at=sim_at,
            sim_cells=cells,
            lattice_fallback=lattice_fallback,
            label_maps=real_design is not None and real_design.maps,
        )
        fallbacks.extend(real_result.fallbacks)
        warnings.extend(real_result.notes)

    # the M3 peaks from the trial summaries; the series themselves only of the trials drawn
    empty = table.clear()
    disp = recorded_peaks(dataset, table if displacement else empty)
    disp_sets = set_distribution(disp)
    tabs = tab_sets(disp_sets, [(p.cell["x_mm"], p.cell["phi_deg"]) for p in peaks])
    drawn = table.join(drawn_trials(disp, tabs), on=["file", "trial"], how="semi")
    series = read_series(dataset, drawn, on_file=on_file) if displacement else []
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
        displacement_sets=disp_sets,
        displacement_tabs=tabs if series else [],
        warnings=warnings,
        fallbacks=fallbacks,
        tested=tested,
        forces=forces,
        undecided=tie,
        cells=cells,
        sessions=sessions,
        scenes=groups,
        pooled=pooled,
        design=design,
        notes=notes,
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
            grid = session.grid
            if session.session_id in sim_sessions and grid:
                xs += list(grid.x_mm)
                ps += list(grid.phi_deg)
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
    regression, bilinear at the set; no interval; None without maps) and ``cell`` (the tested
    cell nearest to the set, as for the peaks, as :meth:`~piflog.analysis.maps.CellMaps.at_cell`
    gives it, with its Clopper-Pearson interval). None without simulated trials."""
    m, cells = result.sim, result.cells
    if cells is None:
        return None
    value = None
    if m is not None and m.success.values is not None:
        at = bilinear(m.success.values, m.x, m.y, np.array([x_mm]), np.array([phi_deg]))
        value = float(at[0])
    return {"success_map": value, "cell": cells.at_cell(*cells.nearest_tested(x_mm, phi_deg))}


# --------------------------------------------------------------------------- maps and cells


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
    (bilinear on the fine grid; null for a design without maps). Empty without simulated
    trials."""
    c = result.cells
    if c is None:
        return pl.DataFrame()
    m = result.sim
    xs = np.repeat(c.box.x_cells, c.box.shape[1])
    ps = np.tile(c.box.phi_cells, c.box.shape[0])

    def at(values: np.ndarray | None) -> np.ndarray:
        if m is None:
            return np.full(xs.size, np.nan)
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
            "success_map": finite_or_null(at(None if m is None else m.success.values)),
            "force_score_map": finite_or_null(at(None if m is None else m.force.values)),
            "product": finite_or_null(at(None if m is None else m.product)),
        },
        schema_overrides=dict.fromkeys(
            ("success_rate", "mean_force_n", "success_map", "force_score_map", "product"),
            pl.Float64,
        ),
    )


def design_parts(result: Analysis) -> dict[str, Design | None]:
    """The design of the simulated and of the labelled real trials (None: no such trials)."""
    return {"sim": result.design.get("sim"), "real": result.design.get("real")}


def curves(result: Analysis) -> list[Curve]:
    """The curves of a line design: the simulated cells along the line, and the labelled real
    sets when they lie on a line too (on the simulated one, when there is one)."""
    out: list[Curve] = []
    sim, real = result.design.get("sim"), result.design.get("real")
    if result.cells is not None and sim is not None and sim.kind == "line" and sim.axis:
        rows = tested_sets(result.cells, sim.axis)
        n = np.array([int(r["trials"] or 0) for r in rows])
        k = np.array([int(r["successes"] or 0) for r in rows])
        lo, hi = clopper_pearson(k, n)
        pos = np.array([float(r[sim.axis] or 0.0) for r in rows])
        out.append(Curve("sim", sim.axis, float(sim.at or 0.0), pos, k, n, lo, hi))
    on_sim_line = sim is None or (
        real is not None and (sim.kind, sim.axis, sim.at) == ("line", real.axis, real.at)
    )
    if result.real is not None and real is not None and real.kind == "line" and on_sim_line:
        sets = real_sets(result.real_trials).sort(real.axis or "phi_deg")
        n, k = sets["trials"].to_numpy(), sets["successes"].to_numpy()
        lo, hi = clopper_pearson(k, n)
        pos = sets[real.axis or "phi_deg"].to_numpy().astype(float)
        out.append(Curve("real", real.axis or "phi_deg", float(real.at or 0.0), pos, k, n, lo, hi))
    return out
