"""PNG images of the maps for people without a viewer, drawn with numpy and OpenCV only.

matplotlib is not a dependency: a heat map with axes, ticks, a colour bar, a legend and marked
points is a few dozen lines of cv2, and it keeps the install small. Each map image: a title
with the run's name and its number of trials, the map over the search box (x to the right,
phi upwards), viridis colours (grey where a cell has no trial or a run no data), the trial
samples as small dots, peaks and sets as labelled crosses, a legend for what the dots and
crosses are, and a colour bar with round ticks.

Colour scales are fixed by default so that two images, of one run or of two, compare: success
rates and probabilities 0-1, forces 0-150 N, the combined maps 0-1, a difference of two runs
-1..1 on a diverging scale, white at 0 (the scales and colours of ``piflog.viz.scales``,
shared with the Rerun recordings). ``auto_scale`` gives each image the range of its own values
instead (the real labels' KDE density, which has no natural scale, always has its own). A line
design (one tested x or phi) is drawn as a curve of the sets' rates along the other axis, with
their intervals (:func:`render_curve`). The same functions draw `piflog analyze`'s images and
`piflog compare`'s (:mod:`piflog.outputs.compare`).
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from piflog.analysis.kde import Limits2D
from piflog.analysis.run import curves, design_parts, drawn_maps
from piflog.model import FORCE_LIMIT_N
from piflog.viz.scales import (
    DIVERGING_RGB,
    FORCE_SCALE,
    SUCCESS_SCALE,
    UNIT_SCALE,
    Scale,
)

if TYPE_CHECKING:
    from piflog.analysis.run import Analysis

PLOT_PX = 512
CURVE_H = 320  # the plot height of a curve (its width is PLOT_PX)
MARGIN_LEFT, MARGIN_RIGHT, MARGIN_TOP, MARGIN_BOTTOM = 76, 104, 62, 96
FONT = cv2.FONT_HERSHEY_SIMPLEX
WHITE = (255, 255, 255)
BLACK = (0, 0, 0)
NO_DATA = (150, 150, 150)
SUCCESS_BGR = (90, 200, 90)
FAILURE_BGR = (60, 60, 230)
OVER_LIMIT_BGR = (40, 40, 255)
#: the two runs of a comparison, and a real series beside a simulated one (BGR)
SERIES_BGR = ((180, 100, 30), (30, 120, 230), (60, 60, 200), (40, 160, 40))


@dataclass(frozen=True)
class Mark:
    x_mm: float
    phi_deg: float
    label: str
    color: tuple[int, int, int] = (255, 255, 255)  # BGR
    marker: int = cv2.MARKER_CROSS
    size: int = 14


@dataclass(frozen=True)
class Legend:
    """One entry of an image's legend: a glyph (``dot``, or a cv2 marker) and its meaning."""

    label: str
    color: tuple[int, int, int]
    marker: int | str = "dot"


@dataclass(frozen=True)
class Series:
    """One curve of :func:`render_curve`: positions along the axis, rates and their
    interval ends."""

    label: str
    position: np.ndarray
    rate: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    color: tuple[int, int, int] = SERIES_BGR[0]


def nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """Round tick values inside [lo, hi], about ``count`` of them: steps of 1, 2, 2.5 or 5
    times a power of ten (0, 0.2, ..., 1; 0, 50, 100, 150)."""
    span = hi - lo
    if not np.isfinite(span) or span <= 0:
        return [lo]
    raw = span / count
    mag = 10 ** np.floor(np.log10(raw))
    step = float(next(m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw * 0.999))
    first = np.ceil(lo / step - 1e-9) * step
    ticks = np.arange(first, hi + step * 1e-6, step)
    return [0.0 if abs(t) < step * 1e-9 else float(round(t, 12)) for t in ticks]


def tick_label(value: float, ticks: Sequence[float]) -> str:
    """A tick with as few decimals as the ticks beside it need (``0.25``, ``50``, ``-1``)."""
    digits = next((d for d in range(5) if all(abs(round(t, d) - t) < 1e-9 for t in ticks)), 4)
    return f"{value:.{digits}f}"


def _text_size(text: str, scale: float, thickness: int = 1) -> tuple[int, int]:
    (w, h), base = cv2.getTextSize(text, FONT, scale, thickness)
    return w, h + base


def _fit(text: str, width: int, scale: float, smallest: float = 0.38) -> tuple[str, float]:
    """``text`` at the largest font scale from ``scale`` down to ``smallest`` that fits
    ``width`` pixels, shortened with ``...`` if even that does not."""
    s = scale
    while s > smallest and _text_size(text, s)[0] > width:
        s = round(s - 0.02, 3)
    while len(text) > 4 and _text_size(text, s)[0] > width:
        text = text[:-4] + "..."
    return text, s


def _put(
    canvas: np.ndarray,
    text: str,
    origin: tuple[int, int],
    scale: float,
    color: tuple[int, int, int] = BLACK,
    outline: bool = False,
) -> None:
    if outline:
        cv2.putText(canvas, text, origin, FONT, scale, BLACK, 3, cv2.LINE_AA)
    cv2.putText(canvas, text, origin, FONT, scale, color, 1, cv2.LINE_AA)


#: The difference maps' colours as an OpenCV colormap (BGR): Rerun's (viz) own.
DIVERGING = np.ascontiguousarray(DIVERGING_RGB[:, ::-1][:, None, :])


def _colorize(img8: np.ndarray, diverging: bool) -> np.ndarray:
    if diverging:
        return cv2.applyColorMap(img8, DIVERGING)
    return cv2.applyColorMap(img8, cv2.COLORMAP_VIRIDIS)


def _value_range(values: np.ndarray, scale: Scale | None) -> Scale:
    """The colour range: ``scale``, or the finite values' own (a flat map gets a unit one)."""
    if scale is not None:
        return scale
    finite = values[np.isfinite(values)]
    lo = float(finite.min()) if finite.size else 0.0
    hi = float(finite.max()) if finite.size else 1.0
    return (lo, hi) if hi > lo else (lo, lo + 1.0)


def _canvas(plot_h: int, title: Sequence[str]) -> tuple[np.ndarray, int]:
    """A white canvas for a plot of PLOT_PX x ``plot_h`` with its title lines drawn; returns
    it and the plot's top edge."""
    h = MARGIN_TOP + plot_h + MARGIN_BOTTOM
    w = MARGIN_LEFT + PLOT_PX + MARGIN_RIGHT
    canvas = np.full((h, w, 3), 255, np.uint8)
    y = 22
    for k, line in enumerate(title[:2]):
        text, s = _fit(line, w - 16, 0.6 if k == 0 else 0.5)
        _put(canvas, text, (8, y), s)
        y += 22
    return canvas, MARGIN_TOP


def _legend(canvas: np.ndarray, entries: Sequence[Legend], top: int) -> None:
    """The legend entries in rows from ``top``, wrapping at the canvas width."""
    u, v = 12, top
    width = canvas.shape[1]
    for e in entries:
        tw, _ = _text_size(e.label, 0.42)
        if u + 18 + tw > width - 8 and u > 12:
            u, v = 12, v + 18
        if e.marker == "dot":
            cv2.circle(canvas, (u + 5, v - 4), 4, e.color, -1, cv2.LINE_AA)
        else:
            cv2.drawMarker(canvas, (u + 5, v - 4), BLACK, int(e.marker), 13, 3, cv2.LINE_AA)
            cv2.drawMarker(canvas, (u + 5, v - 4), e.color, int(e.marker), 11, 1, cv2.LINE_AA)
        gap = 14 if e.marker == "dot" else 18
        _put(canvas, e.label, (u + gap, v), 0.42)
        u += gap + tw + 18


def _colour_bar(
    canvas: np.ndarray, top: int, height: int, lo: float, hi: float, unit: str, diverging: bool
) -> None:
    bar_x = MARGIN_LEFT + PLOT_PX + 14
    ramp = np.linspace(255, 0, height).astype(np.uint8)[:, None].repeat(16, 1)
    canvas[top : top + height, bar_x : bar_x + 16] = _colorize(ramp, diverging)
    cv2.rectangle(canvas, (bar_x, top), (bar_x + 16, top + height), BLACK, 1)
    ticks = nice_ticks(lo, hi)
    for t in ticks:
        v = round(top + (hi - t) / (hi - lo) * height)
        cv2.line(canvas, (bar_x + 16, v), (bar_x + 20, v), BLACK, 1)
        _put(canvas, tick_label(t, ticks), (bar_x + 23, v + 4), 0.4)
    text, s = _fit(unit, MARGIN_RIGHT - 8, 0.42)
    tw, _ = _text_size(text, s)
    _put(canvas, text, (min(bar_x, canvas.shape[1] - tw - 4), top - 8), s)


def _axes(
    canvas: np.ndarray,
    top: int,
    height: int,
    xlim: tuple[float, float],
    ylim: tuple[float, float],
    xlabel: str,
    ylabel: tuple[str, str],
) -> None:
    """The frame, round ticks on both axes (labels centred / right-aligned, inside the
    canvas) and the axis labels."""
    (x0, x1), (y0, y1) = xlim, ylim
    cv2.rectangle(canvas, (MARGIN_LEFT, top), (MARGIN_LEFT + PLOT_PX, top + height), BLACK, 1)
    xt = nice_ticks(x0, x1, 6)
    for t in xt:
        u = round(MARGIN_LEFT + (t - x0) / (x1 - x0) * PLOT_PX)
        base = top + height
        cv2.line(canvas, (u, base), (u, base + 5), BLACK, 1)
        label = tick_label(t, xt)
        tw, _ = _text_size(label, 0.42)
        _put(canvas, label, (max(2, u - tw // 2), base + 20), 0.42)
    yt = nice_ticks(y0, y1, 6)
    for t in yt:
        v = round(top + (y1 - t) / (y1 - y0) * height)
        cv2.line(canvas, (MARGIN_LEFT - 5, v), (MARGIN_LEFT, v), BLACK, 1)
        label = tick_label(t, yt)
        tw, _ = _text_size(label, 0.42)
        _put(canvas, label, (MARGIN_LEFT - 8 - tw, v + 4), 0.42)
    tw, _ = _text_size(xlabel, 0.5)
    _put(canvas, xlabel, (MARGIN_LEFT + (PLOT_PX - tw) // 2, top + height + 42), 0.5)
    _put(canvas, ylabel[0], (6, top + height // 2 - 8), 0.5)
    _put(canvas, ylabel[1], (6, top + height // 2 + 12), 0.5)


def _place_label(
    canvas: np.ndarray, text: str, u: int, v: int, color: tuple[int, int, int], top: int
) -> None:
    """A mark's label beside it, on the side that keeps it inside the plot."""
    tw, th = _text_size(text, 0.45)
    lu = u + 8 if u + 8 + tw <= MARGIN_LEFT + PLOT_PX else u - 8 - tw
    lv = v - 8 if v - 8 - th >= top else v + 8 + th
    lu = int(np.clip(lu, 2, canvas.shape[1] - tw - 2))
    _put(canvas, text, (lu, lv), 0.45, color, outline=True)


def render_map(
    values: np.ndarray,
    limits: Limits2D,
    *,
    title: str | Sequence[str],
    unit: str,
    marks: Sequence[Mark] = (),
    samples: np.ndarray | None = None,
    sample_colors: np.ndarray | None = None,
    scale: Scale | None = None,
    legend: Sequence[Legend] = (),
    diverging: bool = False,
) -> np.ndarray:
    """A BGR image of ``values[i, j]`` (x index i, phi index j) over ``limits``: NaN grey,
    colours over ``scale`` (values beyond it at its ends; None: the values' own range),
    ``diverging`` for a difference (white at 0)."""
    (x0, x1), (p0, p1) = limits
    finite = np.isfinite(values)
    lo, hi = _value_range(values, scale)
    unit_values = np.clip((np.nan_to_num(values, nan=lo) - lo) / (hi - lo), 0, 1)
    img8 = (unit_values * 255).round().astype(np.uint8).T[::-1]  # rows: phi down
    colored = _colorize(img8, diverging)
    colored[~finite.T[::-1]] = NO_DATA
    plot = cv2.resize(colored, (PLOT_PX, PLOT_PX), interpolation=cv2.INTER_NEAREST)

    canvas, top = _canvas(PLOT_PX, [title] if isinstance(title, str) else list(title))
    canvas[top : top + PLOT_PX, MARGIN_LEFT : MARGIN_LEFT + PLOT_PX] = plot

    def px(x: float, phi: float) -> tuple[int, int]:
        u = MARGIN_LEFT + (x - x0) / (x1 - x0) * PLOT_PX
        v = top + (p1 - phi) / (p1 - p0) * PLOT_PX
        return round(u), round(v)

    if samples is not None and len(samples):
        colors = sample_colors if sample_colors is not None else np.full((len(samples), 3), 255)
        for u, v, *c in _distinct_dots(samples, colors, (x0, x1), (p0, p1), top):
            cv2.circle(canvas, (u, v), 2, tuple(c), -1, cv2.LINE_AA)
    for m in marks:
        u, v = px(m.x_mm, m.phi_deg)
        cv2.drawMarker(canvas, (u, v), BLACK, m.marker, m.size + 2, 4, cv2.LINE_AA)
        cv2.drawMarker(canvas, (u, v), m.color, m.marker, m.size, 2, cv2.LINE_AA)
        if m.label:
            _place_label(canvas, m.label, u, v, m.color, top)
    _axes(canvas, top, PLOT_PX, (x0, x1), (p0, p1), "x [mm]", ("phi", "[deg]"))
    _colour_bar(canvas, top, PLOT_PX, lo, hi, unit, diverging)
    _legend(canvas, legend, top + PLOT_PX + 68)
    return canvas


def _distinct_dots(
    samples: np.ndarray,
    colors: np.ndarray,
    xs: tuple[float, float],
    ps: tuple[float, float],
    top: int,
) -> list[list[int]]:
    """Each sample's dot (pixel u, v and colour) once, in the order of its last appearance: a
    sweep has many trials per cell, and drawing each of 100,000 trials' dots took seconds for
    the same picture (the last colour drawn at a place is the one seen)."""
    (x0, x1), (p0, p1) = xs, ps
    u = np.round(MARGIN_LEFT + (samples[:, 0] - x0) / (x1 - x0) * PLOT_PX)
    v = np.round(top + (p1 - samples[:, 1]) / (p1 - p0) * PLOT_PX)
    dots = np.column_stack([u, v, colors]).astype(np.int64)[::-1]
    _, first = np.unique(dots, axis=0, return_index=True)
    out: list[list[int]] = dots[np.sort(first)][::-1].tolist()
    return out


def render_curve(
    series: Sequence[Series],
    *,
    title: str | Sequence[str],
    axis: str,
    unit: str = "success rate",
    scale: Scale | None = SUCCESS_SCALE,
) -> np.ndarray:
    """Success along one axis (a line design): per series its sets' rates as dots joined by a
    line, each with its interval as a bar; ``axis`` names the x axis (``phi [deg]``)."""
    canvas, top = _canvas(CURVE_H, [title] if isinstance(title, str) else list(title))
    positions = np.concatenate([s.position for s in series]) if series else np.zeros(1)
    a0, a1 = float(positions.min()), float(positions.max())
    pad = (a1 - a0) * 0.05 if a1 > a0 else 1.0
    a0, a1 = a0 - pad, a1 + pad
    if scale is None:
        ends = np.concatenate([[0.0, 1.0], *[np.r_[s.lower, s.upper] for s in series]])
        scale = (float(np.nanmin(ends)), float(np.nanmax(ends)))
    lo, hi = scale

    def px(a: float, r: float) -> tuple[int, int]:
        u = MARGIN_LEFT + (a - a0) / (a1 - a0) * PLOT_PX
        v = top + (hi - r) / (hi - lo) * CURVE_H
        return round(u), round(v)

    for t in nice_ticks(lo, hi, 5):  # light grid lines at the rate ticks
        _, v = px(a0, t)
        cv2.line(canvas, (MARGIN_LEFT, v), (MARGIN_LEFT + PLOT_PX, v), (225, 225, 225), 1)
    for k, s in enumerate(series):
        offset = (k - (len(series) - 1) / 2) * 4  # pixels: two runs' bars side by side
        order = np.argsort(s.position)
        points = [px(float(s.position[i]), float(s.rate[i])) for i in order]
        for (u0, v0), (u1, v1) in itertools.pairwise(points):
            cv2.line(canvas, (u0 + round(offset), v0), (u1 + round(offset), v1), s.color, 1)
        for i in order:
            u, v = px(float(s.position[i]), float(s.rate[i]))
            u += round(offset)
            _, vl = px(0.0, float(s.lower[i]))
            _, vu = px(0.0, float(s.upper[i]))
            cv2.line(canvas, (u, vl), (u, vu), s.color, 1, cv2.LINE_AA)
            cv2.line(canvas, (u - 3, vl), (u + 3, vl), s.color, 1)
            cv2.line(canvas, (u - 3, vu), (u + 3, vu), s.color, 1)
            cv2.circle(canvas, (u, v), 4, s.color, -1, cv2.LINE_AA)
    _axes(canvas, top, CURVE_H, (a0, a1), (lo, hi), axis, ("rate", ""))
    entries = [Legend(f"{s.label}: rate per set, bar = 95 % interval", s.color) for s in series]
    _legend(canvas, entries, top + CURVE_H + 68)
    return canvas


def side_by_side(images: Sequence[np.ndarray], gap: int = 12) -> np.ndarray:
    """Images in a row on white, top-aligned."""
    h = max(i.shape[0] for i in images)
    parts: list[np.ndarray] = []
    for k, image in enumerate(images):
        if k:
            parts.append(np.full((h, gap, 3), 255, np.uint8))
        pad = np.full((h - image.shape[0], image.shape[1], 3), 255, np.uint8)
        parts.append(np.vstack([image, pad]))
    return np.hstack(parts)


def save_png(folder: Path, name: str, image: np.ndarray, out: dict[str, Path]) -> None:
    """``folder/name.png``; adds it to ``out``."""
    path = folder / f"{name}.png"
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: writing the PNG failed")
    out[name] = path


def trials_text(count: int) -> str:
    return f"{count} trial{'' if count == 1 else 's'}"


def run_title(name: str, trials: int, what: str) -> list[str]:
    """An image's title lines: ``name: N trials`` and what the image shows (OpenCV's fonts
    have ASCII only)."""
    return [f"{name}: {trials_text(trials)}" if name else trials_text(trials), what]


SAMPLE_LEGEND = (
    Legend("simulated trial: success", SUCCESS_BGR),
    Legend("failure", FAILURE_BGR),
)


def peak_legend(color: tuple[int, int, int] = WHITE) -> Legend:
    return Legend("peak of the product map (rank: [x, phi])", color, cv2.MARKER_CROSS)


def sample_points(result: Analysis) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The simulated trials as (x, phi) points and their colours (success / failure)."""
    sim = result.sim_trials
    if not sim.height:
        return None, None
    samples = sim.select("x_mm", "phi_deg").to_numpy().astype(float)
    ok = sim["success"].fill_null(False).to_numpy()
    return samples, np.where(ok[:, None], [SUCCESS_BGR], [FAILURE_BGR])


def line_series(result: Analysis, label: str, color: tuple[int, int, int]) -> list[Series]:
    """A line design's curves (:func:`~piflog.analysis.run.curves`) to draw: the simulated
    one in ``color``, a real one beside it in red."""
    out: list[Series] = []
    for c in curves(result):
        own = f"{label} ({c.source})" if label else c.source
        tint = color if not out else SERIES_BGR[2]
        out.append(Series(own, c.position, c.rate, c.lower, c.upper, tint))
    return out


def axis_text(axis: str | None) -> str:
    return "x [mm]" if axis == "x_mm" else "phi [deg]"


def write_images(
    result: Analysis, folder: Path, *, name: str = "", auto_scale: bool = False
) -> dict[str, Path]:
    """One PNG per map of ``result`` into ``folder`` (titles with ``name``, the run's); for a
    line design the curve instead of the maps; returns name -> path."""
    out: dict[str, Path] = {}
    limits = result.box.limits
    peak_marks = [
        Mark(p.x_mm, p.phi_deg, f"{p.rank}: [{p.x_mm:.1f}, {p.phi_deg:.1f}]") for p in result.peaks
    ]
    samples, colors = sample_points(result)
    n_sim = result.sim_trials.height

    def scale(fixed: Scale) -> Scale | None:
        return None if auto_scale else fixed

    designs = design_parts(result)
    curves = line_series(result, name, SERIES_BGR[0])
    if curves:
        line = designs["sim"] if designs["sim"] is not None else designs["real"]
        axis = None if line is None else line.axis
        fixed = "x" if axis == "phi_deg" else "phi"
        unit = "mm" if axis == "phi_deg" else "deg"
        at = "" if line is None or line.at is None else f" at {fixed} = {line.at:g} {unit}"
        n = sum(len(s.position) for s in curves)
        what = f"success per tested set{at} ({n} sets, 95 % intervals)"
        image = render_curve(
            curves,
            title=run_title(name, result.table.height, what),
            axis=axis_text(axis),
            scale=scale(SUCCESS_SCALE),
        )
        save_png(folder, "curve_success", image, out)
    if result.sim is not None:
        m = result.sim
        cells = m.cells
        save_png(
            folder,
            "map_success_rate",
            render_map(
                cells.on_grid(cells.success_rate, m.x, m.y),
                limits,
                title=run_title(name, n_sim, "success rate per cell (sim; grey: no trial)"),
                unit="rate",
                scale=scale(SUCCESS_SCALE),
            ),
            out,
        )
        flagged = [
            Mark(
                float(cells.box.x_cells[a]),
                float(cells.box.phi_cells[b]),
                "",
                OVER_LIMIT_BGR,
                cv2.MARKER_TILTED_CROSS,
                8,
            )
            for a, b in zip(*np.nonzero(cells.over_limit), strict=True)
        ]
        save_png(
            folder,
            "map_mean_force",
            render_map(
                cells.on_grid(cells.mean_force_n, m.x, m.y),
                limits,
                title=run_title(name, n_sim, "mean max contact force per cell (sim)"),
                unit="N",
                marks=flagged,
                scale=scale(FORCE_SCALE),
                legend=[
                    Legend(
                        f"mean over {FORCE_LIMIT_N:g} N", OVER_LIMIT_BGR, cv2.MARKER_TILTED_CROSS
                    )
                ]
                if flagged
                else (),
            ),
            out,
        )
        smoothed = drawn_maps(result)
        for key, what, unit in (
            ("success", "success map (kernel regression)", "P(success)"),
            ("force_score", "force-score map (kernel regression)", "mean q"),
        ):
            values = smoothed.get(key)
            if values is not None:
                save_png(
                    folder,
                    f"kde_{key}",
                    render_map(
                        values,
                        limits,
                        title=run_title(name, n_sim, what),
                        unit=unit,
                        samples=samples,
                        sample_colors=colors,
                        scale=scale(UNIT_SCALE),
                        legend=SAMPLE_LEGEND,
                    ),
                    out,
                )
        for key, values, what, unit in (
            ("combined_product", m.product, "combined: product (decision)", "S*Q"),
            ("combined_sum", m.sum, "combined: normalised sum", "(S+Q)/2"),
        ):
            save_png(
                folder,
                key,
                render_map(
                    values,
                    limits,
                    title=run_title(name, n_sim, what),
                    unit=unit,
                    marks=peak_marks,
                    scale=scale(UNIT_SCALE),
                    legend=[peak_legend()] if peak_marks else (),
                ),
                out,
            )
    forces = result.forces
    real_design = designs["real"]
    real_maps = real_design is not None and real_design.maps
    if forces is not None and real_maps:
        force_marks = [
            Mark(x, p, f"{n:.0f} N", OVER_LIMIT_BGR)
            for x, p, n in forces.sets.select("x_mm", "phi_deg", "mean_n").rows()
        ]
        n_real = forces.trials.height
        for key, values, what in (
            ("map_force_real", forces.real_map, "measured peak force (kernel regression)"),
            ("map_force_sim", forces.sim_map, "simulated peak force (kernel regression)"),
        ):
            if values is not None:
                trials = n_real if key == "map_force_real" else n_sim
                save_png(
                    folder,
                    key,
                    render_map(
                        values,
                        limits,
                        title=run_title(name, trials, what),
                        unit="N",
                        marks=force_marks,
                        scale=scale(FORCE_SCALE),
                        legend=[
                            Legend(
                                "real set: its mean measured peak", OVER_LIMIT_BGR, cv2.MARKER_CROSS
                            )
                        ],
                    ),
                    out,
                )
    if result.real is not None and result.real.kdes:
        sets = result.real.sets
        real_marks = [
            Mark(x, p, "", OVER_LIMIT_BGR) for x, p in sets.select("x_mm", "phi_deg").rows()
        ]
        n_real = result.real_trials.filter(result.real_trials["d"].is_not_null()).height
        for key, k in result.real.kdes.items():
            save_png(
                folder,
                f"kde_{key}",
                render_map(
                    k.density,
                    limits,
                    title=run_title(name, n_real, f"{key.replace('_', ' ')} KDE (d)"),
                    unit="density",
                    marks=real_marks + peak_marks[:1],
                    legend=[
                        Legend("tested real set", OVER_LIMIT_BGR, cv2.MARKER_CROSS),
                        *([peak_legend()] if peak_marks else []),
                    ],
                ),
                out,
            )
    return out
