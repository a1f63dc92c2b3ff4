"""The robot's plan from a simulated result (the paper's section 4.2): which sets, how many
trials each, and in what order.

::

    from piflog.analysis.plan import choose_sets, from_analysis, run_order
    sim = from_analysis(analyze(open_dataset(["recordings/"])))   # or read_analysis_folder(DIR)
    rows = run_order(choose_sets(sim), seed=0)     # one row per trial, in run order

The design (:func:`choose_sets`): the best set, the second peak, and contrast sets spread over
the simulated map, half from its promising region and half from the rest:

- a set's *predicted success* is what the analysis summary reports for a set: the success
  rate of the tested cell nearest to it (the peaks' ``cell``), with the 95 % Clopper-Pearson
  interval of its counts (:func:`~piflog.analysis.maps.clopper_pearson`, as ``cells.parquet``
  holds it): the plan's ``sim_`` columns. The kernel-regression map has no interval, and a
  role must agree with the number beside it;
- *promising* tested cells: predicted success at least :data:`PROMISING_SHARE` of the highest
  over the tested cells; the others are not promising;
- the second peak: the highest-ranked peak of the combined map more than one cell step from
  the best set on some axis (two sets within one cell step on both axes are *next to* each
  other); without one, its slot goes to a promising set;
- the contrast slots alternate, not promising first, then promising (8 slots: 4 and 4); each
  takes, from its pool of tested cells not yet in the plan, the cell farthest (in box
  fractions, so that mm and deg weigh alike) from every set already chosen, among those not
  next to any of them; ties go to the clearest of the pool (the higher predicted success for
  promising, the lower for not; then the success map's value). A pool with no such cell left
  lends the slot to the other (spread before balance), and the set's role is its own cell's
  class: ``promising`` or ``contrast``; only when no cell apart from the chosen sets is left
  may sets be next to each other.

The choice of sets does not depend on the seed, only their run order does: two series (the
paper's second, blind one) from two seeds test the same sets in other orders.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import polars as pl

from piflog.analysis.maps import CellMaps, SearchBox
from piflog.analysis.run import Analysis, cells_table
from piflog.analysis.verify import trials_to_certify
from piflog.errors import InputError

#: The plan file's columns, in order (``piflog.sessions.plan.read_plan`` reads them).
PLAN_COLUMNS = ("x_mm", "phi_deg", "trials", "sim_success", "sim_lower", "sim_upper", "role")
ROLES = ("best", "peak", "promising", "contrast")
#: A tested cell is promising when its success rate is at least this share of the highest
#: tested cell's.
PROMISING_SHARE = 0.5
#: The paper's design: 10 sets, 10 trials each.
SETS = 10
TRIALS = 10
#: A set between cells (a peak on the fine grid) is rounded to 0.01 mm / 0.01 deg, far below
#: what the robot can place.
SET_DECIMALS = 2
#: --verify plans the trial count that 9 in 10 sessions at the predicted rate certify within:
#: the median would leave every second session short.
VERIFY_QUANTILE = 0.9


@dataclass(frozen=True)
class SimResult:
    """What a plan is chosen from: the simulated trials' cells (counts and intervals), the
    success map at each cell (a tie-break), the best set and the peaks of the combined map
    (ranked)."""

    cells: CellMaps
    success_map: np.ndarray  # cell-shaped, like cells.trials
    best: tuple[float, float]
    peaks: tuple[tuple[float, float], ...]

    @property
    def tested(self) -> int:
        return int((self.cells.trials > 0).sum())


@dataclass(frozen=True)
class PlanSet:
    """One set of the plan with the simulator's prediction there (module docstring)."""

    x_mm: float
    phi_deg: float
    trials: int
    sim_success: float
    sim_lower: float
    sim_upper: float
    role: str
    sim_successes: int  # the nearest tested cell's counts behind sim_success
    sim_trials: int


def _no_map(what: str) -> InputError:
    return InputError(
        f"{what}: no simulated trials, so no map to choose sets from (a plan needs the "
        f"simulator's result: a sweep, a learn run, or their analysis)"
    )


def from_cells_table(
    table: pl.DataFrame,
    best: tuple[float, float] | None,
    peaks: Sequence[tuple[float, float]],
    what: str,
) -> SimResult:
    """A :class:`SimResult` from the per-cell table (``cells_table`` / ``cells.parquet``: every
    cell of the box, x-major) and the peaks; ``what`` names the source in errors."""
    if table.height == 0 or int(table["trials"].sum()) == 0:
        raise _no_map(what)
    if best is None:
        raise InputError(
            f"{what}: no simulated trial succeeded, so there is no best set to plan around"
        )
    box = SearchBox.from_values(table["x_mm"].to_list(), table["phi_deg"].to_list())

    def cell_map(name: str, dtype: type = float) -> np.ndarray:
        column = table[name]
        if dtype is float:  # a cell without trials has no rate (null)
            column = column.cast(pl.Float64).fill_null(np.nan)
        return column.to_numpy().astype(dtype).reshape(box.shape)

    cells = CellMaps(
        box=box,
        trials=cell_map("trials", int),
        successes=cell_map("successes", int),
        success_rate=cell_map("success_rate"),
        mean_force_n=cell_map("mean_force_n"),
        over_limit=cell_map("over_limit", bool),
        force_trials=cell_map("force_trials", int),
        lower_bound=cell_map("lower_bound"),
        upper_bound=cell_map("upper_bound"),
    )
    return SimResult(cells, cell_map("success_map"), best, tuple(peaks))


def from_analysis(result: Analysis) -> SimResult:
    """The :class:`SimResult` of an analysis (``piflog.analysis.run.analyze``)."""
    best = result.best
    return from_cells_table(
        cells_table(result),
        None if best is None else (best.x_mm, best.phi_deg),
        [(p.x_mm, p.phi_deg) for p in result.peaks],
        ", ".join(result.inputs),
    )


def read_analysis_folder(folder: str | Path) -> SimResult:
    """The :class:`SimResult` of an analysis folder (what ``piflog analyze`` writes:
    ``summary.json`` and ``cells.parquet``, see ``piflog.outputs.analysis``)."""
    folder = Path(folder)
    try:
        data = json.loads((folder / "summary.json").read_text("utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"{folder}: cannot read summary.json ({exc})") from None
    cells = folder / "cells.parquet"
    if not cells.is_file():  # an analysis without simulated trials writes none
        raise _no_map(str(folder))
    try:
        table = pl.read_parquet(cells)
    except (OSError, pl.exceptions.PolarsError) as exc:
        raise InputError(f"{cells}: cannot read ({exc})") from None
    best = data.get("best")
    return from_cells_table(
        table,
        None if best is None else (float(best["x_mm"]), float(best["phi_deg"])),
        [(float(p["x_mm"]), float(p["phi_deg"])) for p in data.get("peaks") or []],
        str(folder),
    )


def with_best(sim: SimResult, x_mm: float, phi_deg: float) -> SimResult:
    """The same map with another best set (a learn run's pick, learn.json ``best``)."""
    return replace(sim, best=(float(x_mm), float(phi_deg)))


# --------------------------------------------------------------------------- the sets


def _next_to(box: SearchBox, a: np.ndarray, b: tuple[float, float]) -> np.ndarray:
    """Which points ``a`` (n x 2, mm and deg) lie within one cell step of ``b`` on both axes."""
    steps = np.array(box.steps)
    close = np.abs(a - np.asarray(b)) <= steps * (1 + 1e-9)
    return np.asarray(close.all(axis=1))


def _set_at(
    sim: SimResult, x_mm: float, phi_deg: float, role: str, trials: int, *, round_set: bool
) -> PlanSet:
    """A set with the counts of its nearest tested cell (as the summary's peaks have them)."""
    cell = sim.cells.at_cell(*sim.cells.nearest_tested(x_mm, phi_deg))
    if round_set:
        x_mm, phi_deg = round(x_mm, SET_DECIMALS), round(phi_deg, SET_DECIMALS)
    return PlanSet(
        x_mm=float(x_mm),
        phi_deg=float(phi_deg),
        trials=trials,
        sim_success=float(cell["success_rate"] or 0.0),
        sim_lower=float(cell["lower_bound"] or 0.0),
        sim_upper=float(cell["upper_bound"] or 0.0),
        role=role,
        sim_successes=int(cell["successes"] or 0),
        sim_trials=int(cell["trials"] or 0),
    )


def second_peak(sim: SimResult) -> tuple[float, float] | None:
    """The highest-ranked peak more than one cell step from the best set on some axis."""
    best = sim.best
    for peak in sim.peaks:
        if not _next_to(sim.cells.box, np.array([peak]), best)[0]:
            return peak
    return None


def choose_sets(sim: SimResult, sets: int = SETS, trials: int = TRIALS) -> list[PlanSet]:
    """The paper's design over ``sets`` sets of ``trials`` trials each (module docstring):
    best, peak, then contrast sets from the promising and the non-promising tested cells."""
    if sets < 1 or trials < 1:
        raise InputError(f"sets {sets}, trials {trials}: expected both >= 1")
    if sets > sim.tested:
        raise InputError(
            f"{sets} sets asked, but the simulated map has {sim.tested} tested "
            f"{'cell' if sim.tested == 1 else 'cells'}: a plan's sets (best, peak and contrast "
            f"sets on tested cells) need at least as many tested cells, from a sweep or a "
            f"learn run over a grid"
        )
    chosen = [_set_at(sim, *sim.best, "best", trials, round_set=True)]
    peak = second_peak(sim) if sets > 1 else None
    if peak is not None:
        chosen.append(_set_at(sim, *peak, "peak", trials, round_set=True))
    box = sim.cells.box
    a, b = np.nonzero(sim.cells.trials > 0)
    points = np.stack([box.x_cells[a], box.phi_cells[b]], axis=1)
    rate = sim.cells.success_rate[a, b]
    smoothed = sim.success_map[a, b]
    promising = rate >= PROMISING_SHARE * float(rate.max())
    unused = np.ones(len(points), dtype=bool)
    slots = [i % 2 == 1 for i in range(sets - len(chosen))]  # promising or not, alternating
    if sets > 1 and peak is None:  # the missing peak's slot goes to the region it stands for
        slots = [True, *slots[:-1]]
    for want_promising in slots:
        used = np.array([[s.x_mm, s.phi_deg] for s in chosen])
        unused &= ~(np.abs(points[:, None, :] - used[None]) < 1e-9).all(axis=2).any(axis=1)
        apart = unused & ~np.any([_next_to(box, points, (s.x_mm, s.phi_deg)) for s in chosen], 0)
        own = promising == want_promising
        pools = (apart & own, apart, unused & own, unused)
        cand = np.nonzero(next(p for p in pools if p.any()))[0]
        here = box.normalised(points[cand, 0], points[cand, 1])
        there = box.normalised(used[:, 0], used[:, 1])
        distance = np.hypot(*(here[:, None, :] - there[None]).transpose(2, 0, 1)).min(axis=1)
        sign = -1 if want_promising else 1  # the clearest of its class first
        k = int(cand[np.lexsort((sign * smoothed[cand], sign * rate[cand], -distance))[0]])
        role = "promising" if promising[k] else "contrast"
        x_mm, phi_deg = float(points[k, 0]), float(points[k, 1])
        chosen.append(_set_at(sim, x_mm, phi_deg, role, trials, round_set=False))
    return sorted(chosen, key=lambda s: ROLES.index(s.role))


def verify_set(
    sim: SimResult,
    target: float,
    confidence: float = 0.95,
    *,
    quantile: float = VERIFY_QUANTILE,
) -> PlanSet:
    """The best set alone, with the trials that certify it against ``target`` in ``quantile``
    of sessions at the simulator's predicted rate (:func:`~piflog.analysis.verify.
    trials_to_certify`). A predicted rate of 1 (every simulated trial a success) is taken as
    just under 1: the count then is the one every success in a row needs."""
    best = _set_at(sim, *sim.best, "best", 1, round_set=True)
    where = (
        f"the best set [{best.x_mm:g} mm, {best.phi_deg:g} deg]: the simulator's estimate "
        f"{best.sim_success:.2f} ({best.sim_successes}/{best.sim_trials})"
    )
    if best.sim_success <= target:
        raise InputError(
            f"{where} is at or below the target {target:g}: the set cannot be certified at "
            f"that target by the simulator's estimate"
        )
    rate = min(best.sim_success, 1 - 1e-9)
    needed = trials_to_certify(rate, target, confidence, quantile=quantile)
    if needed is None:
        raise InputError(
            f"{where} is too close to the target {target:g}: certifying it would take more "
            f"trials than the stop rule's simulation looks at"
        )
    return replace(best, trials=needed)


def run_order(sets: Sequence[PlanSet], seed: int) -> pl.DataFrame:
    """The plan file's rows (:data:`PLAN_COLUMNS`): one per trial, ``trials`` 1, in run order.
    Randomised in rounds: round r runs every set that has an r-th trial once, in an order
    drawn afresh (``seed``), so that each set's trials spread evenly over the session and a
    drift at the robot (a warming gripper, a crate that creeps) falls on every set alike."""
    rng = np.random.default_rng(seed)
    order: list[PlanSet] = []
    for r in range(max((s.trials for s in sets), default=0)):
        here = [s for s in sets if s.trials > r]
        order.extend(here[i] for i in rng.permutation(len(here)))
    return pl.DataFrame(
        {
            "x_mm": [s.x_mm for s in order],
            "phi_deg": [s.phi_deg for s in order],
            "trials": [1] * len(order),
            "sim_success": [s.sim_success for s in order],
            "sim_lower": [s.sim_lower for s in order],
            "sim_upper": [s.sim_upper for s in order],
            "role": [s.role for s in order],
        },
        schema={
            "x_mm": pl.Float64,
            "phi_deg": pl.Float64,
            "trials": pl.Int64,
            "sim_success": pl.Float64,
            "sim_lower": pl.Float64,
            "sim_upper": pl.Float64,
            "role": pl.String,
        },
    )
