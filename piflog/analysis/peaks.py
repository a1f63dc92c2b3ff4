"""Peaks of a map on the fine grid: the best parameter set and the further local maxima.

A peak is a fine-grid bin whose value is the largest of its 3 x 3 neighbourhood (edges
included: the box edge is a reflecting boundary, a maximum there is real). Peaks are ranked by
value and kept greedily when they lie at least ``min_separation`` from every kept one, in box
fractions (x and phi scaled by the box's width and height, so that 5 mm and 2 deg steps weigh
alike), and reach ``min_relative_height`` of the best. The best set is rank 1: the map's
maximum on the fine grid, which may lie between cells (the paper's [3.5 mm, 5 deg]).

Peaks are searched only inside the *tested range*, min..max of the tested values per axis (the
map itself spans the box, half a cell wider): a maximum in the padding would name a set no
trial came near. A peak in the outermost fine bin of that range on either axis is
``on_boundary``: the map still rises towards the edge of what was tested, and the best set may
lie beyond it.

A map always has a maximum, even when the trials cannot rank its two best peaks:
:func:`undecided` compares the trials around them (:func:`local_rate`) and says when the
runner-up is not worse by two standard errors of the difference.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from scipy.ndimage import maximum_filter

from piflog.analysis.maps import CellMaps, SimMaps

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
    on_boundary: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {
            "rank": self.rank,
            "x_mm": self.x_mm,
            "phi_deg": self.phi_deg,
            "value": self.value,
            "cell": self.cell,
            "on_boundary": self.on_boundary,
        }


Range = tuple[tuple[float, float], tuple[float, float]]


def range_of_tested_values(cells: CellMaps) -> Range:
    """min..max of the tested values per axis (x, phi)."""
    a, b = np.nonzero(cells.trials > 0)
    if a.size == 0:
        a, b = np.arange(cells.box.shape[0]), np.arange(cells.box.shape[1])
    xs, ps = cells.box.x_cells[a], cells.box.phi_cells[b]
    return (float(xs.min()), float(xs.max())), (float(ps.min()), float(ps.max()))


def _inside(axis: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Fine bins whose centre lies in [lo, hi], or within half a bin of it (so that a single
    tested value still has its bin)."""
    half = float(axis[1] - axis[0]) / 2 if len(axis) > 1 else 0.0
    return np.asarray((axis >= lo - half) & (axis <= hi + half))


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
    within: Range | None = None,
    min_separation: float = MIN_SEPARATION,
    min_relative_height: float = MIN_RELATIVE_HEIGHT,
    max_peaks: int = MAX_PEAKS,
) -> list[Peak]:
    """Ranked peaks inside the tested range (``within``; default
    :func:`range_of_tested_values`), each with its nearest cell's raw numbers and whether it
    lies on the range's edge. Coordinates are fine-bin centres, clamped into the range."""
    (x_lo, x_hi), (p_lo, p_hi) = within if within is not None else range_of_tested_values(cells)
    in_x, in_y = _inside(x, x_lo, x_hi), _inside(y, p_lo, p_hi)
    masked = np.where(np.outer(in_x, in_y), values, 0.0)
    (x0, x1), (y0, y1) = cells.box.limits
    found = local_maxima(
        masked,
        x,
        y,
        scale=(x1 - x0, y1 - y0),
        min_separation=min_separation,
        min_relative_height=min_relative_height,
        max_peaks=max_peaks,
    )
    ix, iy = np.nonzero(in_x)[0], np.nonzero(in_y)[0]
    edges_x, edges_y = {int(ix[0]), int(ix[-1])}, {int(iy[0]), int(iy[-1])}
    peaks = []
    for rank, (i, j, v) in enumerate(found, start=1):
        px = float(np.clip(x[i], x_lo, x_hi))
        py = float(np.clip(y[j], p_lo, p_hi))
        a, b = cells.nearest_tested(px, py)
        edge = i in edges_x or j in edges_y
        peaks.append(Peak(rank, px, py, v, cells.at_cell(a, b), edge))
    return peaks


@dataclass(frozen=True)
class LocalRate:
    """The tested trials' success rate near a point (:func:`local_rate`): ``rate``, and
    ``trials``, how many trials' worth of evidence it rests on (Kish's effective number)."""

    x_mm: float
    phi_deg: float
    rate: float
    trials: float

    @property
    def variance(self) -> float:
        """Of ``rate`` (binomial, over the effective trials; kept off 0 and 1 so that a run
        of successes still has one)."""
        n = max(self.trials, 1.0)
        p = min(max(self.rate, 0.5 / n), 1 - 0.5 / n)
        return p * (1 - p) / n


def local_rate(
    cells: CellMaps, bandwidth: tuple[float, float], x_mm: float, phi_deg: float
) -> LocalRate:
    """Each tested cell's trials weighted by a Gaussian kernel of ``bandwidth`` (the success
    map's) at (x, phi): the weighted success rate and Kish's effective number of trials,
    (sum w)^2 / sum w^2 over the trials. No reflection at the box edge, unlike the map: a point
    on the edge has trials on one side only, and this counts the evidence, not the estimate."""
    hx, hp = bandwidth
    kx = np.exp(-0.5 * ((cells.box.x_cells - x_mm) / hx) ** 2)
    kp = np.exp(-0.5 * ((cells.box.phi_cells - phi_deg) / hp) ** 2)
    w = np.outer(kx, kp)
    n = np.nan_to_num(cells.trials.astype(float))
    s = np.nan_to_num(cells.successes.astype(float))
    total = float((w * n).sum())
    if total <= 0:
        return LocalRate(x_mm, phi_deg, float("nan"), 0.0)
    return LocalRate(
        x_mm, phi_deg, float((w * s).sum()) / total, total**2 / float((w * w * n).sum())
    )


@dataclass(frozen=True)
class Undecided:
    """The best peak and the runner-up whose neighbourhoods the trials do not tell apart:
    the runner-up's local success rate is not lower than the best's by two standard errors of
    the difference (``margin``)."""

    best: LocalRate
    runner_up: LocalRate
    margin: float

    def to_dict(self) -> dict[str, Any]:
        """``summary.json``'s ``undecided``: both local rates (x_mm, phi_deg, rate, trials) and
        the margin."""
        return asdict(self)

    def text(self) -> str:
        b, r = self.best, self.runner_up
        return (
            f"the two best peaks, [{b.x_mm:.2f} mm, {b.phi_deg:.2f} deg] and [{r.x_mm:.2f} mm, "
            f"{r.phi_deg:.2f} deg], are not told apart in success by these trials: around "
            f"them {b.rate:.2f} and {r.rate:.2f} succeed (~{b.trials:.0f} and "
            f"~{r.trials:.0f} trials' worth), closer than two standard errors of the "
            f"difference ({self.margin:.2f})"
        )


def undecided(peaks: list[Peak], maps: SimMaps) -> Undecided | None:
    """Whether the trials tell the best peak from the runner-up (:class:`Undecided`, else
    None): compared on their neighbourhoods' success rates (:func:`local_rate` with the
    success map's bandwidth), since the map's values at two peaks rest on the same few trials
    per cell that the map smooths. None as well without a success map's KDE bandwidth."""
    kde = maps.success.bandwidth.kde
    if len(peaks) < 2 or kde is None:
        return None
    best, runner_up = (local_rate(maps.cells, kde.bandwidth, p.x_mm, p.phi_deg) for p in peaks[:2])
    if not (best.trials > 0 and runner_up.trials > 0):
        return None
    margin = 2 * float(np.sqrt(best.variance + runner_up.variance))
    if best.rate - runner_up.rate >= margin:
        return None
    return Undecided(best, runner_up, margin)
