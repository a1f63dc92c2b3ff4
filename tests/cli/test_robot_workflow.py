"""The lab's way from the simulator to the robot, end to end, as docs/parts/robot.md gives it:
`piflog learn` -> `piflog plan` -> `piflog record real --plan ... --target P` (an image folder
with a labels CSV standing in for the robot) -> `piflog verify` -> `piflog analyze`. Real
pybullet trials, rendered ArUco frames, real MCAP files and a real .rrd."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
from synthetic_markers import default_intrinsics, random_scene, render

from piflog.analysis.verify import verify_sequence
from piflog.cli.main import main
from piflog.scene import MarkerConfig
from piflog.vision.calibration import write_ros_yaml

TARGET = "0.5"  # a target a few robot trials can settle


def test_learn_plan_record_verify_analyze(tmp_path: Path, capsys) -> None:
    learned = tmp_path / "learn"
    assert main(["learn", "--grid", "coarse", "--budget", "48", "--seed", "5", "--workers", "2",
                 "-o", str(learned)]) == 0  # fmt: skip
    result = json.loads((learned / "learn.json").read_text())
    best = result["best"]
    assert result["stopped"] == "budget" and "selection" in best

    plan = tmp_path / "plan.csv"
    args = ["plan", str(learned), "-o", str(plan), "--sets", "2", "--trials", "8", "--seed", "1"]
    assert main(args) == 0
    with plan.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 16
    best_rows = [r for r in rows if r["role"] == "best"]
    assert {(float(r["x_mm"]), float(r["phi_deg"])) for r in best_rows} == {
        (best["x_mm"], best["phi_deg"])
    }

    # the robot: one frame per trial; the operator's labels: every best-set trial succeeds
    # (d = 5), every other fails (d = 1)
    k, markers = default_intrinsics(), MarkerConfig()
    rng = np.random.default_rng(2)
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(len(rows)):
        image = render(k, random_scene(rng, k, [1, 2, 3]), markers, supersample=2)
        cv2.imwrite(str(frames / f"f{i:03d}.jpg"), image)
    write_ros_yaml(k, tmp_path / "camera.yaml")
    markers.write(tmp_path / "markers.yaml")
    labels = "".join(f"{t},{5 if r['role'] == 'best' else 1}\n" for t, r in enumerate(rows, 1))
    (tmp_path / "labels.csv").write_text("trial,d\n" + labels)
    real = tmp_path / "real.mcap"
    capsys.readouterr()
    calib = tmp_path / "camera.yaml"
    assert main(["record", "real", "--source", str(frames), "--calib", str(calib),
                 "--markers", str(tmp_path / "markers.yaml"), "--plan", str(plan),
                 "--labels", str(tmp_path / "labels.csv"), "--frames-per-trial", "1", "--fast",
                 "--target", TARGET, "-o", str(real)]) == 0  # fmt: skip
    told = capsys.readouterr()
    live = told.out + told.err  # a scripted session tells on stderr
    where = f"x={best['x_mm']:g},phi={best['phi_deg']:g}"
    assert f"{where}: 6/6" in live and "certified" in live

    the_set = f"x={best['x_mm']:g},phi={best['phi_deg']:g}"
    assert main(["verify", str(real), "--set", the_set, "--target", TARGET, "--json"]) == 0
    verdict = json.loads(capsys.readouterr().out)
    expected = verify_sequence([True] * 8, float(TARGET))
    assert verdict["trials"] == 8 and verdict["successes"] == 8
    assert verdict["decision"] == "certified" == expected.decision
    assert verdict["decided_after"] == expected.decided_after
    assert verdict["lower_bound"] == expected.lower_bound

    analysis = tmp_path / "analysis"
    assert main(["analyze", str(learned), str(real), "-o", str(analysis)]) == 0
    summary = json.loads((analysis / "summary.json").read_text())
    robot = {(s["x_mm"], s["phi_deg"]): s for s in summary["real"]["sets"]}
    at_best = robot[(best["x_mm"], best["phi_deg"])]
    assert (at_best["trials"], at_best["successes"]) == (8, 8)
    assert summary["learn"] is not None
    assert (analysis / "analysis.rrd").stat().st_size > 0
