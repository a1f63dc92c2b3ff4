"""`piflog verify` on real recordings: a one-set simulated sweep and a real session recorded from
rendered ArUco images with a labels CSV; its --json against verify_sequence on the same
outcomes, read independently of the command; every bad input one line and exit 2."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from synthetic_markers import default_intrinsics, random_scene, render

from piflog.analysis.verify import BOUND, verify_sequence
from piflog.cli.main import main
from piflog.cli.verify import bound_text, meaning
from piflog.model import ActionParams
from piflog.recording import open_dataset
from piflog.scene import MarkerConfig
from piflog.vision.calibration import write_ros_yaml

SET = "x=3.5,phi=5"
#: the real session's plan: 6 trials at SET, then 2 at another set; trial 3 has no label
REAL_PLAN = "x_mm,phi_deg,trials\n3.5,5,6\n-10,-30,2\n"
REAL_LABELS = {1: 5, 2: 4, 4: 1, 5: 3, 6: 2, 7: 0, 8: 5}


def piflog_here(capsys, *args: str) -> tuple[int, str, str]:
    """The CLI's own entry point in this process: exit code, stdout, stderr."""
    capsys.readouterr()
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def sim_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim") / "sweep"
    args = ["record", "sim", "--grid", SET, "--reps", "12", "--seed", "3", "--workers", "1"]
    assert main([*args, "-o", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def real_session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real session recorded from an image folder, one frame per trial, labelled from a CSV
    that leaves trial 3 out."""
    d = tmp_path_factory.mktemp("real")
    k, markers = default_intrinsics(), MarkerConfig()
    rng = np.random.default_rng(4)
    (d / "frames").mkdir()
    for i in range(8):
        frame = render(k, random_scene(rng, k, [1, 2, 3]), markers, supersample=2)
        cv2.imwrite(str(d / "frames" / f"f{i:03d}.jpg"), frame)
    write_ros_yaml(k, d / "camera.yaml")
    markers.write(d / "markers.yaml")
    (d / "plan.csv").write_text(REAL_PLAN)
    rows = "".join(f"{t},{label}\n" for t, label in REAL_LABELS.items())
    (d / "labels.csv").write_text("trial,d\n" + rows)
    out = d / "real.mcap"
    code = main(
        ["record", "real", "--source", str(d / "frames"), "--calib", str(d / "camera.yaml"),
         "--markers", str(d / "markers.yaml"), "--plan", str(d / "plan.csv"), "-o", str(out),
         "--labels", str(d / "labels.csv"), "--frames-per-trial", "1", "--fast"]
    )  # fmt: skip
    assert code == 0
    return out


def labelled_copy(session: Path, tmp_path: Path) -> Path:
    """A copy of the real session with trial 3 labelled too (d = 2: a success)."""
    copy = tmp_path / "real.mcap"
    shutil.copy(session, copy)
    assert main(["label", str(copy), "--trial", "3", "--d", "2"]) == 0
    return copy


def check_json(
    document: dict[str, Any], outcomes: list[bool], target: float, confidence: float
) -> None:
    """The document is the stop rule's verdict: the table's numbers and its sentence."""
    v = verify_sequence(outcomes, target, confidence)
    assert document == {
        "set": {"x_mm": 3.5, "phi_deg": 5.0},
        "trials": v.trials,
        "successes": v.successes,
        "success_rate": v.successes / v.trials,
        "lower_bound": v.lower_bound,
        "upper_bound": v.upper_bound,
        "target": target,
        "confidence": confidence,
        "bound": BOUND,
        "decision": v.decision,
        "decided_after": v.decided_after,
        "more_trials": v.more_trials,
        "meaning": meaning(ActionParams(3.5, 5.0), v),
    }


def test_json_of_a_simulated_sweep_is_verify_sequence_of_its_verdicts(sim_sweep, capsys):
    trials = open_dataset(sim_sweep).trials().sort("start_ns", "trial")
    outcomes = trials["success"].to_list()
    assert len(outcomes) == 12 and 0 < sum(outcomes) < 12
    for target, confidence in ((0.9, 0.95), (0.3, 0.9), (0.5, 0.99)):
        code, out, err = piflog_here(
            capsys, "verify", str(sim_sweep), "--set", SET, "--json",
            "--target", str(target), "--confidence", str(confidence),
        )  # fmt: skip
        assert code == 0 and err == "", err
        check_json(json.loads(out), outcomes, target, confidence)
        # the table says the same: its row and its sentence from the same numbers
        code, table, _ = piflog_here(
            capsys, "verify", str(sim_sweep), "--set", SET,
            "--target", str(target), "--confidence", str(confidence),
        )  # fmt: skip
        document = json.loads(out)
        lower, upper = bound_text(document["lower_bound"], document["upper_bound"], 3)
        row = [document["trials"], document["successes"], f"{document['success_rate']:.3f}",
               lower, upper, f"{target:g}", document["decision"]]  # fmt: skip
        assert re.search(r"[\s│]+".join(re.escape(str(x)) for x in row), table), table
        assert document["meaning"] == table.strip().splitlines()[-1]


def test_the_default_is_target_0_9_at_95_percent_in_a_table_and_a_sentence(sim_sweep, capsys):
    code, out, _ = piflog_here(capsys, "verify", str(sim_sweep), "--set", SET)
    assert code == 0
    outcomes = open_dataset(sim_sweep).trials().sort("start_ns", "trial")["success"].to_list()
    v = verify_sequence(outcomes, 0.9, 0.95)
    assert v.decision == "refuted"  # 6 of 12 at the seed
    assert "at least" in out and "at most" in out and "refuted" in out
    sentence = out.strip().splitlines()[-1]
    assert sentence.startswith(f"The success probability of {SET} is at most ")
    assert "at 95 %, however often it was checked: below the target 0.9, refuted" in sentence
    assert f"(decided after {v.decided_after} of its 12 trials)" in sentence


def test_a_real_session_counts_the_latest_labels(real_session, tmp_path, capsys):
    copy = labelled_copy(real_session, tmp_path)
    code, out, err = piflog_here(capsys, "verify", str(copy), "--set", SET, "--json")
    assert code == 0 and err == "", err
    outcomes = [True, True, True, False, True, True]  # d 5 4 2 1 3 2
    check_json(json.loads(out), outcomes, 0.9, 0.95)
    # a label given later wins over the one recorded: trial 1 (d 5) becomes a failure
    assert main(["label", str(copy), "--trial", "1", "--d", "1"]) == 0
    code, out, _ = piflog_here(capsys, "verify", str(copy), "--set", SET, "--json")
    assert code == 0
    check_json(json.loads(out), [False, *outcomes[1:]], 0.9, 0.95)
    # the other set, d 0 and 5, in a folder given as the recordings
    code, out, _ = piflog_here(capsys, "verify", str(tmp_path), "--set", "x=-10,phi=-30")
    assert code == 0 and "1 more" not in out
    assert out.strip().splitlines()[-1].endswith("decide it if it goes on as so far.")


def one_line_error(capsys, *args: str) -> str:
    code, out, err = piflog_here(capsys, *args)
    assert code == 2, (args, out, err)
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert err.startswith("piflog: error: ")
    return err


def test_bad_inputs_are_one_line_errors(sim_sweep, real_session, capsys):
    sim, real = str(sim_sweep), str(real_session)
    err = one_line_error(capsys, "verify", real, "--set", "x=3,phi=5")
    assert "set x=3,phi=5: no trial at it" in err and "x=3.5,phi=5, x=-10,phi=-30" in err
    err = one_line_error(capsys, "verify", real, "--set", SET)
    assert f"trial 3 of {real_session} has no label d" in err
    assert f"piflog label {real_session} --trial 3 --d D" in err
    err = one_line_error(capsys, "verify", sim, real, "--set", SET)
    assert "12 simulated and 6 real trials" in err
    for option, value in (("--target", "1"), ("--target", "0"), ("--confidence", "1.5")):
        err = one_line_error(capsys, "verify", sim, "--set", SET, option, value)
        assert f"{option} {value}: expected" in err and "0 <" in err
    err = one_line_error(capsys, "verify", sim, "--set", "x=3.5")
    assert "'--set'" in err and "e.g. x=3.5,phi=5" in err
    err = one_line_error(capsys, "verify", sim)
    assert "--set" in err
    err = one_line_error(capsys, "verify", str(Path(sim) / "nope.mcap"), "--set", SET)
    assert "no such file" in err
