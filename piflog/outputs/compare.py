"""The comparison folder: what `piflog compare A B` writes from a
:class:`~piflog.analysis.compare.Comparison`.

::

    from piflog.outputs.compare import write_comparison
    write_comparison(result, Path("recordings/sweep-vs-lab"))   # replaced as a whole

Files: ``compare.json`` (validated against ``schemas/CompareSummary.json`` on every write),
``sets.parquet`` (the per-set table), ``compare.rrd`` (the maps of A and B on one colour scale
and their difference, under the blueprint of ``piflog.viz.blueprints.compare_blueprint``) and
PNGs drawn by the figure code `piflog analyze` uses (:mod:`piflog.outputs.figures`):
``compare_<map>.png`` (A | B | B - A for the success, force-score and product maps),
``compare_success.png`` with the one run's map and the other's sets when only one run has maps,
``compare_curve.png`` for line designs. Written like an analysis folder
(:func:`piflog.outputs.analysis.replace_folder`): into a temporary folder, moved into place
after success; an existing folder is replaced only if it is an earlier comparison or empty.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2

from piflog.analysis.compare import SCHEMA, Comparison, comparison_summary, on_grid
from piflog.outputs.analysis import check_outdir, replace_folder, run_name
from piflog.outputs.figures import (
    WHITE,
    Legend,
    Mark,
    Series,
    axis_text,
    render_curve,
    render_map,
    run_title,
    save_png,
    side_by_side,
)
from piflog.recording.channels import json_schema
from piflog.viz.blueprints import compare_blueprint
from piflog.viz.compare import (
    COMPARE_APPLICATION_ID,
    COMPARE_PATHS,
    COMPARED_MAP_TITLES,
    RUN_COLORS,
    log_compare,
    other_sets,
    single_map,
)
from piflog.viz.scales import SUCCESS_SCALE, UNIT_SCALE, common_scale, difference_scale
from piflog.viz.stream import new_stream

MARKER = "compare.json"


def default_compare_outdir(a: str | Path, b: str | Path) -> Path:
    """``A-vs-B/`` beside A (``recordings/sweep`` and ``recordings/lab``:
    ``recordings/sweep-vs-lab/``)."""
    first = Path(a)
    return first.parent / f"{run_name([a])}-vs-{run_name([b])}"


def check_compare_outdir(outdir: Path) -> None:
    """Before the work: an existing folder may only be an earlier comparison, or empty."""
    check_outdir(outdir, marker=MARKER, what="comparison")


def validate_comparison(data: dict[str, Any]) -> None:
    """compare.json against its JSON Schema (a mismatch is a bug, not bad input)."""
    import jsonschema

    jsonschema.validate(data, json_schema(SCHEMA))


def write_comparison(
    result: Comparison, outdir: Path, *, auto_scale: bool = False
) -> tuple[dict[str, Path], dict[str, Any]]:
    """Write the comparison folder (module docstring); ``auto_scale``: the joint range of
    both runs' values instead of the fixed scales (A and B always share one). Returns file
    name -> path, and compare.json's content."""
    data = comparison_summary(result)
    validate_comparison(data)

    def fill(tmp: Path) -> dict[str, Path]:
        files = {"compare": tmp / MARKER, "sets": tmp / "sets.parquet", "rrd": tmp / "compare.rrd"}
        files["compare"].write_text(
            json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8"
        )
        result.sets.write_parquet(files["sets"])
        write_compare_rrd(result, files["rrd"], data, auto_scale=auto_scale)
        files.update(compare_images(result, tmp, auto_scale=auto_scale))
        return files

    return replace_folder(Path(outdir), fill, marker=MARKER, what="comparison"), data


def write_compare_rrd(
    result: Comparison, path: Path, summary: dict[str, Any], *, auto_scale: bool = False
) -> None:
    """The comparison recording with its one blueprint."""
    rec = new_stream(COMPARE_APPLICATION_ID)
    blueprint = compare_blueprint(
        COMPARE_PATHS,
        result.names,
        maps=[p.name for p in result.maps],
        single=single_map(result),
        curve=bool(result.curves()),
    )
    rec.save(path, default_blueprint=blueprint)
    log_compare(rec, result, summary, auto_scale=auto_scale)
    rec.flush()
    rec.disconnect()


def _bgr(rgb: tuple[int, int, int]) -> tuple[int, int, int]:
    return (rgb[2], rgb[1], rgb[0])


def compare_images(
    result: Comparison, folder: Path, *, auto_scale: bool = False
) -> dict[str, Path]:
    """The comparison's PNGs into ``folder``; returns name -> path."""
    out: dict[str, Path] = {}
    names = result.names
    trials = (result.a.table.height, result.b.table.height)
    for pair in result.maps:
        what, unit = COMPARED_MAP_TITLES[pair.name]
        scale = common_scale([pair.a, pair.b], None if auto_scale else UNIT_SCALE)
        panels = []
        for label, values, run in (("A", pair.a, result.a), ("B", pair.b, result.b)):
            k = 0 if label == "A" else 1
            marks = []
            if pair.name == "product":
                marks = [Mark(p.x_mm, p.phi_deg, f"{p.rank}") for p in run.peaks[:3]]
            panels.append(
                render_map(
                    values,
                    result.limits,
                    title=run_title(f"{label}: {names[k]}", trials[k], what),
                    unit=unit,
                    marks=marks,
                    scale=scale,
                    legend=[Legend("peak of its product map (rank)", WHITE, cv2.MARKER_CROSS)]
                    if marks
                    else [Legend("grey: outside the run's search box", (150, 150, 150))],
                )
            )
        diff = pair.difference
        panels.append(
            render_map(
                diff,
                result.limits,
                title=[f"B - A: {names[1]} - {names[0]}", f"difference of the {what}"],
                unit="B - A",
                scale=difference_scale(diff, auto_scale),
                diverging=True,
                legend=[
                    Legend("red: B higher", (40, 40, 210)),
                    Legend("blue: A higher", (200, 80, 30)),
                    Legend("grey: a run has no data", (150, 150, 150)),
                ],
            )
        )
        save_png(folder, f"compare_{pair.name}", side_by_side(panels), out)
    side = single_map(result)
    if side is not None:
        k = 0 if side == "a" else 1
        run = result.runs[k]
        assert run.sim is not None
        xs, ps, labels = other_sets(result, side)
        values = on_grid(run, run.sim.success.values, result.x, result.y)
        other = names[1 - k]
        image = render_map(
            values,
            result.limits,
            title=run_title(
                names[k], trials[k], f"success map, with {other}'s sets (successes/trials)"
            ),
            unit="P(success)",
            marks=[
                Mark(float(x), float(p), label, (40, 40, 255))
                for x, p, label in zip(xs, ps, labels, strict=True)
            ],
            scale=None if auto_scale else SUCCESS_SCALE,
            legend=[Legend(f"{other}'s set: successes/trials", (40, 40, 255), cv2.MARKER_CROSS)],
        )
        save_png(folder, "compare_success", image, out)
    lines = result.curves()
    if lines:
        series = [
            Series(
                f"{'A' if name == names[0] else 'B'}: {name} ({c.source})",
                c.position,
                c.rate,
                c.lower,
                c.upper,
                _bgr(RUN_COLORS[0 if name == names[0] else 1]),
            )
            for name, c in lines
        ]
        axes = {c.axis for _, c in lines}
        axis = axes.pop() if len(axes) == 1 else None
        image = render_curve(
            series,
            title=[f"A: {names[0]}, B: {names[1]}", "success per tested set along the line"],
            axis=axis_text(axis),
            scale=None if auto_scale else SUCCESS_SCALE,
        )
        save_png(folder, "compare_curve", image, out)
    return out
