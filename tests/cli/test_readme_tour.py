"""The README's tour runs as printed: its `record sim` of recordings/small and every `view` of
it, read from README.md itself (on a small grid, so it takes seconds; a fixed seed, so there are
failed trials to view), plus `piflog path`."""

from __future__ import annotations

import re
import shlex
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from piflog.recording import open_dataset

ROOT = Path(__file__).resolve().parents[2]
SMALL_GRID = "x=0|10,phi=4"  # holds the README's x=0,phi=4; 2 cells, 4 trials with --reps 2


def readme_commands() -> list[str]:
    """Every `piflog ...` line of the README's bash blocks, continuation lines joined and
    comments dropped."""
    text = (ROOT / "README.md").read_text()
    commands = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            if words[:1] == ["piflog"]:
                commands.append(shlex.join(words))
    return commands


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def as_run_here(command: str, root: Path) -> list[str]:
    """The README's command for this test: recordings/ under ``root``, the small grid."""
    words = shlex.split(command)[1:]
    words = [w.replace("recordings/", f"{root}/recordings/") for w in words]
    if "--grid" in words:
        words[words.index("--grid") + 1] = SMALL_GRID
        words += ["--seed", "5"]
    return [sys.executable, "-m", "piflog.cli.main", *words]


def run(args: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(args, capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_readme_tour_runs_as_printed(tmp_path: Path) -> None:
    commands = readme_commands()
    record = [c for c in commands if c.startswith("piflog record sim") and "recordings/small" in c]
    views = [c for c in commands if c.startswith("piflog view recordings/small")]
    assert len(record) == 1 and len(views) >= 3, commands
    (tmp_path / "recordings").mkdir()
    r = run(as_run_here(record[0], tmp_path))
    assert r.returncode == 0, r.stderr
    small = tmp_path / "recordings" / "small"
    assert open_dataset(small).warnings == []
    for view in views:
        args = as_run_here(view, tmp_path)
        if "--serve-web" not in args:
            r = run(args)
            assert r.returncode == 0, (view, r.stderr)
            assert "wrote " in r.stdout, view
            continue
        args += ["--web-port", str(free_port()), "--grpc-port", str(free_port())]
        server = subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
            # a shell running the tests in the background may ignore SIGINT; a terminal does not
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )  # fmt: skip
        try:
            assert server.stdout is not None
            for line in server.stdout:  # "wrote ...", then "serving ...: open URL"
                if line.startswith("serving "):
                    break
            else:
                pytest.fail(f"{view}: no 'serving' line; {server.stderr.read()}")  # type: ignore[union-attr]
            server.send_signal(signal.SIGINT)  # Ctrl-C: the server stops, the view stays
            assert server.wait(timeout=30) == 130  # 128 + SIGINT, as every interrupted command
        finally:
            if server.poll() is None:
                server.kill()
                server.wait()
    names = sorted(p.name for p in small.rglob("*.view.rrd"))
    assert names == [
        "shard-000.trial2.view.rrd",
        "small.failed.view.rrd",
        "small.x0_phi4.view.rrd",
        "small.x0_phi4_rep2.view.rrd",
    ], names
    # on the folder, a trial number is ambiguous: the error says to name a file or a key
    r = run([sys.executable, "-m", "piflog.cli.main", "view", str(small), "--trial", "2"])
    assert r.returncode == 2 and "trial numbers count within one file" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    path = [c for c in commands if c.startswith("piflog path")]
    assert path and run(as_run_here(path[0], tmp_path)).returncode == 0


def test_readme_compare_runs_as_printed(tmp_path: Path) -> None:
    """The tour's `compare` of recordings/sweep and recordings/lab, and its `analyze` of both
    that is refused, run as printed. The two runs stand in for the tour's paper-grid sweeps
    (2925 trials each): small sweeps of the default scene and of an edited lab scene, written
    with the real recorder, each recording its scene as `record sim` does."""
    from synthetic_sweep import write_sim_sweep

    from piflog.model import Grid
    from piflog.scene import SceneConfig

    commands = readme_commands()
    (compare,) = [c for c in commands if c.startswith("piflog compare")]
    (refused,) = [
        c for c in commands if c.startswith("piflog analyze") and "recordings/lab" in c.split()
    ]
    lab = SceneConfig.from_dict({"geometry": {"hole_clearance_mm": 3.0}})
    for name, scene, rate in (("sweep", SceneConfig(), 1.0), ("lab", lab, 0.6)):
        folder = tmp_path / "recordings" / name
        folder.mkdir(parents=True)
        write_sim_sweep(folder / "shard-000.mcap", Grid.parse("x=-5:10:5,phi=0:8:4"), reps=5,
                        poses_per_trial=0, scene=scene.to_dict(), rate=rate)  # fmt: skip
    r = run(as_run_here(compare, tmp_path))
    assert r.returncode == 0, r.stderr
    assert "scenes differ" in r.stdout and "geometry.hole_clearance_mm: 1.8 -> 3.0" in r.stdout
    out = tmp_path / "recordings" / "sweep-vs-lab"  # where the README says it lands
    assert {"compare.json", "compare.rrd", "compare_success.png"} <= {p.name for p in out.iterdir()}
    r = run(as_run_here(refused, tmp_path))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "2 different scenes" in r.stderr and "--pool" in r.stderr
