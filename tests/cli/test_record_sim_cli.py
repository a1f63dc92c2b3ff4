"""`piflog record sim` as a new user meets it: a live view that cannot connect, counts in the
singular, options that do not fit together, an existing file as the output (real subprocesses,
real pybullet, a one-cell grid)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from piflog.recording import open_dataset

ROOT = Path(__file__).resolve().parents[2]
ONE_CELL = ["record", "sim", "--grid", "x=0,phi=4", "--reps", "1", "--seed", "2", "--workers", "1"]


def piflog(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "piflog.cli.main", *args],
        capture_output=True, text=True, cwd=ROOT, timeout=300, env=env,
    )  # fmt: skip


def warnings(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.startswith("piflog: warning:")]


def test_unreachable_viewer_is_one_warning_and_the_sweep_goes_on(tmp_path: Path) -> None:
    out = tmp_path / "connect"
    r = piflog(*ONE_CELL, "-o", str(out), "--connect", "rerun+http://127.0.0.1:9/proxy")
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    assert warnings(r.stderr) == [
        "piflog: warning: no Rerun viewer reachable at rerun+http://127.0.0.1:9/proxy "
        "(Connection refused): recording without the live view"
    ]
    assert open_dataset(out).trials().height == 1


def test_rerun_without_a_display_is_one_warning(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    out = tmp_path / "spawn"
    r = piflog(*ONE_CELL, "-o", str(out), "--rerun", env=env)
    assert r.returncode == 0, r.stderr
    assert warnings(r.stderr) == [
        "piflog: warning: cannot open a Rerun viewer: no display (DISPLAY and WAYLAND_DISPLAY "
        "are unset): recording without the live view"
    ]
    assert open_dataset(out).trials().height == 1


def test_counts_of_one_are_singular(tmp_path: Path) -> None:
    r = piflog(*ONE_CELL, "-o", str(tmp_path / "one"))
    assert r.returncode == 0, r.stderr
    line = r.stdout.strip().splitlines()[-1]
    assert line.startswith("1/1 trial, ") and "(" in line
    assert ", 1 worker)" in line and " 1 trials" not in line and "1 workers" not in line
    assert ("1 success (" in line) or ("0 successes (" in line)


def test_options_that_do_not_fit_are_one_line_errors(tmp_path: Path, capsys) -> None:
    from piflog.cli.main import main

    existing = tmp_path / "existing.mcap"
    existing.write_bytes(b"keep")
    folder = tmp_path / "sweep"
    folder.mkdir()
    cases = [
        (["-o", str(existing)], f"{existing}: is a file", "--resume"),
        (["-o", str(folder)], "--resume finishes it, or another -o", None),
        (["--fps", "5", "-o", str(tmp_path / "new")], "--fps 5 needs --images", None),
    ]
    for args, needle, absent in cases:  # the CLI's entry point, in this process
        capsys.readouterr()
        assert main(["record", "sim", "--grid", "x=0,phi=4", *args]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and needle in err, err
        assert absent is None or absent not in err, err
    assert existing.read_bytes() == b"keep" and not (tmp_path / "new").exists()


def test_workers_help_names_processes_and_ray_actors_apart() -> None:
    r = piflog("record", "sim", "--help", env={**os.environ, "COLUMNS": "200"})
    assert r.returncode == 0
    assert "Worker processes (with --backend ray: Ray actors)" in r.stdout
