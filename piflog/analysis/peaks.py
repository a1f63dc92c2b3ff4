"""Peaks of a map on the fine grid: the best parameter set and the further local maxima.

A peak is a fine-grid bin whose value is the largest of its 3 x 3 neighbourhood (edges
included: the box edge is a reflecting boundary, a maximum there is real). Peaks are ranked by
value and kept greedily when they lie at least ``min_separation`` from every kept one, in box
fractions (x and phi scaled by the box's width and height, so that 5 mm and 2 deg steps weigh
alike), and reach ``min_relative_height`` of the best. The best set is rank 1: the map's
maximum on the fine grid, which may lie between cells (the paper's [3.5 mm, 5 deg]).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.ndimage import maximum_filter

from piflog.analysis.maps import CellMaps

#: Defaults: 10 % of the box apart (the paper's two peaks are 0.2 in x and 0.39 in phi
#: apart), at least 5 % of the best value, at most 10 peaks.
MIN_SEPARATION = 0.1
MIN_RELATIVE_HEIGHT = 0.05
MAX_PEAKS = 10


@dataclass(frozen=True)
class Peak:
    rank: int
    x_mm: float
    phi_deg: float
    value: float
    cell: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {
            "rank": self.rank,
            "x_mm": self.x_mm,
            "phi_deg": self.phi_deg,
            "value": self.value,
            "cell": self.cell,
        }


def local_maxima(
    values: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    *,
    scale: tuple[float, float],
    min_separation: float = MIN_SEPARATION,
    min_relative_height: float = MIN_RELATIVE_HEIGHT,
    max_peaks: int = MAX_PEAKS,
) -> list[tuple[int, int, float]]:
    """(i, j, value) of the ranked, separated local maxima of ``values[i, j]`` at
    ``(x[i], y[j])``; ``scale`` is the box size per axis (separations are in its fractions)."""
    top = float(values.max()) if values.size else 0.0
    if not np.isfinite(top) or top <= 0:
        return []
    is_max = (values >= maximum_filter(values, size=3, mode="nearest")) & (
        values >= min_relative_height * top
    )
    ii, jj = np.nonzero(is_max)
    order = np.argsort(-values[ii, jj], kind="stable")
    kept: list[tuple[int, int, float]] = []
    for k in order:
        i, j = int(ii[k]), int(jj[k])
        here = np.array([x[i] / scale[0], y[j] / scale[1]])
        if any(
            np.hypot(*(here - np.array([x[a] / scale[0], y[b] / scale[1]]))) < min_separation
            for a, b, _ in kept
        ):
            continue
        kept.append((i, j, float(values[i, j])))
        if len(kept) >= max_peaks:
            break
    return kept


def find_peaks(
    values: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    cells: CellMaps,
    *,
    min_separation: float = MIN_SEPARATION,
    min_relative_height: float = MIN_RELATIVE_HEIGHT,
    max_peaks: int = MAX_PEAKS,
) -> list[Peak]:
    """Ranked peaks, each with its nearest cell's raw success rate and mean force."""
    (x0, x1), (y0, y1) = cells.box.limits
    found = local_maxima(
        values,
        x,
        y,
        scale=(x1 - x0, y1 - y0),
        min_separation=min_separation,
        min_relative_height=min_relative_height,
        max_peaks=max_peaks,
    )
    peaks = []
    for rank, (i, j, v) in enumerate(found, start=1):
        a, b = cells.nearest_tested(float(x[i]), float(y[j]))
        peaks.append(Peak(rank, float(x[i]), float(y[j]), v, cells.at_cell(a, b)))
    return peaks
