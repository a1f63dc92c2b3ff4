"""A folder of recordings (a sweep's or a learning run's shards, a lab's sessions):
:func:`check_folder` checks every ``.mcap`` below it, one report each; :func:`recover_folder`
writes each into an output folder under the same relative name (and copies the folder's other
files, such as ``learn.json`` and ``markers.yaml``), refusing before it writes anything if any
of those files exists."""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

from piflog.errors import InputError, NotARecordingError, RecordingExistsError
from piflog.recording.doctor import DoctorReport, Finding, Progress, check_recording
from piflog.recording.recover import Recovery, recover_recording


@dataclass
class FolderReport:
    """:func:`check_folder` / :func:`recover_folder`: a report per recording, in path order;
    after a recovery what was written (``recoveries``, ``copied``: the folder's other files)
    and the recordings nothing could be read from (``skipped``: not written)."""

    folder: Path
    reports: list[DoctorReport] = field(default_factory=list)
    recoveries: list[Recovery] = field(default_factory=list)
    copied: list[Path] = field(default_factory=list)
    skipped: list[Path] = field(default_factory=list)

    @property
    def damaged(self) -> list[DoctorReport]:
        return [r for r in self.reports if r.damaged]

    @property
    def problems(self) -> int:
        return sum(len(r.findings) for r in self.reports)


def folder_recordings(folder: str | os.PathLike[str]) -> list[Path]:
    """Every ``.mcap`` below ``folder`` (shards, round records, label sidecars), in path
    order; :class:`InputError` for a folder that holds none."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError(f"{root}: no such folder")
    found = sorted(p for p in root.rglob("*.mcap") if p.is_file())
    if not found:
        raise InputError(f"{root}: folder holds no .mcap recording")
    return found


def _unreadable(path: Path, exc: InputError) -> DoctorReport:
    """The report of a file in a folder that is no MCAP at all (an empty shard of a killed
    run, a foreign file): damage, with nothing to recover."""
    problem = str(exc).removeprefix(f"{path}: ")
    size = path.stat().st_size if path.is_file() else 0
    return DoctorReport(path, size, findings=[Finding("file", problem)], readable=False)


def _folder_progress(progress: Progress | None, done_before: int) -> Progress | None:
    if progress is None:
        return None
    return lambda done: progress(done_before + done)


def check_folder(folder: str | os.PathLike[str], progress: Progress | None = None) -> FolderReport:
    """Check every recording below ``folder`` (:func:`check_recording`); ``progress`` gets the
    bytes done over all of them."""
    root = Path(folder)
    result = FolderReport(root)
    done = 0
    for path in folder_recordings(root):
        try:
            result.reports.append(check_recording(path, _folder_progress(progress, done)))
        except NotARecordingError as exc:
            result.reports.append(_unreadable(path, exc))
        done += result.reports[-1].size
    return result


def recover_folder(
    folder: str | os.PathLike[str],
    out_dir: str | os.PathLike[str],
    progress: Progress | None = None,
) -> FolderReport:
    """Check every recording below ``folder`` and write everything intact of each to
    ``out_dir`` under the same relative name (:func:`recover_recording`); the folder's other
    files are copied as they are. ``out_dir`` may exist, but none of the files to write may:
    that is refused (:class:`RecordingExistsError`) before anything is written. The input
    is only read."""
    root, out = Path(folder), Path(out_dir)
    recordings = folder_recordings(root)
    if out.resolve() == root.resolve() or root.resolve() in out.resolve().parents:
        raise InputError(f"{out}: inside {root}; the repaired copies go to a folder of their own")
    if out.exists() and not out.is_dir():
        raise RecordingExistsError(f"{out}: already exists and is not a folder")
    if not out.exists() and not out.parent.is_dir():
        raise InputError(f"{out}: folder {out.parent} does not exist")
    others = sorted(
        p for p in root.rglob("*") if p.is_file() and p.suffix != ".mcap" and p not in recordings
    )
    taken = [out / p.relative_to(root) for p in (*recordings, *others)]
    taken = [p for p in taken if p.exists()]
    if taken:
        more = f" (and {len(taken) - 1} more)" if len(taken) > 1 else ""
        raise RecordingExistsError(
            f"{taken[0]}: already exists{more}; piflog never overwrites a file (give another "
            "--recover folder)"
        )
    result = FolderReport(root)
    done = 0
    for path in recordings:
        target = out / path.relative_to(root)
        target.parent.mkdir(parents=True, exist_ok=True)
        try:
            report, recovery = recover_recording(path, target, _folder_progress(progress, done))
        except NotARecordingError as exc:
            result.reports.append(_unreadable(path, exc))
            result.skipped.append(path)
        else:
            result.reports.append(report)
            result.recoveries.append(recovery)
        done += result.reports[-1].size
    for path in others:
        target = out / path.relative_to(root)
        target.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "rb") as source, open(target, "xb") as copy:
            shutil.copyfileobj(source, copy)
        shutil.copystat(path, target)
        result.copied.append(target)
    return result
