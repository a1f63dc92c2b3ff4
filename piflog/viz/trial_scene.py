"""A trial's 3D scene in Rerun: crate, target hole and bottle sized from the session's scene
record and moved by their ground-truth poses, the detected marker frames, the planned and
executed paths, the camera (frustum, frames, detections).
"""

from __future__ import annotations

import numpy as np
import rerun as rr

from piflog.model import CameraIntrinsics
from piflog.scene import SceneGeometry
from piflog.viz.trial_colors import (
    BOTTLE_COLOR,
    CRATE_COLOR,
    DETECTION_COLOR,
    EXECUTED_COLOR,
    HOLE_COLOR,
    TARGET_HOLE_COLOR,
    phase_color,
)
from piflog.viz.trial_data import Poses, TrialData
from piflog.viz.trial_layout import TrialPaths, set_time, time_columns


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


def _log_poses(rec: rr.RecordingStream, entity: str, poses: Poses, start_ns: int) -> None:
    order = np.argsort(np.asarray(poses.t_ns, dtype=np.int64), kind="stable")
    t = np.asarray(poses.t_ns, dtype=np.int64)[order]
    rec.send_columns(
        entity,
        indexes=time_columns(t, start_ns),
        columns=rr.Transform3D.columns(
            translation=np.asarray(poses.translation, dtype=np.float64)[order],
            quaternion=np.asarray(poses.quaternion, dtype=np.float64)[order],
        ),
    )


def log_scene(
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


def log_camera(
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
            indexes=time_columns(data.image_t_ns, start_ns),
            columns=rr.EncodedImage.columns(blob=data.image_blobs, media_type=data.image_media),
        )
    for det in data.detections:
        set_time(rec, det.image_ns, start_ns)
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
