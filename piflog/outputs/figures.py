"""PNG images of the maps for people without a viewer, drawn with numpy and OpenCV only.

matplotlib is not a dependency: a heat map with axes, ticks, a colour bar and marked points is
a few dozen lines of cv2, and it keeps the install small. Each image: the map over the search
box (x to the right, phi upwards), viridis colours (grey where a cell has no trial), the
trial samples as small dots, peaks as labelled crosses.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from piflog.analysis.kde import Limits2D
from piflog.analysis.run import drawn_maps

if TYPE_CHECKING:
    from piflog.analysis.run import Analysis

PLOT_PX = 512
MARGIN_LEFT, MARGIN_RIGHT, MARGIN_TOP, MARGIN_BOTTOM = 70, 120, 44, 56
FONT = cv2.FONT_HERSHEY_SIMPLEX
WHITE = (255, 255, 255)
BLACK = (0, 0, 0)
NO_DATA = (90, 90, 90)


@dataclass(frozen=True)
class Mark:
    x_mm: float
    phi_deg: float
    label: str
    color: tuple[int, int, int] = (255, 255, 255)  # BGR
    marker: int = cv2.MARKER_CROSS
    size: int = 14


def _nice_step(span: float) -> float:
    raw = span / 6
    mag = 10 ** np.floor(np.log10(raw))
    return float(min((m * mag for m in (1, 2, 5, 10) if m * mag >= raw), default=10 * mag))


def render_map(
    values: np.ndarray,
    limits: Limits2D,
    *,
    title: str,
    unit: str,
    marks: Sequence[Mark] = (),
    samples: np.ndarray | None = None,
    sample_colors: np.ndarray | None = None,
) -> np.ndarray:
    """A BGR image of ``values[i, j]`` (x index i, phi index j) over ``limits``."""
    (x0, x1), (p0, p1) = limits
    finite = np.isfinite(values)
    lo = float(values[finite].min()) if finite.any() else 0.0
    hi = float(values[finite].max()) if finite.any() else 1.0
    scale = (values - lo) / (hi - lo) if hi > lo else np.zeros_like(values)
    img8 = np.clip(np.nan_to_num(scale) * 255, 0, 255).astype(np.uint8).T[::-1]  # rows: phi down
    colored = cv2.applyColorMap(img8, cv2.COLORMAP_VIRIDIS)
    colored[~finite.T[::-1]] = NO_DATA
    plot = cv2.resize(colored, (PLOT_PX, PLOT_PX), interpolation=cv2.INTER_NEAREST)

    h = MARGIN_TOP + PLOT_PX + MARGIN_BOTTOM
    w = MARGIN_LEFT + PLOT_PX + MARGIN_RIGHT
    canvas = np.full((h, w, 3), 255, np.uint8)
    canvas[MARGIN_TOP : MARGIN_TOP + PLOT_PX, MARGIN_LEFT : MARGIN_LEFT + PLOT_PX] = plot

    def px(x: float, phi: float) -> tuple[int, int]:
        u = MARGIN_LEFT + (x - x0) / (x1 - x0) * PLOT_PX
        v = MARGIN_TOP + (p1 - phi) / (p1 - p0) * PLOT_PX
        return round(u), round(v)

    if samples is not None and len(samples):
        colors = sample_colors if sample_colors is not None else np.full((len(samples), 3), 255)
        for (sx, sp), c in zip(samples, colors, strict=True):
            cv2.circle(canvas, px(sx, sp), 2, tuple(int(v) for v in c), -1, cv2.LINE_AA)
    for m in marks:
        u, v = px(m.x_mm, m.phi_deg)
        cv2.drawMarker(canvas, (u, v), BLACK, m.marker, m.size + 2, 4, cv2.LINE_AA)
        cv2.drawMarker(canvas, (u, v), m.color, m.marker, m.size, 2, cv2.LINE_AA)
        cv2.putText(canvas, m.label, (u + 8, v - 8), FONT, 0.45, BLACK, 3, cv2.LINE_AA)
        cv2.putText(canvas, m.label, (u + 8, v - 8), FONT, 0.45, m.color, 1, cv2.LINE_AA)

    cv2.rectangle(
        canvas,
        (MARGIN_LEFT, MARGIN_TOP),
        (MARGIN_LEFT + PLOT_PX, MARGIN_TOP + PLOT_PX),
        BLACK,
        1,
    )
    for axis, (a0, a1) in enumerate(limits):
        step = _nice_step(a1 - a0)
        for t in np.arange(np.ceil(a0 / step) * step, a1 + 1e-9, step):
            label = f"{t:g}"
            if axis == 0:
                u, _ = px(t, p0)
                y_base = MARGIN_TOP + PLOT_PX
                cv2.line(canvas, (u, y_base), (u, y_base + 5), BLACK, 1)
                cv2.putText(canvas, label, (u - 4 * len(label), y_base + 20), FONT, 0.42, BLACK, 1)
            else:
                _, v = px(x0, t)
                cv2.line(canvas, (MARGIN_LEFT - 5, v), (MARGIN_LEFT, v), BLACK, 1)
                cv2.putText(
                    canvas, label, (MARGIN_LEFT - 10 - 8 * len(label), v + 4), FONT, 0.42, BLACK, 1
                )
    cv2.putText(
        canvas,
        "x [mm]",
        (MARGIN_LEFT + PLOT_PX // 2 - 25, h - 12),
        FONT,
        0.5,
        BLACK,
        1,
        cv2.LINE_AA,
    )
    cv2.putText(canvas, "phi", (8, MARGIN_TOP + PLOT_PX // 2 - 8), FONT, 0.5, BLACK, 1, cv2.LINE_AA)
    cv2.putText(canvas, "[deg]", (8, MARGIN_TOP + PLOT_PX // 2 + 12), FONT, 0.5, BLACK, 1)
    cv2.putText(canvas, title, (MARGIN_LEFT, 28), FONT, 0.6, BLACK, 1, cv2.LINE_AA)

    # colour bar
    bar_x = MARGIN_LEFT + PLOT_PX + 20
    ramp = np.linspace(255, 0, PLOT_PX).astype(np.uint8)[:, None].repeat(18, 1)
    canvas[MARGIN_TOP : MARGIN_TOP + PLOT_PX, bar_x : bar_x + 18] = cv2.applyColorMap(
        ramp, cv2.COLORMAP_VIRIDIS
    )
    cv2.rectangle(canvas, (bar_x, MARGIN_TOP), (bar_x + 18, MARGIN_TOP + PLOT_PX), BLACK, 1)
    for frac in (0.0, 0.5, 1.0):
        v = int(MARGIN_TOP + (1 - frac) * PLOT_PX)
        cv2.putText(canvas, f"{lo + frac * (hi - lo):.3g}", (bar_x + 24, v + 4), FONT, 0.4, BLACK)
    cv2.putText(canvas, unit, (bar_x - 4, MARGIN_TOP - 8), FONT, 0.4, BLACK, 1)
    return canvas


def write_images(result: Analysis, folder: Path) -> dict[str, Path]:
    """One PNG per map of ``result`` into ``folder``; returns name -> path."""
    out: dict[str, Path] = {}
    limits = result.box.limits
    peak_marks = [
        Mark(p.x_mm, p.phi_deg, f"{p.rank}: [{p.x_mm:.1f}, {p.phi_deg:.1f}]") for p in result.peaks
    ]
    sim = result.sim_trials
    samples = sim.select("x_mm", "phi_deg").to_numpy().astype(float) if sim.height else None
    colors = None
    if samples is not None:
        ok = sim["success"].fill_null(False).to_numpy()
        colors = np.where(ok[:, None], [[90, 220, 90]], [[60, 60, 230]])

    def save(name: str, image: np.ndarray) -> None:
        path = folder / f"{name}.png"
        if not cv2.imwrite(str(path), image):
            raise OSError(f"{path}: writing the PNG failed")
        out[name] = path

    if result.sim is not None:
        m = result.sim
        cells = m.cells
        save(
            "map_success_rate",
            render_map(
                cells.on_grid(cells.success_rate, m.x, m.y),
                limits,
                title="success rate per cell (sim)",
                unit="rate",
            ),
        )
        flagged = [
            Mark(
                float(cells.box.x_cells[a]),
                float(cells.box.phi_cells[b]),
                "",
                (40, 40, 255),
                cv2.MARKER_TILTED_CROSS,
                8,
            )
            for a, b in zip(*np.nonzero(cells.over_limit), strict=True)
        ]
        save(
            "map_mean_force",
            render_map(
                cells.on_grid(cells.mean_force_n, m.x, m.y),
                limits,
                title="mean max contact force per cell (x: > 150 N)",
                unit="N",
                marks=flagged,
            ),
        )
        smoothed = drawn_maps(result)
        for name, title, unit in (
            ("success", "success map (kernel regression)", "P(success)"),
            ("force_score", "force-score map (kernel regression)", "mean q"),
        ):
            values = smoothed.get(name)
            if values is not None:
                save(
                    f"kde_{name}",
                    render_map(
                        values,
                        limits,
                        title=title,
                        unit=unit,
                        samples=samples,
                        sample_colors=colors,
                    ),
                )
        save(
            "combined_product",
            render_map(
                m.product,
                limits,
                title="combined: product (decision)",
                unit="S*Q",
                marks=peak_marks,
            ),
        )
        save(
            "combined_sum",
            render_map(
                m.sum, limits, title="combined: normalised sum", unit="(S+Q)/2", marks=peak_marks
            ),
        )
    forces = result.forces
    if forces is not None:
        force_marks = [
            Mark(x, p, f"{n:.0f} N", (40, 40, 255))
            for x, p, n in forces.sets.select("x_mm", "phi_deg", "mean_n").rows()
        ]
        for name, values, title in (
            ("map_force_real", forces.real_map, "measured peak force (kernel regression)"),
            ("map_force_sim", forces.sim_map, "simulated peak force (kernel regression)"),
        ):
            if values is not None:
                save(name, render_map(values, limits, title=title, unit="N", marks=force_marks))
    if result.real is not None:
        sets = result.real.sets
        real_marks = [
            Mark(x, p, "", (40, 40, 255)) for x, p in sets.select("x_mm", "phi_deg").rows()
        ]
        for name, k in result.real.kdes.items():
            save(
                f"kde_{name}",
                render_map(
                    k.density,
                    limits,
                    title=f"{name.replace('_', ' ')} KDE (d)",
                    unit="density",
                    marks=real_marks + peak_marks[:1],
                ),
            )
    return out
