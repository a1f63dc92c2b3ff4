"""Two runs side by side (`piflog compare A B`): per set, the maps on one grid, the scenes.

::

    from piflog.analysis.compare import compare, comparison_summary
    a = analyze(open_dataset(["recordings/sweep"]), displacement=False)
    b = analyze(open_dataset(["recordings/lab"]), displacement=False)
    result = compare(a, b, ("sweep", "lab"))
    data = comparison_summary(result)          # the numbers of compare.json
    # writing them (compare.json, sets.parquet, compare.rrd, PNGs): piflog.outputs.compare

A run is one analysis (:func:`piflog.analysis.run.analyze`) of one kind: simulated (a sweep, a
learn folder: its simulated cells) or real (its labelled trials per set). Each run is analysed
alone, exactly as `piflog analyze` would, so its numbers here are its analysis's.

Per set (:func:`sets_side_by_side`): every set either run tested, matched exactly (within
:data:`~piflog.analysis.agreement.CELL_TOLERANCE`; a set only one run tested has nulls on the
other side, never a neighbouring cell's counts), each side's trials, successes, rate and exact
95 % Clopper-Pearson interval (the per-cell intervals of the maps, the robot's of the
simulator-and-robot table), the difference of the rates (B - A), ``disjoint`` where the two
intervals do not overlap (the house's "they disagree", as between the simulator and the robot:
:func:`~piflog.analysis.agreement.intervals_disjoint`), and Fisher's exact two-sided test of
equal rates (``p_value``), exact at any count. Neither is adjusted for looking at many sets:
at 585 sets about 29 fall under p = 0.05 by chance alone, and :func:`agreement` says so.

The maps (:class:`MapPair`): where both runs have simulated maps, each run's success map,
force-score map and product (the decision) on one fine grid over the union of the two search
boxes (bilinear from the run's own grid; NaN where a run's box does not reach), and their
difference B - A (NaN where either has none). The success and force-score maps are
probabilities and mean scores, so their difference is one of rates; the product is each run's
own S * Q with S and Q divided by that run's maxima, so its difference compares where each
run's decision lies, not absolute rates.

Line designs (one tested x or phi) give curves (:func:`piflog.analysis.run.curves`), per run.

Numbers only: nothing here draws or writes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import polars as pl

import piflog
from piflog.analysis.agreement import (
    CELL_TOLERANCE,
    NO_SIMULATION_NOTE,
    intervals_disjoint,
    real_sets,
)
from piflog.analysis.design import Curve, tested_sets
from piflog.analysis.kde import Limits2D, bilinear
from piflog.analysis.maps import (
    CONFIDENCE,
    FORCE_COLUMN,
    INTERVAL,
    SearchBox,
    clopper_pearson,
    fine_axes,
)
from piflog.analysis.run import Analysis, curves, design_parts
from piflog.analysis.session_groups import scene_differences
from piflog.analysis.summary import peak_dict
from piflog.errors import InputError

SCHEMA = "CompareSummary"
#: The maps compared (``drawn_maps`` names, then the product).
COMPARED_MAPS = ("success", "force_score", "product")
#: Fisher's test's level for the count of sets it flags (not adjusted for many sets).
ALPHA = 0.05
TEST = "fisher_exact"
TEST_TEXT = (
    "Fisher's exact two-sided test of equal success rates at the set (the 2 x 2 table of "
    "successes and failures of the two runs), exact at any count; not adjusted for looking "
    "at many sets"
)
MAP_NOTE = (
    "success and force-score maps: probabilities and mean scores, their difference one of "
    "rates; product: each run's S * Q over its own maxima, so its difference compares where "
    "each run's decision lies, not absolute rates; NaN where a run's search box does not reach"
)


def run_kind(result: Analysis, name: str) -> str:
    """``sim`` or ``real``: what a run is; a run holding both is refused."""
    sim, real = result.sim_trials.height, result.real_trials.height
    if sim and real:
        raise InputError(
            f"{name}: holds {sim} simulated and {real} real trials; compare takes one kind "
            f"per run (give the simulated run and the real session as A and B)"
        )
    return "sim" if sim else "real"


#: The per-set columns of one run (:func:`run_sets`).
RUN_COLUMNS = ("trials", "successes", "rate", "lower", "upper", "mean_d", "mean_force_n")


def run_sets(result: Analysis, kind: str) -> pl.DataFrame:
    """One run's tested sets: x_mm, phi_deg and :data:`RUN_COLUMNS` (its simulated cells'
    counts, or its labelled real trials per set with their mean d; the mean max contact
    force where trials recorded one)."""
    schema = {"x_mm": pl.Float64, "phi_deg": pl.Float64, "trials": pl.Int64,
              "successes": pl.Int64, "mean_d": pl.Float64, "mean_force_n": pl.Float64}  # fmt: skip
    if kind == "sim":
        rows = [] if result.cells is None else tested_sets(result.cells)
        frame = pl.DataFrame(
            {
                "x_mm": [r["x_mm"] for r in rows],
                "phi_deg": [r["phi_deg"] for r in rows],
                "trials": [r["trials"] for r in rows],
                "successes": [r["successes"] for r in rows],
                "mean_d": [None] * len(rows),
                "mean_force_n": [r["mean_force_n"] for r in rows],
            },
            schema=schema,
        )
    else:
        labelled = result.real_trials.filter(pl.col("d").is_not_null())
        forces = labelled.group_by("x_mm", "phi_deg").agg(
            pl.col(FORCE_COLUMN).mean().alias("mean_force_n")
        )
        frame = (
            real_sets(labelled)
            .join(forces, on=["x_mm", "phi_deg"], how="left")
            .select(list(schema))
            .cast(schema)  # type: ignore[arg-type]
        )
    lower, upper = clopper_pearson(frame["successes"].to_numpy(), frame["trials"].to_numpy())
    return frame.with_columns(
        (pl.col("successes") / pl.col("trials")).alias("rate"),
        pl.Series("lower", lower),
        pl.Series("upper", upper),
    ).select("x_mm", "phi_deg", *RUN_COLUMNS)


def _fisher(ka: int, na: int, kb: int, nb: int) -> float:
    from scipy.stats import fisher_exact  # ~1 s to import: only when used

    return float(fisher_exact([[ka, na - ka], [kb, nb - kb]]).pvalue)


def sets_side_by_side(a: pl.DataFrame, b: pl.DataFrame) -> pl.DataFrame:
    """Every set of either run (:func:`run_sets`), matched exactly: x_mm, phi_deg, ``a_`` and
    ``b_`` :data:`RUN_COLUMNS` (null on a side that did not test the set), ``difference`` (b
    rate - a rate), ``disjoint`` (the intervals do not overlap) and ``p_value`` (Fisher's
    exact test; both null unless both tested the set). Sorted by x, then phi."""

    def keyed(frame: pl.DataFrame, side: str) -> pl.DataFrame:
        return frame.with_columns(
            (pl.col("x_mm") / CELL_TOLERANCE).round().cast(pl.Int64).alias("_kx"),
            (pl.col("phi_deg") / CELL_TOLERANCE).round().cast(pl.Int64).alias("_kp"),
        ).rename({c: f"{side}_{c}" for c in ("x_mm", "phi_deg", *RUN_COLUMNS)})

    joined = keyed(a, "a").join(keyed(b, "b"), on=["_kx", "_kp"], how="full", coalesce=True)
    joined = joined.with_columns(
        pl.coalesce("a_x_mm", "b_x_mm").alias("x_mm"),
        pl.coalesce("a_phi_deg", "b_phi_deg").alias("phi_deg"),
    )
    disjoint: list[bool | None] = []
    p_values: list[float | None] = []
    for row in joined.iter_rows(named=True):
        if row["a_trials"] is None or row["b_trials"] is None:
            disjoint.append(None)
            p_values.append(None)
            continue
        disjoint.append(
            intervals_disjoint(row["a_lower"], row["a_upper"], row["b_lower"], row["b_upper"])
        )
        p_values.append(
            _fisher(row["a_successes"], row["a_trials"], row["b_successes"], row["b_trials"])
        )
    return (
        joined.with_columns(
            (pl.col("b_rate") - pl.col("a_rate")).alias("difference"),
            pl.Series("disjoint", disjoint, dtype=pl.Boolean),
            pl.Series("p_value", p_values, dtype=pl.Float64),
        )
        .select(
            "x_mm",
            "phi_deg",
            *[f"a_{c}" for c in RUN_COLUMNS],
            *[f"b_{c}" for c in RUN_COLUMNS],
            "difference",
            "disjoint",
            "p_value",
        )
        .sort("x_mm", "phi_deg")
    )


@dataclass(frozen=True)
class MapPair:
    """One map of both runs on the common grid (``values[i, j]`` at ``(x[i], y[j])``), NaN
    where a run has no data, and their difference B - A."""

    name: str
    a: np.ndarray
    b: np.ndarray

    @property
    def difference(self) -> np.ndarray:
        return np.asarray(self.b - self.a)

    def stats(self, x: np.ndarray, y: np.ndarray) -> dict[str, Any]:
        """The difference where both runs have data: mean, min, max, and where it is
        largest in size."""
        d = self.difference
        finite = np.isfinite(d)
        if not finite.any():
            return {"mean": None, "min": None, "max": None, "largest": None, "share": 0.0}
        i, j = np.unravel_index(int(np.nanargmax(np.abs(np.where(finite, d, 0.0)))), d.shape)
        return {
            "mean": float(d[finite].mean()),
            "min": float(d[finite].min()),
            "max": float(d[finite].max()),
            "largest": {"x_mm": float(x[i]), "phi_deg": float(y[j]), "difference": float(d[i, j])},
            "share": float(finite.mean()),  # of the common box where both have data
        }


@dataclass(frozen=True)
class Comparison:
    """Everything `piflog compare` computes (``piflog.outputs.compare`` writes it)."""

    names: tuple[str, str]
    a: Analysis
    b: Analysis
    kinds: tuple[str, str]
    sets: pl.DataFrame
    limits: Limits2D
    x: np.ndarray
    y: np.ndarray
    maps: list[MapPair]
    scenes: dict[str, Any]
    notes: list[str] = field(default_factory=list)

    @property
    def runs(self) -> tuple[Analysis, Analysis]:
        return (self.a, self.b)

    def curves(self) -> list[tuple[str, Curve]]:
        """Each run's line-design curves, with the run's name."""
        return [(name, c) for name, run in zip(self.names, self.runs, strict=True)
                for c in curves(run)]  # fmt: skip


def _union(a: Limits2D, b: Limits2D) -> Limits2D:
    (ax0, ax1), (ap0, ap1) = a
    (bx0, bx1), (bp0, bp1) = b
    return (min(ax0, bx0), max(ax1, bx1)), (min(ap0, bp0), max(ap1, bp1))


def on_grid(
    result: Analysis, values: np.ndarray | None, x: np.ndarray, y: np.ndarray
) -> np.ndarray:
    """A run's fine-grid map resampled (bilinear) at the points of another grid ``x`` x
    ``y``; NaN outside the run's search box, zeros for a map that is zero (None)."""
    m = result.sim
    assert m is not None
    xx, yy = np.meshgrid(x, y, indexing="ij")
    (x0, x1), (p0, p1) = result.box.limits
    inside = (xx >= x0) & (xx <= x1) & (yy >= p0) & (yy <= p1)
    grid = np.zeros((m.x.size, m.y.size)) if values is None else values
    out = bilinear(grid, m.x, m.y, xx, yy)
    return np.where(inside, out, np.nan)


def _map_values(result: Analysis) -> dict[str, np.ndarray | None]:
    m = result.sim
    assert m is not None
    return {"success": m.success.values, "force_score": m.force.values, "product": m.product}


def scenes_of(a: Analysis, b: Analysis) -> dict[str, Any]:
    """The two runs' scenes: their digests, whether they are the same (None when a run has no
    simulated scene, a real session, or recorded none), and what differs (A's first scene
    against B's)."""
    da = [g.digest for g in a.scenes]
    db = [g.digest for g in b.scenes]
    unknown = not da or not db or None in da or None in db  # a run recorded no scene
    same = None if unknown else set(da) == set(db)
    differences: list[str] = []
    if same is False:
        differences = scene_differences(a.scenes[0].scene, b.scenes[0].scene)
    return {"a": da, "b": db, "same": same, "differences": differences}


def compare(
    a: Analysis, b: Analysis, names: tuple[str, str], *, grid_size: int = 256
) -> Comparison:
    """Compare two runs' analyses (module docstring); ``names`` say which is which."""
    kinds = (run_kind(a, names[0]), run_kind(b, names[1]))
    sets = sets_side_by_side(run_sets(a, kinds[0]), run_sets(b, kinds[1]))
    limits = _union(a.box.limits, b.box.limits)
    x, y = fine_axes(SearchBox(np.zeros(1), np.zeros(1), limits), grid_size)
    maps: list[MapPair] = []
    notes: list[str] = []
    if a.sim is not None and b.sim is not None:
        va, vb = _map_values(a), _map_values(b)
        maps = [MapPair(k, on_grid(a, va[k], x, y), on_grid(b, vb[k], x, y)) for k in COMPARED_MAPS]
    else:
        without = [n for n, r in zip(names, (a, b), strict=True) if r.sim is None]
        notes.append(
            f"no difference map: {' and '.join(without)} "
            f"{'has' if len(without) == 1 else 'have'} no simulated maps (real trials, or sets "
            f"that span no map); the per-set table compares the sets both tested"
        )
    both = sets.filter(pl.col("p_value").is_not_null()).height
    if not both:
        notes.append("no set was tested by both runs: the per-set table has no comparison")
    return Comparison(names, a, b, kinds, sets, limits, x, y, maps, scenes_of(a, b), notes)


def agreement(result: Comparison) -> dict[str, Any]:
    """How often the runs disagree per set: sets both tested, those with disjoint intervals,
    those under Fisher's p = 0.05, and how many of those chance alone would give."""
    both = result.sets.filter(pl.col("p_value").is_not_null())
    n = both.height
    return {
        "sets_compared": n,
        "only_a": result.sets.filter(pl.col("b_trials").is_null()).height,
        "only_b": result.sets.filter(pl.col("a_trials").is_null()).height,
        "disjoint": int(both["disjoint"].sum()) if n else 0,
        "alpha": ALPHA,
        "p_below_alpha": int((both["p_value"] < ALPHA).sum()) if n else 0,
        "expected_by_chance": ALPHA * n,
    }


def _num(v: Any) -> Any:
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v


def run_entry(result: Analysis, name: str, kind: str) -> dict[str, Any]:
    """One run in compare.json: name, inputs, kind, sessions, design, trials, best."""
    return {
        "name": name,
        "inputs": result.inputs,
        "kind": kind,
        "sessions": [s.to_dict() for s in result.sessions],
        "design": {k: None if d is None else d.to_dict() for k, d in design_parts(result).items()},
        "trials": result.table.height,
        "best": None if result.best is None else peak_dict(result.best),
    }


def comparison_summary(result: Comparison) -> dict[str, Any]:
    """The JSON of a comparison (``compare.json``; schema ``schemas/CompareSummary.json``)."""
    return {
        "piflog_version": piflog.__version__,
        "a": run_entry(result.a, result.names[0], result.kinds[0]),
        "b": run_entry(result.b, result.names[1], result.kinds[1]),
        "scenes": result.scenes,
        "intervals": {"kind": INTERVAL, "confidence": CONFIDENCE},
        "test": {"kind": TEST, "alpha": ALPHA, "description": TEST_TEXT},
        "sets": [{k: _num(v) for k, v in row.items()} for row in result.sets.iter_rows(named=True)],
        "agreement": agreement(result),
        "maps": {
            "limits": {"x_mm": list(result.limits[0]), "phi_deg": list(result.limits[1])},
            "note": MAP_NOTE,
            "difference": {p.name: p.stats(result.x, result.y) for p in result.maps},
        },
        "curves": [
            {
                "run": name,
                "source": c.source,
                "axis": c.axis,
                "at": c.at,
                "sets": len(c.position),
            }
            for name, c in result.curves()
        ],
        "notes": list(result.notes),
        # a real run is analysed alone on purpose: not the note that it has no simulation
        "warnings": [
            w for w in (*result.a.warnings, *result.b.warnings) if w != NO_SIMULATION_NOTE
        ],
    }
