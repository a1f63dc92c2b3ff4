"""Every Rerun layout piflog sends, in one place: one function per view, one per layout.

Change a layout here and both `piflog view` and `piflog analyze` (and the live views of
`piflog record ... --rerun`) follow. Views take the entity paths from the modules that write the
data (:class:`piflog.viz.trial_layout.TrialPaths`, :mod:`piflog.viz.live`), never string literals of
their own.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import rerun.blueprint as rrb

from piflog.viz.analysis import AnalysisPaths
from piflog.viz.compare import COMPARED_MAP_TITLES, ComparePaths
from piflog.viz.trial_layout import TRIALS_ROOT, TrialPaths

# =========================================================================== piflog view


@dataclass(frozen=True)
class TrialView:
    """A trial as the blueprint sees it: its entity paths and a short title."""

    paths: TrialPaths
    title: str  # e.g. "trial 12 · x=3.5 φ=5 · d=5"


TrialLayout = Literal["side", "overlay"]

#: Side-by-side columns beyond this become tabs (one trial per tab).
MAX_SIDE_BY_SIDE = 4


def trial_scene_view(trial: TrialView) -> rrb.Spatial3DView:
    """The 3D scene: crate, hole, bottle, camera frustum, marker axes, planned vs executed path."""
    return rrb.Spatial3DView(origin=trial.paths.scene, name=f"{trial.title} · 3D")


def trial_camera_view(trial: TrialView) -> rrb.Spatial2DView:
    """Camera frames with the detected marker outlines and ids drawn over them."""
    return rrb.Spatial2DView(origin=trial.paths.image, name=f"{trial.title} · camera")


def trial_force_view(trial: TrialView) -> rrb.TimeSeriesView:
    """Contact forces (hole, rest of crate; raw and filtered) and the 150 N limit."""
    return rrb.TimeSeriesView(
        origin=trial.paths.force,
        name=f"{trial.title} · contact force [N]",
        plot_legend=rrb.PlotLegend(corner="LeftTop"),
    )


def trial_phase_view(trial: TrialView) -> rrb.StateTimelineView:
    """The action's phases as labelled spans."""
    return rrb.StateTimelineView(origin=trial.paths.phase, name=f"{trial.title} · phases")


def trial_displacement_view(trial: TrialView) -> rrb.TimeSeriesView:
    """Crate displacement from marker M3 (and ground truth in simulation)."""
    return rrb.TimeSeriesView(
        origin=trial.paths.displacement,
        name=f"{trial.title} · crate displacement",
        plot_legend=rrb.PlotLegend(corner="LeftTop"),
    )


def trial_outcome_view(trial: TrialView) -> rrb.TextDocumentView:
    """Outcome, parameters, perturbation and the label history."""
    return rrb.TextDocumentView(origin=trial.paths.outcome, name=f"{trial.title} · outcome")


def trial_layout(trial: TrialView) -> rrb.Horizontal:
    """One trial on the whole screen: scene and camera left, curves and outcome right."""
    return rrb.Horizontal(
        rrb.Vertical(trial_scene_view(trial), trial_camera_view(trial), row_shares=[3, 2]),
        rrb.Vertical(
            trial_force_view(trial),
            trial_phase_view(trial),
            trial_displacement_view(trial),
            trial_outcome_view(trial),
            row_shares=[3, 1, 2, 2],
        ),
        column_shares=[3, 2],
        name=trial.title,
    )


def trial_column(trial: TrialView) -> rrb.Vertical:
    """One trial as a column, for placing trials side by side."""
    return rrb.Vertical(
        trial_scene_view(trial),
        trial_camera_view(trial),
        trial_force_view(trial),
        trial_phase_view(trial),
        trial_displacement_view(trial),
        trial_outcome_view(trial),
        row_shares=[3, 2, 2, 1, 2, 2],
        name=trial.title,
    )


def trials_side_by_side(trials: Sequence[TrialView]) -> rrb.Container:
    """Trials next to each other (columns); beyond :data:`MAX_SIDE_BY_SIDE`, one tab each."""
    if len(trials) == 1:
        return trial_layout(trials[0])
    if len(trials) <= MAX_SIDE_BY_SIDE:
        return rrb.Horizontal(contents=[trial_column(t) for t in trials])
    return rrb.Tabs(contents=[trial_layout(t) for t in trials])


def _contents(trials: Sequence[TrialView], attribute: str) -> list[str]:
    return [f"+ {getattr(t.paths, attribute)}/**" for t in trials]


def trials_overlay(trials: Sequence[TrialView]) -> rrb.Container:
    """Trials drawn over each other: one 3D scene, one force plot, one phase lane per trial,
    on the shared ``trial_time`` axis; each trial's camera and outcome in tabs."""
    return rrb.Horizontal(
        rrb.Vertical(
            rrb.Spatial3DView(
                origin=TRIALS_ROOT, contents=_contents(trials, "scene"), name="all trials · 3D"
            ),
            rrb.Tabs(contents=[trial_camera_view(t) for t in trials]),
            row_shares=[3, 2],
        ),
        rrb.Vertical(
            rrb.TimeSeriesView(
                origin=TRIALS_ROOT,
                contents=_contents(trials, "force"),
                name="all trials · contact force [N]",
                plot_legend=rrb.PlotLegend(corner="LeftTop"),
            ),
            rrb.StateTimelineView(
                origin=TRIALS_ROOT, contents=_contents(trials, "phase"), name="all trials · phases"
            ),
            rrb.TimeSeriesView(
                origin=TRIALS_ROOT,
                contents=_contents(trials, "displacement"),
                name="all trials · crate displacement",
            ),
            rrb.Tabs(contents=[trial_outcome_view(t) for t in trials]),
            row_shares=[3, 1, 2, 2],
        ),
        column_shares=[3, 2],
    )


def view_blueprint(trials: Sequence[TrialView], layout: TrialLayout = "side") -> rrb.Blueprint:
    """The blueprint `piflog view` writes: the selected trials side by side or overlaid, the
    time panel on ``trial_time`` (the same axis for every trial)."""
    if not trials:
        raise ValueError("view_blueprint: no trials")
    root = trials_side_by_side(trials) if layout == "side" else trials_overlay(trials)
    return rrb.Blueprint(
        root,
        rrb.TimePanel(timeline="trial_time", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


# =========================================================================== live views


def live_sweep_layout(root: str) -> rrb.Horizontal:
    """The maps of a sweep (or of the labelled real trials) and the running counts."""
    return rrb.Horizontal(
        rrb.Spatial2DView(origin=f"{root}/success_map", name="success rate (x →, φ ↓)"),
        rrb.Spatial2DView(origin=f"{root}/force_map", name="mean peak contact force (x →, φ ↓)"),
        rrb.Vertical(
            rrb.TimeSeriesView(origin=f"{root}/progress", name="trials done / successes"),
            rrb.TextLogView(origin=f"{root}/log", name="trials"),
        ),
        name="sweep",
    )


def live_camera_layout(root: str) -> rrb.Horizontal:
    """The camera at the robot: frames with detections, marker axes, servoing."""
    return rrb.Horizontal(
        rrb.Spatial2DView(origin=f"{root}/camera/image", name="camera"),
        rrb.Vertical(
            rrb.Spatial3DView(origin=f"{root}/camera", name="markers (camera frame)"),
            rrb.TimeSeriesView(origin=f"{root}/servo", name="servoing"),
            rrb.TextLogView(origin=f"{root}/log", name="trials"),
        ),
        column_shares=[3, 2],
        name="camera",
    )


def live_learn_layout(root: str) -> rrb.Horizontal:
    """A learning run: the posterior map with each round's chosen sets, the leader's bound."""
    return rrb.Horizontal(
        rrb.Spatial2DView(origin=f"{root}/posterior", name="posterior success (x →, φ ↓)"),
        rrb.Vertical(
            rrb.TimeSeriesView(origin=f"{root}/leader", name="leader: estimate and bound"),
            rrb.TextLogView(origin=f"{root}/log", name="rounds"),
        ),
        column_shares=[3, 2],
        name="learn",
    )


def _live(root: rrb.Container, timeline: str) -> rrb.Blueprint:
    return rrb.Blueprint(
        root,
        rrb.TimePanel(timeline=timeline, state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


def live_sweep_blueprint(root: str) -> rrb.Blueprint:
    """A sweep while it runs: the success and force maps fill in, the counts climb."""
    return _live(live_sweep_layout(root), "trials_done")


def live_learn_blueprint(root: str) -> rrb.Blueprint:
    """A learning run while it runs: round by round."""
    return _live(live_learn_layout(root), "learn_round")


def live_camera_blueprint(root: str, sweep_root: str | None = None) -> rrb.Blueprint:
    """Recording at the robot: the camera, and (``sweep_root``) the maps of the trials so far
    in a second tab."""
    if sweep_root is None:
        return _live(live_camera_layout(root), "log_time")
    return _live(rrb.Tabs(live_camera_layout(root), live_sweep_layout(sweep_root)), "log_time")


# =========================================================================== piflog analyze


def analysis_map_view(origin: str, name: str) -> rrb.Spatial2DView:
    """One map (x →, φ ↑) with what is drawn over it (samples, peaks, sets: its children)."""
    return rrb.Spatial2DView(origin=origin, name=name)


def curve_view(origin: str, name: str) -> rrb.Spatial2DView:
    """Success along a line (x: the position, up: the rate; points labelled with counts)."""
    return rrb.Spatial2DView(origin=origin, name=name)


def analysis_blueprint(
    paths: AnalysisPaths,
    *,
    has_sim: bool,
    real_kdes: Sequence[str] = (),
    displacement_sets: Sequence[str] = (),
    forces: bool = False,
    sim_vs_robot: bool = False,
    curve: bool = False,
    sets: bool = False,
) -> rrb.Blueprint:
    """The blueprint `piflog analyze` writes: tabs for the simulated maps (cell maps, KDEs,
    product and sum with the peaks), or for a design without maps the per-set counts
    (``sets``) and a line's curve (``curve``), the real-label KDEs, the simulator and the robot
    per real set (a table, ``sim_vs_robot``), the measured forces (real and
    simulated force maps, M3 displacement against the measured force), the crate displacement
    (every trial, then one tab per listed set, the per-set peak histograms and per-cell
    peaks), the summary."""
    tabs: list[rrb.Container | rrb.View] = []
    if curve or sets:
        tabs.append(
            rrb.Horizontal(
                *([curve_view(paths.curve, "success per set along the line")] if curve else []),
                *([rrb.TextDocumentView(origin=paths.sets, name="per set")] if sets else []),
                rrb.TextDocumentView(origin=paths.summary, name="summary"),
                name="per set",
            )
        )
    if has_sim:
        tabs.append(
            rrb.Horizontal(
                rrb.Grid(
                    analysis_map_view(paths.success_rate, "success rate per cell"),
                    analysis_map_view(paths.kde_success, "success KDE"),
                    analysis_map_view(paths.product, "combined: product (decision)"),
                    analysis_map_view(paths.mean_force, "mean max contact force [N] per cell"),
                    analysis_map_view(paths.kde_force_score, "force-score KDE"),
                    analysis_map_view(paths.sum, "combined: normalised sum"),
                    grid_columns=3,
                ),
                rrb.TextDocumentView(origin=paths.summary, name="summary"),
                column_shares=[4, 1],
                name="maps",
            )
        )
    if real_kdes:
        tabs.append(
            rrb.Horizontal(
                *[analysis_map_view(paths.real_kde(k), k.replace("_", " ")) for k in real_kdes],
                *([analysis_map_view(paths.product, "simulated product")] if has_sim else []),
                name="real",
            )
        )
    if sim_vs_robot:
        tabs.append(
            rrb.TextDocumentView(origin=paths.sim_vs_robot, name="simulator and robot per set")
        )
    if forces:
        tabs.append(
            rrb.Horizontal(
                analysis_map_view(paths.force_real, "measured peak force [N]"),
                analysis_map_view(paths.force_sim, "simulated peak force [N]"),
                rrb.Spatial2DView(
                    origin=paths.force_vs_displacement,
                    name="M3 peak |p| change [mm, down] vs measured force [N, right]",
                ),
                name="forces",
            )
        )
    if displacement_sets:
        per_set = [
            rrb.Vertical(
                rrb.TimeSeriesView(
                    origin=f"{paths.translation}/{s}", name=f"{s} · |p| change [mm]"
                ),
                rrb.TimeSeriesView(origin=f"{paths.rotation}/{s}", name=f"{s} · rotation [deg]"),
                rrb.BarChartView(
                    origin=f"{paths.peak_hist}/{s}", name=f"{s} · peak [mm] histogram"
                ),
                name=s,
            )
            for s in displacement_sets
        ]
        overview = rrb.Vertical(
            rrb.Horizontal(
                rrb.TimeSeriesView(origin=paths.translation, name="all trials · |p| change [mm]"),
                rrb.TimeSeriesView(origin=paths.rotation, name="all trials · rotation [deg]"),
            ),
            rrb.Horizontal(
                analysis_map_view(paths.peak_map_mm, "median peak |p| change per cell [mm]"),
                analysis_map_view(paths.peak_map_mm_p90, "90th pct. peak |p| change [mm]"),
                analysis_map_view(paths.peak_map_deg, "median peak rotation per cell [deg]"),
                analysis_map_view(paths.peak_map_deg_p90, "90th pct. peak rotation [deg]"),
            ),
            name="all trials",
        )
        tabs.append(rrb.Tabs(overview, *per_set, name="displacement"))
    tabs.append(rrb.TextDocumentView(origin=paths.summary, name="summary"))
    return rrb.Blueprint(
        rrb.Tabs(*tabs),
        rrb.TimePanel(timeline="trial_time", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


# =========================================================================== piflog compare


def compare_blueprint(
    paths: ComparePaths,
    names: tuple[str, str],
    *,
    maps: Sequence[str] = (),
    single: str | None = None,
    curve: bool = False,
) -> rrb.Blueprint:
    """The blueprint `piflog compare` writes: a tab per compared map with run A, run B and
    their difference side by side (one colour scale for A and B, a diverging one for B - A),
    or, when only one run has maps (``single``: its side), that run's success map with the
    other run's sets; the curves of line designs; the per-set table; the summary."""
    tabs: list[rrb.Container | rrb.View] = []
    for name in maps:
        title = COMPARED_MAP_TITLES[name][0]
        tabs.append(
            rrb.Horizontal(
                analysis_map_view(paths.map("a", name), f"A: {names[0]} · {title}"),
                analysis_map_view(paths.map("b", name), f"B: {names[1]} · {title}"),
                analysis_map_view(paths.map("difference", name), f"B - A · {title}"),
                name=title.split(" (")[0],
            )
        )
    if single is not None:
        run = names[0] if single == "a" else names[1]
        other = names[1] if single == "a" else names[0]
        tabs.append(
            analysis_map_view(
                paths.map(single, "success"), f"{run} · success map, {other}'s sets over it"
            )
        )
    if curve:
        tabs.append(curve_view(paths.curve, "success per set along the line (A and B)"))
    tabs.append(rrb.TextDocumentView(origin=paths.sets, name="per set"))
    tabs.append(rrb.TextDocumentView(origin=paths.summary, name="summary"))
    return rrb.Blueprint(
        rrb.Tabs(*tabs),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )
