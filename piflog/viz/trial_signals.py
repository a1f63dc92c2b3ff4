"""A trial's time series in Rerun: contact forces (hole and crate, raw and filtered, the limit),
a real trial's measured wrench, the phases as labelled spans, and the crate's displacement from
marker M3 as the analysis computes it.
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from piflog.displacement import DETECTIONS, GROUND_TRUTH, MARKER, series_from_poses
from piflog.model import FORCE_LIMIT_N
from piflog.viz.trial_colors import (
    FORCE_COLORS,
    LIMIT_COLOR,
    TRIAL_TINTS,
    WRENCH_COLORS,
    phase_color,
)
from piflog.viz.trial_data import TrialData
from piflog.viz.trial_layout import TrialPaths, time_columns


def log_forces(
    rec: rr.RecordingStream, paths: TrialPaths, data: TrialData, index: int, prefix: str
) -> None:
    start_ns = data.start.start_ns
    series: dict[str, list[np.ndarray]] = {name: [] for name in FORCE_COLORS}
    times: list[np.ndarray] = []
    # the total bottle-crate force (the maps' force) is in recordings made since it existed
    has_total = bool(data.forces) and all(b.contact_filtered_n is not None for b in data.forces)
    if not has_total:
        del series["contact_filtered"]
    for batch in data.forces:
        times.append(batch.t_ns)
        series["hole_raw"].append(batch.hole_n)
        series["hole_filtered"].append(batch.hole_filtered_n)
        series["crate_raw"].append(batch.crate_n)
        series["crate_filtered"].append(batch.crate_filtered_n)
        if batch.contact_filtered_n is not None and has_total:
            series["contact_filtered"].append(batch.contact_filtered_n)
    names = {
        "hole_raw": "hole (raw)",
        "hole_filtered": "hole (filtered)",
        "crate_raw": "rest of crate (raw)",
        "crate_filtered": "rest of crate (filtered)",
        "contact_filtered": "bottle-crate total (filtered)",
    }
    if times:
        t = np.concatenate(times)
        order = np.argsort(t, kind="stable")
        for name, parts in series.items():
            entity = f"{paths.force}/{name}"
            filtered = name.endswith("filtered")
            color = FORCE_COLORS[name]
            if filtered and index > 0:
                color = TRIAL_TINTS[name][(index - 1) % len(TRIAL_TINTS[name])]
            rec.log(
                entity,
                rr.SeriesLines(
                    colors=[color], names=[prefix + names[name]], widths=[2.5 if filtered else 1.0]
                ),
                static=True,
            )
            rec.send_columns(
                entity,
                indexes=time_columns(t[order], start_ns),
                columns=rr.Scalars.columns(scalars=np.concatenate(parts)[order]),
            )
    measured = _log_wrench(rec, paths, data, index, prefix)
    if not times and not measured:
        return  # no force at all (a real trial without a wrench): no curves, no limit line
    end_ns = data.end_ns()
    rec.log(
        f"{paths.force}/limit",
        rr.SeriesLines(colors=[LIMIT_COLOR], names=[f"{FORCE_LIMIT_N:g} N limit"], widths=[1.5]),
        static=True,
    )
    rec.send_columns(
        f"{paths.force}/limit",
        indexes=time_columns([start_ns, end_ns], start_ns),
        columns=rr.Scalars.columns(scalars=[FORCE_LIMIT_N, FORCE_LIMIT_N]),
    )


def _log_wrench(
    rec: rr.RecordingStream, paths: TrialPaths, data: TrialData, index: int, prefix: str
) -> bool:
    """A real trial's measured wrench as the simulator's forces are drawn: |F| raw (thin) and
    filtered (thick: what the peak and the maps use), and Fx, Fy, Fz in the wrench's frame.
    Returns whether there was any."""
    if not data.wrench:
        return False
    start_ns = data.start.start_ns
    t = np.concatenate([b.t_ns for b in data.wrench])
    order = np.argsort(t, kind="stable")
    frame = data.wrench[0].frame_id
    columns = {
        "measured_raw": ("contact_n", "measured |F| (raw)"),
        "measured_filtered": ("contact_filtered_n", "measured |F| (filtered)"),
        "fx": ("fx_n", f"Fx ({frame})"),
        "fy": ("fy_n", f"Fy ({frame})"),
        "fz": ("fz_n", f"Fz ({frame})"),
    }
    for name, (key, label) in columns.items():
        values = np.concatenate([getattr(b, key) for b in data.wrench])
        color = WRENCH_COLORS[name]
        if name == "measured_filtered" and index > 0:
            tints = TRIAL_TINTS["contact_filtered"]
            color = tints[(index - 1) % len(tints)]
        entity = f"{paths.force}/{name}"
        rec.log(
            entity,
            rr.SeriesLines(
                colors=[color],
                names=[prefix + label],
                widths=[2.5 if name == "measured_filtered" else 1.0],
            ),
            static=True,
        )
        rec.send_columns(
            entity,
            indexes=time_columns(t[order], start_ns),
            columns=rr.Scalars.columns(scalars=values[order]),
        )
    return True


def log_phases(rec: rr.RecordingStream, paths: TrialPaths, data: TrialData) -> None:
    if not data.phases:
        return
    start_ns = data.start.start_ns
    phases = sorted(data.phases, key=lambda p: (p.start_ns, p.index))
    names = list(dict.fromkeys(p.phase for p in phases))
    rec.log(
        paths.phase,
        rr.StateConfiguration(
            values=names, colors=[phase_color(n, i) for i, n in enumerate(names)]
        ),
        static=True,
    )
    t_ns: list[int] = []
    states: list[str] = []
    for p in phases:
        # a gap between phases shows as no state: reset at an end not met by the next start
        if t_ns and states[-1] == "" and t_ns[-1] == p.start_ns:
            t_ns.pop()
            states.pop()
        t_ns.append(p.start_ns)
        states.append(p.phase)
        t_ns.append(p.end_ns)
        states.append("")
    rec.send_columns(
        paths.phase,
        indexes=time_columns(t_ns, start_ns),
        columns=rr.StateChange.columns(state=states),
    )


def log_displacement(
    rec: rr.RecordingStream, paths: TrialPaths, data: TrialData, prefix: str
) -> None:
    """Marker M3's displacement as the analysis defines it
    (:func:`piflog.analysis.displacement.series_from_poses`): detected, and ground truth where
    the simulator logged the marker's true pose."""
    start_ns = data.start.start_ns
    sources = (
        (data.markers.get(MARKER), DETECTIONS, "M3", ((255, 99, 71), (65, 105, 225))),
        (data.world.get(MARKER), GROUND_TRUTH, "M3 ground truth", ((150, 150, 150), (80, 80, 80))),
    )
    for poses, source, name, (mm_color, deg_color) in sources:
        if poses is None or len(poses.t_ns) < 2:
            continue
        t = np.asarray(poses.t_ns, dtype=np.int64)
        series = series_from_poses(
            "",
            0,
            source,
            t,
            np.asarray(poses.translation, dtype=np.float64),
            np.asarray(poses.quaternion, dtype=np.float64),
        )
        t_sorted = np.sort(t, kind="stable")  # series_from_poses orders the same way
        for suffix, label, color, values in (
            ("mm", f"{name}: |p| change (mm)", mm_color, series.translation_mm),
            ("deg", f"{name}: rotation (deg)", deg_color, series.rotation_deg),
        ):
            entity = f"{paths.displacement}/{source}_{suffix}"
            rec.log(entity, rr.SeriesLines(colors=[color], names=[prefix + label]), static=True)
            rec.send_columns(
                entity,
                indexes=time_columns(t_sorted, start_ns),
                columns=rr.Scalars.columns(scalars=values),
            )
