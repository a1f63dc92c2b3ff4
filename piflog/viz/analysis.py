"""The analysis in Rerun: every map, KDE, peak, sample, displacement curve and the summary text.

Maps are ``DepthImage``s of the raw values with a colormap (hovering shows the value), one
pixel per fine-grid bin, x to the right and phi upwards (image row 0 is the box's largest phi).
Points drawn over them (samples, peaks, tested real sets, flagged cells) use the same pixel
coordinates, see :func:`to_pixels`. Cell maps are drawn on the fine grid (each bin shows its
nearest cell) so that every map shares the same pixels; an untested cell shows 0.

Displacement curves run on the ``trial_time`` timeline (seconds from the trial's first marker
pose), one entity per trial below its parameter set, so a set's view overlays its trials.
Everything else is static. The layout is :func:`piflog.viz.blueprints.analysis_blueprint`.

The simulator and the robot per real set (summary.json ``real.sets``) are one Markdown table at
``/real/sim_vs_robot``: counts, both intervals and a ``disagree`` mark per set, where a reader
reads numbers rather than colours.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import polars as pl
import rerun as rr

from piflog.analysis.agreement import correlation_text
from piflog.model import FORCE_LIMIT_N

if TYPE_CHECKING:
    from piflog.analysis.compare import Comparison
    from piflog.analysis.kde import Limits2D
    from piflog.analysis.run import Analysis
    from piflog.displacement import DisplacementSeries

APPLICATION_ID = "piflog_analysis"

Scale = tuple[float, float]
#: The fixed colour scales of every map, in Rerun and in the PNGs (``--auto-scale``: each map
#: its own range): success rates and probabilities, forces in N, the combined maps and the
#: force score (all in [0, 1]), and a difference of two runs (diverging, 0 in the middle).
SUCCESS_SCALE: Scale = (0.0, 1.0)
FORCE_SCALE: Scale = (0.0, float(FORCE_LIMIT_N))
UNIT_SCALE: Scale = (0.0, 1.0)
DIFF_SCALE: Scale = (-1.0, 1.0)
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
    """Line designs' curves (``items``: name and :class:`~piflog.analysis.run.Curve`) in one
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


#: Above this many simulated trials, only the trials of the sets with a tab of their own get a
#: curve each; every other simulated set gets its median curve (keeps a 2925-trial sweep to
#: ~1200 series instead of ~5850, and the viewer readable).
MAX_SIM_CURVES = 600

#: ... and above this many such sets, none gets a median curve either: hundreds of overlaid
#: medians say nothing a reader can see, and the per-cell maps of the median and 90th
#: percentile peaks show every set (for the paper sweep this halves the .rrd's writing time).
MAX_MEDIAN_CURVES = 60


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
    meta = {
        (f, t): (x, p, src, bl)
        for f, t, x, p, src, bl in result.table.select(
            "file", "trial", "x_mm", "phi_deg", "source", "blind"
        ).rows()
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


def _interval(lo: float | None, hi: float | None) -> str:
    return "-" if lo is None or hi is None else f"{lo:.2f}-{hi:.2f}"


def sim_vs_robot_markdown(summary: dict[str, Any], level: int = 1) -> str:
    """summary.json's ``real.sets`` as a Markdown table with what the simulator's side is, and
    the sets where the two differ (``level``: of its heading)."""
    real = summary["real"]
    lines = [
        f"{'#' * level} Simulator and robot per set",
        "",
        f"Intervals: {real['confidence'] * 100:g} % Clopper-Pearson. "
        f"Simulator: {real['sim_interval']}.",
        "",
        "| x [mm] | phi [deg] | blind | robot | robot CI | mean d | sim | sim CI | |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for s in real["sets"]:
        sim = "-" if s["sim_success"] is None else f"{s['sim_success']:.2f}"
        mean_d = "-" if s.get("mean_d") is None else f"{s['mean_d']:.1f}"
        lines.append(
            f"| {s['x_mm']:g} | {s['phi_deg']:g} | {'yes' if s['blind'] else 'no'} | "
            f"{s['successes']}/{s['trials']} | {_interval(s['lower_bound'], s['upper_bound'])} "
            f"| {mean_d} | {sim} | {_interval(s['sim_lower'], s['sim_upper'])} | "
            f"{'**disagree**' if s['disagree'] else ''} |"
        )
    differ = [s for s in real["sets"] if s["disagree"]]
    if differ:
        lines += ["", disagreement_text(differ)]
    return "\n".join(lines) + "\n"


def sets_markdown(sets: list[dict[str, Any]], level: int = 1) -> str:
    """summary.json's ``sets`` (a design without maps: each tested simulated set's own
    counts) as a Markdown table."""
    from piflog.analysis.maps import counts_text

    lines = [
        f"{'#' * level} Simulated trials per set",
        "",
        "No maps: the tested sets span none (summary.json design); each set's own counts.",
        "",
        "| x [mm] | phi [deg] | successes | mean force [N] |",
        "|---|---|---|---|",
    ]
    for c in sets:
        force = "-" if c["mean_force_n"] is None else f"{c['mean_force_n']:.0f}"
        lines.append(f"| {c['x_mm']:g} | {c['phi_deg']:g} | {counts_text(c)} | {force} |")
    return "\n".join(lines) + "\n"


def sessions_markdown(summary: dict[str, Any]) -> list[str]:
    """summary.json's ``sessions`` as Markdown lines (kind, scene digest, trials, seed)."""
    lines = ["| session | kind | scene | trials | seed |", "|---|---|---|---|---|"]
    for s in summary.get("sessions") or []:
        seed = "-" if s["seed"] is None else str(s["seed"])
        lines.append(
            f"| {s['session_id'][:12]} | {s['kind']} | {s['scene_digest'] or '-'} | "
            f"{s['trials']} | {seed} |"
        )
    return lines


def disagreement_text(differ: list[dict[str, Any]]) -> str:
    """One line naming the sets (summary.json ``real.sets`` entries) whose intervals do not
    overlap."""
    where = ", ".join(
        f"[{s['x_mm']:g} mm, {s['phi_deg']:g} deg{', blind' if s['blind'] else ''}]" for s in differ
    )
    return (
        f"the simulator and the robot differ at {len(differ)} set"
        f"{'' if len(differ) == 1 else 's'} ({where}): their 95 % intervals do not overlap"
    )


def summary_markdown(summary: dict[str, Any]) -> str:
    """The summary as a short Markdown page."""
    from piflog.analysis.maps import counts_text

    lines = ["# piflog analysis", ""]
    c = summary["counts"]
    lines.append(
        f"{c['trials']} trials ({c['sim_trials']} simulated, {c['real_trials']} real, "
        f"{c['real_labelled']} labelled) from {c['files']} file(s); "
        f"{c['cells']} cells, {c['cells_over_force_limit']} over the "
        f"{summary['force_limit_n']:g} N limit."
    )
    lines += ["", *sessions_markdown(summary)]
    for note in summary.get("notes") or []:
        lines += ["", f"*{note}*"]
    lines.append("")
    best = summary["best"]
    maps = summary["method"]["success"] is not None
    if summary.get("sets"):
        lines += [sets_markdown(summary["sets"], level=2)]
    elif best:
        lines.append(
            f"**Best set** (max of the product map): x = {best['x_mm']:.2f} mm, "
            f"phi = {best['phi_deg']:.2f} deg, value {best['value']:.3f}"
            + (" — on the edge of the tested range" if best["on_boundary"] else "")
        )
        lines.append("")
        lines.append(
            f"Nearest cell [{best['cell']['x_mm']:g}, {best['cell']['phi_deg']:g}]: "
            f"{counts_text(best['cell'])}"
        )
    else:
        lines.append("**Best set**: none (no simulated trial with a success)")
    if maps:
        lines += ["", f"Maps: {summary['method']['description']}."]
    if summary["peaks"] and maps:
        lines += ["", "| rank | x [mm] | phi [deg] | value | cell | successes | mean force [N] |"]
        lines.append("|---|---|---|---|---|---|---|")
        for p in summary["peaks"]:
            cell = p["cell"]
            force = "-" if cell["mean_force_n"] is None else f"{cell['mean_force_n']:.0f}"
            lines.append(
                f"| {p['rank']} | {p['x_mm']:.2f} | {p['phi_deg']:.2f} | {p['value']:.3f} | "
                f"[{cell['x_mm']:g}, {cell['phi_deg']:g}] | {counts_text(cell)} | {force} |"
            )
    lines += ["", "## Bandwidths (kernel std)", ""]
    for name, k in summary["kde"].items():
        if k is None:
            lines.append(f"- {name}: none")
        else:
            bw = k["bandwidth"]
            lines.append(
                f"- {name}: {bw['x_mm']:.3g} mm x {bw['phi_deg']:.3g} deg ({k['rule']}, "
                f"N = {k['sample_size']:g})"
            )
    agreement = summary["agreement"]
    if agreement:
        lines += ["", "## Sim vs real (Spearman, product map vs mean d)", ""]
        for split, entry in agreement.items():
            if entry is None:
                continue
            lines.append(f"- {split}: {correlation_text(entry)}")
    if summary.get("real"):
        lines += ["", sim_vs_robot_markdown(summary, level=2)]
    learn = summary.get("learn")
    if learn:
        lines += ["", "## learn's certificate beside this analysis", ""]
        lines += [f"- {line}" for line in learn_lines(learn, summary["best"])]
        lines.append(f"- why they may differ: {learn['note']}")
    forces = summary.get("forces")
    if forces:
        lines += ["", "## Measured forces (real trials with a wrench)", ""]
        lines += ["| x [mm] | phi [deg] | trials | mean [N] | max [N] | sim [N] |"]
        lines.append("|---|---|---|---|---|---|")
        for s in forces["sets"]:
            sim = "-" if s["sim_n"] is None else f"{s['sim_n']:.1f}"
            lines.append(
                f"| {s['x_mm']:g}{' (blind)' if s['blind'] else ''} | {s['phi_deg']:g} | "
                f"{s['trials']} | {s['mean_n']:.1f} | {s['max_n']:.1f} | {sim} |"
            )
        for title, entry, unit in (
            ("measured vs simulated per set", (forces["agreement"] or {}).get("all"), "sets"),
            (
                "M3 displacement vs measured force",
                (forces["displacement_vs_force"] or {}).get("translation"),
                "trials",
            ),
        ):
            if entry is not None:
                lines.append(f"- {title}: Spearman {correlation_text(entry, unit)}")
    disp = summary["displacement"]
    if disp:
        lines += ["", "## Crate displacement (marker M3)", ""]
        lines.append(f"- {disp['trials']} trials; sources: {disp['sources']}")
        lines.append(f"- noise floor: {disp['noise_floor']}")
        lines.append(f"- {disp['tracking_note']}")
    for title, key in (("Fallbacks", "fallbacks"), ("Warnings", "warnings")):
        if summary[key]:
            lines += ["", f"## {title}", ""] + [f"- {w}" for w in summary[key]]
    return "\n".join(lines) + "\n"


def learn_lines(learn: dict[str, Any], best: dict[str, Any] | None) -> list[str]:
    """summary.json's ``learn`` in a few lines: learn's certificate, this analysis at learn's
    set, this analysis's own best set (``best``: summary.json's)."""
    from piflog.analysis.maps import counts_text

    chosen = learn["best"]
    if chosen is None:
        return ["learn: no set chosen"]
    where = f"[{chosen['x_mm']:g} mm, {chosen['phi_deg']:g} deg]"
    level = "" if learn["confidence"] is None else f"{learn['confidence'] * 100:g} % "
    interval = _interval(chosen.get("lower_bound"), chosen.get("upper_bound"))
    bound = learn["bound"] or "anytime-valid bound"
    counts = f"{chosen['successes']}/{chosen['trials']}"
    selection = chosen.get("selection")
    if selection:  # later learn versions: chosen on exploring trials, certified on fresh ones
        certificate = (
            f"learn's set {where}: chosen on {selection['successes']}/{selection['trials']}; "
            f"certified {level}{interval} from {counts} fresh trials ({bound})"
        )
    else:
        certificate = f"learn's set {where}: {counts}, certified {level}{interval} ({bound})"
    lines = [certificate]
    at = learn["at_learn_best"]
    if at is not None:
        cell = "no tested cell" if at["cell"] is None else counts_text(at["cell"])
        value = "-" if at["success_map"] is None else f"{at['success_map']:.2f}"
        lines.append(f"this analysis at {where}: cell {cell}; success map {value}")
    if best is not None:
        cell = best["cell"]
        lines.append(
            f"this analysis's best set [{best['x_mm']:.2f} mm, {best['phi_deg']:.2f} deg]: "
            f"nearest cell [{cell['x_mm']:g}, {cell['phi_deg']:g}] {counts_text(cell)}"
            + (" (learn's set)" if learn["same_cell"] else "")
        )
    return lines


MAX_SET_TABS = 12


def displacement_tabs(result: Analysis) -> list[str]:
    """The sets that get a displacement tab: every real set, then the sim cells nearest the
    peaks, at most :data:`MAX_SET_TABS`."""
    if not result.series:
        return []
    names: list[str] = []
    sets = result.displacement_sets
    for x, p, src, blind in (
        sets.filter(sets["session_source"] == "real")
        .select("x_mm", "phi_deg", "session_source", "blind")
        .rows()
    ):
        names.append(set_name(x, p, blind, src))
    tested = {
        (x, p)
        for x, p in sets.filter(sets["session_source"] == "sim").select("x_mm", "phi_deg").rows()
    }
    for peak in result.peaks:
        cell = (peak.cell["x_mm"], peak.cell["phi_deg"])
        if cell in tested:
            names.append(set_name(cell[0], cell[1], False, "sim"))
    return list(dict.fromkeys(names))[:MAX_SET_TABS]


# =========================================================================== piflog compare


def _diverging_lut() -> np.ndarray:
    """A 256-entry RGB colormap: blue (low) through white (the middle) to red (high)."""
    t = np.linspace(-1.0, 1.0, 256)[:, None]
    blue, white, red = np.array([30, 80, 200]), np.array([250, 250, 250]), np.array([210, 40, 40])
    rows = np.where(t < 0, white + (blue - white) * -t, white + (red - white) * t)
    lut: np.ndarray = np.clip(rows, 0, 255).astype(np.uint8)  # numpy's stubs type this Any
    return lut


#: The difference maps' colours (RGB), blue below 0, white at 0, red above; the PNGs use it
#: too (``piflog.outputs.figures``).
DIVERGING_RGB = _diverging_lut()
NO_DATA_RGB = (150, 150, 150)


def diverging_image(values: np.ndarray, scale: Scale) -> np.ndarray:
    """``values[i, j]`` (x, phi) as an RGB image over ``scale`` (rows phi descending), grey
    where NaN."""
    lo, hi = scale
    unit = np.clip((np.nan_to_num(values, nan=0.0) - lo) / (hi - lo), 0, 1)
    rgb = DIVERGING_RGB[(unit * 255).round().astype(int)]
    rgb[~np.isfinite(values)] = NO_DATA_RGB
    return np.ascontiguousarray(rgb.transpose(1, 0, 2)[::-1])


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


def common_scale(arrays: list[np.ndarray], fixed: Scale | None) -> Scale:
    """One colour range for several maps: ``fixed``, or their finite values' joint range."""
    if fixed is not None:
        return fixed
    finite = np.concatenate([a[np.isfinite(a)] for a in arrays]) if arrays else np.zeros(0)
    if not finite.size:
        return (0.0, 1.0)
    lo, hi = float(finite.min()), float(finite.max())
    return (lo, hi) if hi > lo else (lo, lo + 1.0)


def difference_scale(values: np.ndarray, auto_scale: bool) -> Scale:
    """-1..1, or with ``auto_scale`` symmetric about 0 up to the largest |difference|."""
    if not auto_scale:
        return DIFF_SCALE
    finite = np.abs(values[np.isfinite(values)])
    top = float(finite.max()) if finite.size and finite.max() > 0 else 1.0
    return (-top, top)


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


def _side(row: dict[str, Any], side: str) -> tuple[str, str]:
    n = row[f"{side}_trials"]
    if n is None:
        return "-", "-"
    return f"{row[f'{side}_successes']}/{n}", _interval(row[f"{side}_lower"], row[f"{side}_upper"])


def compare_sets_markdown(summary: dict[str, Any], level: int = 1) -> str:
    """compare.json's ``sets`` as a Markdown table: both runs' counts and intervals, the
    difference, disjoint intervals and Fisher's p."""
    a, b = summary["a"]["name"], summary["b"]["name"]
    lines = [
        f"{'#' * level} Per set: {a} (A) and {b} (B)",
        "",
        f"Intervals: {summary['intervals']['confidence'] * 100:g} % Clopper-Pearson. "
        f"p: {summary['test']['description']}.",
        "",
        "| x [mm] | phi [deg] | A | A CI | B | B CI | B - A | p | |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for row in summary["sets"]:
        (ca, ia), (cb, ib) = _side(row, "a"), _side(row, "b")
        diff = "-" if row["difference"] is None else f"{row['difference']:+.2f}"
        p = "-" if row["p_value"] is None else f"{row['p_value']:.2g}"
        lines.append(
            f"| {row['x_mm']:g} | {row['phi_deg']:g} | {ca} | {ia} | {cb} | {ib} | {diff} | {p} "
            f"| {'**disjoint**' if row['disjoint'] else ''} |"
        )
    return "\n".join(lines) + "\n"


def agreement_text(summary: dict[str, Any]) -> str:
    """compare.json's ``agreement`` in one line."""
    g = summary["agreement"]
    n = g["sets_compared"]
    if not n:
        return "no set was tested by both runs"
    return (
        f"{n} set{'' if n == 1 else 's'} tested by both: {g['disjoint']} with disjoint 95 % "
        f"intervals, {g['p_below_alpha']} with Fisher's p < {g['alpha']:g} (about "
        f"{g['expected_by_chance']:.1f} by chance alone at that level; not adjusted for many "
        f"sets)"
    )


def compare_markdown(summary: dict[str, Any]) -> str:
    """The comparison as a short Markdown page: the runs, their scenes, the agreement per set,
    the maps' differences."""
    lines = ["# piflog comparison", ""]
    for side in ("a", "b"):
        run = summary[side]
        lines.append(
            f"- **{side.upper()}: {run['name']}** ({run['kind']}, {run['trials']} trials, "
            f"{len(run['sessions'])} session(s))"
        )
    scenes = summary["scenes"]
    lines += ["", scenes_text(scenes), "", agreement_text(summary), ""]
    for name, d in summary["maps"]["difference"].items():
        if d["mean"] is not None:
            big = d["largest"]
            lines.append(
                f"- {name} B - A: mean {d['mean']:+.3f}, from {d['min']:+.3f} to {d['max']:+.3f}"
                f" (largest at [{big['x_mm']:.1f} mm, {big['phi_deg']:.1f} deg])"
            )
    if summary["maps"]["difference"]:
        lines += ["", f"Maps: {summary['maps']['note']}."]
    for title, key in (("Notes", "notes"), ("Warnings", "warnings")):
        if summary[key]:
            lines += ["", f"## {title}", ""] + [f"- {w}" for w in summary[key]]
    return "\n".join(lines) + "\n"


def scenes_text(scenes: dict[str, Any]) -> str:
    """compare.json's ``scenes`` in one line."""
    if scenes["same"] is None:
        return "scenes: not compared (a run is real trials, or recorded no simulator scene)"
    if scenes["same"]:
        return f"scenes: the same ({', '.join(d or 'not recorded' for d in scenes['a'])})"
    diffs = scenes["differences"]
    shown = "; ".join(diffs[:4]) + (f"; {len(diffs) - 4} more" if len(diffs) > 4 else "")
    return (
        f"scenes differ ({', '.join(d or 'not recorded' for d in scenes['a'])} vs "
        f"{', '.join(d or 'not recorded' for d in scenes['b'])}): {shown or 'one records none'}"
    )
