"""The analysis in Rerun: every map, KDE, peak, sample, displacement curve and the summary text.

Maps are ``DepthImage``s of the raw values with a colormap (hovering shows the value), one
pixel per fine-grid bin, x to the right and phi upwards (image row 0 is the box's largest phi).
Points drawn over them (samples, peaks, tested real sets, flagged cells) use the same pixel
coordinates, see :func:`to_pixels`. Cell maps are drawn on the fine grid (each bin shows its
nearest cell) so that every map shares the same pixels; an untested cell shows 0.

Displacement curves run on the ``trial_time`` timeline (seconds from the trial's first marker
pose), one entity per trial below its parameter set, so a set's view overlays its trials.
Everything else is static. The layout is :func:`piflog.viz.blueprints.analysis_blueprint`.

"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import polars as pl
import rerun as rr

from piflog.analysis.displacement import MAX_MEDIAN_CURVES, MAX_SIM_CURVES
from piflog.viz.scales import FORCE_SCALE, SUCCESS_SCALE, UNIT_SCALE, Scale
from piflog.viz.summary_text import sets_markdown, sim_vs_robot_markdown, summary_markdown

if TYPE_CHECKING:
    from piflog.analysis.kde import Limits2D
    from piflog.analysis.run import Analysis
    from piflog.displacement import DisplacementSeries

APPLICATION_ID = "piflog_analysis"

SUCCESS_COLOR = (80, 220, 80)
FAILURE_COLOR = (230, 60, 60)
PEAK_COLOR = (255, 255, 255)
REAL_COLOR = (255, 70, 70)
HIST_BINS_MM = np.arange(0.0, 12.5, 0.5)  # peak translation histogram per set


@dataclass(frozen=True)
class AnalysisPaths:
    """Entity paths of the analysis recording (the blueprint takes them from here)."""

    success_rate: str = "/maps/success_rate"
    mean_force: str = "/maps/mean_force_n"
    kde_success: str = "/kde/success"
    kde_force_score: str = "/kde/force_score"
    product: str = "/combined/product"
    sum: str = "/combined/sum"
    real: str = "/real"
    translation: str = "/displacement/translation_mm"
    rotation: str = "/displacement/rotation_deg"
    peak_hist: str = "/displacement/peak_histogram_mm"
    peak_map_mm: str = "/displacement/peak_mm_per_cell"
    peak_map_deg: str = "/displacement/peak_deg_per_cell"
    peak_map_mm_p90: str = "/displacement/peak_mm_p90_per_cell"
    peak_map_deg_p90: str = "/displacement/peak_deg_p90_per_cell"
    summary: str = "/summary"
    sim_vs_robot: str = "/real/sim_vs_robot"
    force_real: str = "/forces/real_map_n"
    force_sim: str = "/forces/sim_map_n"
    force_vs_displacement: str = "/forces/displacement_vs_force"
    curve: str = "/curve/success"  # a line design: success per set along the line
    sets: str = "/sets"  # the per-set counts of a design without maps

    def real_kde(self, name: str) -> str:
        return f"{self.real}/{name}"


PATHS = AnalysisPaths()


def set_name(x_mm: float, phi_deg: float, blind: bool | None = None, source: str = "") -> str:
    """An entity path part for a parameter set, e.g. ``real_x3.5_phi-5_blind`` (characters
    that need no escaping, so the viewer shows it as written)."""
    text = f"{source + '_' if source else ''}x{x_mm:g}_phi{phi_deg:g}"
    if blind:
        text += "_blind"
    return rr.escape_entity_path_part(text)


def to_pixels(limits: Limits2D, size: int, x_mm: np.ndarray, phi_deg: np.ndarray) -> np.ndarray:
    """Pixel positions (u, v) of points in a map image of ``size`` x ``size`` over ``limits``."""
    (x0, x1), (p0, p1) = limits
    u = (np.asarray(x_mm, float) - x0) / (x1 - x0) * size
    v = (p1 - np.asarray(phi_deg, float)) / (p1 - p0) * size
    return np.stack([u, v], axis=-1)


def _image(values: np.ndarray) -> np.ndarray:
    """``values[i, j]`` (x, phi) as an image array (rows phi descending, columns x)."""
    return np.ascontiguousarray(np.nan_to_num(values, nan=0.0).T[::-1]).astype(np.float32)


def log_map(
    rec: rr.RecordingStream,
    path: str,
    values: np.ndarray,
    scale: Scale | None = None,
    colormap: Literal["viridis", "spectral"] = "viridis",
) -> None:
    """A map as a ``DepthImage`` coloured over ``scale`` (None: its own finite range)."""
    finite = values[np.isfinite(values)]
    lo = float(finite.min()) if finite.size else 0.0
    hi = float(finite.max()) if finite.size else 1.0
    if scale is not None:
        lo, hi = scale
    rec.log(
        path,
        rr.DepthImage(
            _image(values), meter=1.0, colormap=colormap, depth_range=(lo, max(hi, lo + 1e-12))
        ),
        static=True,
    )


def has_curve(result: Analysis) -> bool:
    """A line design: success per set along the line (:func:`~piflog.analysis.run.curves`)."""
    return any(d is not None and d.kind == "line" for d in result.design.values())


def log_curves(
    rec: rr.RecordingStream, path: str, items: list[tuple[str, Any]], colors: list[Any]
) -> None:
    """Line designs' curves (``items``: name and :class:`~piflog.analysis.design.Curve`) in one
    2-D view in data units: x = the position along the axis, y = the rate drawn upwards over
    the axis's span (so the view is about square), a point per set labelled with its counts and
    interval, the interval as a vertical bar."""
    spans = [float(np.ptp(c.position)) for _, c in items if len(c.position)]
    height = max(max(spans, default=1.0), 1.0)
    for (name, c), color in zip(items, colors, strict=False):
        y = -c.rate * height
        points = np.stack([c.position, y], axis=1)
        unit = "mm" if c.axis == "x_mm" else "deg"
        labels = [
            f"{p:g} {unit}: {k}/{n} ({lo:.2f}-{hi:.2f})"
            for p, k, n, lo, hi in zip(
                c.position, c.successes, c.trials, c.lower, c.upper, strict=True
            )
        ]
        rec.log(
            f"{path}/{name}/sets",
            rr.Points2D(points, colors=color, radii=height / 120, labels=labels, show_labels=True),
            static=True,
        )
        rec.log(
            f"{path}/{name}/line",
            rr.LineStrips2D([points], colors=color, radii=height / 400),
            static=True,
        )
        bars = [
            [[p, -lo * height], [p, -hi * height]]
            for p, lo, hi in zip(c.position, c.lower, c.upper, strict=True)
        ]
        rec.log(
            f"{path}/{name}/intervals",
            rr.LineStrips2D(bars, colors=color, radii=height / 600),
            static=True,
        )
    if items:
        lo_x = min(float(c.position.min()) for _, c in items)
        hi_x = max(float(c.position.max()) for _, c in items)
        rec.log(  # the rate axis: 0 and 1, as a frame around the curves
            f"{path}/frame",
            rr.LineStrips2D(
                [[[lo_x, 0.0], [hi_x, 0.0]], [[lo_x, -height], [hi_x, -height]]],
                colors=(160, 160, 160),
                radii=height / 800,
                labels=["rate 0", "rate 1"],
            ),
            static=True,
        )


def log_analysis(
    rec: rr.RecordingStream,
    result: Analysis,
    summary: dict[str, Any],
    *,
    auto_scale: bool = False,
) -> None:
    """Log everything of ``result`` into ``rec`` (maps on the fixed colour scales unless
    ``auto_scale``)."""
    # not at import: the blueprints import this module
    from piflog.analysis.run import curves, drawn_maps

    def scale(fixed: Scale) -> Scale | None:
        return None if auto_scale else fixed

    limits = result.box.limits
    g = result.grid_size
    smoothed = drawn_maps(result)
    sim = result.sim_trials
    lines = curves(result)
    if lines:
        log_curves(
            rec,
            PATHS.curve,
            [(c.source, c) for c in lines],
            [SUCCESS_COLOR if c.source == "sim" else REAL_COLOR for c in lines],
        )
    if summary.get("sets"):
        rec.log(
            PATHS.sets,
            rr.TextDocument(sets_markdown(summary["sets"]), media_type="text/markdown"),
            static=True,
        )
    if result.sim is not None:
        m = result.sim
        cells = m.cells
        log_map(
            rec,
            PATHS.success_rate,
            cells.on_grid(cells.success_rate, m.x, m.y),
            scale(SUCCESS_SCALE),
        )
        log_map(
            rec, PATHS.mean_force, cells.on_grid(cells.mean_force_n, m.x, m.y), scale(FORCE_SCALE)
        )
        a, b = np.nonzero(cells.over_limit)
        if a.size:
            rec.log(
                f"{PATHS.mean_force}/over_limit",
                rr.Points2D(
                    to_pixels(limits, g, cells.box.x_cells[a], cells.box.phi_cells[b]),
                    colors=REAL_COLOR,
                    radii=1.5,
                ),
                static=True,
            )
        samples = to_pixels(limits, g, sim["x_mm"].to_numpy(), sim["phi_deg"].to_numpy())
        ok = sim["success"].fill_null(False).to_numpy()
        colors = np.where(ok[:, None], [SUCCESS_COLOR], [FAILURE_COLOR]).astype(np.uint8)
        for path, key in ((PATHS.kde_success, "success"), (PATHS.kde_force_score, "force_score")):
            values = smoothed.get(key)
            drawn = values if values is not None else np.zeros((g, g))
            log_map(rec, path, drawn, scale(UNIT_SCALE))
            rec.log(f"{path}/samples", rr.Points2D(samples, colors=colors, radii=1.0), static=True)
        for path, values in ((PATHS.product, m.product), (PATHS.sum, m.sum)):
            log_map(rec, path, values, scale(UNIT_SCALE))
            if result.peaks:
                xs = np.array([p.x_mm for p in result.peaks])
                ps = np.array([p.phi_deg for p in result.peaks])
                rec.log(
                    f"{path}/peaks",
                    rr.Points2D(
                        to_pixels(limits, g, xs, ps),
                        colors=PEAK_COLOR,
                        radii=3.0,
                        labels=[  # the product's value: the peaks are the product's
                            f"{p.rank}: [{p.x_mm:.1f} mm, {p.phi_deg:.1f}°]"
                            + (f" {p.value:.3f}" if path == PATHS.product else "")
                            for p in result.peaks
                        ],
                        show_labels=True,
                    ),
                    static=True,
                )
    if result.real is not None:
        sets = result.real.sets
        set_px = to_pixels(limits, g, sets["x_mm"].to_numpy(), sets["phi_deg"].to_numpy())
        labels = [
            f"[{x:g}, {p:g}]{' blind' if bl else ''} d̄={d:.1f} ({n})"
            for x, p, bl, d, n in sets.select("x_mm", "phi_deg", "blind", "mean_d", "trials").rows()
        ]
        for name, k in result.real.kdes.items():
            path = PATHS.real_kde(name)
            log_map(rec, path, k.density)
            rec.log(
                f"{path}/sets",
                rr.Points2D(set_px, colors=REAL_COLOR, radii=2.5, labels=labels),
                static=True,
            )
    if summary.get("real"):
        rec.log(
            PATHS.sim_vs_robot,
            rr.TextDocument(sim_vs_robot_markdown(summary), media_type="text/markdown"),
            static=True,
        )
    _log_forces(rec, result, auto_scale)
    _log_displacement(rec, result)
    rec.log(
        PATHS.summary,
        rr.TextDocument(summary_markdown(summary), media_type="text/markdown"),
        static=True,
    )


def _log_forces(rec: rr.RecordingStream, result: Analysis, auto_scale: bool = False) -> None:
    """The measured and simulated force maps on one colour range (0-150 N, or with
    ``auto_scale`` up to their larger maximum; no maps when the real sets span none), the real
    sets with their mean peak force, and the per-trial M3 displacement against the measured
    force."""
    forces = result.forces
    if forces is None:
        return
    limits, g = result.box.limits, result.grid_size
    drawn = ((PATHS.force_real, forces.real_map), (PATHS.force_sim, forces.sim_map))
    real = result.design.get("real")
    spans = real is not None and real.maps
    maps = [(path, values) for path, values in drawn if values is not None and spans]
    hi = max((float(np.nanmax(v)) for _, v in maps), default=1.0)
    if not auto_scale:
        hi = FORCE_SCALE[1]
    sets = forces.sets
    set_px = to_pixels(limits, g, sets["x_mm"].to_numpy(), sets["phi_deg"].to_numpy())
    labels = [
        f"[{x:g}, {p:g}]{' blind' if bl else ''} F̄={f:.1f} N ({n})"
        for x, p, bl, f, n in sets.select("x_mm", "phi_deg", "blind", "mean_n", "trials").rows()
    ]
    for path, values in maps:
        rec.log(
            path,
            rr.DepthImage(
                _image(values), meter=1.0, colormap="viridis", depth_range=(0.0, max(hi, 1e-9))
            ),
            static=True,
        )
        rec.log(
            f"{path}/sets",
            rr.Points2D(set_px, colors=REAL_COLOR, radii=2.5, labels=labels),
            static=True,
        )
    both = forces.trials.filter(forces.trials["peak_mm"].is_not_null())
    if both.height:
        # a scatter in data units: x = the measured peak force (N), y = the M3 peak (mm)
        rec.log(
            PATHS.force_vs_displacement,
            rr.Points2D(
                np.stack(
                    [both["max_contact_force_n"].to_numpy(), -both["peak_mm"].to_numpy()], axis=1
                ),
                colors=REAL_COLOR,
                radii=0.5,
                labels=[
                    f"trial {t}: {f:.1f} N, {m:.2f} mm"
                    for t, f, m in both.select("trial", "max_contact_force_n", "peak_mm").rows()
                ],
            ),
            static=True,
        )


def _median_curve(series: list[DisplacementSeries]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The median translation and rotation of a set's trials on the first trial's times."""
    t = series[0].t_s
    mm = np.median([np.interp(t, s.t_s, s.translation_mm) for s in series], axis=0)
    deg = np.median([np.interp(t, s.t_s, s.rotation_deg) for s in series], axis=0)
    return t, mm, deg


def _send_curve(
    rec: rr.RecordingStream, leaf: str, t: np.ndarray, mm: np.ndarray, deg: np.ndarray
) -> None:
    index = [rr.TimeColumn("trial_time", duration=t)]
    rec.send_columns(
        f"{PATHS.translation}/{leaf}", indexes=index, columns=rr.Scalars.columns(scalars=mm)
    )
    rec.send_columns(
        f"{PATHS.rotation}/{leaf}", indexes=index, columns=rr.Scalars.columns(scalars=deg)
    )


def _log_displacement(rec: rr.RecordingStream, result: Analysis) -> None:
    if not result.series:
        return
    read = pl.DataFrame(
        [(s.file, s.trial) for s in result.series], schema=["file", "trial"], orient="row"
    )
    meta = {  # the trials drawn only: a large sweep draws a few hundred of them
        (f, t): (x, p, src, bl)
        for f, t, x, p, src, bl in result.table.join(read, on=["file", "trial"], how="semi")
        .select("file", "trial", "x_mm", "phi_deg", "source", "blind")
        .rows()
    }
    files = {f: i for i, f in enumerate(dict.fromkeys(s.file for s in result.series))}
    tabs = set(displacement_tabs(result))
    sim_count = sum(1 for s in result.series if meta[(s.file, s.trial)][2] == "sim")
    by_set: dict[str, list[DisplacementSeries]] = {}
    for s in result.series:
        x, p, src, blind = meta[(s.file, s.trial)]
        name = set_name(x, p, blind, src)
        if src == "sim" and sim_count > MAX_SIM_CURVES and name not in tabs:
            by_set.setdefault(name, []).append(s)
            continue
        leaf = f"f{files[s.file]}_t{s.trial}" if len(files) > 1 else f"t{s.trial}"
        _send_curve(rec, f"{name}/{leaf}", s.t_s, s.translation_mm, s.rotation_deg)
    if len(by_set) <= MAX_MEDIAN_CURVES:
        for name, group in by_set.items():
            _send_curve(rec, f"{name}/median_of_{len(group)}", *_median_curve(group))
    peaks = result.displacement
    for (x, p, src, blind), part in peaks.group_by(
        "x_mm", "phi_deg", "session_source", "blind", maintain_order=True
    ):
        name = set_name(float(x), float(p), bool(blind), str(src))
        if src == "sim" and name not in tabs:
            continue  # simulated sets: the per-cell maps of median and 90th percentile peaks
        counts, _ = np.histogram(part["peak_mm"].to_numpy(), bins=HIST_BINS_MM)
        rec.log(
            f"{PATHS.peak_hist}/{name}",
            rr.BarChart(counts, abscissa=HIST_BINS_MM[:-1]),
            static=True,
        )
    sim_sets = result.displacement_sets.filter(result.displacement_sets["session_source"] == "sim")
    if result.sim is not None and sim_sets.height:
        cells = result.sim.cells
        for col, path in (
            ("peak_mm_median", PATHS.peak_map_mm),
            ("peak_deg_median", PATHS.peak_map_deg),
            ("peak_mm_p90", PATHS.peak_map_mm_p90),
            ("peak_deg_p90", PATHS.peak_map_deg_p90),
        ):
            grid = np.full(cells.box.shape, np.nan)
            ia = cells.box.cell_index(sim_sets["x_mm"].to_numpy(), 0)
            ib = cells.box.cell_index(sim_sets["phi_deg"].to_numpy(), 1)
            grid[ia, ib] = sim_sets[col].to_numpy()
            log_map(rec, path, cells.on_grid(grid, result.sim.x, result.sim.y))


def displacement_tabs(result: Analysis) -> list[str]:
    """The sets that get a displacement tab (:func:`piflog.analysis.displacement.tab_sets`),
    by their entity path names."""
    return list(
        dict.fromkeys(set_name(x, p, blind, src) for x, p, blind, src in result.displacement_tabs)
    )
