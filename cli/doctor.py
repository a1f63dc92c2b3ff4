"""`piflog doctor`: check a recording for damage and, on request, write a repaired copy."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Annotated

import typer

from piflog.errors import RecordingExistsError
from piflog.recording.doctor import DoctorReport, check_recording, recover_recording
from piflog.recording.mcapio import check_magic

from .common import console, err_console, plural, progress


def command(
    path: Annotated[
        Path, typer.Argument(help="The recording (.mcap) to check.", show_default=False)
    ],
    recover: Annotated[
        Path | None,
        typer.Option(
            "--recover",
            metavar="OUT",
            help="Also write everything intact to OUT, a new fully indexed .mcap "
            "(OUT must not exist; the input is never modified).",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Check a recording for damage; with --recover OUT, write a repaired copy.

    Checks the MCAP magic, the summary and indexes, every chunk's CRC,
    and every JSON message against the JSON Schema of its channel
    (protobuf messages must parse).

    Exit code 0: clean. 1: damage found (each finding is listed).
    2: bad input (a missing file, not an MCAP file, OUT already exists).

    Each problem is listed with its byte offset and what it costs (the
    trials lost). A recording whose writer was killed has no summary: that
    is damage too. --recover OUT writes every intact chunk and message (every
    ended trial) into a new, fully indexed file. The input is never modified.
    """
    check_magic(path)  # bad input fails before anything is shown or written
    if recover is not None and recover.exists():
        raise RecordingExistsError(f"{recover}: already exists; piflog never overwrites a file")
    bar = progress(transient=True) if err_console.is_terminal else None
    with bar or contextlib.nullcontext():
        task = bar.add_task("checking", total=path.stat().st_size, rate="") if bar else None

        def advance(done: int) -> None:
            if bar is not None and task is not None:
                bar.update(task, completed=done)

        if recover is None:
            report = check_recording(path, advance)
            recovery = None
        else:
            report, recovery = recover_recording(path, recover, advance)
    _print_report(report)
    if recovery is not None:
        console.print(
            f"recovered: {recovery.out} ({plural(recovery.messages, 'message')} in "
            f"{plural(recovery.chunks, 'chunk')}, indexed)",
            markup=False,
            soft_wrap=True,
        )
    if report.damaged:
        raise typer.Exit(1)


def _print_report(report: DoctorReport) -> None:
    kind = "indexed" if report.indexed else "no summary, scanned linearly"
    line = f"{report.path}: {plural(report.size, 'byte')}, {kind}; "
    line += f"{plural(report.chunks_checked, 'chunk')} and "
    line += f"{plural(report.messages_checked, 'message')} checked"
    console.print(line, markup=False, soft_wrap=True)
    for note in report.notes:
        console.print(f"  note: {note}", markup=False, soft_wrap=True)
    for finding in report.findings:
        console.print(f"  DAMAGE {finding}", markup=False, soft_wrap=True)
    n = len(report.findings)
    verdict = f"{plural(n, 'problem')} found" if report.damaged else "clean"
    console.print(f"{report.path}: {verdict}", markup=False, soft_wrap=True)
