"""The one CSV reader of the sessions: plans, segments and ROS bag trial windows.

Every file has a header row; blank lines are skipped; a UTF-8 byte order mark (what a
spreadsheet writes) is accepted. Errors name the file, the line and what was expected.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from piflog.errors import InputError


@dataclass(frozen=True)
class CsvRow:
    line: int  # 1-based line in the file
    cells: dict[str, str]  # column -> stripped text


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
    expected = ",".join(required) + "".join(f"[,{name}]" for name in optional)
    if not p.is_file():
        raise InputError(f"{what} {p}: no such file (expected a CSV with header {expected})")
    try:
        with open(p, newline="", encoding="utf-8-sig") as f:
            rows = [
                (line, r)
                for line, r in enumerate(csv.reader(f), start=1)
                if any(c.strip() for c in r)
            ]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{what} {p}: cannot read as CSV ({exc})") from None
    header = [h.strip().lower() for h in rows[0][1]] if rows else []
    rest = header[len(required) :]
    if (
        header[: len(required)] != list(required)
        or not set(rest) <= set(optional)
        or len(set(rest)) != len(rest)
    ):
        raise InputError(f"{what} {p}: header {','.join(header)!r}, expected {expected}")
    out = []
    for line, row in rows[1:]:
        if len(row) != len(header):
            raise InputError(f"{what} {p}:{line}: {len(row)} fields, expected {len(header)}")
        out.append(CsvRow(line, dict(zip(header, (c.strip() for c in row), strict=True))))
    if not out:
        raise InputError(f"{what} {p}: no rows below the header {','.join(header)}")
    return header, out
