"""piflog.analysis.compare on recordings written here with the real recorder: per set both
runs' exact counts and intervals (checked against scipy), Fisher's test, exact matching of sets
(no neighbouring cell stands in), the maps of both runs on one grid, the scenes, and a run of
two kinds refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
from scipy.stats import binomtest, fisher_exact
from synthetic_sweep import success_probability, write_real_session, write_sim_sweep

from piflog.analysis.compare import compare, comparison_summary, run_sets
from piflog.analysis.run import analyze
from piflog.errors import InputError
from piflog.model import Grid
from piflog.recording.dataset import open_dataset
from piflog.scene import SceneConfig

GRID = Grid.parse("x=-5:10:5,phi=0:8:4")  # 4 x 3 cells around the best set
REPS = 20


def exact(k: int, n: int) -> tuple[float, float]:
    ci = binomtest(k, n).proportion_ci(0.95, method="exact")
    return float(ci.low), float(ci.high)


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("compare")
    wide = SceneConfig.from_dict({"geometry": {"hole_clearance_mm": 4.0}}).to_dict()
    paths = {name: root / f"{name}.mcap" for name in ("a", "b", "shifted", "real", "mixed")}
    write_sim_sweep(paths["a"], GRID, reps=REPS, poses_per_trial=0, scene=SceneConfig().to_dict())
    write_sim_sweep(paths["b"], GRID, reps=REPS, poses_per_trial=0, scene=wide, rate=0.5, seed=2)
    write_sim_sweep(paths["shifted"], Grid.parse("x=5:20:5,phi=0:8:4"), reps=4, poses_per_trial=0)
    write_real_session(paths["real"], [(5.0, 4.0, 5), (3.5, 5.0, 1), (-5.0, 0.0, 4)], reps=6,
                       poses_per_trial=0)  # fmt: skip
    return paths


def analysis(*paths: Path):
    return analyze(open_dataset(list(paths)), displacement=False)


def test_per_set_counts_intervals_and_test_of_two_sweeps(runs: dict[str, Path]) -> None:
    a, b = analysis(runs["a"]), analysis(runs["b"])
    result = compare(a, b, ("a", "b"))
    sets = result.sets
    assert sets.height == len(GRID)
    for row in sets.iter_rows(named=True):
        p = float(success_probability(row["x_mm"], row["phi_deg"]))
        ka, kb = round(REPS * p), round(REPS * 0.5 * p)
        assert (row["a_trials"], row["a_successes"]) == (REPS, ka)
        assert (row["b_trials"], row["b_successes"]) == (REPS, kb)
        assert (row["a_lower"], row["a_upper"]) == pytest.approx(exact(ka, REPS), abs=1e-9)
        assert (row["b_lower"], row["b_upper"]) == pytest.approx(exact(kb, REPS), abs=1e-9)
        assert row["difference"] == pytest.approx((kb - ka) / REPS)
        table = [[ka, REPS - ka], [kb, REPS - kb]]
        assert row["p_value"] == pytest.approx(fisher_exact(table).pvalue)
        assert row["disjoint"] is (
            row["a_upper"] < row["b_lower"] or row["b_upper"] < row["a_lower"]
        )
    # at the best set 19/20 against 10/20: the intervals part, and Fisher's test says so
    best = sets.filter((pl.col("x_mm") == 5.0) & (pl.col("phi_deg") == 4.0)).row(0, named=True)
    assert (best["a_successes"], best["b_successes"]) == (19, 10)
    assert best["disjoint"] is True and best["p_value"] < 0.01
    data = comparison_summary(result)
    agreement = data["agreement"]
    assert agreement["sets_compared"] == len(GRID) and agreement["only_a"] == 0
    assert agreement["disjoint"] == int(sets["disjoint"].sum()) >= 1
    assert agreement["expected_by_chance"] == pytest.approx(0.05 * len(GRID))
    # one grid: each run's map is its own analysis's, B - A their difference
    (success,) = [m for m in result.maps if m.name == "success"]
    assert a.sim is not None and b.sim is not None
    np.testing.assert_allclose(success.a, a.sim.success.values, atol=1e-12)
    np.testing.assert_allclose(success.difference, b.sim.success.values - a.sim.success.values)
    stats = data["maps"]["difference"]["success"]
    assert stats["share"] == 1.0 and stats["max"] < 0.05 and stats["min"] < -0.3
    # the scenes: not the same, and which value differs
    assert data["scenes"]["same"] is False
    assert data["scenes"]["differences"] == ["geometry.hole_clearance_mm: 1.8 -> 4.0"]


def test_sets_match_exactly_and_boxes_join(runs: dict[str, Path]) -> None:
    a, shifted = analysis(runs["a"]), analysis(runs["shifted"])
    result = compare(a, shifted, ("a", "shifted"))
    both = result.sets.filter(pl.col("p_value").is_not_null())
    assert sorted(set(both["x_mm"])) == [5.0, 10.0]  # x 5 and 10 tested by both
    only_a = result.sets.filter(pl.col("b_trials").is_null())
    assert sorted(set(only_a["x_mm"])) == [-5.0, 0.0]
    assert only_a["disjoint"].is_null().all() and only_a["difference"].is_null().all()
    # one grid over both boxes: x -7.5..22.5; each run has no data beyond its own box
    assert result.limits[0] == (-7.5, 22.5)
    (success,) = [m for m in result.maps if m.name == "success"]
    assert np.isnan(success.a[result.x > 12.5 + 1e-9]).all()
    assert np.isnan(success.b[result.x < 2.5 - 1e-9]).all()
    assert np.isfinite(success.difference[(result.x > 3) & (result.x < 12)]).all()


def test_a_real_run_beside_a_sweep(runs: dict[str, Path]) -> None:
    a, real = analysis(runs["a"]), analysis(runs["real"])
    frame = run_sets(real, "real")
    assert frame.filter(pl.col("x_mm") == 5.0)["mean_d"].to_list() == [5.0]
    result = compare(a, real, ("a", "real"))
    rows = {(r["x_mm"], r["phi_deg"]): r for r in result.sets.iter_rows(named=True)}
    # (3.5, 5) is no cell of A: its A side is empty, not the nearest cell's counts
    assert rows[(3.5, 5.0)]["a_trials"] is None and rows[(3.5, 5.0)]["b_trials"] == 6
    assert (rows[(5.0, 4.0)]["a_successes"], rows[(5.0, 4.0)]["b_successes"]) == (19, 6)
    assert result.maps == [] and "no difference map" in result.notes[0]
    assert comparison_summary(result)["scenes"]["same"] is None  # a real run has no scene


def test_a_run_of_two_kinds_is_refused(runs: dict[str, Path]) -> None:
    mixed = analysis(runs["a"], runs["real"])
    with pytest.raises(InputError, match="mixed: holds 240 simulated and 18 real trials"):
        compare(mixed, analysis(runs["b"]), ("mixed", "b"))
