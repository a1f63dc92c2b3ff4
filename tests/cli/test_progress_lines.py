"""Without a terminal (a log file, `| tee`), progress goes out as one line every
PROGRESS_LINE_S seconds (10 s; shortened here): trials done, rate, ETA. No bar characters."""

from __future__ import annotations

import re
import time

import pytest

from piflog.cli import common
from piflog.cli.main import main

LINE = re.compile(
    r"^sweep: (\d+)/(\d+) trials \((\d+) %\), [\d.]+ trials/s, elapsed \d+:\d\d, ETA \d+:\d\d$",
    re.M,
)


def test_record_sim_into_a_file_prints_a_progress_line_now_and_then(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, tmp_path
) -> None:
    monkeypatch.setattr(common, "PROGRESS_LINE_S", 0.25)
    capsys.readouterr()
    args = ["record", "sim", "--grid", "x=-5:5:5,phi=-8:8:4", "--reps", "1", "--seed", "2"]
    assert main([*args, "--workers", "1", "-o", str(tmp_path / "sweep")]) == 0
    out, err = capsys.readouterr()
    lines = LINE.findall(err)
    assert lines, err
    assert all(total == "15" and int(done) <= 15 for done, total, _ in lines), lines
    assert "━" not in err and "━" not in out  # no bar drawn into a file
    assert "15/15 trials" in out  # the command's own summary, as before


def test_a_progress_line_without_a_total_yet_and_with_a_field() -> None:
    with common.progress(unit="trials") as bar:
        task = bar.add_task("learn", total=None, rate="leader x=0,phi=8 1/1")
        assert common.progress_line(bar.tasks[0]).startswith("learn: 0, rate not known yet")
        time.sleep(0.05)
        bar.update(task, total=40, advance=4)
        line = common.progress_line(bar.tasks[0], "trials")
    assert re.match(r"learn: 4/40 trials \(10 %\), [\d.]+ trials/s, elapsed 0:00, ETA \d+:\d\d; "
                    r"leader x=0,phi=8 1/1$", line), line  # fmt: skip


def test_a_progress_line_in_bytes_counts_megabytes() -> None:
    # doctor counts bytes: "12435264/52414902 bytes, 1251190.3 bytes/s" was unreadable
    with common.progress(unit="bytes") as bar:
        task = bar.add_task("checking 3 recordings", total=52_414_902, rate="")
        time.sleep(0.05)
        bar.update(task, completed=12_435_264)
        line = common.progress_line(bar.tasks[0], "bytes")
    assert re.match(
        r"checking 3 recordings: 12\.4/52\.4 MB \(24 %\), [\d.]+ MB/s, elapsed 0:00, ETA \d+:\d\d$",
        line,
    ), line
