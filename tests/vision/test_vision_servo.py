"""PBVS as a closed loop: synthetic noisy poses, then rendered frames through the detector."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from synthetic_markers import PlacedMarker, default_intrinsics, render

from piflog import transforms as tf
from piflog.model import Pose
from piflog.recording.messages import ServoStepRecord
from piflog.scene import MarkerConfig
from piflog.vision.detect import MarkerDetector
from piflog.vision.servo import (
    ServoConfig,
    ServoStep,
    run_servo,
    servo_step,
    step_in_frame,
    updated_crate_pose,
)


def facing(tilt_xyz_deg=(0.0, 0.0, 0.0)) -> tuple[float, float, float, float]:
    """A marker turned towards the camera, then tilted."""
    rot = Rotation.from_euler("xyz", tilt_xyz_deg, degrees=True) * Rotation.from_euler(
        "x", 180, degrees=True
    )
    qx, qy, qz, qw = (float(v) for v in rot.as_quat())
    return qx, qy, qz, qw


def noisy(pose: Pose, rng: np.random.Generator, pos_sigma: float, rot_sigma_deg: float) -> Pose:
    dq = Rotation.from_rotvec(np.deg2rad(rng.normal(0, rot_sigma_deg, 3))).as_quat()
    return Pose(
        tuple(np.add(pose.position_m, rng.normal(0, pos_sigma, 3))),
        tf.quat_mul(dq, pose.quaternion_xyzw),
    )


def apply_step(m1: Pose, translation, rotation) -> Pose:
    return Pose(
        tuple(np.add(m1.position_m, translation)), tf.quat_mul(rotation, m1.quaternion_xyzw)
    )


def test_closed_loop_converges_on_noisy_poses():
    rng = np.random.default_rng(11)
    config = ServoConfig(
        offset=Pose((0.0, 0.0, 0.15)), gain=0.5, max_step_m=0.05, threshold_m=0.002
    )
    # the world: camera looking down at 45 deg; a robot moves the gripper in world axes
    camera = Pose((0.0, -0.6, 0.9), tuple(Rotation.from_euler("x", -135, degrees=True).as_quat()))
    m2_world = tf.compose(camera, Pose((0.05, 0.02, 0.75), facing((10, -5, 0))))
    state = {"m1": tf.compose(camera, Pose((-0.2, -0.12, 0.55), facing((0, 25, 40))))}

    def observe():
        cam_inv = tf.inverse(camera)
        return (
            noisy(tf.compose(cam_inv, state["m1"]), rng, 0.0005, 0.3),
            noisy(tf.compose(cam_inv, m2_world), rng, 0.0005, 0.3),
        )

    def move(step: ServoStep):
        translation, rotation = step_in_frame(step, camera)
        # the arm carries out 90 % of each step, with 0.3 mm of its own error
        translation = 0.9 * np.asarray(translation) + rng.normal(0, 0.0003, 3)
        state["m1"] = apply_step(state["m1"], translation, rotation)

    run = run_servo(observe, move, config)
    goal = tf.compose(m2_world, config.offset)
    final_error = float(np.linalg.norm(np.subtract(goal.position_m, state["m1"].position_m)))
    norms = [np.linalg.norm(s.step_position_m) for s in run.steps[:-1]]
    print(
        f"PBVS on noisy poses: converged in {run.iterations} iterations, true final error "
        f"{final_error * 1000:.2f} mm, final angle error {run.steps[-1].error_angle_deg:.2f} deg"
    )
    assert run.converged and run.iterations <= 20
    assert final_error < 0.004  # threshold 2 mm + the measurement noise
    assert max(norms) <= config.max_step_m + 1e-12
    assert norms[-1] < norms[0] / 10  # the steps shrink as the distance shrinks
    assert run.steps[-1].error_angle_deg < 3.0


def test_step_is_a_fraction_of_the_error_and_stops_under_threshold():
    config = ServoConfig(offset=Pose((0.0, 0.0, 0.1)), gain=0.4, max_step_m=1.0, threshold_m=0.002)
    m2 = Pose((0.0, 0.0, 1.0), facing())
    goal = tf.compose(m2, config.offset)  # facing the camera: 0.1 m towards it
    assert goal.position_m == pytest.approx((0.0, 0.0, 0.9))
    step = servo_step(Pose((0.1, 0.0, 0.9), facing()), m2, config)
    assert step.step_position_m == pytest.approx((-0.04, 0.0, 0.0))
    assert step.distance_m == pytest.approx(0.1) and not step.converged
    done = servo_step(Pose((0.001, 0.0, 0.9), facing()), m2, config)
    assert done.converged and done.step_position_m == (0.0, 0.0, 0.0)
    capped = servo_step(
        Pose((1.0, 0.0, 0.9), facing()), m2, ServoConfig(max_step_m=0.05, offset=config.offset)
    )
    assert np.linalg.norm(capped.step_position_m) == pytest.approx(0.05)
    record = step.to_record(3)
    assert record.trial == 3 and record.iteration == step.iteration
    written = set(record.to_json())  # every field of the schema written
    assert written == set(ServoStepRecord.schema()["properties"])


def test_crate_update_from_final_m2_and_blind_mode():
    m2_in_crate = Pose((0.27, -0.06, 0.15))
    crate_true = Pose((0.6, 0.1, 0.0), tuple(Rotation.from_euler("z", 2.0, degrees=True).as_quat()))
    nominal = Pose((0.6, 0.1035, 0.0))
    camera = Pose((0.0, -0.6, 0.9), tuple(Rotation.from_euler("x", -135, degrees=True).as_quat()))
    m2_cam = tf.compose(tf.inverse(camera), tf.compose(crate_true, m2_in_crate))
    updated = updated_crate_pose(nominal, m2_cam, camera, m2_in_crate, blind=False)
    assert updated.position_m == pytest.approx(crate_true.position_m, abs=1e-9)
    assert updated.quaternion_xyzw == pytest.approx(crate_true.quaternion_xyzw, abs=1e-9)
    assert updated_crate_pose(nominal, m2_cam, camera, m2_in_crate, blind=True) == nominal
    assert updated_crate_pose(nominal, None, camera, m2_in_crate, blind=False) == nominal


def test_closed_loop_on_rendered_frames_through_the_detector():
    """M1 driven beside M2 (offset 9 cm along M2's x) using poses detected in rendered frames."""
    k = default_intrinsics()
    markers = MarkerConfig()
    detector = MarkerDetector(markers, k)
    config = ServoConfig(
        offset=Pose((0.09, 0.0, 0.0)), gain=0.6, threshold_m=0.002, servo_orientation=True
    )
    m2 = Pose((-0.04, 0.01, 0.45), facing((15, 0, 0)))
    state = {"m1": Pose((0.1, 0.08, 0.5), facing((0, 20, 30)))}

    def observe():
        frame = render(
            k,
            [PlacedMarker(1, 0.05, state["m1"]), PlacedMarker(2, 0.05, m2)],
            markers,
            supersample=2,
        )
        found = {d.name: d.pose for d in detector.detect(frame)}
        return found.get("marker_m1"), found.get("marker_m2")

    def move(step: ServoStep):
        state["m1"] = apply_step(state["m1"], step.step_position_m, step.step_rotation_xyzw)

    run = run_servo(observe, move, config)
    goal = tf.compose(m2, config.offset)
    final_error = float(np.linalg.norm(np.subtract(goal.position_m, state["m1"].position_m)))
    print(
        f"PBVS on rendered frames: converged in {run.iterations} iterations, true final "
        f"error {final_error * 1000:.2f} mm"
    )
    assert run.converged and run.iterations <= 15
    assert final_error < 0.005
