"""The analysis estimators for any design: kernel regression against the paper's KDE on its
uniform design, an uneven design that breaks the KDE, intervals per cell, the best set inside
the tested range, one plain message per fallback, and real-label bandwidths that do not
depend on the simulated trials."""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import polars as pl
import pytest
from scipy.stats import beta
from test_maps import BEST, real_table, synthetic_table

from piflog.analysis.agreement import analyze_real
from piflog.analysis.kde import kde2d
from piflog.analysis.maps import (
    SearchBox,
    cell_maps,
    clopper_pearson,
    counts_text,
    design_weights,
    sim_maps,
)
from piflog.analysis.peaks import (
    Peak,
    Undecided,
    find_peaks,
    local_rate,
    range_of_tested_values,
    undecided,
)
from piflog.analysis.run import boundary_warning
from piflog.model import Grid
from piflog.recording.channels import json_schema


def lattice_ripple(h: float, step: float) -> float:
    """Relative amplitude of a Gaussian kernel (std h) summed over a lattice of spacing step:
    2 sum_k exp(-2 pi^2 k^2 (h / step)^2) (Poisson summation)."""
    return float(2 * sum(np.exp(-2 * np.pi**2 * k**2 * (h / step) ** 2) for k in range(1, 6)))


def test_on_the_uniform_design_the_regression_is_the_papers_kde_up_to_a_constant() -> None:
    table = synthetic_table()
    box = SearchBox.from_values(table["x_mm"], table["phi_deg"])
    maps = sim_maps(table, box)
    reg = maps.success
    assert reg.values is not None and reg.numerator is not None and reg.denominator is not None
    points = table.select("x_mm", "phi_deg").to_numpy().astype(float)
    y = table["success"].to_numpy().astype(float)
    paper = kde2d(points, y, limits=box.limits, exact=True)  # the paper's KDE, unbinned
    # the same bandwidth rule on the same sample: the design weights are all 1
    np.testing.assert_array_equal(design_weights(points, box), np.ones(len(y)))
    assert reg.bandwidth.kde is not None
    assert reg.bandwidth.kde.bandwidth == paper.bandwidth
    np.testing.assert_allclose(reg.numerator.density, paper.density, rtol=0, atol=1e-12)
    # the smoothed trials are flat up to the kernel's lattice ripple (Poisson summation)
    ripple = sum(lattice_ripple(h, s) for h, s in zip(paper.bandwidth, box.steps, strict=True))
    assert 1e-6 < ripple < 1e-3  # the kernels are 0.7 x-steps and 2.8 phi-steps wide
    den = reg.denominator.density
    assert np.abs(den / den.mean() - 1).max() <= ripple * 1.001
    # so the map is the KDE times a constant, to that precision, where there is mass
    where = paper.density > 1e-3 * paper.density.max()
    ratio = reg.values[where] / paper.density[where]
    assert np.abs(ratio / ratio.mean() - 1).max() <= 2.001 * ripple
    # and the values are probabilities (the 98 % bump, smoothed by the kernel, peaks lower)
    assert float(reg.values.min()) >= 0.0 and 0.7 < float(reg.values.max()) <= 1.0


def uneven_table(seed: int, poor: tuple[float, float] = (5.0, -30.0)) -> pl.DataFrame:
    """The paper sweep (5 trials a cell, Bernoulli outcomes of an 80 % bump at BEST) plus 150
    re-test trials at one poor set, 10 % of which succeed."""
    rng = np.random.default_rng(seed)
    rows = []
    for x in Grid.paper().x_mm:
        for phi in Grid.paper().phi_deg:
            p = 0.8 * np.exp(-(((x - BEST[0]) / 8) ** 2) - ((phi - BEST[1]) / 10) ** 2)
            for _ in range(5):
                rows.append((x, phi, bool(rng.random() < p), 150 * (1 - p)))
    rows += [(*poor, bool(rng.random() < 0.1), 135.0) for _ in range(150)]
    return pl.DataFrame(
        rows, schema=["x_mm", "phi_deg", "success", "max_contact_force_n"], orient="row"
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_heavy_sampling_at_a_poor_set_does_not_pull_the_best_set_there(seed: int) -> None:
    table = uneven_table(seed)
    box = SearchBox.from_values(table["x_mm"], table["phi_deg"])
    points = table.select("x_mm", "phi_deg").to_numpy().astype(float)
    success = table["success"].to_numpy().astype(float)
    # the paper's success KDE counts successes: its maximum moves to the re-tested set
    paper = kde2d(points, success, limits=box.limits)
    i, j = np.unravel_index(paper.density.argmax(), paper.density.shape)
    assert abs(paper.x[i] - 5.0) < 1 and abs(paper.y[j] + 30.0) < 1
    maps = sim_maps(table, box)
    (best, *_) = find_peaks(maps.product, maps.x, maps.y, maps.cells)
    assert abs(best.x_mm - BEST[0]) <= 2.5 and abs(best.phi_deg - BEST[1]) <= 2.0
    # the success map reads the poor set at its own rate, not at its number of successes
    assert maps.success.values is not None
    at_poor = maps.success.values[np.abs(maps.x - 5).argmin(), np.abs(maps.y + 30).argmin()]
    assert at_poor < 0.2
    # the bandwidth comes from the design-corrected sample: kernels wider than half a cell
    assert maps.success.bandwidth.kde is not None
    assert min(np.array(maps.success.bandwidth.kde.bandwidth) / box.steps) > 0.5


def test_clopper_pearson_intervals_per_cell() -> None:
    s, n = np.array([5, 0, 3, 0]), np.array([5, 5, 10, 0])
    lower, upper = clopper_pearson(s, n)
    assert lower[0] == pytest.approx(0.025 ** (1 / 5)) and upper[0] == 1.0  # 0.478..1
    assert lower[1] == 0.0 and upper[1] == pytest.approx(1 - 0.025 ** (1 / 5))
    assert lower[2] == pytest.approx(beta.ppf(0.025, 3, 8)) and upper[2] == pytest.approx(
        beta.ppf(0.975, 4, 7)
    )
    assert (lower[3], upper[3]) == (0.0, 1.0)  # no trial: nothing known
    table = synthetic_table()
    cells = cell_maps(table, SearchBox.from_values(table["x_mm"], table["phi_deg"]))
    a, b = cells.box.nearest_cell(5.0, 4.0)
    cell = cells.at_cell(a, b)
    assert (cell["trials"], cell["successes"]) == (5, 5)
    assert counts_text(cell) == "5/5, 95 % CI 0.48-1.00 (Clopper-Pearson)"


def edge_table() -> pl.DataFrame:
    """The coarse grid (phi -44..44 step 8) on a landscape whose optimum, phi = -60, lies
    beyond the tested phi range."""
    rows = []
    for x in Grid.coarse().x_mm:
        for phi in Grid.coarse().phi_deg:
            p = 0.95 * np.exp(-((x / 15) ** 2) - ((phi + 60) / 25) ** 2)
            for rep in range(5):
                rows.append((x, phi, rep < round(5 * p), 150 * (1 - p)))
    return pl.DataFrame(
        rows, schema=["x_mm", "phi_deg", "success", "max_contact_force_n"], orient="row"
    )


def test_the_best_set_stays_inside_the_tested_range_and_says_when_it_is_on_its_edge() -> None:
    table = edge_table()
    box = SearchBox.from_values(table["x_mm"], table["phi_deg"])
    assert box.limits[1] == (-48.0, 48.0)  # the map spans the padded box
    maps = sim_maps(table, box)
    _, j = np.unravel_index(maps.product.argmax(), maps.product.shape)
    assert maps.y[j] < -44  # the map's own maximum lies in the padding, outside the range
    tested = range_of_tested_values(maps.cells)
    assert tested == ((-30.0, 30.0), (-44.0, 44.0))
    best, *others = find_peaks(maps.product, maps.x, maps.y, maps.cells, within=tested)
    assert -44.0 <= best.phi_deg < -43.5 and abs(best.x_mm) <= 2.5
    assert best.on_boundary and not any(p.on_boundary for p in others if p.phi_deg > -40)
    text = boundary_warning(best, tested)
    assert "on the edge of the tested range (x -30..30 mm, phi -44..44 deg)" in text
    # an optimum inside the range is not on the boundary
    inner = synthetic_table()
    inner_maps = sim_maps(inner, SearchBox.from_values(inner["x_mm"], inner["phi_deg"]))
    (top, *_) = find_peaks(inner_maps.product, inner_maps.x, inner_maps.y, inner_maps.cells)
    assert not top.on_boundary


def test_a_chain_of_fallbacks_is_one_consistent_message() -> None:
    # successes at two far cells only: with N = 10 samples the fixed point's root resolves
    # single cells; with N = 2 distinct sets it has no root, so the Scott rule decides
    table = synthetic_table()
    two = ((pl.col("x_mm") == 5.0) & (pl.col("phi_deg") == 4.0)) | (
        (pl.col("x_mm") == -20.0) & (pl.col("phi_deg") == -30.0)
    )
    table = table.with_columns(two.alias("success"))
    maps = sim_maps(table, SearchBox.from_values(table["x_mm"], table["phi_deg"]))
    (message,) = [f for f in maps.fallbacks if f.startswith("success map")]
    # the sample size counted in trials first, then the weights' sum the fixed point used
    trials = table.height
    assert message.startswith(
        f"success map: with {trials} trials (weights summing to N = 10) the diffusion fixed "
        "point gave"
    )
    assert "chosen again with N = 2 distinct sets" in message
    assert message.endswith(
        "the diffusion fixed point had no solution, so the normal-reference (Scott) rule gave "
        f"{maps.success.bandwidth.kde.bandwidth[0]:.3g} mm x "  # type: ignore[union-attr]
        f"{maps.success.bandwidth.kde.bandwidth[1]:.3g} deg"  # type: ignore[union-attr]
    )
    assert not [w for w in maps.warnings if w.startswith("success map")]


def test_the_real_label_bandwidth_does_not_depend_on_the_simulated_box() -> None:
    sets = [(3.5, 5.0, 5), (-10.0, -30.0, 4), (10.0, -30.0, 1), (-15.0, 20.0, 0), (5.0, 25.0, 3)]
    real = real_table(sets)
    own = SearchBox.from_values(real["x_mm"], real["phi_deg"])
    sim_box = SearchBox.from_values(Grid.paper().x_mm, Grid.paper().phi_deg)
    alone = analyze_real(real, own, grid_size=128, sim_at=None)
    beside = analyze_real(real, sim_box, grid_size=128, sim_at=None)
    for name in ("real_labels", "real_labels_blind", "real_labels_not_blind"):
        assert beside.kdes[name].bandwidth == alone.kdes[name].bandwidth
        assert beside.kdes[name].limits == sim_box.limits  # drawn over the analysis box
    assert alone.fallbacks == beside.fallbacks


def two_peak_table(second_height: float, reps: int = 5) -> pl.DataFrame:
    """The paper grid with two bumps of success, 0.9 high at (3.5, 5) and ``second_height``
    at (-10, -30), of one shape; round(reps * p) of each cell's trials succeed."""
    rows = []
    for x in Grid.paper().x_mm:
        for phi in Grid.paper().phi_deg:
            shape = [np.exp(-(((x - a) / 10) ** 2) - ((phi - b) / 14) ** 2) for a, b in BUMPS]
            p = max(0.9 * shape[0], second_height * shape[1])
            for rep in range(1, reps + 1):
                rows.append((x, phi, rep <= round(reps * p), 180.0 * (1 - p) + rep))
    return pl.DataFrame(
        rows, schema=["x_mm", "phi_deg", "success", "max_contact_force_n"], orient="row"
    )


BUMPS = [(3.5, 5.0), (-10.0, -30.0)]


def test_a_local_rate_counts_the_trials_the_kernel_reaches() -> None:
    table = synthetic_table()
    cells = cell_maps(table, SearchBox.from_values(table["x_mm"], table["phi_deg"]))
    wide = local_rate(cells, (1e4, 1e4), 0.0, 0.0)  # every trial alike: the plain rate, N
    assert wide.rate == pytest.approx(table["success"].mean(), rel=1e-4)
    assert wide.trials == pytest.approx(table.height, rel=1e-4)
    narrow = local_rate(cells, (1e-2, 1e-2), 5.0, 4.0)  # one cell: its own 5 trials
    own = table.filter((pl.col("x_mm") == 5.0) & (pl.col("phi_deg") == 4.0))
    assert narrow.rate == pytest.approx(own["success"].mean())
    assert narrow.trials == pytest.approx(5.0)


def two_peak_verdict(second_height: float) -> tuple[list[Peak], Undecided | None]:
    """The analysis' peaks of :func:`two_peak_table` and whether they are undecided."""
    table = two_peak_table(second_height)
    maps = sim_maps(table, SearchBox.from_values(table["x_mm"], table["phi_deg"]))
    peaks = find_peaks(maps.product, maps.x, maps.y, maps.cells)
    return peaks, undecided(peaks, maps)


def test_two_peaks_the_trials_do_not_tell_apart_are_said_to_be_undecided() -> None:
    peaks, tie = two_peak_verdict(0.9)  # two equal bumps: 5 trials a cell cannot rank them
    assert isinstance(tie, Undecided)
    assert (tie.best.x_mm, tie.best.phi_deg) == (peaks[0].x_mm, peaks[0].phi_deg)
    assert abs(tie.best.rate - tie.runner_up.rate) < tie.margin
    assert "are not told apart in success by these trials" in tie.text()
    # as summary.json writes it, valid against the schema's "undecided"
    summary = json_schema("AnalysisSummary")
    schema = {"$defs": summary["$defs"], **summary["properties"]["undecided"]}
    jsonschema.validate(json.loads(json.dumps(tie.to_dict())), schema)
    peaks, tie = two_peak_verdict(0.6)  # a lower second bump is told apart
    assert len(peaks) >= 2 and tie is None


def test_the_cli_says_how_to_tell_undecided_peaks_apart() -> None:
    from types import SimpleNamespace

    from piflog.analysis.session_groups import SessionEntry
    from piflog.cli.analyze import retest_hint

    peaks, tie = two_peak_verdict(0.9)
    hint = retest_hint(SimpleNamespace(undecided=tie, peaks=peaks, sessions=[]))
    assert hint is not None and "piflog learn" in hint
    # a learn folder's trials are learn's already: no advice to let learn spend them
    learn = SessionEntry("s1", "learn", None, 100, 1, ("learn/shard-000.mcap",))
    told = retest_hint(SimpleNamespace(undecided=tie, peaks=peaks, sessions=[learn]))
    assert told is not None and "--reps 100" in told and "piflog learn" not in told
    spec = hint.split("--grid '")[1].split("'")[0]  # a grid the command accepts, with both
    grid = Grid.parse(spec)
    for p in peaks[:2]:
        assert p.cell["x_mm"] in grid.x_mm and p.cell["phi_deg"] in grid.phi_deg
    assert retest_hint(SimpleNamespace(undecided=None, peaks=peaks, sessions=[])) is None
