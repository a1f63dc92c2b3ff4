"""`piflog analyze` on what a lab's second week gives it (issue 27), on recordings written here
with the real recorder: runs of different scenes (refused, or pooled with --pool and said so),
a one-set re-test and a two-set one (counts with exact intervals, no maps), one tested x (the
curve), real trials in the terminal, quiet warnings (each once; the KDE details under -v), and
--json."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from synthetic_sweep import write_real_session, write_sim_sweep

from piflog.analysis.session_groups import scene_digest
from piflog.cli.main import main
from piflog.model import Grid
from piflog.scene import SceneConfig

SCHEMA = json.loads((Path(__file__).parents[2] / "schemas" / "AnalysisSummary.json").read_text())
GRID = Grid.parse("x=-10:10:5,phi=-8:12:4")  # 5 x 6 cells around the best set
DEFAULT = SceneConfig().to_dict()
WIDE = SceneConfig.from_dict({"geometry": {"hole_clearance_mm": 4.0}}).to_dict()


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two sweeps of the default scene (seeds 1, 2), one of a wide-hole scene, a one-set
    re-test of 100 trials, a two-set one, a line at one x, and real trials at one set."""
    root = tmp_path_factory.mktemp("runs")
    for name, scene, seed in (("sweep", DEFAULT, 1), ("again", DEFAULT, 2), ("wide", WIDE, 3)):
        (root / name).mkdir()
        write_sim_sweep(
            root / name / "shard-000.mcap", GRID, reps=2, seed=seed, poses_per_trial=0, scene=scene
        )
    write_sim_sweep(root / "best.mcap", Grid.parse("x=3.5,phi=5"), reps=100, poses_per_trial=0)
    write_sim_sweep(root / "two.mcap", Grid.parse("x=3.5|-10,phi=5"), reps=20, poses_per_trial=0)
    write_sim_sweep(root / "line.mcap", Grid.parse("x=3.5,phi=-40:40:5"), reps=4, poses_per_trial=0)
    write_real_session(root / "real.mcap", [(3.5, 5.0, 5)], reps=4, poses_per_trial=0)
    return root


def analyze(*args: str | Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(["analyze", *map(str, args)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_runs_of_different_scenes_are_not_pooled(runs: Path, run_cli, tmp_path: Path) -> None:
    out = tmp_path / "pooled"
    r = run_cli("analyze", str(runs / "sweep"), str(runs / "wide"), "-o", str(out))
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and r.stderr.count("\n") == 1, r.stderr
    line = r.stderr.strip()
    assert line.startswith("piflog: error: the simulated recordings hold 2 different scenes")
    for scene in (DEFAULT, WIDE):  # both scenes named by their digests, with their trials
        assert f"scene {scene_digest(scene)} (" in line
    assert "geometry.hole_clearance_mm: 1.8 -> 4.0" in line  # which key differs, and how
    assert "--pool" in line and "piflog compare A B" in line
    assert not out.exists() and not list(tmp_path.iterdir())  # nothing written


def test_plan_from_different_scenes_is_refused_with_the_way_out(
    runs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    capsys.readouterr()
    plan = tmp_path / "plan.csv"
    assert main(["plan", str(runs / "sweep"), str(runs / "wide"), "-o", str(plan)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "2 different scenes" in err
    assert "analyze --pool" in err and not plan.exists()


def test_pool_pools_different_scenes_and_says_what_it_pooled(
    runs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "pooled"
    code, printed, _ = analyze(runs / "sweep", runs / "wide", "--pool", "-o", out, capsys=capsys)
    assert code == 0
    (said,) = [s for s in printed.splitlines() if s.startswith("pooled 2 different scenes")]
    assert f"scene {scene_digest(DEFAULT)}" in said and f"scene {scene_digest(WIDE)}" in said
    summary = json.loads((out / "summary.json").read_text())
    jsonschema.validate(summary, SCHEMA)
    assert summary["counts"]["sim_trials"] == 2 * len(GRID) * 2  # both runs in one map
    assert [p["scene_digest"] for p in summary["pooled"]] == [
        scene_digest(DEFAULT),
        scene_digest(WIDE),
    ]
    assert [p["trials"] for p in summary["pooled"]] == [len(GRID) * 2] * 2
    assert summary["notes"][0] == said


def test_summary_lists_every_session_and_one_scene_pools_silently(
    runs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "same"
    code, printed, err = analyze(
        runs / "sweep", runs / "again", runs / "real.mcap", "-o", out, capsys=capsys
    )
    assert code == 0, err
    assert "pooled" not in printed  # one scene: nothing to say
    summary = json.loads((out / "summary.json").read_text())
    jsonschema.validate(summary, SCHEMA)
    assert summary["pooled"] is None
    sessions = summary["sessions"]
    assert [(s["kind"], s["scene_digest"], s["trials"], s["seed"]) for s in sessions] == [
        ("sim", scene_digest(DEFAULT), len(GRID) * 2, 1),  # in the order given
        ("sim", scene_digest(DEFAULT), len(GRID) * 2, 2),
        ("real", None, 4, None),
    ]
    assert sessions[1]["files"] == [str((runs / "again" / "shard-000.mcap").resolve())]


def test_a_one_set_retest_prints_its_counts_and_skips_the_maps(
    runs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "best"
    code, printed, err = analyze(runs / "best.mcap", "-o", out, capsys=capsys)
    assert code == 0, err
    # why there are no maps, then the set's own counts with the exact interval
    assert "simulated trials: 1 tested set, so no maps" in printed
    row = next(s for s in printed.splitlines() if "98/100" in s)
    assert "0.98" in row and "0.93-1.00" in row
    # none of the old noise: no "best set" of value 1.000, no inf steps, no widening advice
    assert "best set" not in printed and "1.000" not in printed
    assert "inf" not in err and "widen" not in err and "edge" not in err, err
    assert err == ""
    summary = json.loads((out / "summary.json").read_text())
    jsonschema.validate(summary, SCHEMA)
    assert summary["design"]["sim"] == {"kind": "sets", "sets": 1, "axis": None, "at": None}
    (only,) = summary["sets"]
    assert (only["x_mm"], only["phi_deg"], only["successes"], only["trials"]) == (3.5, 5, 98, 100)
    assert summary["best"]["value"] == pytest.approx(0.98)  # its own rate, not a map's 1.000
    assert summary["method"]["success"] is None and summary["kde"] == {}
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == []  # no checkerboard of a single cell


def test_two_sets_are_counts_too(runs: Path, capsys: pytest.CaptureFixture[str], tmp_path):
    out = tmp_path / "two"
    code, printed, err = analyze(runs / "two.mcap", "-o", out, capsys=capsys)
    assert code == 0 and err == "", err
    assert "simulated trials: 2 tested sets, so no maps" in printed
    summary = json.loads((out / "summary.json").read_text())
    assert summary["design"]["sim"]["kind"] == "sets"
    assert [(s["x_mm"], s["trials"]) for s in summary["sets"]] == [(-10.0, 20), (3.5, 20)]


def test_one_tested_x_draws_the_curve_along_phi(
    runs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "line"
    code, printed, err = analyze(runs / "line.mcap", "-o", out, capsys=capsys)
    assert code == 0 and err == "", err
    assert "17 sets at one x (3.5 mm), so no 2-D maps" in printed
    summary = json.loads((out / "summary.json").read_text())
    jsonschema.validate(summary, SCHEMA)
    assert summary["design"]["sim"] == {"kind": "line", "sets": 17, "axis": "phi_deg", "at": 3.5}
    assert [s["phi_deg"] for s in summary["sets"]] == list(range(-40, 45, 5))
    assert sorted(p.name for p in out.glob("*.png")) == ["curve_success.png"]
    assert (out / "curve_success.png").read_bytes()[:4] == b"\x89PNG"


def test_real_trials_show_in_the_terminal_counted_in_trials(
    runs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "real"
    code, printed, err = analyze(runs / "real.mcap", "-o", out, "-v", capsys=capsys)
    assert code == 0, err
    assert "real trials per set" in printed
    row = next(s for s in printed.splitlines() if "4/4" in s)
    assert "0.40-1.00" in row and "5.0" in row  # counts, exact interval, mean d
    assert "4 trials in 1 set" in printed
    assert "samples" not in err and "Spearman n/a" not in printed
    # with the simulator: its cell beside the robot's, and no empty rank correlation
    code, printed, err = analyze(
        runs / "best.mcap", runs / "real.mcap", "-o", tmp_path / "both", capsys=capsys
    )
    assert code == 0, err
    row = next(s for s in printed.splitlines() if "4/4" in s)
    assert "98/100" in row and "0.93-1.00" in row
    assert "Spearman" not in printed


def test_warnings_are_quiet_and_printed_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from recording_samples import killed_recording

    from piflog.recording.dataset import open_dataset

    torn = tmp_path / "torn.mcap"
    killed_recording(torn, "torn-session", after=3)
    assert any("was not closed" in w.text for w in open_dataset(torn).warnings)
    coarse = tmp_path / "coarse.mcap"  # few trials a cell: the bandwidth falls back
    write_sim_sweep(coarse, Grid.parse("x=0|5|10,phi=0|4|8"), reps=5, poses_per_trial=0)
    code, _, err = analyze(torn, "-o", tmp_path / "a", capsys=capsys)
    assert code == 0
    lines = err.splitlines()
    (closed,) = [w for w in lines if "was not closed" in w]  # once, with the repair
    assert closed.endswith("(piflog doctor --recover repairs it)")
    assert len(lines) == len(set(lines))
    code, _, quiet = analyze(coarse, "-o", tmp_path / "b", capsys=capsys)
    assert code == 0
    assert "fixed point" not in quiet and "Scott" not in quiet and "detail" not in quiet
    code, _, loud = analyze(coarse, "-o", tmp_path / "b", "-v", capsys=capsys)
    assert code == 0
    details = [w for w in loud.splitlines() if w.startswith("piflog: detail: ")]
    assert details and all("fixed point" in w for w in details)
    summary = json.loads((tmp_path / "b" / "summary.json").read_text())
    assert [f"piflog: detail: {f}" for f in summary["fallbacks"]] == details


def test_json_prints_the_tables_numbers(
    runs: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "json"
    code, printed, _ = analyze(
        runs / "sweep", runs / "real.mcap", "-o", out, "--json", "--no-displacement", capsys=capsys
    )
    assert code == 0
    data = json.loads(printed)  # one document, nothing else on stdout
    summary = json.loads((out / "summary.json").read_text())
    assert data["outdir"] == str(out) and "summary.json" in data["files"]
    for key in ("sessions", "best", "peaks", "real", "design", "counts"):
        assert data[key] == summary[key], key
    assert data["real"]["sets"][0]["mean_d"] == 5.0
    code, printed, _ = analyze(runs / "best.mcap", "-o", tmp_path / "j2", "--json", capsys=capsys)
    assert json.loads(printed)["sets"][0]["trials"] == 100
