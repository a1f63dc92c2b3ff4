"""A comparison of two runs in Rerun (``piflog compare``): per compared map run A's and B's on
one colour scale and their difference on a diverging one, the sets, the curves, the summary.
The layout is :func:`piflog.viz.blueprints.compare_blueprint`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import polars as pl
import rerun as rr

from piflog.viz.analysis import PEAK_COLOR, REAL_COLOR, log_curves, log_map, to_pixels
from piflog.viz.scales import (
    SUCCESS_SCALE,
    UNIT_SCALE,
    common_scale,
    difference_scale,
    diverging_image,
)
from piflog.viz.summary_text import compare_markdown, compare_sets_markdown

if TYPE_CHECKING:
    from piflog.analysis.compare import Comparison


@dataclass(frozen=True)
class ComparePaths:
    """Entity paths of the comparison recording: run A's and B's maps, their difference, the
    per-set table, the curves of line designs, the summary."""

    a: str = "/a"
    b: str = "/b"
    difference: str = "/difference"
    sets: str = "/sets"
    curve: str = "/curve"
    summary: str = "/summary"

    def map(self, side: str, name: str) -> str:
        return f"{getattr(self, side)}/{name}"


COMPARE_PATHS = ComparePaths()
COMPARE_APPLICATION_ID = "piflog_compare"
#: What each compared map is, in a view's or an image's title.
COMPARED_MAP_TITLES = {
    "success": ("success map (kernel regression)", "P(success)"),
    "force_score": ("force-score map (kernel regression)", "mean q"),
    "product": ("combined: product (decision)", "S*Q"),
}
#: The two runs' colours (RGB) wherever they are drawn together.
RUN_COLORS = ((30, 100, 180), (230, 120, 30))


def single_map(result: Comparison) -> str | None:
    """Without a difference map: the side (``a`` / ``b``) whose run alone has simulated maps
    (its success map is shown with the other run's sets over it), else None."""
    if result.maps:
        return None
    with_maps = [side for side, run in zip("ab", result.runs, strict=True) if run.sim is not None]
    return with_maps[0] if len(with_maps) == 1 else None


def other_sets(result: Comparison, side: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The sets of the run that is not ``side``, as x, phi and labels of their counts."""
    other = "b" if side == "a" else "a"
    rows = result.sets.filter(pl.col(f"{other}_trials").is_not_null())
    labels = [f"{k}/{n}" for k, n in rows.select(f"{other}_successes", f"{other}_trials").rows()]
    return rows["x_mm"].to_numpy(), rows["phi_deg"].to_numpy(), labels


def log_compare(
    rec: rr.RecordingStream,
    result: Comparison,
    summary: dict[str, Any],
    *,
    auto_scale: bool = False,
) -> None:
    """Log a :class:`~piflog.analysis.compare.Comparison` into ``rec``: per compared map run
    A's and B's on one colour scale and their difference on a diverging one, each run's tested
    sets over its map (without a difference: the one run's success map with the other run's
    sets), line designs' curves, the per-set table and the summary."""
    paths = COMPARE_PATHS
    g = result.x.size
    side = single_map(result)
    if side is not None:
        run = result.a if side == "a" else result.b
        assert run.sim is not None
        path = paths.map(side, "success")
        from piflog.analysis.compare import on_grid  # not at import: blueprints import this

        values = on_grid(run, run.sim.success.values, result.x, result.y)
        log_map(rec, path, values, None if auto_scale else SUCCESS_SCALE)
        xs, ps, labels = other_sets(result, side)
        rec.log(
            f"{path}/other_run_sets",
            rr.Points2D(
                to_pixels(result.limits, g, xs, ps),
                colors=REAL_COLOR,
                radii=2.5,
                labels=labels,
                show_labels=True,
            ),
            static=True,
        )
    for pair in result.maps:
        fixed = None if auto_scale else UNIT_SCALE
        scale = common_scale([pair.a, pair.b], fixed)
        for side, values, run in (("a", pair.a, result.a), ("b", pair.b, result.b)):
            path = paths.map(side, pair.name)
            log_map(rec, path, values, scale)
            cells = run.cells
            if cells is not None:
                ia, ib = np.nonzero(cells.trials > 0)
                xs, ps = cells.box.x_cells[ia], cells.box.phi_cells[ib]
                rec.log(
                    f"{path}/sets",
                    rr.Points2D(to_pixels(result.limits, g, xs, ps), colors=PEAK_COLOR, radii=1.0),
                    static=True,
                )
        rec.log(
            paths.map("difference", pair.name),
            rr.Image(
                diverging_image(pair.difference, difference_scale(pair.difference, auto_scale))
            ),
            static=True,
        )
    lines = result.curves()
    if lines:
        log_curves(
            rec,
            paths.curve,
            [(rr.escape_entity_path_part(f"{name}_{c.source}"), c) for name, c in lines],
            [RUN_COLORS[0] if name == result.names[0] else RUN_COLORS[1] for name, _ in lines],
        )
    rec.log(
        paths.sets,
        rr.TextDocument(compare_sets_markdown(summary), media_type="text/markdown"),
        static=True,
    )
    rec.log(
        paths.summary,
        rr.TextDocument(compare_markdown(summary), media_type="text/markdown"),
        static=True,
    )
