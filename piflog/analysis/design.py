"""What the tested sets of a source span (summary.json ``design``): the 2-D maps, a line (a
curve along one axis) or a few sets (their own counts); the tested sets' counts, a line's
curve and, without a map, the best tested set.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import polars as pl

from piflog.analysis.maps import CellMaps
from piflog.analysis.peaks import Peak

#: A map smooths between tested sets on both axes: with fewer sets, or all on one line, the
#: analysis reports the sets' own counts (and a curve along the line) instead.
MIN_MAP_SETS = 3


@dataclass(frozen=True)
class Design:
    """What the tested sets of one source span (summary.json ``design``): ``map`` (sets on
    both axes: the 2-D maps), ``line`` (one tested x or one tested phi, at least
    :data:`MIN_MAP_SETS` sets: the curve along the other axis, ``axis``, at ``at`` on the
    fixed one) or ``sets`` (one or two sets: their counts alone)."""

    kind: str
    sets: int
    axis: str | None = None
    at: float | None = None

    @property
    def maps(self) -> bool:
        return self.kind == "map"

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "sets": self.sets, "axis": self.axis, "at": self.at}

    def note(self, what: str) -> str | None:
        """Why there are no maps of ``what``, in one line (None for a map)."""
        if self.kind == "map":
            return None
        if self.kind == "sets":
            return (
                f"{what}: {self.sets} tested set{'' if self.sets == 1 else 's'}, so no maps "
                f"(a map smooths between sets on both axes, which needs at least "
                f"{MIN_MAP_SETS} sets not on one line); the per-set counts with exact 95 % "
                f"intervals instead"
            )
        fixed, unit = ("x", "mm") if self.axis == "phi_deg" else ("phi", "deg")
        along = "phi" if self.axis == "phi_deg" else "x"
        return (
            f"{what}: {self.sets} sets at one {fixed} ({self.at:g} {unit}), so no 2-D maps; "
            f"success along {along} per set with exact 95 % intervals instead"
        )


def design_of(frame: pl.DataFrame) -> Design | None:
    """The design of the trials in ``frame`` (x_mm, phi_deg); None without trials."""
    if not frame.height:
        return None
    sets = frame.select("x_mm", "phi_deg").unique()
    xs, ps = sets["x_mm"].unique(), sets["phi_deg"].unique()
    if sets.height < MIN_MAP_SETS:
        return Design("sets", sets.height)
    if xs.len() == 1:
        return Design("line", sets.height, "phi_deg", float(xs[0]))
    if ps.len() == 1:
        return Design("line", sets.height, "x_mm", float(ps[0]))
    return Design("map", sets.height)


def tested_sets(cells: CellMaps, axis: str | None = None) -> list[dict[str, Any]]:
    """The tested cells' own counts (:meth:`CellMaps.at_cell`), x-major, or sorted along
    ``axis`` (a line's)."""
    a, b = np.nonzero(cells.trials > 0)
    rows = [cells.at_cell(int(i), int(j)) for i, j in zip(a, b, strict=True)]
    if axis is not None:
        rows.sort(key=lambda r: float(r[axis] or 0.0))
    return rows


@dataclass(frozen=True)
class Curve:
    """Success along a line design's axis (``x_mm`` or ``phi_deg``, the other one fixed at
    ``at``), one source's (``sim`` or ``real``): per tested set in order along the axis, its
    position, successes, trials, rate and 95 % Clopper-Pearson interval."""

    source: str
    axis: str
    at: float
    position: np.ndarray
    successes: np.ndarray
    trials: np.ndarray
    lower: np.ndarray
    upper: np.ndarray

    @property
    def rate(self) -> np.ndarray:
        return np.asarray(self.successes / np.maximum(self.trials, 1))


def best_tested(cells: CellMaps) -> Peak | None:
    """Without a map: the tested set with the highest success rate (ties: the higher lower
    bound, then more trials), its value its own rate; None without a success."""
    rows = [r for r in tested_sets(cells) if r["successes"]]
    if not rows:
        return None
    top = max(rows, key=lambda r: (r["success_rate"] or 0.0, r["lower_bound"], r["trials"]))
    return Peak(1, float(top["x_mm"] or 0.0), float(top["phi_deg"] or 0.0),
                float(top["success_rate"] or 0.0), top, False)  # fmt: skip
