"""`piflog view`'s library half: pick trials of a dataset, write them to one ``.rrd``.

::

    ds = open_dataset("recordings/demo")
    chosen = select_trials(ds, failed=True)
    write_view(ds, chosen, Path("demo.view.rrd"))

The ``.rrd`` is written to a temporary name beside the target and moved into place when it is
complete, so an interrupted run never leaves half a file under the target's name.
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
import rerun as rr

from piflog.errors import InputError
from piflog.model import ActionParams, OutcomeLabel
from piflog.recording.reader import Dataset
from piflog.viz.blueprints import MAX_SIDE_BY_SIDE, TrialLayout, TrialView, view_blueprint
from piflog.viz.trial import TrialPaths, TrialSummary, log_trial

#: Without a selection, a dataset with at most this many trials is shown whole.
DEFAULT_ALL_LIMIT = MAX_SIDE_BY_SIDE

APPLICATION_ID = "piflog"


@dataclass(frozen=True)
class SelectedTrial:
    file: str
    trial: int
    view: TrialView
    row: dict[str, Any]
    short: str  # "trial 12", or "f2 trial 12" when several files are shown


def _title(row: dict[str, Any], multi_file: bool, file_index: int) -> str:
    d = row.get("d")
    verdict = "incomplete" if not row["complete"] else ("?" if d is None else f"d={d}")
    if d is not None:
        verdict = ("✓ " if OutcomeLabel(int(d)).is_success else "✗ ") + verdict
    where = f"f{file_index + 1} " if multi_file else ""
    return f"{where}trial {row['trial']} · x={row['x_mm']:g} φ={row['phi_deg']:g} · {verdict}"


def select_trials(
    ds: Dataset,
    *,
    trial: int | None = None,
    params: ActionParams | None = None,
    failed: bool = False,
    all_trials: bool = False,
) -> list[SelectedTrial]:
    """The trials `piflog view` converts: one selector, or none (then every trial of a small
    dataset; a large one needs a selector). Incomplete trials are included (shown as such)."""
    if sum([trial is not None, params is not None, failed, all_trials]) > 1:
        raise InputError("choose one of --trial, --set, --failed, --all")
    table = ds.trials(include_incomplete=True)
    what = ", ".join(str(f) for f in ds.files)
    if table.is_empty():
        raise InputError(f"{what}: holds no trials")
    if trial is not None:
        chosen = table.filter(pl.col("trial") == trial)
        if chosen.is_empty():
            last = max(table["trial"].to_list())
            raise InputError(f"--trial {trial}: no such trial in {what} (trials 1..{last})")
    elif params is not None:
        chosen = table.filter(
            ((pl.col("x_mm") - params.x_mm).abs() < 1e-6)
            & ((pl.col("phi_deg") - params.phi_deg).abs() < 1e-6)
        )
        if chosen.is_empty():
            raise InputError(f"--set {params}: no trial with these parameters in {what}")
    elif failed:
        chosen = table.filter(pl.col("complete") & (pl.col("success") == False))  # noqa: E712
        if chosen.is_empty():
            raise InputError(f"--failed: {what} holds no failed trial")
    elif all_trials or table.height <= DEFAULT_ALL_LIMIT:
        chosen = table
    else:
        raise InputError(
            f"{what}: holds {table.height} trials; choose with --trial N, --set x=..,phi=.., "
            "--failed or --all"
        )
    file_order = {str(f): i for i, f in enumerate(ds.files)}
    multi_file = chosen["file"].n_unique() > 1
    out = []
    for row in chosen.iter_rows(named=True):
        index = file_order.get(row["file"], 0)
        tag = (
            f"f{index + 1}_trial_{row['trial']:04d}" if multi_file else f"trial_{row['trial']:04d}"
        )
        view = TrialView(paths=TrialPaths(tag), title=_title(row, multi_file, index))
        short = f"f{index + 1} trial {row['trial']}" if multi_file else f"trial {row['trial']}"
        out.append(
            SelectedTrial(
                file=row["file"], trial=int(row["trial"]), view=view, row=row, short=short
            )
        )
    return out


def default_output(ds: Dataset) -> Path:
    """``NAME.view.rrd`` beside the input (for a folder: inside it, named after it)."""
    first = ds.files[0]
    if len(ds.files) == 1:
        return first.with_name(first.name.removesuffix(".mcap") + ".view.rrd")
    common = Path(os.path.commonpath([str(f.parent) for f in ds.files]))
    return common / f"{common.name}.view.rrd"


def default_layout(count: int) -> TrialLayout:
    return "side" if count <= MAX_SIDE_BY_SIDE else "overlay"


def rerun_binary() -> Path:
    """The `rerun` executable shipped with the installed rerun-sdk (the one that wrote the
    files, so viewer and data match). Run it directly: ``python -m rerun`` is a wrapper process
    that a signal would end without ending the viewer or server behind it."""
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return Path(override)
    import rerun_cli

    binary = Path(rerun_cli.__file__).with_name("rerun")
    if not binary.exists():
        raise InputError(f"{binary}: the rerun-sdk install has no rerun binary")
    return binary


def new_stream(application_id: str = APPLICATION_ID) -> rr.RecordingStream:
    """A stream of its own (no global state), with Rerun's wall-clock timelines off: piflog
    names its own ``log_time`` (the recording's clock)."""
    rec = rr.RecordingStream(application_id, recording_id=uuid.uuid4())
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    return rec


def write_view(
    ds: Dataset,
    selected: Sequence[SelectedTrial],
    out: Path,
    *,
    layout: TrialLayout | None = None,
    on_trial: Callable[[SelectedTrial, TrialSummary], None] | None = None,
) -> list[TrialSummary]:
    """Write ``selected`` to ``out`` (an ``.rrd`` with its blueprint); returns what each held."""
    if out.suffix != ".rrd":
        raise InputError(f"{out}: the output must be an .rrd file")
    if not out.parent.is_dir():
        raise InputError(f"{out}: folder {out.parent} does not exist")
    chosen_layout = layout or default_layout(len(selected))
    blueprint = view_blueprint([s.view for s in selected], chosen_layout)
    sessions = {str(f): ds.index(f).session or {} for f in ds.files}
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    rec = new_stream()
    summaries: list[TrialSummary] = []
    try:
        rec.save(tmp, default_blueprint=blueprint)
        rec.send_recording_name(out.name.removesuffix(".rrd"))
        for index, sel in enumerate(selected):
            summary = log_trial(
                rec,
                ds,
                sel.file,
                sel.trial,
                sel.view.paths,
                row=sel.row,
                session=sessions.get(sel.file, {}),
                index=index,
                series_prefix=f"{sel.short}: " if len(selected) > 1 else "",
            )
            summaries.append(summary)
            if on_trial is not None:
                on_trial(sel, summary)
        rec.flush()
        rec.disconnect()  # finishes the file (footer) before it is moved into place
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    return summaries
