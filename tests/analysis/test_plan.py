"""The robot's plan (piflog.analysis.plan) from the analysis of a simulated sweep with two
separated success regions (tests/synthetic_sweep.py: real MCAP files through the Recorder)."""

from __future__ import annotations

from collections import Counter
from itertools import combinations
from pathlib import Path

import numpy as np
import polars as pl
import pytest
from synthetic_sweep import BEST, SECOND, write_real_session, write_sim_sweep

from piflog.analysis.maps import clopper_pearson
from piflog.analysis.plan import (
    PLAN_COLUMNS,
    PROMISING_SHARE,
    VERIFY_QUANTILE,
    SimResult,
    choose_sets,
    from_analysis,
    run_order,
    verify_set,
    with_best,
)
from piflog.analysis.run import analyze
from piflog.analysis.verify import trials_to_certify
from piflog.errors import InputError
from piflog.model import Grid
from piflog.recording.dataset import open_dataset
from piflog.sessions.plan import PLAN_NOTES

GRID = Grid.parse("x=-20:15:5,phi=-44:24:4")  # 8 x 18 cells, both success regions inside
STEPS = (5.0, 4.0)


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> SimResult:
    path = tmp_path_factory.mktemp("plan") / "sim.mcap"
    write_sim_sweep(path, GRID, reps=3, poses_per_trial=0)
    return from_analysis(analyze(open_dataset([path]), displacement=False))


def next_to(a: tuple[float, float], b: tuple[float, float]) -> bool:
    return all(abs(u - v) <= s for u, v, s in zip(a, b, STEPS, strict=True))


def test_the_papers_design_best_peak_and_spread_contrast_sets(sim: SimResult) -> None:
    sets = choose_sets(sim)
    assert len(sets) == 10 and all(s.trials == 10 for s in sets)
    assert Counter(s.role for s in sets) == {"best": 1, "peak": 1, "promising": 4, "contrast": 4}
    best, peak = sets[0], sets[1]
    assert (best.role, peak.role) == ("best", "peak")
    assert abs(best.x_mm - BEST[0]) < STEPS[0] and abs(best.phi_deg - BEST[1]) < STEPS[1]
    assert abs(peak.x_mm - SECOND[0]) < STEPS[0] and abs(peak.phi_deg - SECOND[1]) < STEPS[1]
    points = [(s.x_mm, s.phi_deg) for s in sets]
    assert len(set(points)) == 10
    assert not any(next_to(a, b) for a, b in combinations(points, 2))
    box = sim.cells.box
    top = float(np.nanmax(np.where(sim.cells.trials > 0, sim.cells.success_rate, np.nan)))
    for s in sets[2:]:  # contrast sets lie on tested cells of the box
        a, b = box.nearest_cell(s.x_mm, s.phi_deg)
        assert (box.x_cells[a], box.phi_cells[b]) == (s.x_mm, s.phi_deg)
        assert sim.cells.trials[a, b] > 0
        promising = s.sim_success >= PROMISING_SHARE * top
        assert s.role == ("promising" if promising else "contrast")
    # the promising sets are likelier to succeed than the contrast sets, by the sweep's design
    rates = {r: [s.sim_success for s in sets if s.role == r] for r in ("promising", "contrast")}
    assert min(rates["promising"]) > max(rates["contrast"])


def test_each_set_carries_its_nearest_cells_counts_and_interval(sim: SimResult) -> None:
    for s in choose_sets(sim):
        a, b = sim.cells.nearest_tested(s.x_mm, s.phi_deg)
        n, k = sim.cells.trials[a, b], sim.cells.successes[a, b]
        lower, upper = clopper_pearson(np.array([k]), np.array([n]))
        assert (s.sim_trials, s.sim_successes) == (n, k)
        assert s.sim_success == pytest.approx(k / n)
        assert (s.sim_lower, s.sim_upper) == pytest.approx((lower[0], upper[0]))
        assert s.sim_lower <= s.sim_success <= s.sim_upper


def test_run_order_is_one_row_per_trial_in_seeded_rounds(sim: SimResult) -> None:
    sets = choose_sets(sim)
    rows = run_order(sets, seed=0)
    assert rows.columns == list(PLAN_COLUMNS)
    assert ("x_mm", "phi_deg", "trials", *PLAN_NOTES) == PLAN_COLUMNS  # what read_plan reads
    assert rows.height == 100 and rows["trials"].to_list() == [1] * 100
    totals = rows.group_by("x_mm", "phi_deg", "role").agg(pl.col("trials").sum())
    assert sorted(totals["trials"].to_list()) == [10] * 10
    keys = list(zip(rows["x_mm"], rows["phi_deg"], strict=True))
    for r in range(10):  # every round runs each set once
        assert len(set(keys[r * 10 : (r + 1) * 10])) == 10
    grouped = [(s.x_mm, s.phi_deg) for s in sets for _ in range(s.trials)]
    assert keys != grouped
    assert run_order(sets, seed=0).equals(rows)
    assert not run_order(sets, seed=1).equals(rows)


def test_fewer_sets_keep_the_best_and_the_peak(sim: SimResult) -> None:
    assert [s.role for s in choose_sets(sim, 1, 3)] == ["best"]
    assert [s.role for s in choose_sets(sim, 2, 3)] == ["best", "peak"]
    three = choose_sets(sim, 3, 2)
    assert [s.role for s in three] == ["best", "peak", "contrast"]
    assert run_order(three, seed=4).height == 6


def test_a_learn_runs_best_replaces_the_maps_and_the_peak_stays_apart(sim: SimResult) -> None:
    learned = with_best(sim, -10.0, -28.0)  # next to the second peak: the peak is then another
    sets = choose_sets(learned, 4, 1)
    assert (sets[0].x_mm, sets[0].phi_deg, sets[0].role) == (-10.0, -28.0, "best")
    peak = next(s for s in sets if s.role == "peak")
    assert not next_to((peak.x_mm, peak.phi_deg), (-10.0, -28.0))
    assert abs(peak.x_mm - BEST[0]) < STEPS[0]  # the analysis's best is the remaining peak


def test_a_map_with_one_peak_gives_its_slot_to_a_promising_set(sim: SimResult) -> None:
    one = SimResult(sim.cells, sim.success_map, sim.best, sim.peaks[:1])
    sets = choose_sets(one, 4, 1)
    assert [s.role for s in sets] == ["best", "promising", "promising", "contrast"]


def test_verify_plans_the_trials_that_certify_the_best_set(sim: SimResult) -> None:
    best = verify_set(sim, 0.9)
    assert best.role == "best" and best.sim_success == 1.0  # 3/3 at the synthetic best
    assert best.trials == trials_to_certify(1 - 1e-9, 0.9, 0.95, quantile=VERIFY_QUANTILE)
    assert verify_set(sim, 0.97).trials > best.trials
    peak = with_best(sim, *SECOND)  # 2/3 there
    with pytest.raises(InputError, match=r"at or below the target 0\.9: the set cannot be"):
        verify_set(peak, 0.9)
    assert verify_set(peak, 0.5).trials > 0


def test_more_sets_than_tested_cells_is_an_input_error(sim: SimResult) -> None:
    with pytest.raises(InputError, match="145 sets asked, but the simulated map has 144"):
        choose_sets(sim, 145, 1)


def test_a_one_cell_retest_cannot_give_contrast_sets(tmp_path: Path) -> None:
    path = tmp_path / "retest.mcap"
    write_sim_sweep(path, Grid.parse("x=5,phi=4"), reps=10, poses_per_trial=0)
    one = from_analysis(analyze(open_dataset([path]), displacement=False))
    assert [s.role for s in choose_sets(one, 1, 10)] == ["best"]
    with pytest.raises(InputError, match="map has 1 tested cell: a plan's sets"):
        choose_sets(one)


def test_real_trials_alone_have_no_map(tmp_path: Path) -> None:
    path = tmp_path / "real.mcap"
    write_real_session(path, [(3.5, 5.0, 5), (-10.0, -30.0, 1)], reps=2, poses_per_trial=3)
    with pytest.raises(InputError, match="no simulated trials, so no map to choose sets from"):
        from_analysis(analyze(open_dataset([path]), displacement=False))
