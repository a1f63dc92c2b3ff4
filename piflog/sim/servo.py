"""Visual servoing in simulation before the Peg-in-Hole action (paper, section 3.1; owned by
the vision part): vision's closed loop (:func:`piflog.vision.servo.run_servo`) fed by the
scene: render the camera, detect M1 and M2, move the gripper by the PBVS step until converged.
Plain data out (:class:`SimServoResult`), written
into a trial by :func:`log_servo`.

The goal "above the crate" is the gripper pose ``above_m`` over the target hole, bottle upright;
the servo's offset (M1's goal in M2's frame) is taken from the scene at that pose, as a robot's
would be taught once. The loop itself only sees detections.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from piflog import transforms as tf
from piflog.model import Pose
from piflog.recording import TrialLog
from piflog.recording import channels as ch
from piflog.recording.messages import DetectedMarker
from piflog.sim.world import Scene
from piflog.vision.detect import MarkerDetector
from piflog.vision.servo import (
    ServoConfig,
    ServoStep,
    run_servo,
    step_in_frame,
    updated_crate_pose,
)


@dataclass
class SimServoResult:
    steps: list[ServoStep] = field(default_factory=list)
    step_times_ns: list[int] = field(default_factory=list)
    frames: list[tuple[int, np.ndarray]] = field(default_factory=list)  # (time_ns, BGR)
    detections: list[tuple[int, list[DetectedMarker], dict[str, Pose]]] = field(
        default_factory=list
    )
    converged: bool = False
    start_ns: int = 0
    end_ns: int = 0
    final_error_m: float = float("nan")  # true gripper position error at the end
    crate_pose: Pose | None = None  # from the final M2 reading; None in blind mode

    @property
    def iterations(self) -> int:
        return len(self.steps)


def goal_gripper(scene: Scene, above_m: float = 0.22) -> Pose:
    """The gripper over the target hole, bottle upright, ``above_m`` above the rim (world)."""
    hole = scene.hole_pose()
    return tf.compose(hole, Pose((0.0, 0.0, above_m)))


def teach(scene: Scene, detector: MarkerDetector, goal: Pose) -> tuple[Pose, Pose]:
    """Show the robot the goal once, as one would at a real cell: with the gripper at ``goal``
    and the crate at its nominal pose, the detected M1 in M2's frame (the servo offset) and the
    detected M2 in the crate's frame (for the crate update). Taught from detections, so the
    result does not depend on how the scene names its marker frames."""
    frame, _ = scene.render(goal)
    poses = {d.name: d.pose for d in detector.detect(frame)}
    if "marker_m1" not in poses or "marker_m2" not in poses:
        raise RuntimeError("servo teach: M1 and M2 must both be visible at the goal pose")
    offset = tf.compose(tf.inverse(poses["marker_m2"]), poses["marker_m1"])
    m2_world = tf.compose(scene.camera_pose(), poses["marker_m2"])
    return offset, tf.compose(tf.inverse(scene.crate_pose()), m2_world)


def run_sim_servo(
    scene: Scene,
    detector: MarkerDetector,
    *,
    start_offset_m: tuple[float, float, float] = (-0.08, -0.05, 0.02),
    above_m: float = 0.22,
    config: ServoConfig | None = None,
    start_ns: int = 0,
    step_duration_s: float = 0.2,
    blind: bool = False,
) -> SimServoResult:
    """Reset the scene, hold the bottle ``start_offset_m`` (world) away from the goal, and servo."""
    scene.reset()
    goal = goal_gripper(scene, above_m)
    # at most 30 x 0.2 s = 6 s of sim time: with the ~1.1 s action it fits a 10 s trial slot
    base = config or ServoConfig(max_iterations=30)
    offset, m2_in_crate = teach(scene, detector, goal)
    config = replace(base, offset=offset)
    start = Pose(tuple(np.add(goal.position_m, start_offset_m)), goal.quaternion_xyzw)
    scene.hold(start, Pose((0.0, 0.0, 0.0)))
    camera = scene.camera_pose()
    out = SimServoResult(start_ns=start_ns)
    step_ns = round(step_duration_s * 1e9)
    t = start_ns  # the next frame's time: one step later after a move or a frame without both
    last_m2: Pose | None = None

    def observe() -> tuple[Pose | None, Pose | None]:
        nonlocal t, last_m2
        frame, _ = scene.render(scene.gripper_pose(), time_ns=t)
        found = detector.detect(frame)
        poses = {d.name: d.pose for d in found}
        out.frames.append((t, frame))
        out.detections.append((t, [d.to_record() for d in found], poses))
        m1, m2 = poses.get("marker_m1"), poses.get("marker_m2")
        if m1 is None or m2 is None:
            t += step_ns
        else:
            last_m2 = m2
        return m1, m2

    def move(step: ServoStep) -> None:
        nonlocal t
        translation, rotation = step_in_frame(step, camera)
        scene.move_gripper(translation, rotation, duration_s=step_duration_s)
        t += step_ns

    run = run_servo(observe, move, config, on_step=lambda _: out.step_times_ns.append(t))
    out.steps, out.converged, out.end_ns = run.steps, run.converged, t
    out.final_error_m = float(
        np.linalg.norm(np.subtract(scene.gripper_pose().position_m, goal.position_m))
    )
    if not blind and last_m2 is not None:
        out.crate_pose = updated_crate_pose(
            scene.crate_pose(), last_m2, camera, m2_in_crate, blind=False
        )
    return out


def log_servo(trial: TrialLog, result: SimServoResult, *, clahe: bool = True) -> None:
    """Write the servo phase into a trial: frames, detections (JSON and /markers/poses),
    servo steps."""
    for index, ((t, frame), (_, dets, poses)) in enumerate(
        zip(result.frames, result.detections, strict=True)
    ):
        trial.log_image(frame, time_ns=t)
        if poses:
            trial.log_transforms(poses, parent="camera", channel=ch.MARKER_POSES, time_ns=t)
        trial.log_detections(frame=index, image_ns=t, detections=dets, clahe=clahe)
    for t, step in zip(result.step_times_ns, result.steps, strict=True):
        trial.log_servo_step(step.to_record(trial.number), time_ns=t)
