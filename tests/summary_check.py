"""Every recording the tests read holds the trial summary's promise: wherever a trial table is
read from trial summaries, the same files are read again from their messages (the path of a
file without one), and the two tables must be equal column by column, and the M3 peaks the
recorder summed up equal to those computed from the poses; and wherever ``info`` sums files
up from their trial summaries alone, the reader's sums of them must be the same. Installed for
the whole run by ``conftest.py``; a file the message path finds damaged is left out (there the
summary keeps rows the messages lost, by design: ``tests/recording/test_damage.py``).

Each file is checked once per run (by path, size and modification time).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import polars as pl

from piflog.analysis.displacement import peaks_table, read_series, recorded_peaks
from piflog.errors import PiflogError
from piflog.recording import info
from piflog.recording.dataset import Dataset, open_dataset

_checked: set[tuple[str, int, int]] = set()
#: The M3 peaks are compared on recordings of up to this many trials (reading every trial's
#: poses again costs seconds on the paper sweeps; the trial table is compared on all)
PEAKS_UP_TO = 1000
_trials = Dataset.trials  # the reader's own, unwrapped
_from_summaries = info._from_summaries


def _key(path: Path) -> tuple[str, int, int]:
    stat = path.stat()
    return (str(path), stat.st_size, stat.st_mtime_ns)


def check_files(files: tuple[Path, ...]) -> None:
    """Raise AssertionError where a file's trial summary and its messages disagree."""
    todo = [f for f in files if f.exists() and _key(f) not in _checked]
    summarised = Dataset(todo)
    todo = [f for f in todo if summarised.recorded(f) is not None]
    if not todo:
        return
    messages = Dataset(todo, summaries=False)
    try:
        expected = _trials(messages, include_incomplete=True)
    except PiflogError:
        return
    if messages.warnings:
        return  # damaged (or torn): the summary may keep more, by design
    got = _trials(Dataset(todo), include_incomplete=True)
    _assert_equal(got, expected, f"trial table of {', '.join(map(str, todo))}")
    complete = expected.filter(pl.col("complete"))
    if complete.height <= PEAKS_UP_TO:
        from_poses = peaks_table(read_series(messages, complete), complete)
        if not messages.warnings:  # a bulk chunk damaged (the table chunks read clean)
            _assert_equal(recorded_peaks(Dataset(todo), complete), from_poses, "M3 peaks")
    _checked.update(_key(f) for f in todo)


def _assert_equal(got: pl.DataFrame, expected: pl.DataFrame, what: str) -> None:
    assert got.columns == expected.columns, f"{what}: columns {got.columns} != {expected.columns}"
    assert got.height == expected.height, f"{what}: {got.height} rows != {expected.height}"
    for column in expected.columns:
        same = got[column].eq_missing(expected[column]).all()
        assert same, f"{what}: column {column} differs between the summary and the messages"


def check_info(files: list[Path], summed: Any) -> None:
    """``info``'s sums from the trial summaries alone (``summed``: the files' infos, the
    sessions and the table's rows) against those it makes through the reader."""
    dataset = open_dataset(files)
    infos, sessions, rows = summed
    assert infos == [info.file_info(dataset, f) for f in dataset.files], "info's files"
    assert sessions == dataset.sessions(), "info's sessions"
    assert rows == _trials(dataset).height, "info's trial table rows"


def install() -> None:
    """Check every trial table a test reads from trial summaries (wraps ``Dataset.trials``),
    and every ``info`` that needs no reader against the reader's."""

    def trials(self: Dataset, *, include_incomplete: bool = False) -> pl.DataFrame:
        table = _trials(self, include_incomplete=include_incomplete)
        if self.summaries:
            check_files(self.files)
        return table

    checked: Any = trials
    Dataset.trials = checked  # type: ignore[method-assign]

    def from_summaries(files: list[Path]) -> Any:
        summed = _from_summaries(files)
        if summed is not None:
            check_info(files, summed)
        return summed

    info._from_summaries = from_summaries
