"""`piflog view`'s library half: pick trials of a dataset, write them to one ``.rrd``.

::

    ds = open_dataset("recordings/demo")
    chosen = select_trials(ds, failed=True)
    write_view(ds, chosen, default_output(ds, Selection(failed=True)))  # demo.failed.view.rrd

The ``.rrd`` is written to a temporary name beside the target and moved into place when it is
complete, so an interrupted run never leaves half a file under the target's name.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl
import rerun as rr

from piflog.analysis.sets import at_set, nearest_sets
from piflog.errors import InputError, RecordingExistsError
from piflog.files import replacing
from piflog.model import ActionParams, OutcomeLabel
from piflog.recording.dataset import Dataset
from piflog.viz.blueprints import MAX_SIDE_BY_SIDE, TrialLayout, TrialView, view_blueprint
from piflog.viz.stream import new_stream
from piflog.viz.trial import TrialSummary, log_trial
from piflog.viz.trial_layout import TrialPaths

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


class TooManyTrialsError(InputError):
    """Nothing was selected in a dataset too large to show whole."""

    def __init__(self, what: str, count: int) -> None:
        self.what, self.count = what, count
        super().__init__(
            f"{what}: holds {count} trials; choose a trial, a set, the failed ones or all"
        )


@dataclass(frozen=True)
class Selection:
    """Which trials a view shows: one of a trial number (within its file), a trial key, a
    parameter set, the failed trials, or all of them (nothing chosen: all)."""

    trial: int | None = None
    key: str | None = None
    params: ActionParams | None = None
    failed: bool = False
    all_trials: bool = False

    def __post_init__(self) -> None:
        chosen = [self.trial is not None, self.key is not None, self.params is not None]
        if sum([*chosen, self.failed, self.all_trials]) > 1:
            raise InputError("one selection at a time: a trial, a set, the failed ones or all")

    def describe(self) -> str:
        if self.trial is not None:
            return f"trial {self.trial}"
        if self.key is not None:
            return f"trial {self.key}"
        if self.params is not None:
            return f"set {self.params}"
        return "failed trials" if self.failed else "all trials"

    def slug(self) -> str:
        """The selection in a file name: ``trial3``, ``x3.5_phi5_rep2``, ``x3.5_phi5``,
        ``failed``, ``all``."""
        if self.trial is not None:
            return f"trial{self.trial}"
        if self.key is not None:
            return re.sub(r"[^A-Za-z0-9.+-]+", "_", self.key.replace("=", "")).strip("_")
        if self.params is not None:
            return str(self.params).replace("=", "").replace(",", "_")
        return "failed" if self.failed else "all"


def _title(row: dict[str, Any], multi_file: bool, file_index: int) -> str:
    d = row.get("d")
    verdict = "incomplete" if not row["complete"] else ("?" if d is None else f"d={d}")
    if d is not None:
        verdict = ("✓ " if OutcomeLabel(int(d)).is_success else "✗ ") + verdict
    where = f"f{file_index + 1} " if multi_file else ""
    return f"{where}trial {row['trial']} · x={row['x_mm']:g} φ={row['phi_deg']:g} · {verdict}"


def _by_key(table: pl.DataFrame, key: str, what: str) -> pl.DataFrame:
    """The trials whose key is ``key``, as written or as the set and repetition it names
    (``x=3.5,phi=5,rep=2``, numbers compared as numbers)."""
    chosen = table.filter(pl.col("key") == key)
    base, sep, rep = key.replace(" ", "").rpartition(",rep=")
    if chosen.is_empty() and sep and rep.isdigit():
        params = ActionParams.parse(base)
        chosen = table.filter(at_set(params) & (pl.col("rep") == int(rep)))
    if chosen.is_empty():
        example = table["key"][0]
        raise InputError(
            f"trial {key}: no trial with this key in {what} (keys look like {example})"
        )
    if chosen.height > 1:
        raise InputError(
            f"trial {key}: {chosen.height} trials have this key in {what} (several sessions): "
            "choose one file"
        )
    return chosen


def select_trials(
    ds: Dataset,
    *,
    trial: int | None = None,
    key: str | None = None,
    params: ActionParams | None = None,
    failed: bool = False,
    all_trials: bool = False,
) -> list[SelectedTrial]:
    """The trials `piflog view` converts: one selector, or none (then every trial of a small
    dataset; a large one needs a selector). Incomplete trials are included (shown as such).
    A trial number counts within one file, so it needs a dataset of one file; a key names a
    trial in any dataset where it is unique."""
    Selection(trial, key, params, failed, all_trials)  # one selector at most
    table = ds.trials(include_incomplete=True)
    what = ", ".join(str(f) for f in ds.files)
    if table.is_empty():
        raise InputError(f"{what}: holds no trials")
    if trial is not None:
        if len(ds.files) > 1:
            raise InputError(
                f"trial {trial}: trial numbers count within one file, and {len(ds.files)} files "
                f"are given: choose one file (e.g. {ds.files[0]}), or a trial's key (e.g. "
                f"{table['key'][0]})"
            )
        chosen = table.filter(pl.col("trial") == trial)
        if chosen.is_empty():
            last = max(table["trial"].to_list())
            raise InputError(f"trial {trial}: no such trial in {what} (trials 1..{last})")
    elif key is not None:
        chosen = _by_key(table, key, what)
    elif params is not None:
        chosen = table.filter(at_set(params))
        if chosen.is_empty():
            near = "; ".join(str(p) for p in nearest_sets(table, params))
            raise InputError(
                f"set {params}: no trial with these parameters in {what}; nearest tested: {near}"
            )
    elif failed:
        chosen = table.filter(pl.col("complete") & (pl.col("success") == False))  # noqa: E712
        if chosen.is_empty():
            raise InputError(f"{what} holds no failed trial")
    elif all_trials or table.height <= DEFAULT_ALL_LIMIT:
        chosen = table
    else:
        raise TooManyTrialsError(what, table.height)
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


def default_output(ds: Dataset, selection: Selection | None = None) -> Path:
    """``NAME.SELECTION.view.rrd`` beside the input (for a folder: inside it, named after it),
    e.g. ``sweep.failed.view.rrd``, ``sweep.x3.5_phi5.view.rrd``: views of different
    selections never share a name."""
    slug = (selection or Selection()).slug()
    first = ds.files[0]
    if len(ds.files) == 1:
        return first.with_name(f"{first.name.removesuffix('.mcap')}.{slug}.view.rrd")
    common = Path(os.path.commonpath([str(f.parent) for f in ds.files]))
    return common / f"{common.name}.{slug}.view.rrd"


class ViewExistsError(RecordingExistsError):
    """The target holds a view of other trials (or is no piflog view): it is not replaced."""


#: The recording property naming what a view shows (read back before a view is replaced).
VIEW_PROPERTY = "piflog_view"


def view_origin(path: Path) -> tuple[str, str] | None:
    """(selection, inputs) of a view piflog wrote, from its recording property (written
    first, so the file is read no further); None when ``path`` is not such a view."""
    from rerun.chunk import RrdReader

    try:
        for chunk in RrdReader(path).stream():
            if chunk.entity_path == f"/__properties/{VIEW_PROPERTY}":
                row = chunk.to_record_batch().to_pylist()[0]
                return str(row["selection"][0]), str(row["inputs"][0])
    except Exception:  # not an .rrd Rerun can read
        return None
    return None


def _check_replace(out: Path, selection: str, inputs: str) -> None:
    if not out.exists():
        return
    origin = view_origin(out)
    if origin is None:
        raise ViewExistsError(f"{out}: already exists and is not a piflog view; not replaced")
    if origin != (selection, inputs):
        shown = origin[0] if origin[1] == inputs else f"{origin[0]} of {origin[1]}"
        raise ViewExistsError(
            f"{out}: holds the view of {shown}; a view of {selection} does not replace it"
        )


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


def write_view(
    ds: Dataset,
    selected: Sequence[SelectedTrial],
    out: Path,
    *,
    layout: TrialLayout | None = None,
    on_trial: Callable[[SelectedTrial, TrialSummary], None] | None = None,
    selection: Selection | None = None,
) -> list[TrialSummary]:
    """Write ``selected`` to ``out`` (an ``.rrd`` with its blueprint); returns what each held.
    The file records what it shows (``selection``, default: the trials by name, and the
    inputs); an existing ``out`` is replaced only by a view of the same selection of the same
    inputs (:class:`ViewExistsError` otherwise)."""
    if out.suffix != ".rrd":
        raise InputError(f"{out}: the output must be an .rrd file")
    if not out.parent.is_dir():
        raise InputError(f"{out}: folder {out.parent} does not exist")
    shown = selection.describe() if selection is not None else ", ".join(s.short for s in selected)
    inputs = ", ".join(str(f) for f in ds.files)
    _check_replace(out, shown, inputs)
    chosen_layout = layout or default_layout(len(selected))
    blueprint = view_blueprint([s.view for s in selected], chosen_layout)
    rec = new_stream(APPLICATION_ID)
    summaries: list[TrialSummary] = []
    with replacing(out) as tmp:
        rec.save(tmp, default_blueprint=blueprint)
        rec.send_recording_name(out.name.removesuffix(".rrd"))
        rec.send_property(VIEW_PROPERTY, rr.AnyValues(selection=shown, inputs=inputs))
        rec.flush()  # the property's chunk first in the file: view_origin finds it at once
        for index, sel in enumerate(selected):
            summary = log_trial(
                rec,
                ds,
                sel.file,
                sel.trial,
                sel.view.paths,
                row=sel.row,
                session=ds.session(sel.file),
                index=index,
                series_prefix=f"{sel.short}: " if len(selected) > 1 else "",
            )
            summaries.append(summary)
            if on_trial is not None:
                on_trial(sel, summary)
        rec.flush()
        rec.disconnect()  # finishes the file (footer) before it is moved into place
    return summaries
