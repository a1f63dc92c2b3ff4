"""Synthetic piflog recordings for the viz tests and benchmark, written through the Recorder.

Each trial has what a simulated one has: phases, a planned path, ground-truth transforms of the
crate, hole, bottle, camera and markers, camera frames (solid magenta JPEGs with a black marker
square: a colour no other part of the viewer uses) with detections and marker poses, contact
forces and an outcome. Times are a virtual clock: trial N spans [base + N*10 s, +2 s].
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

import cv2
import numpy as np

from piflog.model import ActionParams, CameraIntrinsics, Grid, OutcomeLabel, Pose, TrialOutcome
from piflog.recording import Recorder, SessionInfo
from piflog.recording import channels as ch
from piflog.recording.messages import DetectedMarker, PathPoint
from piflog.scene import SceneGeometry

BASE_NS = 1_800_000_000_000_000_000
TRIAL_SPACING_NS = 10_000_000_000
TRIAL_DURATION_NS = 2_000_000_000
PHASES = ("approach", "first_linear", "circular", "second_linear")
FRAME_BGR = (200, 20, 230)  # magenta in BGR: RGB (230, 20, 200)
CAMERA = CameraIntrinsics(width=320, height=240, k=(300.0, 0, 160.0, 0, 300.0, 120.0, 0, 0, 1))
GEOMETRY = SceneGeometry(bottle_radius_mm=33.0)
SCENE = {"geometry": asdict(GEOMETRY)}
CRATE_Z = GEOMETRY.crate_height_mm / 2000  # the crate frame is its bounding-box centre
HOLE = tuple(v / 1000 for v in GEOMETRY.target_hole_mm)


def _look_at(eye: np.ndarray, target: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) of an OpenCV camera frame (z forward, y down) at ``eye``."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.array([0.0, 0.0, 1.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.column_stack([x, y, z])
    w = np.sqrt(max(1e-12, 1 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    return (
        (m[2, 1] - m[1, 2]) / (4 * w),
        (m[0, 2] - m[2, 0]) / (4 * w),
        (m[1, 0] - m[0, 1]) / (4 * w),
        w,
    )


CAMERA_POSE = Pose((0.0, -0.9, 0.7), _look_at(np.array([0.0, -0.9, 0.7]), np.array([0.0, 0, 0.2])))


def frame_jpeg(width: int = CAMERA.width, height: int = CAMERA.height) -> bytes:
    img = np.zeros((height, width, 3), np.uint8)
    img[:] = FRAME_BGR
    cv2.rectangle(img, (width // 3, height // 3), (width // 2, height // 2), (0, 0, 0), -1)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


def write_recording(
    path: Path,
    grid: Grid,
    *,
    reps: int = 1,
    frames: int = 8,
    steps: int = 40,
    force_samples: int = 200,
    fail_every: int = 3,
) -> Path:
    """Write one trial per grid cell and rep; every ``fail_every``-th trial fails."""
    jpeg = frame_jpeg()
    session = SessionInfo(
        source="sim",
        seed=7,
        grid=grid,
        reps=reps,
        camera=CAMERA,
        scene=SCENE,
        markers={"dictionary": "DICT_4X4_50", "size_m": 0.05, "ids": {"m1": 1, "m2": 2, "m3": 3}},
        created_ns=BASE_NS - 1,
    )
    n = 0
    with Recorder(path, session) as rec:
        for params in grid.cells():
            for rep in range(1, reps + 1):
                n += 1
                _write_trial(
                    rec,
                    n,
                    params,
                    rep,
                    jpeg,
                    frames,
                    steps,
                    force_samples,
                    fail=(n % fail_every == 0),
                )
    return path


def _write_trial(
    rec: Recorder,
    n: int,
    params: ActionParams,
    rep: int,
    jpeg: bytes,
    frames: int,
    steps: int,
    force_samples: int,
    *,
    fail: bool,
) -> None:
    t0 = BASE_NS + n * TRIAL_SPACING_NS
    phase_ns = TRIAL_DURATION_NS // len(PHASES)
    x = params.x_mm / 1000
    path = []
    for i, phase in enumerate(PHASES):
        for k in range(3):
            s = i + k / 2
            position = (x * (1 - s / 4), 0.0, 0.05 * (1 - s / 4))
            path.append(
                PathPoint(phase=phase, position_m=position, quaternion_xyzw=(0.0, 0.0, 0.0, 1.0))
            )
    with rec.trial(params, rep=rep, seed=n, path=path, time_ns=t0) as trial:
        for i, phase in enumerate(PHASES):
            trial.log_phase(
                phase, index=i, start_ns=t0 + i * phase_ns, end_ns=t0 + (i + 1) * phase_ns
            )
        for k in range(steps):
            t = t0 + k * TRIAL_DURATION_NS // steps
            s = k / steps
            crate_dx = 0.004 * s if fail else 0.0002 * s
            bottle = (HOLE[0] + x * (1 - s), HOLE[1], CRATE_Z + HOLE[2] + 0.08 * (1 - s) - 0.03 * s)
            trial.log_transforms(
                {
                    "crate": Pose((crate_dx, 0.0, CRATE_Z)),
                    "hole": Pose((HOLE[0] + crate_dx, HOLE[1], CRATE_Z + HOLE[2])),
                    "bottle": Pose(bottle),
                    "gripper": Pose((bottle[0], bottle[1], bottle[2] + 0.16)),
                    "camera": CAMERA_POSE,
                    "marker_m3": Pose((crate_dx, -0.16, CRATE_Z)),
                },
                time_ns=t,
            )
        for f in range(frames):
            t = t0 + f * TRIAL_DURATION_NS // max(frames, 1)
            trial.log_image(jpeg, time_ns=t)
            corners = ((107.0, 80.0), (160.0, 80.0), (160.0, 120.0), (107.0, 120.0))
            marker = DetectedMarker(id=3, name="marker_m3", corners_px=corners, size_m=0.05)
            trial.log_detections(frame=f, image_ns=t, detections=[marker])
            shift = (0.004 if fail else 0.0002) * f / max(frames, 1)
            trial.log_transforms(
                {"marker_m3": Pose((0.02, 0.05, 0.8 + shift), (0.0, 0.0, 0.01 * f, 1.0))},
                parent="camera",
                channel=ch.MARKER_POSES,
                time_ns=t,
            )
        force_t = t0 + np.arange(force_samples, dtype=np.int64) * (
            TRIAL_DURATION_NS // force_samples
        )
        peak = 180.0 if fail else 40.0
        raw = peak * np.exp(-(((np.arange(force_samples) / force_samples) - 0.6) ** 2) / 0.005)
        trial.log_contact_forces(
            force_t,
            hole_n=raw,
            crate_n=raw * 0.3,
            hole_filtered_n=raw * 0.9,
            crate_filtered_n=raw * 0.25,
            filter="moving_average_20ms",
            contact_n=raw * 1.1,
            contact_filtered_n=raw,
        )
        d = OutcomeLabel.FAILURE if fail else OutcomeLabel.SUCCESS_SMALL_FORCE
        trial.set_outcome(
            TrialOutcome(
                success=not fail,
                d=d,
                max_hole_force_n=peak * 0.9,
                max_crate_force_n=peak * 0.25,
                max_contact_force_n=peak,
                crate_disp_mm=4.0 if fail else 0.2,
                reason="jammed" if fail else "",
            ),
            end_ns=t0 + TRIAL_DURATION_NS,
        )
