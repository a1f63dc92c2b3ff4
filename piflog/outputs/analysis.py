"""The analysis folder: what `piflog analyze` writes from an :class:`~piflog.analysis.run.Analysis`.

::

    from piflog.outputs.analysis import write_outputs
    write_outputs(result, Path("recordings/analysis"))   # replaced as a whole, after success

Files: ``summary.json`` (validated against ``schemas/AnalysisSummary.json`` on every write),
``trials.parquet`` (the trial table's columns), ``cells.parquet`` (one row per cell),
``displacement.parquet`` / ``displacement_sets.parquet``, with measured forces
``forces_sets.parquet`` / ``forces_trials.parquet``, ``analysis.rrd`` and PNG maps. They
are written into ``.OUTDIR.tmp-*`` beside OUTDIR and moved into place only after everything
succeeded; an existing OUTDIR is replaced only if it is an earlier analysis or empty.

A `piflog learn` folder among the inputs (its ``learn.json`` beside the shards): learn's
certificate goes into ``summary.json`` ``learn`` beside this analysis's own estimate at the same
set (:func:`learn_beside_analysis`). learn.json is read here as plain data: the analysis layer
does not know piflog.learn's files.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from piflog.analysis.agreement import CELL_TOLERANCE
from piflog.analysis.run import Analysis, cells_table, sim_at_set
from piflog.analysis.summary import SUMMARY_SCHEMA, summary
from piflog.errors import InputError
from piflog.files import replacing_folder
from piflog.outputs.figures import write_images
from piflog.recording.channels import json_schema
from piflog.recording.trialsummary import TRIAL_SCHEMA
from piflog.viz.analysis import (
    APPLICATION_ID,
    PATHS,
    displacement_tabs,
    has_curve,
    log_analysis,
)
from piflog.viz.blueprints import analysis_blueprint
from piflog.viz.stream import new_stream


def run_name(paths: list[str] | list[Path] | list[str | Path]) -> str:
    """A run's name for titles, from the paths it was given as: a folder's or a file's name
    (``sweep``, ``real-1``), a few of them joined, or the first and how many more."""
    names = [Path(p).name.removesuffix(".mcap") or str(p) for p in paths]
    if len(names) <= 2:
        return " + ".join(names)
    return f"{names[0]} + {len(names) - 1} more"


def default_outdir(paths: list[str | Path]) -> Path:
    """``DIR/analysis/`` for a folder, ``NAME.analysis/`` beside a file (the first input)."""
    first = Path(paths[0])
    if first.is_dir():
        return first / "analysis"
    return first.with_name(first.stem + ".analysis")


def check_outdir(outdir: Path, *, marker: str = "summary.json", what: str = "analysis") -> None:
    """An existing OUTDIR may only be an earlier piflog ``what`` (its ``marker`` file written
    by piflog) or empty: never a user's folder."""
    if not outdir.exists():
        if not outdir.parent.is_dir():
            raise InputError(f"{outdir}: folder {outdir.parent} does not exist")
        return
    if not outdir.is_dir():
        raise InputError(f"{outdir}: exists and is not a folder; choose another -o OUTDIR")
    entries = list(outdir.iterdir())
    if not entries:
        return
    if _earlier_summary(outdir, marker) is None:
        raise InputError(
            f"{outdir}: exists and is not a piflog {what} folder (no {marker} of "
            f"piflog); choose another -o OUTDIR"
        )


def _earlier_summary(outdir: Path, marker: str = "summary.json") -> dict[str, Any] | None:
    """The ``marker`` JSON (summary.json) of an earlier piflog output in ``outdir``, else
    None."""
    try:
        data = json.loads((outdir / marker).read_text("utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) and "piflog_version" in data else None


def replace_folder(
    outdir: Path,
    fill: Callable[[Path], dict[str, Path]],
    *,
    marker: str = "summary.json",
    what: str = "analysis",
) -> dict[str, Path]:
    """``fill(tmp)`` writes every file into a temporary folder beside ``outdir``, which then
    takes the place of ``outdir`` as a whole (:func:`check_outdir` first). On any failure
    nothing is left behind and an earlier ``outdir`` is untouched. Returns file name -> path
    in ``outdir``."""
    outdir = Path(outdir)
    check_outdir(outdir, marker=marker, what=what)
    with replacing_folder(outdir) as tmp:
        files = fill(tmp)
    return {key: outdir / path.name for key, path in files.items()}


def earlier_inputs(outdir: Path, inputs: list[str]) -> list[str] | None:
    """The input files of the earlier analysis in ``outdir`` when they differ from ``inputs``
    (compared as resolved paths), else None: what a new analysis there would replace."""
    earlier = _earlier_summary(Path(outdir))
    if earlier is None or not isinstance(earlier.get("inputs"), list):
        return None

    def resolved(paths: list[str]) -> set[Path]:
        return {Path(p).resolve() for p in paths}

    before = [str(p) for p in earlier["inputs"]]
    return None if resolved(before) == resolved(inputs) else before


#: The result file of a `piflog learn` folder (``piflog.learn.run.RESULT_FILE``, which a test
#: holds equal; not imported: that module loads the simulator, seconds for a name).
LEARN_RESULT_FILE = "learn.json"

LEARN_NOTE = (
    "learn's interval is an anytime-valid bound (a confidence sequence, valid however long "
    "learn ran) from the chosen set's own trials (from a later learn version on: from fresh "
    "verification trials at the chosen set only); this analysis's map pools neighbouring cells "
    "by kernel regression over every trial, adaptively placed where learn looked, and its cell "
    "interval is a fixed-sample Clopper-Pearson one of the cell's own trials: so its best set "
    "(the combined map's maximum) and its interval may differ from learn's. Neither is wrong; "
    "at the robot, verify the set learn certified"
)


def find_learn_result(inputs: list[str]) -> tuple[Path | None, list[str]]:
    """The ``learn.json`` beside the input recordings (a learn folder's), with warnings: None
    for other input, and with a warning when several learn folders came together."""
    found = sorted({p for p in (Path(f).parent / LEARN_RESULT_FILE for f in inputs) if p.is_file()})
    if len(found) > 1:
        return None, [
            f"{len(found)} learn folders among the inputs ({', '.join(map(str, found))}): "
            f"learn's certificates not shown; analyze each folder alone to see its own"
        ]
    return (found[0] if found else None), []


def _learn_best(data: Any) -> dict[str, Any] | None:
    """learn.json's ``best`` (None when learn chose none); InputError when it is not one."""
    if not isinstance(data, dict):
        raise InputError("not a JSON object")
    best = data.get("best")
    if best is None:
        return None
    numbers = ("x_mm", "phi_deg", "trials", "successes")
    if not isinstance(best, dict) or not all(
        isinstance(best.get(k), int | float) and not isinstance(best.get(k), bool) for k in numbers
    ):
        raise InputError(f"best without the numbers {', '.join(numbers)}")
    return best


def learn_beside_analysis(result: Analysis, path: Path) -> tuple[dict[str, Any] | None, list[str]]:
    """summary.json's ``learn``: learn.json's best (its certificate, as written: today's shape
    or the later one with ``best.selection``, ``runner_up``, ``target_met``) beside this
    analysis's estimate at that set and :data:`LEARN_NOTE`; None with a warning when the file
    cannot be read as one."""
    try:
        data = json.loads(Path(path).read_text("utf-8"))
        best = _learn_best(data)
    except (OSError, ValueError, InputError) as exc:  # ValueError: not JSON
        return None, [f"{path}: not a learn result ({exc}); learn's part left out"]
    at_best = None if best is None else sim_at_set(result, best["x_mm"], best["phi_deg"])
    ours = result.best
    same_cell = None
    if best is not None and ours is not None:
        same_cell = all(
            abs(float(ours.cell[k]) - float(best[k])) <= CELL_TOLERANCE for k in ("x_mm", "phi_deg")
        )
    return {
        "file": str(path),
        "best": best,
        "runner_up": data.get("runner_up"),
        "target_met": data.get("target_met"),
        "confidence": data.get("confidence"),
        "bound": data.get("bound"),
        "at_learn_best": at_best,
        "same_cell": same_cell,
        "note": LEARN_NOTE,
    }, []


def write_outputs(
    result: Analysis,
    outdir: Path,
    *,
    learn: dict[str, Any] | None = None,
    name: str = "",
    auto_scale: bool = False,
) -> dict[str, Path]:
    """Write every file of the analysis folder into a temporary folder beside ``outdir``, then
    put it in place of ``outdir`` as a whole (``learn``: summary.json's ``learn`` part,
    :func:`learn_beside_analysis`; ``name``: the run's, in the images' titles; ``auto_scale``:
    each image and map its own colour range instead of the fixed ones). On any failure nothing
    is left behind and an earlier ``outdir`` is untouched. Returns file name -> path."""

    def fill(tmp: Path) -> dict[str, Path]:
        data = summary(result, learn=learn)
        validate_summary(data)
        files = {
            "summary": tmp / "summary.json",
            "trials": tmp / "trials.parquet",
            "rrd": tmp / "analysis.rrd",
        }
        files["summary"].write_text(
            json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8"
        )
        result.table.select(list(TRIAL_SCHEMA)).write_parquet(files["trials"])
        cells = cells_table(result)
        if cells.height:
            files["cells"] = tmp / "cells.parquet"
            cells.write_parquet(files["cells"])
        if result.displacement.height:
            files["displacement"] = tmp / "displacement.parquet"
            result.displacement.write_parquet(files["displacement"])
            files["displacement_sets"] = tmp / "displacement_sets.parquet"
            result.displacement_sets.write_parquet(files["displacement_sets"])
        if result.forces is not None:
            files["forces_sets"] = tmp / "forces_sets.parquet"
            result.forces.sets.write_parquet(files["forces_sets"])
            files["forces_trials"] = tmp / "forces_trials.parquet"
            result.forces.trials.write_parquet(files["forces_trials"])
        write_rrd(result, files["rrd"], summary=data, auto_scale=auto_scale)
        files.update(write_images(result, tmp, name=name, auto_scale=auto_scale))
        return files

    return replace_folder(Path(outdir), fill)


def write_rrd(
    result: Analysis, path: Path, *, summary: dict[str, Any], auto_scale: bool = False
) -> None:
    """Write the analysis recording (:func:`~piflog.viz.analysis.log_analysis`) with its
    blueprint to ``path``."""
    rec = new_stream(APPLICATION_ID)
    blueprint = analysis_blueprint(
        PATHS,
        has_sim=result.sim is not None,
        curve=has_curve(result),
        sets=bool(summary.get("sets")),
        forces=result.forces is not None,
        real_kdes=list(result.real.kdes) if result.real is not None else [],
        displacement_sets=displacement_tabs(result),
        sim_vs_robot=result.real is not None,
    )
    rec.save(path, default_blueprint=blueprint)
    log_analysis(rec, result, summary, auto_scale=auto_scale)
    rec.flush()
    rec.disconnect()


def validate_summary(data: dict[str, Any]) -> None:
    """Check the summary against its JSON Schema (``jsonschema`` is a dependency); a summary
    that breaks the schema is a bug, not bad input."""
    import jsonschema

    jsonschema.validate(data, json_schema(SUMMARY_SCHEMA))
