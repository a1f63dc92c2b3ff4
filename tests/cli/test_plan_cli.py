"""`piflog plan` as a user runs it: a real pybullet sweep (a 5 x 6 grid, one rep), its
analysis folder, a tiny learn run; the plan file read back by record real's reader, and
recorded blind by record real itself."""

from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
from synthetic_markers import default_intrinsics, random_scene, render
from synthetic_sweep import write_real_session, write_sim_sweep

from piflog.analysis.plan import ROLES
from piflog.cli.main import main
from piflog.model import Grid
from piflog.recording import open_dataset
from piflog.scene import MarkerConfig
from piflog.sessions.plan import read_plan
from piflog.vision.calibration import write_ros_yaml

ROOT = Path(__file__).resolve().parents[2]
GRID = "x=-20:20:10,phi=-40:40:16"  # 30 cells: the successes lie around x = 0


def piflog_process(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "piflog.cli.main", *args],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )  # fmt: skip


def piflog(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """The command in this process (a plan needs no worker, and imports are paid once)."""
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A simulated sweep and its analysis folder (DIR/analysis)."""
    out = tmp_path_factory.mktemp("plan") / "sweep"
    r = piflog_process("record", "sim", "--grid", GRID, "--reps", "1", "--seed", "5",
                       "--workers", "2", "-o", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert main(["analyze", str(out), "--no-displacement"]) == 0
    return out


def per_set(path: Path) -> Counter[tuple[float, float]]:
    return Counter((t.params.x_mm, t.params.phi_deg) for t in read_plan(path))


def roles(path: Path) -> dict[tuple[float, float], set[str]]:
    lines = path.read_text().splitlines()
    assert lines[0] == "x_mm,phi_deg,trials,sim_success,sim_lower,sim_upper,role"
    out: dict[tuple[float, float], set[str]] = {}
    for line in lines[1:]:
        x, phi, trials, *_, role = line.split(",")
        assert trials == "1"
        out.setdefault((float(x), float(phi)), set()).add(role)
    return out


def test_plan_from_recordings_and_from_their_analysis(sweep: Path, tmp_path: Path, capsys) -> None:
    from_logs, from_folder = tmp_path / "logs.csv", tmp_path / "folder.csv"
    code, out, err = piflog(capsys, "plan", str(sweep), "-o", str(from_logs))
    assert code == 0, err
    assert f"wrote {from_logs}: 100 trials in 10 sets (run order shuffled with seed 0)" in out
    assert "best" in out and "promising" in out and "contrast" in out
    code, _, err = piflog(capsys, "plan", str(sweep / "analysis"), "-o", str(from_folder))
    assert code == 0, err
    assert from_folder.read_bytes() == from_logs.read_bytes()
    # record real's reader: 10 sets x 10 trials, each row one trial in run order
    assert sorted(per_set(from_logs).values()) == [10] * 10
    trials = read_plan(from_logs)
    assert [t.rep for t in trials[:10]] == [1] * 10  # round 1 runs every set once
    order = [t.params for t in trials]
    assert order != sorted(order, key=order.index)  # not grouped by set
    by_set = roles(from_logs)
    assert all(len(r) == 1 for r in by_set.values())
    counted = Counter(next(iter(r)) for r in by_set.values())
    assert counted["best"] == 1 and set(counted) <= set(ROLES)
    assert counted["promising"] >= 1 and counted["contrast"] >= 1


def test_the_seed_orders_the_same_sets(sweep: Path, tmp_path: Path, capsys) -> None:
    a, b, c = tmp_path / "a.csv", tmp_path / "b.csv", tmp_path / "c.csv"
    folder = str(sweep / "analysis")
    for path, seed in ((a, "3"), (b, "3"), (c, "4")):
        assert piflog(capsys, "plan", folder, "--seed", seed, "-o", str(path))[0] == 0
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes() and per_set(a) == per_set(c)


def test_sets_and_trials(sweep: Path, tmp_path: Path, capsys) -> None:
    path = tmp_path / "small.csv"
    code, out, _ = piflog(capsys, "plan", str(sweep / "analysis"), "--sets", "4", "--trials",
                          "3", "-o", str(path))  # fmt: skip
    assert code == 0 and "12 trials in 4 sets" in out
    assert sorted(per_set(path).values()) == [3] * 4


def test_verify_plans_the_best_set_alone(sweep: Path, tmp_path: Path, capsys) -> None:
    path = tmp_path / "verify.csv"
    code, out, err = piflog(capsys, "plan", str(sweep / "analysis"), "--verify", "-o", str(path))
    assert code == 0, err
    ((best, n),) = per_set(path).items()
    assert n > 10 and set(roles(path)[best]) == {"best"}
    assert f"{n} trials in 1 set (certifies >= 0.9 at 0.95 confidence in 90%" in out


def test_a_learn_folder_plans_around_learn_json_best(tmp_path: Path, capsys) -> None:
    out = tmp_path / "learn"
    r = piflog_process("learn", "--grid", "coarse", "--budget", "40", "--seed", "3",
                       "--workers", "2", "-o", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    best = json.loads((out / "learn.json").read_text())["best"]
    path = tmp_path / "plan.csv"
    code, _, err = piflog(capsys, "plan", str(out), "--sets", "5", "-o", str(path))
    assert code == 0, err
    assert roles(path)[(best["x_mm"], best["phi_deg"])] == {"best"}
    assert sum(per_set(path).values()) == 50


def test_record_real_runs_the_plan_as_written_and_blind(
    sweep: Path, tmp_path: Path, capsys
) -> None:
    plan = tmp_path / "plan.csv"
    assert piflog(capsys, "plan", str(sweep / "analysis"), "--sets", "3", "--trials", "2",
                  "-o", str(plan))[0] == 0  # fmt: skip
    k, config, rng = default_intrinsics(), MarkerConfig(), np.random.default_rng(1)
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(6):
        image = render(k, random_scene(rng, k, [1, 2, 3]), config, supersample=1)
        cv2.imwrite(str(frames / f"{i:03d}.png"), image)
    write_ros_yaml(k, tmp_path / "camera.yaml")
    config.write(tmp_path / "markers.yaml")
    out = tmp_path / "blind.mcap"
    camera, markers = str(tmp_path / "camera.yaml"), str(tmp_path / "markers.yaml")
    code, _, err = piflog(capsys, "record", "real", "--source", str(frames), "--calib", camera,
                          "--markers", markers, "--plan", str(plan), "-o", str(out), "--fast",
                          "--no-prompt", "--frames-per-trial", "1", "--blind")  # fmt: skip
    assert code == 0, err
    table = open_dataset([out]).trials()
    assert [(t.params.x_mm, t.params.phi_deg, t.rep) for t in read_plan(plan)] == list(
        zip(table["x_mm"], table["phi_deg"], table["rep"], strict=True)
    )
    assert table["blind"].to_list() == [True] * 6


@pytest.fixture(scope="module")
def odd_inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real-only session and a one-cell re-test at 8/10 (the synthetic second peak)."""
    d = tmp_path_factory.mktemp("odd")
    write_real_session(d / "real.mcap", [(3.5, 5.0, 5)], reps=2, poses_per_trial=3)
    write_sim_sweep(d / "retest.mcap", Grid.parse("x=-10,phi=-30"), reps=10, poses_per_trial=0)
    (d / "taken.csv").write_text("x_mm,phi_deg,trials\n0,0,1\n")
    return d


def error_cases(sweep: Path, odd: Path) -> list[tuple[list[str], str]]:
    a = str(sweep / "analysis")
    return [
        ([str(odd / "missing"), "-o", "p.csv"], "no such file or folder"),
        ([str(odd / "real.mcap"), "-o", "p.csv"], "no simulated trials, so no map"),
        ([str(odd / "retest.mcap"), "-o", "p.csv"],
         "10 sets asked, but the simulated map has 1 tested cell"),
        ([str(odd / "retest.mcap"), "--verify", "-o", "p.csv"],
         "estimate 0.80 (8/10) is at or below the target 0.9: the set cannot be certified"),
        ([a, "--sets", "0", "-o", "p.csv"], "--sets 0: expected a number of sets >= 1"),
        ([a, "--sets", "31", "-o", "p.csv"], "31 sets asked, but the simulated map has 30"),
        ([a, "--trials", "0", "-o", "p.csv"], "--trials 0: expected"),
        ([a, "--verify", "--target", "1.5", "-o", "p.csv"], "--target 1.5: expected"),
        ([a, "--verify", "--target", "0", "-o", "p.csv"], "--target 0: expected"),
        ([a, "--target", "0.8", "-o", "p.csv"], "--target and --confidence choose the trials"),
        ([a, "--verify", "--sets", "3", "-o", "p.csv"], "leave out --sets and --trials"),
        ([a, "-o", str(odd / "taken.csv")], "taken.csv: already exists; give --force"),
    ]  # fmt: skip


def test_bad_input_is_one_line_and_writes_nothing(
    sweep: Path, odd_inputs: Path, tmp_path: Path, capsys, monkeypatch
) -> None:
    monkeypatch.chdir(tmp_path)
    for args, message in error_cases(sweep, odd_inputs):
        code, _, err = piflog(capsys, "plan", *args)
        assert code == 2, (args, err)
        assert err.startswith("piflog: error: ") and err.count("\n") == 1, err
        assert message in err, (message, err)
        assert "Traceback" not in err and not (tmp_path / "p.csv").exists()
    assert (odd_inputs / "taken.csv").read_text() == "x_mm,phi_deg,trials\n0,0,1\n"


def test_force_replaces_a_plan(sweep: Path, tmp_path: Path, capsys) -> None:
    path = tmp_path / "p.csv"
    path.write_text("x_mm,phi_deg,trials\n0,0,1\n")
    assert piflog(capsys, "plan", str(sweep / "analysis"), "-o", str(path), "--force")[0] == 0
    assert sum(per_set(path).values()) == 100


def test_bad_input_through_the_real_entry_point(tmp_path: Path) -> None:
    r = piflog_process("plan", str(tmp_path / "missing"), "-o", str(tmp_path / "p.csv"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
