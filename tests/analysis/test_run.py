"""`piflog analyze` end to end on recordings made here through the Recorder API: the .rrd is
read back with Rerun's own reader, summary.json validates against its schema, the parquet has
one row per trial, and bad input leaves nothing half-written."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import polars as pl
import pytest
from rerun.chunk import RrdReader
from synthetic_sweep import BEST, SECOND, write_real_session, write_sim_sweep

from piflog.cli.main import main
from piflog.model import Grid
from piflog.recording.trialsummary import TRIAL_SCHEMA

SCHEMA = json.loads((Path(__file__).parents[2] / "schemas" / "AnalysisSummary.json").read_text())
GRID = Grid.parse("x=-20:15:5,phi=-44:24:4")  # 8 x 18 cells, both success regions inside
REAL_SETS = [(3.5, 5.0, 5), (-10.0, -30.0, 4), (10.0, -30.0, 1), (-15.0, 20.0, 0)]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("logs")
    write_sim_sweep(folder / "sim.mcap", GRID, reps=3, poses_per_trial=11)
    write_real_session(folder / "real.mcap", REAL_SETS, reps=3, poses_per_trial=11)
    write_real_session(
        folder / "blind.mcap", REAL_SETS, reps=3, blind=True, poses_per_trial=11, seed=5
    )
    return folder


def entities(rrd: Path) -> dict[str, list[str]]:
    """Entity path -> component columns, from Rerun's own reader."""
    out: dict[str, list[str]] = {}
    for chunk in RrdReader(rrd).stream().to_chunks():
        batch = chunk.to_record_batch()
        cols = [name for name in batch.schema.names if ":" in name]
        out.setdefault(str(chunk.entity_path), []).extend(cols)
    return out


def view_names(rrd: Path) -> set[str]:
    """The display names of the views in the file's blueprint (its own store)."""
    reader = RrdReader(rrd)
    (blueprint,) = reader.blueprints()
    names: set[str] = set()
    for chunk in reader.stream(store=blueprint).to_chunks():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:display_name" in batch.schema.names:
            for value in batch.column("ViewBlueprint:display_name").to_pylist():
                names.update(value or [])
    return names


def test_analyze_mixed_sim_and_real(recordings: Path, run_cli) -> None:
    r = run_cli("analyze", str(recordings))
    assert r.returncode == 0, r.stderr
    out = recordings / "analysis"
    # the table of the best set and the peaks, with counts and intervals, not bare rates
    assert "best set and peaks" in r.stdout and "Spearman" in r.stdout
    assert "3/3, 95 % CI 0.29-1.00 (Clopper-Pearson)" in r.stdout.replace("\n", " ")

    summary = json.loads((out / "summary.json").read_text())
    jsonschema.validate(summary, SCHEMA)
    best, second = summary["peaks"][0], summary["peaks"][1]
    assert summary["best"] == best
    # within a grid step (5 mm, 4 deg) of the known optimum and of the second region
    assert abs(best["x_mm"] - BEST[0]) <= 5 and abs(best["phi_deg"] - BEST[1]) <= 4
    assert abs(second["x_mm"] - SECOND[0]) <= 5 and abs(second["phi_deg"] - SECOND[1]) <= 4
    assert best["cell"]["trials"] == 3 and best["cell"]["success_rate"] == 1.0
    assert best["cell"]["successes"] == 3 and best["cell"]["upper_bound"] == 1.0
    assert best["cell"]["lower_bound"] == pytest.approx(0.025 ** (1 / 3))
    assert best["on_boundary"] is False
    assert summary["method"]["success"] == summary["method"]["force_score"] == "kernel_regression"
    assert summary["method"]["real_labels"] == "kde"
    assert summary["intervals"]["kind"] == "clopper_pearson"
    assert summary["tested_range"] == {"x_mm": [-20, 15], "phi_deg": [-44, 24]}
    cells = pl.read_parquet(out / "cells.parquet")
    assert cells.height == len(GRID) and cells["trials"].to_list() == [3] * len(GRID)
    row = cells.filter(
        (pl.col("x_mm") == best["cell"]["x_mm"]) & (pl.col("phi_deg") == best["cell"]["phi_deg"])
    ).row(0, named=True)
    assert row["successes"] == 3 and row["lower_bound"] == best["cell"]["lower_bound"]
    assert 0 < row["success_map"] <= 1 and row["product"] > 0.5
    counts = summary["counts"]
    assert counts["sim_trials"] == len(GRID) * 3 and counts["real_trials"] == 2 * 4 * 3
    assert counts["cells"] == len(GRID) and counts["real_sets"] == 4
    assert summary["limits"]["x_mm"] == [-22.5, 17.5] and summary["limits"]["phi_deg"] == [-46, 26]
    assert set(summary["bandwidth"]) >= {"success", "force_score", "real_labels"}
    assert {"real_labels_blind", "real_labels_not_blind"} <= set(summary["kde"])
    agreement = summary["agreement"]
    assert agreement["all"]["n_sets"] == 4 and agreement["all"]["rho"] > 0.5
    assert agreement["blind"]["n_sets"] == 4 and agreement["not_blind"]["n_sets"] == 4
    # 4 sets: the p-value is exact, and no rho of 4 sets can reach p < 0.05 (a caution says so)
    assert agreement["all"]["p_method"] == "exact" and agreement["all"]["p_value"] >= 1 / 12
    assert "fewer than 5" in agreement["all"]["caution"]
    line = next(s for s in r.stdout.splitlines() if s.startswith("sim vs real"))
    assert f"over 4 sets (p = {agreement['all']['p_value']:.2g}, exact)" in line
    assert "caution: only 4 tested sets" in line
    for real_set in summary["real_sets"]:  # the histogram of d, named as one
        assert len(real_set["d_counts"]) == 6 and sum(real_set["d_counts"]) == real_set["trials"]
    disp = summary["displacement"]
    assert disp["sources"] == {"ground_truth": len(GRID) * 3, "detections": 24}
    assert "millimetre" in disp["tracking_note"]

    trials = pl.read_parquet(out / "trials.parquet")
    assert trials.height == counts["trials"] == len(GRID) * 3 + 24
    assert trials.columns == list(TRIAL_SCHEMA)
    assert trials.select("file", "trial").unique().height == trials.height

    for name in (
        "map_success_rate",
        "map_mean_force",
        "kde_success",
        "kde_force_score",
        "combined_product",
        "combined_sum",
        "kde_real_labels",
    ):
        assert (out / f"{name}.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    found = entities(out / "analysis.rrd")
    for path in (
        "/maps/success_rate",
        "/maps/mean_force_n",
        "/kde/success",
        "/kde/force_score",
        "/combined/product",
        "/combined/sum",
        "/real/real_labels",
    ):
        assert "DepthImage:buffer" in found[path], path
    assert "Points2D:positions" in found["/combined/product/peaks"]
    assert "Points2D:labels" in found["/combined/product/peaks"]
    assert "Points2D:positions" in found["/kde/success/samples"]
    assert "Points2D:positions" in found["/real/real_labels/sets"]
    assert "TextDocument:text" in found["/summary"]
    # files in name order: f0 blind.mcap, f1 real.mcap, f2 sim.mcap; trial 1 of each at its set
    assert "Scalars:scalars" in found["/displacement/translation_mm/real_x3.5_phi5/f1_t1"]
    assert "Scalars:scalars" in found["/displacement/rotation_deg/real_x3.5_phi5_blind/f0_t1"]
    assert "Scalars:scalars" in found["/displacement/translation_mm/sim_x-20_phi-44/f2_t1"]
    views = view_names(out / "analysis.rrd")
    for name in (
        "success rate per cell",
        "success KDE",
        "force-score KDE",
        "summary",
        "combined: product (decision)",
        "combined: normalised sum",
        "real labels",
        "real labels blind",
        "all trials · |p| change [mm]",
        "real_x3.5_phi5 · |p| change [mm]",
    ):
        assert name in views, name
    curves = [p for p in found if p.startswith("/displacement/translation_mm/")]
    assert len(curves) == counts["trials"]  # one curve per trial, below its set
    assert any(p.startswith("/displacement/peak_histogram_mm/real_x10_phi-30") for p in found)


def test_rerun_replaces_an_earlier_analysis_as_a_whole(recordings: Path) -> None:
    out = recordings.parent / "out-replace"
    assert main(["analyze", str(recordings / "sim.mcap"), "-o", str(out)]) == 0
    (out / "stray.txt").write_text("from the earlier run")
    assert main(["analyze", str(recordings / "sim.mcap"), "-o", str(out), "--no-displacement"]) == 0
    assert not (out / "stray.txt").exists()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["displacement"] is None and summary["agreement"] is None
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".out-replace")]


def test_replacing_an_analysis_made_from_other_inputs_says_so(
    recordings: Path, run_cli, tmp_path: Path
) -> None:
    out = tmp_path / "analysis"
    sim, real = str(recordings / "sim.mcap"), str(recordings / "real.mcap")
    assert run_cli("analyze", sim, "-o", str(out)).returncode == 0
    again = run_cli("analyze", sim, "-o", str(out), "--no-displacement")
    assert again.returncode == 0 and "replaced" not in again.stderr  # the same inputs
    mixed = run_cli("analyze", sim, real, "-o", str(out), "--no-displacement")
    assert mixed.returncode == 0, mixed.stderr
    assert (
        f"{out}: replaced the earlier analysis there, made from other inputs (sim.mcap; now "
        "real.mcap, sim.mcap)" in mixed.stderr.replace("\n", "")
    )
    assert json.loads((out / "summary.json").read_text())["inputs"] == [sim, real]


def test_spearman_p_is_exact_for_few_sets() -> None:
    import numpy as np

    from piflog.analysis.agreement import spearman

    ranks = np.arange(1.0, 6.0)
    # a perfect ranking of n sets has the exact two-sided p = 2 / n!
    for n, p in ((3, 1 / 3), (4, 1 / 12), (5, 1 / 60)):
        entry = spearman(ranks[:n], ranks[:n] ** 2)
        assert entry["rho"] == pytest.approx(1.0) and entry["p_value"] == pytest.approx(p)
        assert (entry["caution"] is None) == (n >= 5)
    # one swap in five: rho 0.9; 10 of the 120 pairings are at least as far from 0 (both signs)
    assert spearman(ranks, ranks[[0, 1, 2, 4, 3]])["p_value"] == pytest.approx(10 / 120)
    many = spearman(np.arange(12.0), np.arange(12.0) ** 3)
    assert many["p_method"] == "t approximation" and many["caution"] is None


def test_default_outdir_beside_a_file(tmp_path: Path) -> None:
    sim = tmp_path / "one.mcap"
    write_sim_sweep(sim, Grid.parse("x=0|5,phi=0|4"), reps=2, poses_per_trial=0)
    assert main(["analyze", str(sim)]) == 0
    assert (tmp_path / "one.analysis" / "summary.json").exists()


def test_refuses_a_folder_that_is_not_an_analysis(recordings: Path, capsys, tmp_path: Path) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    code = main(["analyze", str(recordings / "sim.mcap"), "-o", str(mine)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and "not a piflog analysis folder" in err
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]


def test_no_complete_trial_exits_2_and_writes_nothing(run_cli, tmp_path: Path) -> None:
    from piflog.model import ActionParams
    from piflog.recording import Recorder, SessionInfo

    path = tmp_path / "empty.mcap"
    with Recorder(path, SessionInfo(source="sim")) as rec, rec.trial(ActionParams(0, 0)):
        pass  # begun, never given an outcome
    r = run_cli("analyze", str(path))
    assert r.returncode == 2
    assert "no complete trial" in r.stderr and r.stderr.count("\n") == 1
    assert "Traceback" not in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.mcap"]


def test_real_session_without_labels_exits_2(recordings: Path, capsys, tmp_path: Path) -> None:
    path = tmp_path / "unlabelled.mcap"
    write_real_session(path, REAL_SETS[:2], reps=2, labelled=False, poses_per_trial=0)
    code = main(["analyze", str(recordings / "sim.mcap"), str(path), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "has no labelled trial" in err and "piflog label" in err
    assert not (tmp_path / "out").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def test_real_only_input_has_no_best_and_no_agreement(recordings: Path, tmp_path: Path) -> None:
    out = tmp_path / "real-only"
    assert main(["analyze", str(recordings / "real.mcap"), "-o", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    jsonschema.validate(summary, SCHEMA)
    assert summary["best"] is None and summary["peaks"] == [] and summary["agreement"] is None
    assert summary["counts"]["real_sets"] == 4 and summary["kde"]["real_labels"] is not None
    assert (out / "kde_real_labels.png").exists() and not (out / "combined_product.png").exists()
    assert pl.read_parquet(out / "trials.parquet").height == 12


def test_a_best_set_on_the_edge_of_the_grid_warns_and_says_how_to_widen_it(
    run_cli, tmp_path: Path
) -> None:
    path = tmp_path / "edge.mcap"
    # the optimum (3.5 mm, 5 deg) lies beyond the tested x range -20..0
    write_sim_sweep(path, Grid.parse("x=-20:0:5,phi=-20:24:4"), reps=3, poses_per_trial=0)
    r = run_cli("analyze", str(path), "--no-displacement")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "edge.analysis" / "summary.json").read_text())
    best = summary["best"]
    assert best["on_boundary"] and -0.5 < best["x_mm"] <= 0.0
    lines = r.stderr.splitlines()
    assert any("is on the edge of the tested range (x -20..0 mm" in w for w in lines)
    (hint,) = [w for w in lines if "widen the grid" in w]
    assert "--grid x=START:STOP:STEP,phi=START:STOP:STEP" in hint
    assert hint.endswith("piflog record sim --grid x=-20:20:5,phi=-20:24:4")
