"""The one CSV reader: plans, segments, ROS bag trial windows, wrench streams and labels.

Every file has a header row; blank lines are skipped; a UTF-8 byte order mark (what a
spreadsheet writes) is accepted. Errors are one line naming the kind of file (``what``; none
when it is empty), the file, the line and what was expected. In the core (stdlib only), so that
the recording layer's labels read their CSV with it too.
:func:`follow_csv_rows` goes on reading the rows another program appends to a file (a sensor
logging beside a live camera), with the same rules.
"""

from __future__ import annotations

import csv
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

from piflog.errors import InputError


@dataclass(frozen=True)
class CsvRow:
    line: int  # 1-based line in the file
    cells: dict[str, str]  # column -> stripped text


def _expected(required: Sequence[str], optional: Sequence[str]) -> str:
    return ",".join(required) + "".join(f"[,{name}]" for name in optional)


def _named(what: str, p: Path) -> str:
    """What starts every message about the file: ``plan plan.csv``, or the file alone."""
    return f"{what} {p}" if what else str(p)


def _header(
    p: Path, what: str, cells: list[str], required: Sequence[str], optional: Sequence[str]
) -> list[str]:
    """The header, checked: ``required`` in order, then any of ``optional`` once each."""
    header = [h.strip().lower() for h in cells]
    rest = header[len(required) :]
    if (
        header[: len(required)] != list(required)
        or not set(rest) <= set(optional)
        or len(set(rest)) != len(rest)
    ):
        expected = _expected(required, optional)
        raise InputError(f"{_named(what, p)}: header {','.join(header)!r}, expected {expected}")
    return header


def _open(p: Path, what: str, required: Sequence[str], optional: Sequence[str]) -> IO[str]:
    if not p.is_file():
        raise InputError(
            f"{_named(what, p)}: no such file (expected a CSV with header "
            f"{_expected(required, optional)})"
        )
    try:
        return open(p, newline="", encoding="utf-8-sig")
    except OSError as exc:
        raise InputError(f"{_named(what, p)}: cannot read as CSV ({exc})") from None


def read_csv_rows(
    path: str | os.PathLike[str],
    *,
    what: str,
    required: Sequence[str],
    optional: Sequence[str] = (),
) -> tuple[list[str], list[CsvRow]]:
    """The header and rows of a CSV whose header starts with ``required`` (in that order),
    followed by any of ``optional`` (in any order, each once). Returns at least one row."""
    p = Path(path)
    try:
        with _open(p, what, required, optional) as f:
            rows = [
                (line, r)
                for line, r in enumerate(csv.reader(f), start=1)
                if any(c.strip() for c in r)
            ]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{_named(what, p)}: cannot read as CSV ({exc})") from None
    header = _header(p, what, rows[0][1] if rows else [], required, optional)
    out = [_row(p, what, header, line, row) for line, row in rows[1:]]
    if not out:
        raise InputError(f"{_named(what, p)}: no rows below the header {','.join(header)}")
    return header, out


def _row(p: Path, what: str, header: list[str], line: int, row: list[str]) -> CsvRow:
    if len(row) != len(header):
        raise InputError(f"{_named(what, p)}:{line}: {len(row)} fields, expected {len(header)}")
    return CsvRow(line, dict(zip(header, (c.strip() for c in row), strict=True)))


def read_csv_header(
    path: str | os.PathLike[str],
    *,
    what: str,
    required: Sequence[str],
    optional: Sequence[str] = (),
) -> list[str]:
    """The checked header of a CSV whose rows may still be being written (its first
    non-blank line; see :func:`follow_csv_rows`)."""
    p = Path(path)
    try:
        with _open(p, what, required, optional) as f:
            for text in f:
                cells = next(csv.reader([text]), [])
                if any(c.strip() for c in cells):
                    return _header(p, what, cells, required, optional)
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{_named(what, p)}: cannot read as CSV ({exc})") from None
    return _header(p, what, [], required, optional)  # no header: the error names what is wanted


def follow_csv_rows(
    path: str | os.PathLike[str],
    *,
    what: str,
    header: list[str],
    stop: Callable[[], bool],
    poll_s: float = 0.005,
    wait: bool = True,
) -> Iterator[CsvRow]:
    """The rows below the header of a CSV that another program is writing (a sensor logging
    beside a live camera): those there already, then each line as it is completed (at its
    newline), until ``stop()``; every ``poll_s`` while there is nothing new. The same rules as
    :func:`read_csv_rows` (a row of the wrong width is an :class:`InputError`). With
    ``wait=False``, only the rows complete now."""
    p = Path(path)
    with open(p, newline="", encoding="utf-8-sig") as f:
        line, partial, seen_header = 0, "", False
        while not stop():
            text = f.readline()
            if not text:
                if not wait:
                    return
                time.sleep(poll_s)
                continue
            partial += text
            if not partial.endswith("\n"):
                continue  # the writer is in the middle of the line
            line += 1
            cells = next(csv.reader([partial]), [])
            partial = ""
            if not any(c.strip() for c in cells):
                continue
            if not seen_header:
                seen_header = True
                continue
            yield _row(p, what, header, line, cells)
