"""One recorded trial as Rerun data: what `piflog view` shows of it, drawn from the trial as
:mod:`piflog.viz.trial_data` gathers it through the reader.

Every trial gets an entity subtree of its own, ``/trials/<tag>/...`` (see :class:`TrialPaths`),
so several trials sit in one ``.rrd`` side by side. Data carry two timelines:

- ``trial_time``: time since the trial's start (a duration), the same axis for every trial, so
  trials can be overlaid;
- ``log_time``: the MCAP log time of the message (a timestamp; Rerun's own wall-clock
  ``log_time`` is switched off on the streams piflog writes, so this name means the recording's
  clock).

What is drawn, from which channel:

- camera frames (``/camera/image``) as ``EncodedImage``: the JPEG bytes as recorded, no
  re-encoding; detected marker outlines and ids over them (``/piflog/markers/detections``);
- the 3D scene: crate, target hole and bottle as primitives sized from the session's scene
  record, moved by their ground-truth poses (``/world/tf``, parent ``world``); the camera
  frustum (``Pinhole`` from the session's intrinsics); marker frames as axes, both the detected
  ones (``/markers/poses``, parent ``camera``) and ground truth where the simulator logged it;
- the planned path (``TrialStart.path``, in the hole frame), one strip per phase in the phase's
  colour, and the executed one (the bottle's positions over time);
- contact forces (``/piflog/trial/contact_force``): hole and rest of crate, raw and filtered,
  with the 150 N limit; a real trial's measured wrench (``/piflog/trial/wrench``) the same way:
  |F| raw and filtered (the force the maps use) and its components, with the 150 N limit;
- phases (``/piflog/trial/phase``) as labelled spans (``StateChange``);
- crate displacement from marker M3, as the analysis computes it: the change of the length of
  its position vector (mm) and its rotation (deg) against the trial's quiet start; detected,
  and ground truth where the simulator logged it;
- outcome, parameters, perturbation and the label history as a markdown document.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import rerun as rr

from piflog.colors import rgb8
from piflog.displacement import DETECTIONS, GROUND_TRUTH, MARKER, series_from_poses
from piflog.model import FORCE_LIMIT_N, CameraIntrinsics, OutcomeLabel
from piflog.recording.messages import SessionRecord
from piflog.recording.reader import Dataset
from piflog.scene import SceneGeometry
from piflog.viz.trial_data import Poses, TrialData, outside_calibration, read_trial, scene_geometry

# --------------------------------------------------------------------------- entity layout

TRIALS_ROOT = "/trials"


@dataclass(frozen=True)
class TrialPaths:
    """The entity paths of one trial's subtree. Blueprints use these, never string literals."""

    tag: str

    @property
    def root(self) -> str:
        return f"{TRIALS_ROOT}/{self.tag}"

    @property
    def scene(self) -> str:
        return f"{self.root}/scene"

    @property
    def camera(self) -> str:
        return f"{self.scene}/camera"

    @property
    def image(self) -> str:
        return f"{self.camera}/image"

    @property
    def detections(self) -> str:
        return f"{self.image}/detections"

    @property
    def force(self) -> str:
        return f"{self.root}/force"

    @property
    def phase(self) -> str:
        return f"{self.root}/phase"

    @property
    def displacement(self) -> str:
        return f"{self.root}/displacement"

    @property
    def outcome(self) -> str:
        return f"{self.root}/outcome"


# --------------------------------------------------------------------------- colours

#: Phase colours (sim phases of the paper's action, then real-robot phases); others cycle.
PHASE_COLORS: dict[str, tuple[int, int, int]] = {
    "approach": (66, 133, 244),
    "first_linear": (251, 188, 5),
    "circular": (234, 67, 53),
    "second_linear": (52, 168, 83),
    "servo": (155, 89, 182),
    "action": (26, 188, 156),
    "release": (127, 140, 141),
}
_EXTRA_COLORS = ((230, 126, 34), (41, 128, 185), (192, 57, 43), (22, 160, 133))

# the simulator's colours (piflog.colors), so the 3D scene matches its camera frames
CRATE_COLOR = rgb8("crate")
HOLE_COLOR = (25, 45, 30)
TARGET_HOLE_COLOR = (255, 230, 0)
BOTTLE_COLOR = rgb8("bottle")
EXECUTED_COLOR = (30, 30, 30)
DETECTION_COLOR = (0, 255, 255)
LIMIT_COLOR = (220, 20, 60)
FORCE_COLORS = {
    "hole_raw": (255, 190, 130),
    "hole_filtered": (230, 100, 0),
    "crate_raw": (150, 190, 255),
    "crate_filtered": (30, 90, 220),
    "contact_filtered": (200, 20, 20),
}
#: A real trial's measured wrench: |F| raw and filtered, and the force's components.
WRENCH_COLORS = {
    "measured_raw": (255, 160, 160),
    "measured_filtered": (200, 20, 20),
    "fx": (230, 126, 34),
    "fy": (39, 174, 96),
    "fz": (41, 128, 185),
}

#: Filtered-force colours of the 2nd, 3rd, ... trial shown (the 1st uses FORCE_COLORS).
_TRIAL_TINTS = {
    "hole_filtered": ((170, 0, 170), (120, 60, 0), (200, 0, 60), (90, 90, 0)),
    "crate_filtered": ((0, 150, 150), (60, 0, 160), (0, 110, 40), (40, 40, 120)),
    "contact_filtered": ((150, 0, 90), (140, 70, 0), (90, 0, 0), (120, 0, 160)),
}


def phase_color(phase: str, index: int = 0) -> tuple[int, int, int]:
    return PHASE_COLORS.get(phase, _EXTRA_COLORS[index % len(_EXTRA_COLORS)])


# --------------------------------------------------------------------------- scene shapes


def _log_bodies(rec: rr.RecordingStream, scene: str, geo: SceneGeometry) -> None:
    """Static primitives in each body's own frame (the simulator's frames, see
    ``piflog/scene.py``): crate at its bounding-box centre, hole at the centre of its top
    opening, bottle at the centre of its bottom, all z up."""
    mm = 1e-3
    cx, cy, cz = geo.crate_size_mm
    rec.log(
        f"{scene}/crate/body",
        rr.Boxes3D(
            half_sizes=[(cx * mm / 2, cy * mm / 2, cz * mm / 2)],
            colors=[CRATE_COLOR],
            fill_mode="solid",
            labels=["crate"],
            show_labels=False,
        ),
        static=True,
    )
    # every hole of the deck as a dark disc on the crate's top face (the target one is drawn
    # by the hole frame below, so it moves with the hole's own pose)
    target = (geo.target_row, geo.target_col)
    others = [
        geo.hole_center_mm(r, c)
        for r in range(geo.hole_rows)
        for c in range(geo.hole_cols)
        if (r, c) != target
    ]
    if others:
        rec.log(
            f"{scene}/crate/holes",
            rr.Cylinders3D(
                lengths=[0.002] * len(others),
                radii=[geo.hole_radius_mm * mm] * len(others),
                centers=[(x * mm, y * mm, z * mm + 0.001) for x, y, z in others],
                colors=[HOLE_COLOR],
                fill_mode="solid",
            ),
            static=True,
        )
    depth = geo.top_thickness_mm * mm
    rec.log(
        f"{scene}/hole/opening",
        rr.Cylinders3D(
            lengths=[depth],
            radii=[geo.hole_radius_mm * mm],
            centers=[(0.0, 0.0, -depth / 2 + 0.001)],
            colors=[TARGET_HOLE_COLOR],
            fill_mode="majorwireframe",
            line_radii=[0.0015],
            labels=["target hole"],
            show_labels=False,
        ),
        static=True,
    )
    body = geo.bottle_body_height_mm * mm
    neck = (geo.bottle_height_mm - geo.bottle_body_height_mm) * mm
    rec.log(
        f"{scene}/bottle/body",
        rr.Cylinders3D(
            lengths=[body, neck],
            radii=[geo.bottle_radius_mm * mm, geo.bottle_neck_radius_mm * mm],
            centers=[(0.0, 0.0, body / 2), (0.0, 0.0, body + neck / 2)],
            colors=[BOTTLE_COLOR],
            fill_mode="solid",
        ),
        static=True,
    )


# --------------------------------------------------------------------------- logging


def _time_columns(t_ns: Sequence[int] | np.ndarray, start_ns: int) -> list[rr.TimeColumn]:
    t = np.asarray(t_ns, dtype=np.int64)
    return [
        rr.TimeColumn("trial_time", duration=(t - start_ns).astype("timedelta64[ns]")),
        rr.TimeColumn("log_time", timestamp=t.astype("datetime64[ns]")),
    ]


def _set_time(rec: rr.RecordingStream, t_ns: int, start_ns: int) -> None:
    rec.set_time("trial_time", duration=np.timedelta64(int(t_ns) - start_ns, "ns"))
    rec.set_time("log_time", timestamp=np.datetime64(int(t_ns), "ns"))


def _log_poses(rec: rr.RecordingStream, entity: str, poses: Poses, start_ns: int) -> None:
    order = np.argsort(np.asarray(poses.t_ns, dtype=np.int64), kind="stable")
    t = np.asarray(poses.t_ns, dtype=np.int64)[order]
    rec.send_columns(
        entity,
        indexes=_time_columns(t, start_ns),
        columns=rr.Transform3D.columns(
            translation=np.asarray(poses.translation, dtype=np.float64)[order],
            quaternion=np.asarray(poses.quaternion, dtype=np.float64)[order],
        ),
    )


def _log_scene(
    rec: rr.RecordingStream, paths: TrialPaths, data: TrialData, geo: SceneGeometry
) -> None:
    start_ns = data.start.start_ns
    scene = paths.scene
    if not data.world:
        # no ground truth (a real session): the scene is the camera's frame, bodies unknown
        rec.log(scene, rr.ViewCoordinates.RDF, static=True)
    else:
        rec.log(scene, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        _log_bodies(rec, scene, geo)
    for frame, poses in sorted(data.world.items()):
        entity = f"{scene}/{frame}"
        _log_poses(rec, entity, poses, start_ns)
        if frame.startswith("marker_") or frame == "gripper":
            rec.log(entity, rr.TransformAxes3D(0.04, show_frame=False), static=True)
    # Detected marker frames, in the camera frame.
    for frame, poses in sorted(data.markers.items()):
        entity = f"{paths.camera}/detected/{frame}"
        _log_poses(rec, entity, poses, start_ns)
        rec.log(entity, rr.TransformAxes3D(0.05, show_frame=False), static=True)
    _log_paths(rec, paths, data)


def _log_paths(rec: rr.RecordingStream, paths: TrialPaths, data: TrialData) -> None:
    waypoints = data.start.path or ()
    strips: list[list[tuple[float, float, float]]] = []
    colors: list[tuple[int, int, int]] = []
    labels: list[str] = []
    last: tuple[float, float, float] | None = None
    for wp in waypoints:
        phase = wp.phase
        x, y, z = (float(v) for v in wp.position_m)
        p3 = (x, y, z)
        # a strip per run of one phase, starting where the previous one ended
        if not labels or labels[-1] != phase:
            strips.append([last] if last is not None else [])
            colors.append(phase_color(phase, len(labels)))
            labels.append(phase)
        strips[-1].append(p3)
        last = p3
    keep = [i for i, strip in enumerate(strips) if len(strip) > 1]  # one point draws nothing
    strips = [strips[i] for i in keep]
    colors = [colors[i] for i in keep]
    labels = [labels[i] for i in keep]
    if strips:
        rec.log(
            f"{paths.scene}/hole/planned_path",
            # labelled (hover) but not drawn: the phase colours are those of the phase lanes
            rr.LineStrips3D(strips, colors=colors, labels=labels, radii=[0.002], show_labels=False),
            static=True,
        )
    bottle = data.world.get("bottle")
    if bottle is not None and len(bottle.t_ns) > 1:
        order = np.argsort(np.asarray(bottle.t_ns), kind="stable")
        executed = np.asarray(bottle.translation, dtype=np.float64)[order]
        rec.log(
            f"{paths.scene}/executed_path",
            rr.LineStrips3D(
                [executed],
                colors=[EXECUTED_COLOR],
                labels=["executed"],
                radii=[0.0015],
                show_labels=False,
            ),
            static=True,
        )


def _log_camera(
    rec: rr.RecordingStream, paths: TrialPaths, data: TrialData, camera: CameraIntrinsics | None
) -> None:
    start_ns = data.start.start_ns
    intrinsics = camera or data.calibration
    if intrinsics is not None:
        rec.log(
            paths.image,
            rr.Pinhole(
                image_from_camera=intrinsics.matrix,
                resolution=(intrinsics.width, intrinsics.height),
                camera_xyz=rr.ViewCoordinates.RDF,  # OpenCV's optical frame
                image_plane_distance=0.15,
            ),
            static=True,
        )
    if data.image_blobs:
        rec.send_columns(
            paths.image,
            indexes=_time_columns(data.image_t_ns, start_ns),
            columns=rr.EncodedImage.columns(blob=data.image_blobs, media_type=data.image_media),
        )
    for det in data.detections:
        _set_time(rec, det.image_ns, start_ns)
        found = det.detections
        outlines = [[*d.corners_px, d.corners_px[0]] for d in found]
        names = [f"{d.name or 'marker'} (id {d.id})" for d in found]
        rec.log(
            paths.detections,
            rr.LineStrips2D(outlines, colors=[DETECTION_COLOR], labels=names, radii=[1.5]),
        )
        rec.log(  # each marker's corner 0 (ArUco's top-left): shows how the marker is turned
            f"{paths.detections}/corners",
            rr.Points2D(
                [c for d in found for c in d.corners_px[:1]],
                colors=[(255, 0, 0)],
                radii=[3.0],
            ),
        )
    rec.reset_time()


def _log_forces(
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
                color = _TRIAL_TINTS[name][(index - 1) % len(_TRIAL_TINTS[name])]
            rec.log(
                entity,
                rr.SeriesLines(
                    colors=[color], names=[prefix + names[name]], widths=[2.5 if filtered else 1.0]
                ),
                static=True,
            )
            rec.send_columns(
                entity,
                indexes=_time_columns(t[order], start_ns),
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
        indexes=_time_columns([start_ns, end_ns], start_ns),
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
            tints = _TRIAL_TINTS["contact_filtered"]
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
            indexes=_time_columns(t[order], start_ns),
            columns=rr.Scalars.columns(scalars=values[order]),
        )
    return True


def _log_phases(rec: rr.RecordingStream, paths: TrialPaths, data: TrialData) -> None:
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
        indexes=_time_columns(t_ns, start_ns),
        columns=rr.StateChange.columns(state=states),
    )


def _log_displacement(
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
                indexes=_time_columns(t_sorted, start_ns),
                columns=rr.Scalars.columns(scalars=values),
            )


def _fmt(value: Any, unit: str = "", digits: int = 1) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        if math.isnan(value):
            return "–"
        return f"{value:.{digits}f}{unit}"
    return f"{value}{unit}"


def outcome_markdown(
    data: TrialData, row: Mapping[str, Any], labels: pl.DataFrame, file_name: str
) -> str:
    """The trial's card: parameters, outcome, forces, displacement, perturbation, labels."""
    s, o = data.start, data.outcome
    d = row.get("d")
    verdict = (
        "incomplete (no outcome)"
        if data.outcome is None
        else (
            "not labelled yet"
            if d is None
            else f"{'success' if OutcomeLabel(d).is_success else 'failure'}: d = {d}, "
            f"{OutcomeLabel(d).meaning}"
        )
    )
    lines = [
        f"## Trial {s.trial} of `{file_name}`",
        "",
        f"**x = {s.x_mm:g} mm, φ = {s.phi_deg:g}°, rep {s.rep}** — {verdict}",
        "",
        "| | |",
        "|---|---|",
        f"| key | `{s.key}` |",
        f"| seed | {_fmt(s.seed)} |",
        f"| blind | {s.blind} |",
        f"| recorded d | {_fmt(None if o is None else o.d)} |",
        *(
            [f"| suggested d (from the peak force) | {o.d_suggested} |"]
            if o is not None and o.d_suggested is not None
            else []
        ),
        f"| max contact force | {_fmt(None if o is None else o.max_contact_force_n, ' N')} "
        f"(limit {FORCE_LIMIT_N:g} N) |",
        f"| max hole force | {_fmt(None if o is None else o.max_hole_force_n, ' N')} |",
        f"| max crate force | {_fmt(None if o is None else o.max_crate_force_n, ' N')} |",
        f"| crate displacement | {_fmt(None if o is None else o.crate_disp_mm, ' mm', 2)} |",
        f"| crate rotation | {_fmt(None if o is None else o.crate_rot_deg, '°', 2)} |",
        f"| reason | {(None if o is None else o.reason) or '–'} |",
        f"| duration | {_fmt((data.end_ns() - s.start_ns) / 1e9, ' s', 2)} |",
        f"| frames | {len(data.image_blobs)} |",
    ]
    noise = s.perturbation
    if noise:
        lines += ["", "**Perturbation**", ""]
        for body, b in (("crate", noise.crate), ("bottle", noise.bottle)):
            lines.append(
                f"- {body}: {b.pos_mm:+.2f} mm along {b.pos_axis}, "
                f"{b.rot_deg:+.2f}° about {b.rot_axis}"
            )
    lines += ["", "**Label history**", ""]
    if labels.is_empty():
        lines.append("no labels given (the recorded outcome stands)")
    else:
        lines += ["| when (UTC) | d | note |", "|---|---|---|"]
        for lab in labels.iter_rows(named=True):
            when = np.datetime64(int(lab["labelled_ns"]), "ns").astype("datetime64[s]")
            lines.append(f"| {when} | {lab['d']} | {lab['note'] or ''} |")
        lines.append("")
        if row.get("source") == "sim":
            lines.append(
                "the simulator's verdict stays the trial's d and success; the latest label is "
                "shown beside it (label_d)"
            )
        else:
            lines.append("the latest label decides the trial's d and success")
    return "\n".join(lines)


@dataclass(frozen=True)
class TrialSummary:
    """What was converted of one trial (for reports and tests)."""

    messages: int
    frames: int
    force_samples: int
    shapes_from_record: bool
    wrench_samples: int = 0


def log_trial(
    rec: rr.RecordingStream,
    ds: Dataset,
    file: str,
    trial: int,
    paths: TrialPaths,
    *,
    row: Mapping[str, Any],
    session: SessionRecord,
    index: int = 0,
    series_prefix: str = "",
) -> TrialSummary:
    """Convert trial ``trial`` of ``file`` into ``rec`` under ``paths``.

    ``index`` (the trial's place among those shown) tints its filtered force curves so that
    overlaid trials differ; ``series_prefix`` goes before each curve's legend name."""
    data = read_trial(ds, file, trial)
    geo, from_record = scene_geometry(session.scene)
    camera = session.camera
    if camera is None and data.calibration is None:
        data.calibration = outside_calibration(ds, file)
    _log_scene(rec, paths, data, geo)
    _log_camera(rec, paths, data, camera)
    _log_forces(rec, paths, data, index, series_prefix)
    _log_phases(rec, paths, data)
    _log_displacement(rec, paths, data, series_prefix)
    labels = ds.labels().filter((pl.col("file") == str(file)) & (pl.col("trial") == int(trial)))
    rec.log(
        paths.outcome,
        rr.TextDocument(
            outcome_markdown(data, row, labels, Path(file).name), media_type="text/markdown"
        ),
        static=True,
    )
    return TrialSummary(
        messages=data.messages,
        frames=len(data.image_blobs),
        force_samples=sum(len(b.t_ns) for b in data.forces),
        wrench_samples=sum(len(b.t_ns) for b in data.wrench),
        shapes_from_record=from_record,
    )
