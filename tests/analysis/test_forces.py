"""`piflog analyze` on real trials with a measured wrench: per-set peak-force statistics, the
real force map beside the simulated one, their agreement per set, and M3 displacement beside
the measured force per trial. Recordings written through the Recorder and the sessions' own
wrench writer; summary.json checked against its schema, the .rrd read back."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import polars as pl
import pytest
from rerun.chunk import RrdReader
from rrd_helpers import column, rrd_chunks
from synthetic_sweep import write_real_session, write_sim_sweep

from piflog.analysis.run import analyze
from piflog.model import Grid
from piflog.recording import open_dataset

SCHEMA = json.loads((Path(__file__).parents[2] / "schemas" / "AnalysisSummary.json").read_text())
GRID = Grid.parse("x=-20:15:5,phi=-44:24:4")
REAL_SETS = [(3.5, 5.0, 5), (-10.0, -30.0, 4), (10.0, -30.0, 1), (-15.0, 20.0, 0), (0, -10, 2)]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("forces")
    write_sim_sweep(folder / "sim.mcap", GRID, reps=3, poses_per_trial=11)
    write_real_session(folder / "real.mcap", REAL_SETS, reps=4, poses_per_trial=11, wrench=True)
    return folder


def test_measured_forces_against_the_simulation(recordings: Path, run_cli) -> None:
    r = run_cli("analyze", str(recordings))
    assert r.returncode == 0, r.stderr
    assert (
        "measured forces: 20 real trials in 5 sets; measured vs simulated force per set: "
        "Spearman rho = 0.900 over 5 sets" in r.stdout.replace("\n", " ")
    ), r.stdout
    out = recordings / "analysis"
    summary = json.loads((out / "summary.json").read_text())
    jsonschema.validate(summary, SCHEMA)
    forces = summary["forces"]
    assert forces["column"] == "max_contact_force_n" and forces["trials"] == 20
    table = open_dataset(recordings / "real.mcap").trials()
    sim = open_dataset(recordings / "sim.mcap").trials()
    for s in forces["sets"]:
        part = table.filter((pl.col("x_mm") == s["x_mm"]) & (pl.col("phi_deg") == s["phi_deg"]))
        f = part["max_contact_force_n"].to_numpy()
        assert s["trials"] == 4 and s["mean_n"] == pytest.approx(f.mean())
        assert s["max_n"] == pytest.approx(f.max()) and s["median_n"] == pytest.approx(np.median(f))
        assert s["std_n"] == pytest.approx(f.std(ddof=1)) and s["over_limit"] == int(
            (f > 150).sum()
        )
        # the simulated force map at the set: the Nadaraya-Watson mean of the simulated peaks
        # with a Gaussian of the reported kernel (computed here directly; away from the box's
        # reflecting edges, where the two agree)
        if s["phi_deg"] <= 5:
            h = forces["maps"]["sim"]["bandwidth"]
            w = np.exp(
                -0.5 * ((sim["x_mm"].to_numpy() - s["x_mm"]) / h["x_mm"]) ** 2
                - 0.5 * ((sim["phi_deg"].to_numpy() - s["phi_deg"]) / h["phi_deg"]) ** 2
            )
            direct = float((w * sim["max_contact_force_n"].to_numpy()).sum() / w.sum())
            assert s["sim_n"] == pytest.approx(direct, abs=2.0)
    # measured = 0.9 x simulated + noise: the per-set ranks agree (the two failing sets, both
    # near 160 N measured, swap under the noise: rho 0.9 of 5 sets)
    agreement = forces["agreement"]["all"]
    assert agreement["n_sets"] == 5 and agreement["rho"] >= 0.9 - 1e-9
    # exact p of 5 sets: 10 of the 120 pairings rank as far from 0 as rho 0.9 (scipy's t
    # approximation said 0.037 here); a perfect ranking would have 2/120
    assert agreement["p_method"] == "exact" and agreement["caution"] is None
    assert agreement["p_value"] == pytest.approx(10 / 120 if agreement["rho"] < 1 else 2 / 120)
    assert forces["agreement"]["blind"] is None
    # failed sets press harder and move the crate more: displacement tracks the force
    disp = forces["displacement_vs_force"]["translation"]
    assert disp["n_trials"] == 20 and disp["rho"] > 0.6 and disp["p_value"] < 0.01
    assert forces["maps"]["real"]["bandwidth"]["x_mm"] > 0
    assert forces["maps"]["sim"]["method"] == "kernel_regression"
    # the files: per-set and per-trial tables, two PNG maps, the rrd's forces tab
    trials = pl.read_parquet(out / "forces_trials.parquet")
    assert trials.height == 20 and trials["peak_mm"].null_count() == 0
    assert pl.read_parquet(out / "forces_sets.parquet").height == 5
    assert (out / "map_force_real.png").stat().st_size > 1000
    assert (out / "map_force_sim.png").stat().st_size > 1000
    entities = {str(c.entity_path) for c in RrdReader(out / "analysis.rrd").stream().to_chunks()}
    assert {"/forces/real_map_n", "/forces/sim_map_n", "/forces/displacement_vs_force"} <= entities
    text = column(rrd_chunks(out / "analysis.rrd"), "/summary", "TextDocument:text")[0][0]
    assert "## Measured forces" in text
    assert "measured vs simulated per set: Spearman rho = 0.900 over 5 sets" in text


def test_real_force_map_follows_the_measurement_alone(recordings: Path) -> None:
    """Without simulated trials: the measured map and statistics, nothing to agree with; the
    same real map (kernel from the real trials alone) as beside the sweep."""
    alone = analyze(open_dataset(recordings / "real.mcap"))
    both = analyze(open_dataset(recordings))
    assert alone.forces is not None and both.forces is not None
    assert alone.forces.agreement is None and alone.forces.sim_map is None
    assert any("not compared" in w for w in alone.warnings)
    a, b = alone.forces.real_bandwidth, both.forces.real_bandwidth
    assert a is not None and b is not None and a.kde is not None and b.kde is not None
    assert a.kde.bandwidth == pytest.approx(b.kde.bandwidth)
    assert alone.forces.real_map is not None
    # kernel regression of forces: values within the measured range
    measured = alone.forces.trials["max_contact_force_n"].to_numpy()
    assert alone.forces.real_map.max() <= measured.max() + 1e-9
    assert alone.forces.real_map.max() > 0.5 * measured.max()


def test_sessions_without_a_wrench_have_no_forces(tmp_path: Path) -> None:
    write_real_session(tmp_path / "r.mcap", REAL_SETS[:3], reps=2, poses_per_trial=11)
    result = analyze(open_dataset(tmp_path / "r.mcap"))
    assert result.forces is None
