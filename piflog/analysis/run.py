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

import hashlib
import json
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

import piflog
from piflog.analysis.agreement import (
    SIM_INTERVAL_TEXT,
    RealAnalysis,
    analyze_real,
    real_sets,
)
from piflog.analysis.displacement import peaks_table, read_series, set_distribution
from piflog.analysis.forces import ForceAnalysis, analyze_forces
from piflog.analysis.kde import KDE2D, bilinear
from piflog.analysis.maps import (
    CONFIDENCE,
    FORCE_COLUMN,
    INTERVAL,
    METHOD,
    METHOD_TEXT,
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
from piflog.displacement import K_SIGMA, MIN_FLOOR, QUIET_FRACTION, DisplacementSeries
from piflog.errors import InputError
from piflog.model import FORCE_LIMIT_N
from piflog.recording.messages import SessionRecord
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


# --------------------------------------------------------------------------- sessions, scenes


#: ``extra.format`` of a `piflog learn` session starts with this (``piflog.learn.run``'s
#: ``LEARN_FORMAT``, ``piflog.learn/1``; not imported: learn sits above analysis).
LEARN_FORMAT_PREFIX = "piflog.learn/"


@dataclass(frozen=True)
class SessionEntry:
    """One session of the input (summary.json ``sessions``): its kind (``sim``: a sweep or any
    other simulated run, ``learn``: a `piflog learn` run, ``real``), the digest of the scene
    it recorded (None for a real session, or a simulated one that recorded none), its
    complete trials in the analysis, its seed, and its files."""

    session_id: str
    kind: str
    scene_digest: str | None
    trials: int
    seed: int | None
    files: tuple[str, ...]

    @property
    def simulated(self) -> bool:
        return self.kind != "real"

    def to_dict(self) -> dict[str, Any]:
        return {
            "session_id": self.session_id,
            "kind": self.kind,
            "scene_digest": self.scene_digest,
            "trials": self.trials,
            "seed": self.seed,
            "files": list(self.files),
        }


def session_kind(session: SessionRecord) -> str:
    """``real``, ``learn`` or ``sim`` for a session record."""
    if session.source == "real":
        return "real"
    fmt = session.extra.get("format")
    return "learn" if str(fmt or "").startswith(LEARN_FORMAT_PREFIX) else "sim"


def scene_digest(scene: Mapping[str, Any] | None) -> str | None:
    """A short digest (12 hex digits of SHA-256 over the canonical JSON) of a recorded scene:
    equal for equal scenes, whatever the key order; None for no scene."""
    if not scene:
        return None
    text = json.dumps(scene, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    """A nested mapping as ``part.key`` -> value."""
    if not isinstance(value, Mapping):
        return {prefix: value}
    out: dict[str, Any] = {}
    for key, item in value.items():
        out.update(_flat(item, f"{prefix}.{key}" if prefix else str(key)))
    return out


def scene_differences(a: Mapping[str, Any] | None, b: Mapping[str, Any] | None) -> list[str]:
    """``part.key: A -> B`` for every value that differs between two recorded scenes, in A's
    key order (then B's keys A lacks); one entry when one of them recorded no scene."""
    if not a or not b:
        return [] if not a and not b else ["one records no scene"]
    fa, fb = _flat(a), _flat(b)
    keys = list(fa) + [k for k in fb if k not in fa]
    missing = "(none)"
    return [
        f"{k}: {fa.get(k, missing)!r} -> {fb.get(k, missing)!r}"
        for k in keys
        if fa.get(k, missing) != fb.get(k, missing)
    ]


def list_sessions(dataset: Dataset, table: pl.DataFrame) -> list[SessionEntry]:
    """Every session of ``dataset`` in file order with its trials in ``table``."""
    files: dict[str, list[str]] = {}
    records: dict[str, SessionRecord] = {}
    for f in dataset.files:
        session = dataset.index(f).session
        assert session is not None  # read_index raises without one
        sid = session.session_id
        records.setdefault(sid, session)
        files.setdefault(sid, []).append(str(f))
    counts = dict(table.group_by("session").len().rows()) if table.height else {}
    return [
        SessionEntry(
            session_id=sid,
            kind=session_kind(record),
            scene_digest=scene_digest(record.scene),
            trials=int(counts.get(sid, 0)),
            seed=record.seed,
            files=tuple(files[sid]),
        )
        for sid, record in records.items()
    ]


def _where(files: list[str]) -> str:
    """Where some files are, in few characters: the folder they share (a sweep's shards), else
    the file; relative to the working directory when below it."""
    parents = {str(Path(f).parent) for f in files}
    place = parents.pop() if len(files) > 1 and len(parents) == 1 else files[0]
    rel = os.path.relpath(place)
    return place if rel.startswith("..") else rel


@dataclass(frozen=True)
class SceneGroup:
    """The simulated sessions that recorded one scene."""

    digest: str | None
    sessions: tuple[SessionEntry, ...]
    scene: Mapping[str, Any] | None

    @property
    def trials(self) -> int:
        return sum(s.trials for s in self.sessions)

    @property
    def name(self) -> str:
        return f"scene {self.digest}" if self.digest else "a scene not recorded"

    def text(self) -> str:
        kinds = sorted({s.kind for s in self.sessions})
        files = [f for s in self.sessions for f in s.files]
        sessions = len(self.sessions)
        return (
            f"{self.name} ({_where(files)}: {sessions} {'/'.join(kinds)} "
            f"session{'' if sessions == 1 else 's'}, {self.trials} trials)"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "scene_digest": self.digest,
            "sessions": [s.session_id for s in self.sessions],
            "trials": self.trials,
        }


def scene_groups(dataset: Dataset, sessions: list[SessionEntry]) -> list[SceneGroup]:
    """The simulated sessions grouped by the scene they recorded, in file order (real sessions
    record no simulator scene and join every group)."""
    scenes: dict[str, Mapping[str, Any] | None] = {}
    for f in dataset.files:
        record = dataset.index(f).session
        assert record is not None  # read_index raises without one
        scenes.setdefault(record.session_id, record.scene)
    groups: dict[str | None, list[SessionEntry]] = {}
    for s in sessions:
        if s.simulated:
            groups.setdefault(s.scene_digest, []).append(s)
    return [
        SceneGroup(digest, tuple(members), scenes.get(members[0].session_id))
        for digest, members in groups.items()
    ]


def _differ_text(groups: list[SceneGroup], limit: int = 4) -> str:
    """What the scenes differ in, against the first: the keys and values, a few of them."""
    first = groups[0]
    parts = []
    for other in groups[1:]:
        diffs = scene_differences(first.scene, other.scene)
        shown = "; ".join(diffs[:limit]) + (f"; {len(diffs) - limit} more" if diffs[limit:] else "")
        parts.append(f"{other.name} differs from {first.name} in {shown or 'nothing listed'}")
    return ", ".join(parts)


class ScenesDiffer(InputError):
    """Simulated recordings of different scenes were given together: pooling their trials into
    one map would mix two simulators. ``groups``: the sessions per scene."""

    def __init__(self, groups: list[SceneGroup]) -> None:
        self.groups = groups
        super().__init__(
            f"the simulated recordings hold {len(groups)} different scenes, not pooled into "
            f"one map: {', '.join(g.text() for g in groups)}; {_differ_text(groups)}"
        )


def pooled_text(groups: list[SceneGroup]) -> str:
    """What pooling different scenes pooled, in one line."""
    return (
        f"pooled {len(groups)} different scenes into one map: "
        f"{', '.join(g.text() for g in groups)}; {_differ_text(groups)}"
    )


# --------------------------------------------------------------------------- the design


#: A map smooths between tested sets on both axes: with fewer sets, or all on one line, the
#: analysis reports the sets' own counts (and a curve along the line) instead.
MIN_MAP_SETS = 3


@dataclass(frozen=True)
class Design:
    """What the tested sets of one source span (summary.json ``design``): ``map`` (sets on
    both axes: the 2-D maps), ``line`` (one tested x or one tested phi, at least
    :data:`MIN_MAP_SETS` sets: the curve along the other axis, ``axis``, at ``at`` on the
    fixed one) or ``sets`` (one or two sets: their counts alone)."""

    kind: str
    sets: int
    axis: str | None = None
    at: float | None = None

    @property
    def maps(self) -> bool:
        return self.kind == "map"

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "sets": self.sets, "axis": self.axis, "at": self.at}

    def note(self, what: str) -> str | None:
        """Why there are no maps of ``what``, in one line (None for a map)."""
        if self.kind == "map":
            return None
        if self.kind == "sets":
            return (
                f"{what}: {self.sets} tested set{'' if self.sets == 1 else 's'}, so no maps "
                f"(a map smooths between sets on both axes, which needs at least "
                f"{MIN_MAP_SETS} sets not on one line); the per-set counts with exact 95 % "
                f"intervals instead"
            )
        fixed, unit = ("x", "mm") if self.axis == "phi_deg" else ("phi", "deg")
        along = "phi" if self.axis == "phi_deg" else "x"
        return (
            f"{what}: {self.sets} sets at one {fixed} ({self.at:g} {unit}), so no 2-D maps; "
            f"success along {along} per set with exact 95 % intervals instead"
        )


def design_of(frame: pl.DataFrame) -> Design | None:
    """The design of the trials in ``frame`` (x_mm, phi_deg); None without trials."""
    if not frame.height:
        return None
    sets = frame.select("x_mm", "phi_deg").unique()
    xs, ps = sets["x_mm"].unique(), sets["phi_deg"].unique()
    if sets.height < MIN_MAP_SETS:
        return Design("sets", sets.height)
    if xs.len() == 1:
        return Design("line", sets.height, "phi_deg", float(xs[0]))
    if ps.len() == 1:
        return Design("line", sets.height, "x_mm", float(ps[0]))
    return Design("map", sets.height)


def tested_sets(cells: CellMaps, axis: str | None = None) -> list[dict[str, Any]]:
    """The tested cells' own counts (:meth:`CellMaps.at_cell`), x-major, or sorted along
    ``axis`` (a line's)."""
    a, b = np.nonzero(cells.trials > 0)
    rows = [cells.at_cell(int(i), int(j)) for i, j in zip(a, b, strict=True)]
    if axis is not None:
        rows.sort(key=lambda r: float(r[axis] or 0.0))
    return rows


@dataclass(frozen=True)
class Curve:
    """Success along a line design's axis (``x_mm`` or ``phi_deg``, the other one fixed at
    ``at``), one source's (``sim`` or ``real``): per tested set in order along the axis, its
    position, successes, trials, rate and 95 % Clopper-Pearson interval."""

    source: str
    axis: str
    at: float
    position: np.ndarray
    successes: np.ndarray
    trials: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @property
    def rate(self) -> np.ndarray:
        return np.asarray(self.successes / np.maximum(self.trials, 1))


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


def best_tested(cells: CellMaps) -> Peak | None:
    """Without a map: the tested set with the highest success rate (ties: the higher lower
    bound, then more trials), its value its own rate; None without a success."""
    rows = [r for r in tested_sets(cells) if r["successes"]]
    if not rows:
        return None
    top = max(rows, key=lambda r: (r["success_rate"] or 0.0, r["lower_bound"], r["trials"]))
    return Peak(1, float(top["x_mm"] or 0.0), float(top["phi_deg"] or 0.0),
                float(top["success_rate"] or 0.0), top, False)  # fmt: skip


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


def design_parts(result: Analysis) -> dict[str, Design | None]:
    """The design of the simulated and of the labelled real trials (None: no such trials)."""
    return {"sim": result.design.get("sim"), "real": result.design.get("real")}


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
