"""Issue 27's smaller points, each as a user meets it: help texts that show every bracket,
``--version``, an interrupted command's message on a line of its own (on a real terminal),
labels on a simulated trial, sets outside the scene's geometry, calibrate's one-line error,
the docs citing only files that are there."""

from __future__ import annotations

import os
import pty
import re
import select
import signal
import sys
import time
from importlib import metadata
from pathlib import Path

import pytest
import typer
from rich.text import Text

from piflog.cli.main import build_app, main

ROOT = Path(__file__).resolve().parents[2]
PYTHON = sys.executable


def piflog(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


# --------------------------------------------------------------------------- help and version


def every_command() -> list[tuple[str, object]]:
    """(path, click command) of the root and every (sub)command."""
    found: list[tuple[str, object]] = []

    def walk(cmd: object, path: str) -> None:
        found.append((path, cmd))
        for name, sub in getattr(cmd, "commands", {}).items():
            walk(sub, f"{path} {name}")

    walk(typer.main.get_command(build_app([])), "piflog")
    return found


def test_no_help_text_loses_a_bracket_to_rich_markup():
    """`record real --help` showed "pip install 'piflog')": rich took [ur] for a style. Every
    help text, rendered as the help renders it, keeps its brackets (a literal one is written
    \\[ in the source)."""
    lost = []
    for path, cmd in every_command():
        texts = [("help", getattr(cmd, "help", None) or "")]
        texts += [(p.name, getattr(p, "help", None) or "") for p in getattr(cmd, "params", [])]
        for name, text in texts:
            if Text.from_markup(text).plain != text.replace("\\[", "["):
                lost.append(f"{path} {name}: {text!r}")
    assert not lost, lost
    assert len(every_command()) > 12


def test_record_real_help_shows_the_ur_extra(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "300")
    code, out, _ = piflog(capsys, "record", "real", "--help")
    assert code == 0 and "pip install 'piflog[ur]'" in out, out


def test_version_prints_the_package_version(capsys):
    code, out, err = piflog(capsys, "--version")
    assert (code, out, err) == (0, f"piflog {metadata.version('piflog')}\n", "")
    code, out, _ = piflog(capsys, "--help")
    assert code == 0 and "--version" in out


# --------------------------------------------------------------------------- a real terminal


def screen(raw: str) -> list[str]:
    """The lines a terminal shows for ``raw``: carriage return, erase-line and newline obeyed,
    colours and cursor modes dropped."""
    lines = [""]
    col = 0
    i = 0
    while i < len(raw):
        c = raw[i]
        if c == "\x1b":
            m = re.match(r"\x1b\[[0-9;?]*([A-Za-z])", raw[i:])
            assert m, repr(raw[i : i + 10])
            if m.group(1) == "K":  # erase in line: 2K the whole line, K its end
                lines[-1] = "" if m.group(0) == "\x1b[2K" else lines[-1][:col]
            elif m.group(1) == "A":  # cursor up (a bar of several lines)
                n = int(m.group(0)[2:-1] or 1)
                del lines[len(lines) - n :]
                lines.append("")
            i += len(m.group(0))
            continue
        if c == "\r":
            col = 0
        elif c == "\n":
            lines.append("")
            col = 0
        else:
            line = lines[-1]
            lines[-1] = line[:col] + c + line[col + 1 :]
            col += 1
        i += 1
    return [line.rstrip() for line in lines if line.strip()]


def on_terminal(args: list[str], ready: str, timeout: float = 60) -> tuple[int, str]:
    """Run ``args`` as the foreground job of a new pseudo-terminal, press Ctrl-C once
    ``ready`` shows (the terminal echoes ^C and signals the job), return its exit code and
    all it wrote."""
    pid, fd = pty.fork()
    if pid == 0:  # the child: the terminal's session leader
        try:
            # as a shell starts a foreground job: default dispositions, no signal blocked (the
            # pytest worker may hold an ignored or blocked SIGINT from an earlier test in it,
            # and exec keeps both: the full suite's Ctrl-C then never arrived)
            for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGQUIT):
                signal.signal(signum, signal.SIG_DFL)
            signal.pthread_sigmask(signal.SIG_SETMASK, set())
            os.chdir(ROOT)
            os.environ["COLUMNS"] = "100"
            os.execv(PYTHON, [PYTHON, *args])
        finally:
            os._exit(127)
    seen = b""
    sent = False
    deadline = time.monotonic() + timeout
    try:
        while time.monotonic() < deadline:
            if not sent and ready.encode() in seen:
                time.sleep(0.3)
                os.write(fd, b"\x03")
                sent = True
            readable, _, _ = select.select([fd], [], [], 0.1)
            if readable:
                try:
                    chunk = os.read(fd, 65536)
                except OSError:
                    break
                if not chunk:
                    break
                seen += chunk
    finally:
        if time.monotonic() >= deadline:
            os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        os.close(fd)
    assert sent, seen
    return os.waitstatus_to_exitcode(status), seen.decode(errors="replace")


def test_interrupted_message_starts_its_own_line_after_the_bar_and_the_echoed_ctrl_c():
    """After Ctrl-C the resume message landed on the progress-bar line. Whatever holds the
    line (a bar's last frame, the terminal's ^C echo), the message starts a line of its own."""
    script = (
        "import signal, sys, time\n"
        "from piflog.cli.common import interrupted\n"
        "got = []\n"
        "signal.signal(signal.SIGINT, lambda *_: got.append(1))\n"
        "sys.stderr.write('sweep ---- 40/165 ETA 0:00:10'); sys.stderr.flush()\n"
        "while not got: time.sleep(0.05)\n"
        "exit_ = interrupted(signal.SIGINT, 'resume with: piflog record sim --resume -o X')\n"
        "sys.exit(exit_.exit_code)\n"
    )
    code, raw = on_terminal(["-c", script], ready="ETA")
    assert code == 130
    lines = screen(raw)
    assert "piflog: interrupted: resume with: piflog record sim --resume -o X" in lines, lines


def test_ctrl_c_inside_a_command_says_interrupted_on_its_own_line(tmp_path):
    """A Ctrl-C that a command lets out ended it silently (typer turned it into exit 130):
    `calibrate` blocked on an image that never comes (a FIFO) and interrupted says so."""
    fifo = tmp_path / "shot.png"
    os.mkfifo(fifo)
    args = ["-m", "piflog.cli.main", "calibrate", str(fifo), "--board", "chessboard:9x6:0.025"]
    code, raw = on_terminal([*args, "-o", str(tmp_path / "c.yaml")], ready="finding the board")
    assert code == 130, raw
    assert "piflog: interrupted" in screen(raw), screen(raw)
    assert "Traceback" not in raw


# --------------------------------------------------------------------------- labels of a sim run


def test_labelling_a_simulated_trial_says_its_d_does_not_change(capsys, tmp_path):
    from recording_samples import write_recording

    from piflog.recording import open_dataset

    rec = tmp_path / "s.mcap"
    write_recording(rec, trials=3, images=0)
    before = open_dataset(rec).trials()["d"].to_list()
    code, out, err = piflog(capsys, "label", str(rec), "--trial", "2", "--d", "0")
    assert code == 0 and err == ""
    (line, kept) = out.strip().splitlines()
    assert line.startswith(f"{rec}: trial 2 labelled d=0 (bottle fell from the gripper); ")
    assert "a simulated trial: the label is kept beside the simulator's verdict" in line
    assert f"and does not change its d, which stays d={before[1]}" in line
    assert kept.startswith("labels kept in")
    assert open_dataset(rec).trials()["d"].to_list() == before


def test_labelling_a_real_trial_says_nothing_more(capsys, tmp_path):
    from recording_samples import log_trial

    from piflog.model import Grid
    from piflog.recording import Recorder, SessionInfo, open_dataset

    rec = tmp_path / "r.mcap"
    with (
        Recorder(rec, SessionInfo(source="real")) as r,
        r.trial(Grid.coarse().cells()[0], time_ns=10**9) as t,
    ):
        log_trial(t, 1, images=0)
    code, out, _ = piflog(capsys, "label", str(rec), "--trial", "1", "--d", "0")
    assert code == 0 and "simulated" not in out
    assert open_dataset(rec).trials()["d"].to_list() == [0]


# --------------------------------------------------------------------------- sets out of range


def test_sets_outside_the_scenes_geometry_are_named_with_the_range_it_allows():
    from piflog.model import Grid
    from piflog.scene import SceneGeometry

    geom = SceneGeometry()
    assert geom.x_limit_mm == geom.hole_pitch_mm / 2 == 37.5
    assert geom.out_of_range(30, -44) is None and geom.out_of_range(-37.5, 89.9) is None
    text = geom.out_of_range(300, 95)
    assert text is not None
    assert text.startswith("set x=300,phi=95: x = 300 mm and phi = 95 deg are outside")
    assert "x from -37.5 to 37.5 mm (half the 75 mm hole pitch" in text
    assert "phi between -90 and 90 deg" in text
    assert geom.grid_out_of_range(Grid.paper()) is None
    grid = geom.grid_out_of_range(Grid.parse("x=-60:60:30,phi=0"))
    assert grid is not None and grid.startswith("grid: x = -60, 60 mm are outside")
    wide = SceneGeometry(hole_pitch_mm=150.0)  # a wider crate allows more
    assert wide.out_of_range(60, 0) is None


def test_path_warns_of_a_set_outside_the_geometry_and_prints_it_all_the_same(capsys):
    code, out, err = piflog(capsys, "path", "--x", "500", "--phi", "4")
    assert code == 0 and "path for x=500 mm" in out
    assert err.startswith("piflog: warning: set x=500,phi=4: x = 500 mm is outside the sets")
    assert "x from -37.5 to 37.5 mm" in err and len(err.strip().splitlines()) == 1
    code, out, err = piflog(capsys, "path", "--x", "3.5", "--phi", "5")
    assert code == 0 and err == ""


# --------------------------------------------------------------------------- calibrate, docs


def test_calibrate_on_a_missing_image_is_one_line_without_opencvs_warning(capfd, tmp_path):
    """OpenCV logged '[ WARN:0@0.853] global loadsave.cpp ... imread_' on stderr (its own,
    below Python: capfd sees it) before the error."""
    (tmp_path / "bad.png").write_text("not an image")
    for name, why in (("missing.png", "no such file"), ("bad.png", "not a readable image")):
        capfd.readouterr()
        code = main(
            ["calibrate", str(tmp_path / name), "--board", "chessboard:9x6:0.025",
             "-o", str(tmp_path / "c.yaml")]
        )  # fmt: skip
        err = capfd.readouterr().err
        assert code == 2
        assert err == f"piflog: error: calibration image {tmp_path / name}: {why}\n"


def test_docs_cite_only_files_in_the_repository():
    """ARCHITECTURE.md cited `shared/paper.txt`, which is not in the repository. Every file
    path the docs quote (README, docs/, schemas/README.md) exists, but the outputs the tour
    itself makes under recordings/."""
    docs = [ROOT / "README.md", ROOT / "schemas" / "README.md"]
    docs += sorted((ROOT / "docs").rglob("*.md"))
    quoted = re.compile(r"`([\w.-]+(?:/[\w.-]+)+\.(?:txt|py|md|json|yaml|toml|csv|sh|pdf))`")
    missing = [
        f"{doc.relative_to(ROOT)}: {path}"
        for doc in docs
        for path in quoted.findall(doc.read_text())
        if not path.startswith("recordings/")
        and not (ROOT / path).exists()
        and not (doc.parent / path).exists()
    ]
    assert not missing, missing
    assert "shared/" not in (ROOT / "docs" / "ARCHITECTURE.md").read_text()


def test_the_readmes_re_test_example_is_a_set_the_simulator_does_well():
    """The README re-tested x = 3.5, phi = 5, the paper's best, which succeeds 17 of 100 in the
    simulator, with the reason only in docs/parts/fidelity.md. Its re-test and path examples
    now take a set of the simulator's best region (its measured truth, 40 trials a cell:
    tests/bench/data/sim_truth.json), and the paper's set is named with the reason beside."""
    import json

    readme = (ROOT / "README.md").read_text()
    retest = re.search(r"piflog record sim --grid x=([-\d.]+),phi=([-\d.]+) --reps 100", readme)
    assert retest, "no one-set re-test in the README"
    x, phi = float(retest.group(1)), float(retest.group(2))
    assert f"piflog path --x {retest.group(1)} --phi {retest.group(2)} --json" in readme
    truth = json.loads((ROOT / "tests" / "bench" / "data" / "sim_truth.json").read_text())
    cell = next(c for c in truth["grid"] if (c["x_mm"], c["phi_deg"]) == (x, phi))
    assert cell["successes"] / cell["trials"] >= 0.85, cell
    paper = next(c for c in truth["grid"] if (c["x_mm"], c["phi_deg"]) == (5.0, 4.0))
    assert paper["successes"] / paper["trials"] < 0.3  # the paper's set's neighbour cell
    said = readme[retest.start() : retest.start() + 1200]
    assert "x = 3.5" in said and "docs/parts/fidelity.md" in said


def test_the_readme_names_the_python_to_use_and_what_the_browser_test_needs():
    """The README hard-coded python3.11 and its test command did not say that the web-viewer
    test needs a browser. The two first commands stay as they are (runnable where python3.11
    is); beside them, what to use where the binary is named otherwise, and the install script
    of the browser."""
    readme = (ROOT / "README.md").read_text()
    first = re.findall(r"```bash\n(python3\.11 -m venv .*)\n```", readme)
    assert first[:2] == [
        "python3.11 -m venv .venv && . .venv/bin/activate && pip install . && piflog record sim "
        "-o recordings/demo && piflog analyze recordings/demo",
        "python3.11 -m venv .venv && . .venv/bin/activate && pip install -q -e '.[test,ray]' "
        "&& pytest",
    ]
    tests_at = readme.index("pip install -q -e '.[test,ray]' && pytest")
    assert "where it is named otherwise" in readme[:tests_at]
    after = readme[tests_at : tests_at + 600]
    assert "bash .ci/install-system-deps" in after and "chromium" in after
    assert (ROOT / ".ci" / "install-system-deps").exists()


def test_record_sim_warns_of_a_grid_outside_the_geometry(capsys, tmp_path):
    """`record sim --grid x=300,phi=0` runs (the user asked), but says the set is outside."""
    out = tmp_path / "far"
    args = ["record", "sim", "--grid", "x=300,phi=0", "--reps", "1", "--workers", "1",
            "--seed", "1", "-o", str(out)]  # fmt: skip
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "x = 300 mm" in err and "37.5" in err
    assert list(out.glob("shard-*.mcap"))
