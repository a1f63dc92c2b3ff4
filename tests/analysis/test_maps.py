"""Maps, KDEs and peaks on a synthetic trial table with a known optimum: two separated success
regions, the better one centred between cells as the paper's [3.5 mm, 5 deg]."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from piflog.analysis.agreement import analyze_real, real_sets
from piflog.analysis.kde import bilinear
from piflog.analysis.maps import SearchBox, cell_maps, design_weights, force_score, sim_maps
from piflog.analysis.peaks import find_peaks
from piflog.model import FORCE_LIMIT_N, Grid

BEST = (3.5, 5.0)
SECOND = (-10.0, -30.0)


def success_probability(x: np.ndarray, phi: np.ndarray) -> np.ndarray:
    a = 0.98 * np.exp(-(((x - BEST[0]) / 12) ** 2 + ((phi - BEST[1]) / 18) ** 2))
    b = 0.75 * np.exp(-(((x - SECOND[0]) / 10) ** 2 + ((phi - SECOND[1]) / 14) ** 2))
    p: np.ndarray = np.maximum(a, b)  # numpy's stubs type this Any
    return p


def synthetic_table(reps: int = 5) -> pl.DataFrame:
    """The paper's grid, ``reps`` trials per cell; round(reps * p) of them succeed, and the
    force falls where success is likely (rising past the 150 N limit far from both)."""
    grid = Grid.paper()
    rows = []
    for x in grid.x_mm:
        for phi in grid.phi_deg:
            p = float(success_probability(np.array(x), np.array(phi)))
            wins = round(reps * p)
            for rep in range(1, reps + 1):
                rows.append(
                    {
                        "source": "sim",
                        "x_mm": x,
                        "phi_deg": phi,
                        "rep": rep,
                        "success": rep <= wins,
                        "max_contact_force_n": 180.0 * (1 - p) + rep,
                        "blind": False,
                        "d": None,
                    }
                )
    return pl.DataFrame(rows, schema_overrides={"d": pl.Int64})


def test_search_box_pads_half_a_step() -> None:
    box = SearchBox.from_values(Grid.paper().x_mm, Grid.paper().phi_deg)
    assert box.limits == ((-32.5, 32.5), (-45.0, 45.0))
    assert box.shape == (13, 45)


def test_cell_maps_are_the_raw_rates_and_mean_forces() -> None:
    table = synthetic_table()
    box = SearchBox.from_values(table["x_mm"], table["phi_deg"])
    cells = cell_maps(table, box)
    a, b = box.nearest_cell(5.0, 4.0)
    p = float(success_probability(np.array(5.0), np.array(4.0)))
    assert cells.trials[a, b] == 5
    assert cells.success_rate[a, b] == round(5 * p) / 5
    assert cells.mean_force_n[a, b] == pytest.approx(180 * (1 - p) + 3)  # mean of +1..+5
    far = box.nearest_cell(30.0, 44.0)
    assert cells.over_limit[far] and not cells.over_limit[a, b]
    assert cells.mean_force_n[far] > FORCE_LIMIT_N


def test_force_score() -> None:
    np.testing.assert_allclose(force_score(np.array([0, 75, 150, 300])), [1, 0.5, 0, 0])


def test_best_set_and_second_peak_within_a_grid_step() -> None:
    table = synthetic_table()
    box = SearchBox.from_values(table["x_mm"], table["phi_deg"])
    maps = sim_maps(table, box, grid_size=256)
    assert maps.success.numerator is not None and maps.force.numerator is not None
    assert maps.success.numerator.limits == box.limits == maps.force.numerator.limits
    # the decision is the success map times the force-score map, each scaled to its maximum
    s_values, q_values = maps.success.values, maps.force.values
    assert s_values is not None and q_values is not None
    np.testing.assert_allclose(
        maps.product, (s_values / s_values.max()) * (q_values / q_values.max())
    )
    peaks = find_peaks(maps.product, maps.x, maps.y, maps.cells)
    assert len(peaks) >= 2
    best, second = peaks[0], peaks[1]
    # the best lies between cells, found on the fine grid within one cell step (5 mm, 2 deg)
    assert abs(best.x_mm - BEST[0]) <= 5.0 and abs(best.phi_deg - BEST[1]) <= 2.0
    assert abs(second.x_mm - SECOND[0]) <= 5.0 and abs(second.phi_deg - SECOND[1]) <= 2.0
    assert best.value == pytest.approx(float(maps.product.max()))
    i, j = np.unravel_index(maps.product.argmax(), maps.product.shape)  # the best is the argmax
    assert (best.x_mm, best.phi_deg) == (float(maps.x[i]), float(maps.y[j]))
    assert best.value > second.value
    # each peak names its nearest tested cell with the cell's raw numbers
    assert best.cell["trials"] == 5 and best.cell["success_rate"] >= 0.8
    assert abs(best.cell["x_mm"] - best.x_mm) <= 2.5
    # the normalised sum is in [0, 1] and has its maximum near the best as well
    i, j = np.unravel_index(maps.sum.argmax(), maps.sum.shape)
    assert maps.sum.min() >= 0 and maps.sum.max() <= 1
    assert abs(maps.x[i] - BEST[0]) <= 5.0 and abs(maps.y[j] - BEST[1]) <= 4.0


def test_no_success_gives_a_zero_map_and_a_note() -> None:
    table = synthetic_table().with_columns(pl.lit(False).alias("success"))
    box = SearchBox.from_values(table["x_mm"], table["phi_deg"])
    maps = sim_maps(table, box, grid_size=64)
    assert maps.success.values is None and float(maps.product.max()) == 0.0
    assert any(n.startswith("success map: no sample") for n in maps.fallbacks)
    assert not maps.warnings  # the force-score KDE is smooth
    assert find_peaks(maps.product, maps.x, maps.y, maps.cells) == []


def real_table(sets: list[tuple[float, float, int]]) -> pl.DataFrame:
    """10 trials per set not blind (all labelled d) and 10 blind (every other one a label lower)."""
    rows = []
    for blind in (False, True):
        for x, phi, d in sets:
            for rep in range(10):
                label = max(0, d - (rep % 2) * int(blind))
                rows.append(
                    {"x_mm": x, "phi_deg": phi, "blind": blind, "d": label, "success": label >= 2}
                )
    return pl.DataFrame(rows)


def test_few_successes_on_a_lattice_fall_back_to_distinct_sets() -> None:
    table = synthetic_table()
    # keep only the successes of the cells nearest the best set: 8 sets, 5 reps each
    near = (abs(pl.col("x_mm") - BEST[0]) <= 6) & (abs(pl.col("phi_deg") - BEST[1]) <= 3)
    table = table.with_columns((pl.col("success") & near).alias("success"))
    box = SearchBox.from_values(table["x_mm"], table["phi_deg"])
    raw = sim_maps(table, box, grid_size=128, lattice_fallback=False)
    raw_kde = raw.success.bandwidth.kde
    assert raw_kde is not None
    # the fixed point's only root is the small one: a spike on each set, and a warning
    assert raw_kde.roots == 1 and raw_kde.bandwidth[0] < 1.0
    assert any(w.startswith("success map") and "spike on each" in w for w in raw.warnings)
    maps = sim_maps(table, box, grid_size=128)
    kde = maps.success.bandwidth.kde
    assert kde is not None
    sets = table.filter(pl.col("success")).select("x_mm", "phi_deg").unique().height
    assert sets == 8
    assert kde.sample_size == sets  # N = the distinct sets with a success
    assert kde.bandwidth[0] > 2.5 and kde.bandwidth[1] > 1.0
    assert maps.success.numerator is not None
    assert maps.success.numerator.bandwidth == kde.bandwidth  # the map uses that bandwidth
    (message,) = [f for f in maps.fallbacks if f.startswith("success map")]
    wins = int(table["success"].sum())
    trials = table.height  # counted in trials, then the weights' sum (the successes)
    assert f"with {trials} trials (weights summing to N = {wins}) the diffusion fixed" in message
    assert "chosen again with N = 8 distinct sets" in message
    assert not any(w.startswith("success map") for w in maps.warnings)


def test_an_uneven_design_names_its_weighted_sample_size_in_three_digits() -> None:
    table = synthetic_table()
    near = (abs(pl.col("x_mm") - BEST[0]) <= 6) & (abs(pl.col("phi_deg") - BEST[1]) <= 3)
    table = table.with_columns((pl.col("success") & near).alias("success"))
    # one more trial (a failure) at one of the successful sets: cells hold 5 and 6 trials,
    # so the design-corrected successes no longer sum to a whole number
    one = (
        table.filter(pl.col("success"))
        .head(1)
        .with_columns(pl.lit(False).alias("success"), (pl.col("rep") + 100).alias("rep"))
    )
    table = pl.concat([table, one])
    box = SearchBox.from_values(table["x_mm"], table["phi_deg"])
    points = table.select("x_mm", "phi_deg").to_numpy()
    weighted = float((table["success"].to_numpy() * design_weights(points, box)).sum())
    assert not weighted.is_integer()
    maps = sim_maps(table, box, grid_size=128)
    (message,) = [f for f in maps.fallbacks if f.startswith("success map")]
    assert (
        f"with {table.height} trials (weights summing to N = {weighted:.3g}, weighted to an "
        "even design) the diffusion" in message
    )


def test_real_sets_and_agreement() -> None:
    sim = synthetic_table()
    box = SearchBox.from_values(sim["x_mm"], sim["phi_deg"])
    maps = sim_maps(sim, box, grid_size=128)

    def at(values: np.ndarray):
        return lambda x, p: bilinear(values, maps.x, maps.y, x, p)

    sim_at = {"product": at(maps.product), "sum": at(maps.sum)}
    where = [BEST, SECOND, (10.0, 14.0), (-5.0, -12.0), (25.0, -40.0)]
    values = sim_at["product"](np.array([w[0] for w in where]), np.array([w[1] for w in where]))
    assert len(set(np.round(values, 6))) == 5  # five distinct simulated values
    ranks = np.argsort(np.argsort(values))  # 0 = lowest
    sets = [(x, phi, int(r) + 1) for (x, phi), r in zip(where, ranks, strict=True)]

    table = real_sets(real_table(sets))
    assert table.height == 5 and table["trials"].to_list() == [20] * 5
    top = next(s for s in sets if s[2] == 5)
    row = table.filter((pl.col("x_mm") == top[0]) & (pl.col("phi_deg") == top[1])).row(
        0, named=True
    )
    assert row["mean_d"] == pytest.approx(4.75) and row["d_5"] == 15 and row["d_4"] == 5
    assert row["success_rate"] == 1.0

    result = analyze_real(real_table(sets), box, grid_size=128, sim_at=sim_at)
    assert set(result.kdes) == {"real_labels", "real_labels_blind", "real_labels_not_blind"}
    assert result.kdes["real_labels"].limits == box.limits
    assert result.agreement is not None
    for split in ("all", "blind", "not_blind"):
        assert result.agreement[split]["n_sets"] == 5
        assert result.agreement[split]["rho"] == pytest.approx(1.0)
    assert "sim_product" in result.sets.columns and result.sets.height == 10

    reversed_sets = [(x, phi, 6 - d) for x, phi, d in sets]
    against = analyze_real(real_table(reversed_sets), box, grid_size=64, sim_at=sim_at)
    assert against.agreement is not None
    assert against.agreement["not_blind"]["rho"] == pytest.approx(-1.0)

    assert analyze_real(real_table(sets), box, grid_size=64, sim_at=None).agreement is None
