"""`piflog doctor`: check a recording (or every recording of a folder) for damage and, on
request, write repaired copies."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from piflog.errors import RecordingExistsError
from piflog.recording.doctor import DoctorReport, check_recording
from piflog.recording.folders import FolderReport, check_folder, folder_recordings, recover_folder
from piflog.recording.mcap.records import check_magic
from piflog.recording.recover import recover_recording

from .common import console, plural, progress


def command(
    path: Annotated[
        Path,
        typer.Argument(
            help="The recording (.mcap) to check, or a folder: every .mcap below it (a sweep's "
            "or a learning run's shards).",
            show_default=False,
        ),
    ],
    recover: Annotated[
        Path | None,
        typer.Option(
            "--recover",
            metavar="OUT",
            help="Also write everything intact to OUT, a new fully indexed .mcap (OUT must not "
            "exist; the input is never modified). For a folder OUT is a folder: each recording "
            "repaired under its own name, the other files copied; none of them may exist.",
            show_default=False,
        ),
    ] = None,
) -> None:
    """Check a recording, or every recording of a folder, for damage; with --recover OUT,
    write repaired copies.

    Checks the MCAP magic, the summary and indexes, every chunk's CRC,
    and every JSON message against the JSON Schema of its channel
    (protobuf messages must parse).

    Exit code 0: clean. 1: damage found (each finding is listed).
    2: bad input (a missing file, not an MCAP file, OUT already exists).

    Each problem is listed with its byte offset and what it costs (the
    trials lost). A recording whose writer was killed has no summary: that
    is damage too. --recover OUT writes every intact chunk and message (every
    ended trial) into a new, fully indexed file. The input is never modified.

    A folder (a killed sweep's shards): one report per recording and a total; --recover
    OUTDIR repairs them all into OUTDIR under the same names, copies the folder's other files
    (learn.json, markers.yaml) and refuses, before writing anything, if any of them exists.
    """
    if path.is_dir():
        _folder(path, recover)
        return
    check_magic(path)  # bad input fails before anything is shown or written
    if recover is not None and recover.exists():
        raise RecordingExistsError(f"{recover}: already exists; piflog never overwrites a file")
    with progress(transient=True, unit="bytes") as bar:
        task = bar.add_task("checking", total=path.stat().st_size, rate="")

        def advance(done: int) -> None:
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


def _folder(folder: Path, recover: Path | None) -> None:
    files = folder_recordings(folder)  # a folder without recordings fails before any output
    total = sum(f.stat().st_size for f in files)
    with progress(transient=True, unit="bytes") as bar:
        task = bar.add_task(f"checking {plural(len(files), 'recording')}", total=total, rate="")

        def advance(done: int) -> None:
            bar.update(task, completed=done)

        if recover is None:
            result = check_folder(folder, advance)
        else:
            result = recover_folder(folder, recover, advance)
    for report in result.reports:
        _print_report(report)
    _print_total(result)
    if recover is not None:
        _print_recovery(result, recover)
    if result.damaged:
        raise typer.Exit(1)


def _print_total(result: FolderReport) -> None:
    n, damaged = len(result.reports), len(result.damaged)
    line = f"total: {plural(n, 'recording')} in {result.folder}: {n - damaged} clean"
    if damaged:
        line += f", {damaged} damaged ({plural(result.problems, 'problem')})"
    console.print(line, markup=False, soft_wrap=True)


def _print_recovery(result: FolderReport, out: Path) -> None:
    messages = sum(r.messages for r in result.recoveries)
    chunks = sum(r.chunks for r in result.recoveries)
    console.print(
        f"recovered: {plural(len(result.recoveries), 'recording')} into {out} "
        f"({plural(messages, 'message')} in {plural(chunks, 'chunk')}, indexed)",
        markup=False,
        soft_wrap=True,
    )
    for path in result.skipped:
        console.print(
            f"  not recovered: {path} (nothing in it reads as MCAP)", markup=False, soft_wrap=True
        )
    if result.copied:
        names = ", ".join(str(p.relative_to(out)) for p in result.copied)
        console.print(f"  copied as they are: {names}", markup=False, soft_wrap=True)


def _print_report(report: DoctorReport) -> None:
    if not report.readable:
        console.print(f"{report.path}: {plural(report.size, 'byte')}", markup=False, soft_wrap=True)
    else:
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
