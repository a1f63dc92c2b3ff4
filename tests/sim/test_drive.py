"""The compliant drive's law (piflog.sim.drive) on its own: no pybullet, no scene."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from piflog import transforms as tf
from piflog.scene import DriveConfig
from piflog.sim.drive import GRAVITY, Wrench, drive_wrench

DRIVE = DriveConfig()
MASS_KG = 0.85
GRIP_FROM_COM_M = 0.055
COM = (0.1, -0.2, 0.4)
UPRIGHT = (0.0, 0.0, 0.0, 1.0)
GRIP = (COM[0], COM[1], COM[2] + GRIP_FROM_COM_M)  # the grip point of the upright bottle
WEIGHT = np.array([0.0, 0.0, MASS_KG * GRAVITY])
ZERO = (0.0, 0.0, 0.0)


def drive(**state: object) -> Wrench | None:
    """The drive's wrench for the upright bottle at rest at its set point, but for ``state``."""
    arguments: dict[str, object] = {
        "mass_kg": MASS_KG,
        "grip_from_com_m": GRIP_FROM_COM_M,
        "position_m": COM,
        "orientation_xyzw": UPRIGHT,
        "velocity_m_s": ZERO,
        "angular_velocity_rad_s": ZERO,
        "target_position_m": GRIP,
        "target_orientation_xyzw": UPRIGHT,
    }
    return drive_wrench(DRIVE, **(arguments | state))  # type: ignore[arg-type]


def wrench(**state: object) -> Wrench:
    out = drive(**state)
    assert out is not None, "grip lost"
    return out


def spring_force(w: Wrench) -> np.ndarray:
    """The drive's force without the weight it carries."""
    force: np.ndarray = np.array(w.force_n) - WEIGHT  # numpy's stubs type this Any
    return force


def test_zero_at_rest_but_the_weight():
    w = wrench()
    np.testing.assert_allclose(spring_force(w), 0.0, atol=1e-12)
    np.testing.assert_allclose(w.torque_nm, 0.0, atol=1e-12)
    np.testing.assert_allclose(w.point_m, GRIP, atol=1e-15)


def test_force_along_the_error():
    error = np.array([0.004, -0.003, 0.002])  # 5.4 mm: 21.5 N, under the cap
    force = spring_force(wrench(target_position_m=tuple(np.add(GRIP, error))))
    np.testing.assert_allclose(force, DRIVE.stiffness_n_per_m * error, rtol=1e-9)


def test_force_capped_at_the_limit_along_the_error():
    assert DRIVE.force_limit_n == 150.0
    error = np.array([0.0, 0.03, -0.025])  # 39 mm: 156 N uncapped, inside the slip limit
    assert DRIVE.stiffness_n_per_m * np.linalg.norm(error) > DRIVE.force_limit_n
    force = spring_force(wrench(target_position_m=tuple(np.add(GRIP, error))))
    assert np.linalg.norm(force) == pytest.approx(150.0, rel=1e-12)
    np.testing.assert_allclose(force / 150.0, error / np.linalg.norm(error), atol=1e-12)


def test_damping_opposes_the_motion_and_follows_the_command():
    v = np.array([0.1, 0.0, -0.05])
    moving = spring_force(wrench(velocity_m_s=tuple(v)))
    np.testing.assert_allclose(moving, -DRIVE.damping_ns_per_m * v, rtol=1e-9)
    commanded = spring_force(wrench(target_velocity_m_s=tuple(v)))
    np.testing.assert_allclose(commanded, DRIVE.damping_ns_per_m * v, rtol=1e-9)


def test_tilt_and_twist_springs():
    angle = math.radians(2.0)
    tilted = wrench(target_orientation_xyzw=tf.axis_angle("x", angle))
    np.testing.assert_allclose(
        tilted.torque_nm, (DRIVE.tilt_stiffness_nm_per_rad * angle, 0.0, 0.0), atol=1e-9
    )
    twisted = wrench(target_orientation_xyzw=tf.axis_angle("z", angle))
    np.testing.assert_allclose(
        twisted.torque_nm, (0.0, 0.0, DRIVE.twist_stiffness_nm_per_rad * angle), atol=1e-9
    )


def test_weight_carried_without_a_torque_about_the_centre_of_mass():
    q = tf.axis_angle("y", math.radians(20.0))
    grip = np.add(COM, tf.rotate(q, (0.0, 0.0, GRIP_FROM_COM_M)))
    w = wrench(orientation_xyzw=q, target_orientation_xyzw=q, target_position_m=tuple(grip))
    np.testing.assert_allclose(w.point_m, grip, atol=1e-15)
    about_com = np.array(w.torque_nm) + np.cross(np.subtract(w.point_m, COM), w.force_n)
    np.testing.assert_allclose(about_com, 0.0, atol=1e-12)


def test_grip_lost_beyond_the_slip_limits():
    limit_m = DRIVE.slip_distance_mm * 1e-3
    assert drive(target_position_m=(GRIP[0] + limit_m - 1e-4, GRIP[1], GRIP[2])) is not None
    assert drive(target_position_m=(GRIP[0] + limit_m + 1e-4, GRIP[1], GRIP[2])) is None
    limit = math.radians(DRIVE.slip_angle_deg)
    assert drive(target_orientation_xyzw=tf.axis_angle("x", limit - 0.01)) is not None
    assert drive(target_orientation_xyzw=tf.axis_angle("x", limit + 0.01)) is None


def test_the_drive_law_needs_no_pybullet():
    code = "import sys, piflog.sim.drive; sys.exit('pybullet' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0
