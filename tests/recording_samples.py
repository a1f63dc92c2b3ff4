"""Sample recordings for the recording tests: every channel, real JPEG frames, real files."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from piflog.model import (
    ActionParams,
    CameraIntrinsics,
    Grid,
    OutcomeLabel,
    Pose,
    TrialOutcome,
    trial_seed,
)
from piflog.recording import Recorder, SessionInfo, TrialLog
from piflog.recording import channels as ch
from piflog.recording.messages import DetectedMarker, PathPoint, ServoStepRecord
from piflog.scene import NoiseModel

CAMERA = CameraIntrinsics(
    640, 480, (600.0, 0.0, 320.0, 0.0, 600.0, 240.0, 0.0, 0.0, 1.0), (0.1, -0.05, 0, 0, 0.01)
)
SECOND = 1_000_000_000


def frame(i: int, width: int = 64, height: int = 48) -> np.ndarray:
    """A small real BGR image that differs per frame."""
    img = np.zeros((height, width, 3), np.uint8)
    cv2.circle(img, (8 + (i * 7) % (width - 16), height // 2), 6, (0, 255, 255), -1)
    cv2.putText(img, str(i), (2, height - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255))
    return img


def session(seed: int = 1, session_id: str | None = None) -> SessionInfo:
    return SessionInfo(
        source="sim",
        session_id=session_id or f"test-session-{seed}",
        seed=seed,
        grid=Grid.coarse(),
        reps=1,
        noise=NoiseModel(),
        scene={"hole_diameter_mm": 32.0, "crate": {"rows": 4, "cols": 6}},
        markers={"dictionary": "DICT_4X4_50", "length_m": 0.05, "ids": {"m1": 1, "m3": 3}},
        camera=CAMERA,
        notes="test session",
    )


def log_trial(
    t: TrialLog, number: int, *, images: int = 2, outcome: bool = True, forces: int = 50
) -> None:
    """Log one trial on every trial channel; times within the trial's second."""
    t0 = t.start_ns
    for k in range(images):
        if k % 2:
            buf = cv2.imencode(".jpg", frame(number * 10 + k))[1]
            t.log_image(buf.tobytes(), time_ns=t0 + 1000 + k)
        else:
            t.log_image(frame(number * 10 + k), time_ns=t0 + 1000 + k)
    tt = t0 + 2000 + np.arange(forces) * 4_166_666
    force = np.abs(np.sin(np.arange(forces) / 7.0 + number)) * 30
    t.log_contact_forces(
        tt,
        hole_n=force,
        crate_n=force / 3,
        hole_filtered_n=force * 0.9,
        crate_filtered_n=force / 4,
        filter="moving_average_20",
        contact_n=force * 4 / 3,
        contact_filtered_n=force * 1.2,
    )
    wrench = np.stack([force / 2, -force / 3, force], axis=1)
    t.log_wrench(
        tt,
        force_n=wrench,
        torque_nm=wrench / 100,
        contact_filtered_n=np.linalg.norm(wrench, axis=1) * 0.9,
        frame_id="base",
        filter="moving_average_20ms_causal",
        joint_positions_rad=np.tile(np.linspace(-1, 1, 6), (forces, 1)),
    )
    t.log_transforms({"tcp": Pose((0.3, 0.1, 0.4))}, parent="base", channel=ch.TCP_POSES,
                     time_ns=t0 + 2500)  # fmt: skip
    for k in range(3):
        t.log_transforms(
            {
                "bottle": Pose((0.01 * k, 0.0, 0.2), (0.0, 0.0, 0.0, 1.0)),
                "crate": Pose((0.0, 0.0, 0.0)),
                "hole": Pose((0.0, 0.0, 0.1)),
            },
            time_ns=t0 + 3000 + k,
        )
    t.log_transforms(
        {"marker_m1": Pose((0.1, 0.0, 0.5)), "marker_m3": Pose((-0.1, 0.0, 0.5))},
        parent="camera",
        channel=ch.MARKER_POSES,
        time_ns=t0 + 4000,
    )
    t.log_detections(
        frame=k,
        image_ns=t0 + 4000,
        detections=[
            DetectedMarker(id=1, name="m1", corners_px=((1, 2), (3, 2), (3, 4), (1, 4))),
        ],
    )
    t.log_servo_step(
        ServoStepRecord(
            trial=t.number,
            iteration=1,
            distance_m=0.1,
            error_position_m=(0.001, 0.0, 0.002),
            error_angle_deg=0.2,
            converged=False,
        ),
        time_ns=t0 + 5000,
    )
    for k, phase in enumerate(("approach", "tilt", "insert")):
        t.log_phase(phase, index=k, start_ns=t0 + 6000 + k * 10, end_ns=t0 + 6009 + k * 10)
    if outcome:
        d = OutcomeLabel(number % 6)
        t.set_outcome(
            TrialOutcome(
                d.is_success,
                d,
                max_hole_force_n=float(force.max()),
                max_crate_force_n=float(force.max() / 3),
                max_contact_force_n=float(force.max() * 4 / 3),
                crate_disp_mm=0.4,
                crate_rot_deg=0.1,
            ),
            end_ns=t0 + SECOND - 1,
        )


def write_recording(
    path: Path,
    trials: int = 4,
    *,
    images: int = 2,
    seed: int = 1,
    session_id: str | None = None,
    first: int = 0,
) -> list[ActionParams]:
    """A closed recording of ``trials`` complete trials over the coarse grid's first cells."""
    cells = Grid.coarse().cells()[first : first + trials]
    with Recorder(path, session(seed, session_id)) as rec:
        for i, cell in enumerate(cells):
            with rec.trial(
                cell,
                rep=1,
                seed=trial_seed(seed, cell, 1),
                perturbation=NoiseModel().sample(np.random.default_rng(trial_seed(seed, cell, 1))),
                path=[
                    PathPoint(
                        phase="approach", position_m=(0, 0, 0.1), quaternion_xyzw=(0, 0, 0, 1)
                    )
                ],
                time_ns=(first + i + 1) * SECOND,
            ) as t:
                log_trial(t, first + i + 1, images=images)
    return cells


def write_until_killed(path: Path, session_id: str) -> None:
    """Record trials forever, printing ``ended N`` once trial N has ended; mid-trial it logs
    images into small chunks (so a kill can tear one) and sleeps (so a kill lands inside).
    Trial 2 ends without an outcome (as when a trial fails): it stays incomplete."""
    import sys
    import time

    cells = Grid.coarse().cells()
    with Recorder(path, session(1, session_id), chunk_size=16 * 1024) as rec:
        for i in range(10_000):
            cell = cells[i % len(cells)]
            with rec.trial(cell, rep=1 + i // len(cells), seed=i, time_ns=(i + 1) * SECOND) as t:
                t.log_image(frame(i), time_ns=t.start_ns)
                time.sleep(0.02)  # a kill most likely lands here, inside a trial
                log_trial(t, i + 1, images=24, outcome=i + 1 != 2)
            print(f"ended {i + 1}", flush=True)
            sys.stdout.flush()


def killed_recording(path: Path, session_id: str, *, after: int = 5) -> int:
    """Run :func:`write_until_killed` in a subprocess and SIGKILL it once ``after`` trials have
    ended; returns the number of trials it reported ended."""
    import signal
    import subprocess
    import sys

    proc = subprocess.Popen(
        [sys.executable, __file__, str(path), session_id],
        stdout=subprocess.PIPE,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    ended = 0
    assert proc.stdout is not None
    try:
        for line in proc.stdout:
            ended = int(line.split()[1])
            if ended >= after:
                proc.send_signal(signal.SIGKILL)
                break
    finally:
        proc.kill()
        proc.wait(timeout=30)
    for line in proc.stdout:  # a trial may have ended between the last line read and the kill
        ended = int(line.split()[1])
    assert proc.returncode == -signal.SIGKILL
    return ended


if __name__ == "__main__":
    import sys

    write_until_killed(Path(sys.argv[1]), sys.argv[2])
