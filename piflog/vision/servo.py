"""Position-based visual servoing (paper, section 3.1), as pure functions over poses.

Marker M1 is on the gripper, M2 on the crate; the camera sees both, so both poses are in the
camera frame and the camera's own pose cancels out. The goal for M1 is a fixed offset from M2
("above the crate"), given in M2's frame. Each iteration moves M1 a fraction ``gain`` of the way
to the goal (linear interpolation of the position, slerp of the orientation), so the steps
shrink as the distance shrinks and the arm does not overshoot; a step is capped at
``max_step_m``. The loop stops once the distance is under ``threshold_m``; then the crate pose
is updated from a final M2 reading, except in blind mode (paper, section 4.3).

A robot stack calls :func:`servo_step` with its latest detections, turns the camera-frame step
into its base frame with :func:`step_in_frame`, moves, and repeats while not ``converged``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from piflog import transforms as tf
from piflog.errors import InputError
from piflog.model import Pose
from piflog.recording.messages import ServoStepRecord

IDENTITY = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class ServoConfig:
    #: M1's goal in M2's frame ("above the crate"): 0.15 m out of M2's face by default.
    offset: Pose = field(default_factory=lambda: Pose((0.0, 0.0, 0.15)))
    gain: float = 0.5  # fraction of the remaining error per step
    max_step_m: float = 0.05
    threshold_m: float = 0.002
    max_iterations: int = 60
    servo_orientation: bool = True  # also turn M1 towards the goal's orientation

    def __post_init__(self) -> None:
        if not 0 < self.gain <= 1:
            raise InputError(f"servo gain {self.gain}: expected 0 < gain <= 1")
        if self.threshold_m <= 0 or self.max_step_m <= 0:
            raise InputError("servo threshold_m and max_step_m must be > 0")


@dataclass(frozen=True)
class ServoStep:
    """One iteration: the error towards the goal and the step to take (camera frame)."""

    iteration: int
    distance_m: float
    error_position_m: tuple[float, float, float]
    error_angle_deg: float
    step_position_m: tuple[float, float, float]
    step_rotation_xyzw: tuple[float, float, float, float]
    gain: float
    converged: bool

    def to_record(self, trial: int) -> ServoStepRecord:
        """The ``piflog.ServoStep`` record of trial ``trial``."""
        return ServoStepRecord(
            trial=trial,
            iteration=self.iteration,
            distance_m=self.distance_m,
            error_position_m=self.error_position_m,
            error_angle_deg=self.error_angle_deg,
            step_position_m=self.step_position_m,
            gain=self.gain,
            converged=self.converged,
        )


def goal_pose(m2: Pose, config: ServoConfig) -> Pose:
    """Where M1 should be: the offset from M2, in the frame M2 is given in."""
    return tf.compose(m2, config.offset)


def pose_error(
    m1: Pose, m2: Pose, config: ServoConfig
) -> tuple[np.ndarray, float, tuple[float, ...]]:
    """(position error goal - M1, its length, rotation taking M1's orientation to the goal's);
    all in the frame the poses are given in."""
    goal = goal_pose(m2, config)
    error = np.subtract(goal.position_m, m1.position_m)
    rotation = tf.quat_mul(goal.quaternion_xyzw, tf.quat_conj(m1.quaternion_xyzw))
    return error, float(np.linalg.norm(error)), rotation


def _slerp_from_identity(q: tuple[float, ...], f: float) -> tuple[float, float, float, float]:
    return tf.interpolate(Pose((0.0, 0.0, 0.0)), Pose((0.0, 0.0, 0.0), tuple(q)), f).quaternion_xyzw  # type: ignore[arg-type]


def servo_step(m1: Pose, m2: Pose, config: ServoConfig, iteration: int = 0) -> ServoStep:
    """The next incremental displacement of M1 (camera frame): ``gain`` x the error, capped at
    ``max_step_m``; none once the distance is under the threshold."""
    error, distance, rotation = pose_error(m1, m2, config)
    converged = distance < config.threshold_m
    if converged:
        step = np.zeros(3)
        step_rot = IDENTITY
    else:
        step = config.gain * error
        norm = float(np.linalg.norm(step))
        if norm > config.max_step_m:
            step *= config.max_step_m / norm
        step_rot = (
            _slerp_from_identity(rotation, config.gain) if config.servo_orientation else IDENTITY
        )
    return ServoStep(
        iteration=iteration,
        distance_m=distance,
        error_position_m=(float(error[0]), float(error[1]), float(error[2])),
        error_angle_deg=math.degrees(tf.angle_between(rotation, IDENTITY)),
        step_position_m=(float(step[0]), float(step[1]), float(step[2])),
        step_rotation_xyzw=tuple(float(v) for v in step_rot),  # type: ignore[arg-type]
        gain=config.gain,
        converged=converged,
    )


def step_in_frame(
    step: ServoStep, frame_from_camera: Pose
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The step's translation and rotation expressed in another frame (e.g. the robot base or
    the world), given that frame's pose of the camera."""
    q = frame_from_camera.quaternion_xyzw
    translation = tf.rotate(q, step.step_position_m)
    rotation = tf.quat_mul(tf.quat_mul(q, step.step_rotation_xyzw), tf.quat_conj(q))
    return translation, rotation


def updated_crate_pose(
    nominal_crate: Pose,
    final_m2_in_camera: Pose | None,
    camera: Pose,
    m2_in_crate: Pose,
    *,
    blind: bool,
) -> Pose:
    """The crate pose the action uses: from the final M2 reading (``camera`` and the result in
    the same frame, e.g. world), or the nominal pose unchanged in blind mode or without a
    reading."""
    if blind or final_m2_in_camera is None:
        return nominal_crate
    return tf.compose(tf.compose(camera, final_m2_in_camera), tf.inverse(m2_in_crate))


@dataclass
class ServoRun:
    steps: list[ServoStep]
    converged: bool

    @property
    def iterations(self) -> int:
        return len(self.steps)


def run_servo(
    observe: Callable[[], tuple[Pose | None, Pose | None]],
    move: Callable[[ServoStep], None],
    config: ServoConfig,
    *,
    on_step: Callable[[ServoStep], None] | None = None,
) -> ServoRun:
    """The closed loop: ``observe()`` gives the latest (M1, M2) detections in the camera frame
    (None when a marker was not seen: that iteration is skipped and counts), ``move(step)``
    carries out a step. Stops when converged or after ``max_iterations``."""
    steps: list[ServoStep] = []
    for i in range(config.max_iterations):
        m1, m2 = observe()
        if m1 is None or m2 is None:
            continue
        step = servo_step(m1, m2, config, iteration=i)
        steps.append(step)
        if on_step is not None:
            on_step(step)
        if step.converged:
            return ServoRun(steps, True)
        move(step)
    return ServoRun(steps, False)
