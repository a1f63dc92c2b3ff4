"""`piflog learn` end to end on real pybullet: recording, determinism, kill -9 and resume."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import polars as pl
import pytest

from piflog.cli.verify import bound_text
from piflog.learn.run import read_rounds
from piflog.model import Grid
from piflog.recording import open_dataset
from piflog.recording.channels import json_schema
from piflog.scene import SceneConfig

ROOT = Path(__file__).resolve().parents[2]
GRID = "x=-5:5:5,phi=-40:-28:4"  # 3 x 4 cells around the best region
COLUMNS = ["key", "x_mm", "phi_deg", "rep", "seed", "success", "d", "max_contact_force_n",
           "start_ns"]  # fmt: skip


def piflog(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "piflog.cli.main", *args],
        capture_output=True, text=True, cwd=ROOT, timeout=timeout,
        env={**os.environ, "CI": "true", "COLUMNS": "200"},  # table rows unwrapped
    )  # fmt: skip


def learn(out: Path, *extra: str, workers: int = 2) -> subprocess.CompletedProcess[str]:
    return piflog("learn", "--grid", GRID, "--budget", "40", "--seed", "3",
                  "--workers", str(workers), "-o", str(out), *extra)  # fmt: skip


def table(out: Path) -> pl.DataFrame:
    """The trial table, start times as clock slots (a run's clock starts when it does)."""
    ds = open_dataset(out)
    (session,) = ds.sessions()
    slot = (pl.col("start_ns") - session.extra["base_ns"]) // 10_000_000_000
    return ds.trials().select(COLUMNS).with_columns(slot.alias("start_ns")).sort("key")


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("learn") / "run"
    r = learn(out)
    assert r.returncode == 0, r.stderr
    return out


def test_learn_records_every_trial_round_and_its_result(reference: Path) -> None:
    result = json.loads((reference / "learn.json").read_text())
    assert result["trials_used"] == 40 and result["stopped"] in ("budget", "separated", "target")
    assert result["bound"] == "one-sided-beta-mixture-confidence-sequence"
    assert result["seed"] == 3 and result["grid"] == Grid.parse(GRID).to_dict()
    assert result["scene"] == json.loads(json.dumps(SceneConfig().to_dict()))
    assert result["piflog_version"]
    best = result["best"]
    assert 0 <= best["lower_bound"] <= best["success_rate"] <= best["upper_bound"] <= 1
    ds = open_dataset(reference)
    (session,) = ds.sessions()
    assert session.extra["format"] == "piflog.learn/1"
    assert session.extra["learn"]["config"]["budget"] == 40
    trials = ds.trials()
    assert trials.height == 40 and trials["key"].n_unique() == 40
    # the pick's counts in learn.json, exploring and fresh, are its raw counts in the table
    cell = trials.filter((pl.col("x_mm") == best["x_mm"]) & (pl.col("phi_deg") == best["phi_deg"]))
    chosen = best["selection"]
    assert (cell.height, int(cell["success"].sum())) == (
        best["trials"] + chosen["trials"],
        best["successes"] + chosen["successes"],
    )
    rounds = read_rounds(reference)
    assert [r["round"] for r in rounds] == list(range(len(rounds)))
    schema = json_schema("LearnRound")
    for record in rounds:
        jsonschema.validate(record, schema)
    assert sum(len(r["chosen"]) for r in rounds) == 40 and rounds[-1]["chosen"] == []
    assert rounds[-1]["stop"] == result["stopped"]
    assert rounds[-1]["verification"]["x_mm"] == best["x_mm"]  # the pick (the leader may move)


def test_analyze_and_view_read_a_learning_folder(reference: Path, tmp_path: Path) -> None:
    r = piflog("analyze", str(reference), "-o", str(tmp_path / "analysis"), "--no-displacement")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "analysis" / "summary.json").read_text())
    assert summary["counts"]["sim_trials"] == 40
    key = open_dataset(reference).trials()["key"][0]
    r = piflog("view", str(reference), "--trial", key, "-o", str(tmp_path / "one.rrd"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "one.rrd").stat().st_size > 0


def test_info_says_a_learning_run_has_a_budget_not_reps(reference: Path) -> None:
    r = piflog("info", str(reference))
    assert r.returncode == 0, r.stderr
    session_line = r.stdout.splitlines()[0]
    assert "grid 3 x 4 cells, learning run (budget 40 trials)" in session_line
    assert "reps" not in session_line


def test_same_seed_same_trial_table_whatever_the_workers(reference: Path, tmp_path: Path) -> None:
    one = tmp_path / "one-worker"
    r = learn(one, workers=1)
    assert r.returncode == 0, r.stderr
    assert table(one).equals(table(reference))
    assert read_rounds(one) == read_rounds(reference)


def test_kill_9_then_resume_makes_the_uninterrupted_decisions(
    reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "piflog.cli.main", "learn", "--grid", GRID, "--budget", "40",
         "--seed", "3", "--workers", "2", "-o", str(out)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
        env={**os.environ, "CI": "true"},
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            shards = list(out.glob("shard-*.mcap")) if out.is_dir() else []
            if shards and sum(f.stat().st_size for f in shards) > 150_000:  # ~10 trials in
                break
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    kept = open_dataset(out).trials().height
    assert 0 < kept < 40, kept  # killed mid-run
    r = learn(out, "--resume")
    assert r.returncode == 0, r.stderr
    assert "resuming" in r.stdout
    assert table(out).equals(table(reference))
    assert read_rounds(out) == read_rounds(reference)
    for name in ("best", "trials_used", "rounds", "stopped"):
        assert (
            json.loads((out / "learn.json").read_text())[name]
            == json.loads((reference / "learn.json").read_text())[name]
        )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--budget", "0"), "--budget 0: expected a whole number of trials >= 1"),
        (("--target", "1.2"), "--target 1.2: expected a success probability, 0 < P < 1"),
        (("--target", "0"), "--target 0: expected a success probability"),
        (("--confidence", "1"), "--confidence 1: expected a probability"),
        (("--grid", "x=1,phi"), "grid spec"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(
    tmp_path: Path, args: tuple[str, ...], message: str
) -> None:
    out = tmp_path / "run"
    r = piflog("learn", *args, "-o", str(out))
    assert r.returncode == 2 and message in r.stderr and r.stderr.count("\n") == 1, r.stderr
    assert not out.exists()


def test_an_existing_folder_needs_resume_and_resume_keeps_its_settings(
    reference: Path, tmp_path: Path
) -> None:
    before = sorted(p.name for p in reference.iterdir())
    r = learn(reference)
    assert r.returncode == 2 and "already exists" in r.stderr and "--resume" in r.stderr
    r = learn(reference, "--resume", "--budget", "50")
    assert r.returncode == 2 and "--budget" in r.stderr and r.stderr.count("\n") == 1, r.stderr
    r = piflog("record", "sim", "--resume", "-o", str(reference))
    assert r.returncode == 2 and "piflog learn --resume" in r.stderr, r.stderr
    assert sorted(p.name for p in reference.iterdir()) == before


def table_row(stdout: str) -> list[str]:
    """The cells of the result table's one row (the table fits 80 columns: no row wraps)."""
    (row,) = [line for line in stdout.splitlines() if line.startswith("│")]
    return [cell.strip() for cell in row.strip("│").split("│")]


@pytest.fixture
def here(capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch):
    """``piflog ARGS`` in this process (no interpreter to start): exit code, stdout, stderr;
    a wide console, so that table rows do not wrap."""
    from piflog.cli.main import main

    monkeypatch.setenv("COLUMNS", "200")

    def run(*args: str) -> tuple[int, str, str]:
        capsys.readouterr()
        code = main(list(args))
        out = capsys.readouterr()
        return code, out.out, out.err

    return run


@pytest.mark.parametrize(
    ("target", "stopped", "met", "said"),
    [
        ("0.2", "target", True, "the target 0.2 is met."),
        ("0.5", "budget", None, "the target 0.5 is not decided within the budget."),
    ],
)
def test_the_table_says_whether_the_target_was_met(
    here, tmp_path: Path, target: str, stopped: str, met: bool | None, said: str
) -> None:
    out = tmp_path / "run"
    code, stdout, err = here("learn", "--grid", GRID, "--budget", "10", "--seed", "3",
                             "--workers", "1", "--target", target, "-o", str(out))  # fmt: skip
    assert code == 0, err
    result = json.loads((out / "learn.json").read_text())
    assert result["stopped"] == stopped and result["target_met"] is met
    verdict = f"target {target} {'met' if met else 'not decided'}"
    assert f"learn: the best set ({verdict})" in stdout
    assert stdout.rstrip().splitlines()[-2].endswith(said)
    assert f"stopped: {stopped}, {verdict}; the bound" in stdout.rstrip().splitlines()[-1]


def test_a_budget_too_small_certifies_no_set_and_says_what_it_would_take(
    here, tmp_path: Path
) -> None:
    """The paper grid on 10 trials: the pick went 0/2, which is no best set; --json says
    the same as the table, number for number."""
    args = ["learn", "--budget", "10", "--seed", "3", "--workers", "1"]
    code, stdout, err = here(*args, "-o", str(tmp_path / "table"))
    assert code == 0, err
    assert "learn: the best set" not in stdout
    assert "learn: no set certified, the pick so far" in stdout
    sentence = stdout.rstrip().splitlines()[-2]
    assert sentence.startswith("No set is certified: the pick so far, x=")
    assert "went 0/2 in its fresh trials" in sentence and "it is no best set" in sentence
    assert "The budget, 10 trials, is too small for 585 sets" in sentence
    assert sentence.endswith("this grid takes --budget 731.")

    code, stdout_json, err = here(*args, "-o", str(tmp_path / "json"), "--json")
    assert code == 0, err
    document = json.loads(stdout_json)  # stdout is the document alone
    result = json.loads((tmp_path / "json" / "learn.json").read_text())
    assert {k: document[k] for k in result} == result
    assert document["certified"] is False and document["suggested_budget"] == 731
    assert document["meaning"] == sentence
    assert (document["sets"], document["trials_kept"], document["ran"]) == (585, 10, 10)
    best = document["best"]
    assert table_row(stdout) == [
        f"{best['x_mm']:g}", f"{best['phi_deg']:g}", f"{best['successes']}/{best['trials']}",
        f"{best['selection']['successes']}/{best['selection']['trials']}",
        f"{best['success_rate']:.3f}",
        "[" + ", ".join(bound_text(best["lower_bound"], best["upper_bound"], 3)) + "]",
        f"{best['mean_force_n']:.0f}",
    ]  # fmt: skip
    final = stdout.rstrip().splitlines()[-1]
    assert final.startswith(f"{document['trials_used']} trials in {document['rounds']} rounds ")


def test_ctrl_c_keeps_counts_that_add_up_with_the_resume(tmp_path: Path) -> None:
    """Ctrl-C mid-run: the trials kept are the ones on disk (the round in progress too), and
    a resume reports them recorded and runs exactly the rest of the budget."""
    out = tmp_path / "stopped"
    proc = subprocess.Popen(
        [sys.executable, "-m", "piflog.cli.main", "learn", "--grid", GRID, "--budget", "24",
         "--seed", "3", "--workers", "2", "-o", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True, env={**os.environ, "CI": "true"},
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            shards = list(out.glob("shard-*.mcap")) if out.is_dir() else []
            if shards and sum(f.stat().st_size for f in shards) > 150_000:  # ~8 trials: round 2
                break
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C: the whole foreground group
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    (line,) = [x for x in err.splitlines() if x.startswith("piflog: interrupted: ")]
    found = re.search(
        r"interrupted: (\d+) trials kept \((\d+) in (\d+) complete rounds?"
        r"(?:, (\d+) of the round in progress)?; 0 recorded before, (\d+) run now\), every "
        r"shard closed; the budget of 24 leaves at most (\d+) to run; resume with: "
        r"piflog learn --resume -o ",
        line,
    )
    assert found, line
    kept, told, _, in_round, ran, left = (int(g or 0) for g in found.groups())
    on_disk = open_dataset(out).trials().height
    assert kept == on_disk == told + in_round == ran and left == 24 - kept and 0 < kept < 24
    assert in_round > 0, line  # stopped mid-round: the case the old count got wrong
    r = piflog("learn", "--resume", "--workers", "2", "-o", str(out))
    assert r.returncode == 0, r.stderr
    assert f"resuming {out}: {kept} trials recorded ({told} in " in r.stdout
    final = r.stdout.rstrip().splitlines()[-1]
    assert final.startswith("24 trials in ")
    assert f"({kept} recorded before, {24 - kept} run now, " in final
