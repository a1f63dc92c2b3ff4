"""`piflog fit` from the recordings `record real --plan` writes: rendered ArUco frames stand in
for the robot's camera, a labels CSV for the operator; real pybullet trials make the batch.
And its bad input: one line, exit 2, nothing overwritten."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from synthetic_markers import default_intrinsics, random_scene, render

from piflog.cli.main import main
from piflog.scene import MarkerConfig, SceneConfig
from piflog.vision.calibration import write_ros_yaml

#: (x, phi, trials, successes): the robot's plan and what the operator saw
SETS = [(0.0, -2.0, 6, 6), (10.0, -38.0, 6, 2)]
CRATE = "noise.crate_pos_sigma_mm"


def record_robot(tmp_path: Path, *, labelled: bool = True) -> Path:
    """A real session of the plan SETS: one rendered frame a trial, labels d = 5 / 1."""
    rows, labels = [], []
    for x, phi, trials, successes in SETS:
        for i in range(trials):
            rows.append(f"{x},{phi},1,0.5,0.2,0.8,promising")
            labels.append(5 if i < successes else 1)
    (tmp_path / "plan.csv").write_text(
        "x_mm,phi_deg,trials,sim_success,sim_lower,sim_upper,role\n" + "\n".join(rows) + "\n"
    )
    k, markers = default_intrinsics(), MarkerConfig()
    frames = tmp_path / "frames"
    frames.mkdir()
    rng = np.random.default_rng(0)
    for i in range(len(rows)):
        image = render(k, random_scene(rng, k, [1, 2, 3]), markers, supersample=1)
        cv2.imwrite(str(frames / f"f{i:03d}.jpg"), image)
    write_ros_yaml(k, tmp_path / "camera.yaml")
    markers.write(tmp_path / "markers.yaml")
    real = tmp_path / ("robot.mcap" if labelled else "unlabelled.mcap")
    args = ["record", "real", "--source", str(frames), "--calib", str(tmp_path / "camera.yaml"),
            "--markers", str(tmp_path / "markers.yaml"), "--plan", str(tmp_path / "plan.csv"),
            "--frames-per-trial", "1", "--fast", "-o", str(real)]  # fmt: skip
    if labelled:
        text = "".join(f"{t},{d}\n" for t, d in enumerate(labels, 1))
        (tmp_path / "labels.csv").write_text("trial,d\n" + text)
        args += ["--labels", str(tmp_path / "labels.csv")]
    else:
        args += ["--no-prompt"]
    assert main(args) == 0
    return real


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record_robot(tmp_path_factory.mktemp("robot"))


def test_fit_writes_a_scene_file_the_simulator_reads(robot: Path, tmp_path: Path, capsys) -> None:
    fitted = tmp_path / "fitted.yaml"
    capsys.readouterr()
    assert main(["fit", str(robot), "--params", CRATE, "--sim-trials", "80", "--workers", "2",
                 "-o", str(fitted), "--json"]) == 0  # fmt: skip
    doc = json.loads(capsys.readouterr().out)
    assert doc["trials"] == 12 and doc["sets"] == 2
    assert doc["sim_trials"] == 80
    key = doc["params"][CRATE]
    assert key["start"] == 3.5
    assert key["lower"] <= key["fitted"] <= key["upper"]
    table = {(s["x_mm"], s["phi_deg"]): s for s in doc["sets_table"]}
    assert (table[(10.0, -38.0)]["trials"], table[(10.0, -38.0)]["successes"]) == (6, 2)
    assert doc["loglik_fitted"] >= doc["loglik_base"] - 1e-9
    assert 0 <= doc["p_value"] <= 1
    # the file is an ordinary scene: the fitted value (or the base, not identified), commented
    scene = SceneConfig.load(fitted)
    expected = key["fitted"] if key["changed"] else key["start"]
    assert scene.noise.crate_pos_sigma_mm == pytest.approx(expected)
    text = fitted.read_text()
    line = next(x for x in text.splitlines() if x.strip().startswith("crate_pos_sigma_mm"))
    assert line.split("#")[1].strip().startswith(("fitted (95 % interval", "fitted, bounded",
                                                  "not identified"))  # fmt: skip
    assert str(robot) in text  # where the labels came from
    # the same fit as a table
    assert main(["fit", str(robot), "--params", CRATE, "--sim-trials", "80"]) == 0
    out = capsys.readouterr().out
    assert "12 labelled trials at 2 sets" in out and "likelihood-ratio p" in out
    assert "6/6" in out and "2/6" in out


def run_bad(args: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1, err
    return err


def test_bad_input_is_one_line_and_exit_2(robot: Path, tmp_path: Path, capsys) -> None:
    err = run_bad(["fit", str(robot), "--params", "noise.crate_pos_sigma"], capsys)
    assert "noise.crate_pos_sigma" in err and "did you mean noise.crate_pos_sigma_mm" in err
    err = run_bad(["fit", str(robot), "--params", "noise.crate_pivot"], capsys)
    assert "not a number" in err
    err = run_bad(["fit", str(robot), "--params", "geometry.hole_rows"], capsys)
    assert "integer" in err
    existing = tmp_path / "lab.yaml"
    existing.write_text("kept\n")
    err = run_bad(["fit", str(robot), "-o", str(existing)], capsys)
    assert "already exists" in err and existing.read_text() == "kept\n"
    err = run_bad(["fit", str(robot), "--pivot", "sideways"], capsys)
    assert "--pivot sideways" in err


def test_no_labelled_trial_is_an_error(tmp_path: Path, capsys) -> None:
    unlabelled = record_robot(tmp_path, labelled=False)
    err = run_bad(["fit", str(unlabelled)], capsys)
    assert "no labelled trial" in err and "piflog label" in err
