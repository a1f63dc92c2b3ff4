"""The simulator and the robot side by side per set, in `piflog analyze`: a simulated sweep with
known cell counts, real sessions recorded by `piflog record real` from rendered ArUco frames
with a labels CSV (one of them blind), and a small `piflog learn` run analysed as a folder."""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import jsonschema
import numpy as np
import pytest
from rrd_helpers import column, rrd_chunks
from scipy.stats import binomtest
from synthetic_markers import default_intrinsics, random_scene, render
from synthetic_sweep import success_probability, write_sim_sweep
from test_run import view_names

from piflog.analysis.run import analyze
from piflog.cli.main import main
from piflog.model import Grid, OutcomeLabel
from piflog.recording import open_dataset
from piflog.scene import MarkerConfig
from piflog.vision.calibration import write_ros_yaml

SCHEMA = json.loads((Path(__file__).parents[2] / "schemas" / "AnalysisSummary.json").read_text())
GRID = Grid.parse("x=-20:15:5,phi=-44:20:8")  # 8 x 9 cells, holds [5, 4] and [-20, 20]
SIM_REPS = 10
# (x_mm, phi_deg, labels d of its trials): [5, 4] is where the simulator succeeds (10/10) and
# the robot mostly does; [-20, 20] where the simulator fails (0/10) and the robot succeeds;
# [3.5, 5] lies between cells: the simulator's side there is its nearest tested cell, [5, 4]
PLAN = [(5.0, 4.0, (5, 5, 3, 0)), (-20.0, 20.0, (5, 2, 4, 5)), (3.5, 5.0, (5,))]
BLIND_PLAN = [(5.0, 4.0, (0, 1, 0, 0))]  # blind: the robot fails where the simulator succeeds
FRAMES_PER_TRIAL = 2
FIELDS = ["x_mm", "phi_deg", "blind", "trials", "successes", "lower_bound", "upper_bound",
          "mean_d", "sim_success", "sim_lower", "sim_upper", "disagree"]  # fmt: skip


def exact_interval(successes: int, trials: int) -> tuple[float, float]:
    """The 95 % Clopper-Pearson interval, computed by scipy's own binomial test."""
    ci = binomtest(successes, trials).proportion_ci(0.95, method="exact")
    return float(ci.low), float(ci.high)


def record_real(
    folder: Path, inputs: Path, name: str, plan: Sequence[tuple[float, float, tuple[int, ...]]]
) -> Path:
    """`piflog record real` over the rendered frames, the trials labelled from a CSV."""
    (folder / f"{name}.plan.csv").write_text(
        "x_mm,phi_deg,trials\n" + "".join(f"{x:g},{p:g},{len(d)}\n" for x, p, d in plan)
    )
    labels = [d for _, _, ds in plan for d in ds]
    (folder / f"{name}.labels.csv").write_text(
        "trial,d,note\n" + "".join(f"{i},{d},\n" for i, d in enumerate(labels, 1))
    )
    out = folder / f"{name}.mcap"
    code = main(
        [
            "record", "real", "--source", str(inputs / "frames"),
            "--calib", str(inputs / "camera.yaml"), "--markers", str(inputs / "markers.yaml"),
            "--plan", str(folder / f"{name}.plan.csv"), "--labels",
            str(folder / f"{name}.labels.csv"), "--no-prompt", "--frames-per-trial",
            str(FRAMES_PER_TRIAL), "--fast", "-o", str(out),
            *(["--blind"] if name == "blind" else []),
        ]
    )  # fmt: skip
    assert code == 0
    return out


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> Path:
    inputs = tmp_path_factory.mktemp("inputs")
    k = default_intrinsics()
    config = MarkerConfig()
    (inputs / "frames").mkdir()
    rng = np.random.default_rng(11)
    distinct = [render(k, random_scene(rng, k, [1, 2, 3]), config, supersample=2) for _ in range(3)]
    trials = max(sum(len(d) for _, _, d in plan) for plan in (PLAN, BLIND_PLAN))
    for i in range(trials * FRAMES_PER_TRIAL):
        cv2.imwrite(str(inputs / "frames" / f"f{i:03d}.jpg"), distinct[i % len(distinct)])
    write_ros_yaml(k, inputs / "camera.yaml")
    config.write(inputs / "markers.yaml")
    folder = tmp_path_factory.mktemp("logs")
    write_sim_sweep(folder / "sim.mcap", GRID, reps=SIM_REPS, poses_per_trial=0)
    record_real(folder, inputs, "real", PLAN)
    record_real(folder, inputs, "blind", BLIND_PLAN)
    return folder


def test_per_set_counts_intervals_and_disagreement(recordings: Path) -> None:
    files = sorted(recordings.glob("*.mcap"))
    result = analyze(open_dataset(files), displacement=False)
    assert result.real is not None
    rows = {(r["x_mm"], r["phi_deg"], r["blind"]): r for r in result.real.beside_sim.to_dicts()}
    assert set(rows) == {(5.0, 4.0, False), (-20.0, 20.0, False), (3.5, 5.0, False),
                         (5.0, 4.0, True)}  # fmt: skip
    for plan, blind in ((PLAN, False), (BLIND_PLAN, True)):
        for x, p, labels in plan:
            row = rows[(x, p, blind)]
            wins = sum(OutcomeLabel(d).is_success for d in labels)  # d 2..5
            assert (row["trials"], row["successes"]) == (len(labels), wins)
            assert (row["lower_bound"], row["upper_bound"]) == pytest.approx(
                exact_interval(wins, len(labels)), abs=1e-9
            )
            cell = (5.0, 4.0) if (x, p) == (3.5, 5.0) else (x, p)
            assert (row["sim_x_mm"], row["sim_phi_deg"]) == cell
            assert row["at_cell"] is (cell == (x, p))
            sim_wins = round(SIM_REPS * float(success_probability(*cell)))
            assert (row["sim_trials"], row["sim_successes"]) == (SIM_REPS, sim_wins)
            assert row["sim_success"] == sim_wins / SIM_REPS
            assert (row["sim_lower"], row["sim_upper"]) == pytest.approx(
                exact_interval(sim_wins, SIM_REPS), abs=1e-9
            )
    # the simulator's 10/10 [0.69, 1] against the robot's 3/4 [0.19, 0.99]: they overlap
    assert rows[(5.0, 4.0, False)]["sim_successes"] == 10
    assert rows[(5.0, 4.0, False)]["disagree"] is False
    # 0/10 [0, 0.31] against 4/4 [0.40, 1], and blind 10/10 against 0/4 [0, 0.60]: apart
    assert rows[(-20.0, 20.0, False)]["sim_successes"] == 0
    assert rows[(-20.0, 20.0, False)]["disagree"] is True
    assert rows[(5.0, 4.0, True)]["disagree"] is True
    # between cells: the nearest tested cell's 10/10 against the robot's 1/1 [0.03, 1], and a
    # note names the cell used
    between = rows[(3.5, 5.0, False)]
    assert between["sim_successes"] == 10 and between["disagree"] is False
    note = "[3.5 mm, 5 deg] is no tested simulated cell; the simulator's side there is the "
    assert any(f"{note}nearest tested cell [5 mm, 4 deg]" in w for w in result.warnings)
    # Spearman stays, with its small-sample caution
    assert result.real.agreement is not None
    assert "fewer than 5" in result.real.agreement["all"]["caution"]


def test_cli_prints_the_table_and_writes_it_to_summary_and_rrd(
    recordings: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "analysis"
    capsys.readouterr()
    assert main(["analyze", str(recordings), "--no-displacement", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "simulator and robot per set" in printed
    marked = [s for s in printed.splitlines() if s.endswith("│ ! │")]
    assert len(marked) == 2 and all("/10" in s for s in marked)
    line = next(s for s in printed.splitlines() if s.startswith("! the simulator and the robot"))
    assert "differ at 2 sets ([-20 mm, 20 deg], [5 mm, 4 deg, blind])" in line
    # and points to the fit, naming the robot's recordings (not the sweep)
    fit_command = line.split("`")[1]
    assert fit_command.startswith("piflog fit ") and "real" in fit_command
    assert "sweep" not in fit_command
    assert "0/10" in printed and "10/10" in printed and "4/4" in printed

    summary = json.loads((out / "summary.json").read_text())
    jsonschema.validate(summary, SCHEMA)
    assert summary["learn"] is None  # not a learn folder
    real = summary["real"]
    assert real["interval"] == "clopper_pearson" and real["confidence"] == 0.95
    assert "tested simulated cell nearest to the set" in real["sim_interval"]
    sets = {(s["x_mm"], s["phi_deg"], s["blind"]): s for s in real["sets"]}
    assert all(list(s) == FIELDS for s in real["sets"])
    far = sets[(-20.0, 20.0, False)]
    assert (far["trials"], far["successes"], far["disagree"]) == (4, 4, True)
    assert (far["lower_bound"], far["upper_bound"]) == pytest.approx(exact_interval(4, 4))
    assert (far["sim_success"], far["sim_lower"]) == (0.0, 0.0)
    assert far["sim_upper"] == pytest.approx(exact_interval(0, 10)[1])
    assert sets[(5.0, 4.0, False)]["disagree"] is False
    between = sets[(3.5, 5.0, False)]
    assert (between["sim_success"], between["disagree"]) == (1.0, False)
    assert "10/10*" in printed and "*: the set is no simulated cell" in printed
    assert summary["real_sets"] and summary["agreement"]["all"]["caution"]  # both kept

    chunks = rrd_chunks(out / "analysis.rrd")
    (table,) = column(chunks, "/real/sim_vs_robot", "TextDocument:text")
    table = table[0] if isinstance(table, list) else table
    assert "| -20 | 20 | no | 4/4 | 0.40-1.00 | 4.0 | 0.00 | 0.00-0.31 | **disagree** |" in table
    assert "| 5 | 4 | no | 3/4 | 0.19-0.99 | 3.2 | 1.00 | 0.69-1.00 |  |" in table
    assert "differ at 2 sets" in table
    assert "simulator and robot per set" in view_names(out / "analysis.rrd")


# --------------------------------------------------------------------------- a learn folder

LEARN_GRID = "x=-5:5:5,phi=-40:-28:4"  # 3 x 4 cells, the tests' tiny learn grid


@pytest.fixture(scope="module")
def learn_folder(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from piflog.learn.config import LearnConfig
    from piflog.learn.run import LearnSession, run_learning

    out = tmp_path_factory.mktemp("learn") / "run"
    session = LearnSession.new(Grid.parse(LEARN_GRID), seed=3, config=LearnConfig(budget=16))
    assert run_learning(session, out, workers=1).finished
    return out


def test_the_learn_result_file_name_is_learns() -> None:
    from piflog.learn.run import RESULT_FILE
    from piflog.outputs.analysis import LEARN_RESULT_FILE

    assert LEARN_RESULT_FILE == RESULT_FILE


def analyze_learn(folder: Path, capsys: pytest.CaptureFixture[str]) -> tuple[str, dict[str, Any]]:
    capsys.readouterr()
    assert main(["analyze", str(folder), "--no-displacement"]) == 0
    printed = capsys.readouterr().out
    summary = json.loads((folder / "analysis" / "summary.json").read_text())
    jsonschema.validate(summary, SCHEMA)
    return printed, summary


def test_analyze_on_a_learn_folder_shows_learns_certificate_beside_its_map(
    learn_folder: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    written = json.loads((learn_folder / "learn.json").read_text())
    chosen = written["best"]
    printed, summary = analyze_learn(learn_folder, capsys)
    learn = summary["learn"]
    assert learn["best"] == chosen and learn["file"] == str(learn_folder / "learn.json")
    assert learn["bound"] == written["bound"] and learn["confidence"] == written["confidence"]
    # this analysis's own cell at learn's set holds every trial learn ran there (with a
    # verification phase: the exploring ones it chose on and the fresh ones it certified on)
    selection = chosen.get("selection") or {"trials": 0, "successes": 0}
    cell = learn["at_learn_best"]["cell"]
    n = chosen["trials"] + selection["trials"]
    s = chosen["successes"] + selection["successes"]
    assert (cell["trials"], cell["successes"]) == (n, s)
    lo, hi = exact_interval(s, n)
    assert (cell["lower_bound"], cell["upper_bound"]) == pytest.approx((lo, hi))
    assert 0 <= learn["at_learn_best"]["success_map"] <= 1
    best_cell = summary["best"]["cell"]
    same = (best_cell["x_mm"], best_cell["phi_deg"]) == (chosen["x_mm"], chosen["phi_deg"])
    assert learn["same_cell"] is same
    assert "anytime-valid" in learn["note"] and "kernel regression" in learn["note"]
    text = " ".join(printed.split())
    assert "learn's certificate beside this analysis:" in text
    where = f"[{chosen['x_mm']:g} mm, {chosen['phi_deg']:g} deg]"
    certified = f"certified 95 % {chosen['lower_bound']:.2f}-{chosen['upper_bound']:.2f}"
    assert f"learn's set {where}:" in text and certified in text
    assert f"this analysis at {where}: cell {s}/{n}, 95 % CI {lo:.2f}-{hi:.2f}" in text
    assert "why they may differ" in text and "Neither is wrong" in text


@pytest.mark.parametrize("shape", ["today", "coming"])
def test_both_learn_json_shapes_are_read(
    shape: str, learn_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / shape
    shutil.copytree(learn_folder, folder, ignore=shutil.ignore_patterns("analysis"))
    written = json.loads((folder / "learn.json").read_text())
    x, phi = written["best"]["x_mm"], written["best"]["phi_deg"]
    best = {"x_mm": x, "phi_deg": phi, "trials": 7, "successes": 6, "success_rate": 6 / 7,
            "lower_bound": 0.31, "upper_bound": 0.99, "mean_force_n": 12.0}  # fmt: skip
    data = {"best": best, "trials_used": 16, "rounds": 2, "stopped": "budget",
            "confidence": 0.95, "bound": "robbins-beta-binomial-mixture", "seed": 3}  # fmt: skip
    if shape == "coming":
        best["selection"] = {"trials": 9, "successes": 8}
        data["runner_up"] = {"x_mm": 0.0, "phi_deg": -36.0, "trials": 4, "successes": 2}
        data["target_met"] = False
    (folder / "learn.json").write_text(json.dumps(data))
    printed, summary = analyze_learn(folder, capsys)
    learn = summary["learn"]
    assert learn["best"] == best
    assert learn["runner_up"] == data.get("runner_up")
    assert learn["target_met"] is data.get("target_met")
    text = " ".join(printed.split())
    where = f"[{x:g} mm, {phi:g} deg]"
    if shape == "today":
        assert f"learn's set {where}: 6/7, certified 95 % 0.31-0.99 (robbins-" in text
    else:
        assert f"learn's set {where}: chosen on 8/9; certified 95 % 0.31-0.99 from 6/7 " in text


def test_an_unreadable_learn_json_is_a_warning(
    learn_folder: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    folder = tmp_path / "broken"
    shutil.copytree(learn_folder, folder, ignore=shutil.ignore_patterns("analysis"))
    (folder / "learn.json").write_text('{"best": {"x_mm": 1}}')
    capsys.readouterr()
    assert main(["analyze", str(folder), "--no-displacement"]) == 0
    assert "not a learn result (best without the numbers" in capsys.readouterr().err
    assert json.loads((folder / "analysis" / "summary.json").read_text())["learn"] is None
