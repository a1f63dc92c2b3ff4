"""The vectorised pose arithmetic against the one-pose-at-a-time functions it replaces."""

from __future__ import annotations

import numpy as np
import pytest

from piflog import transforms as tf
from piflog.model import Pose


def _unit_quaternions(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    unit: np.ndarray = q / np.linalg.norm(q, axis=1, keepdims=True)  # numpy's stubs type this Any
    return unit


def test_compose_n_equals_compose_pose_by_pose() -> None:
    rng = np.random.default_rng(7)
    p, q = rng.normal(size=(40, 3)), _unit_quaternions(rng, 40)
    offsets = [
        Pose(tuple(rng.normal(size=3)), tuple(_unit_quaternions(rng, 1)[0])) for _ in range(3)
    ] + [Pose((0.0, 0.0, -0.1))]  # a pure translation, as the bottle's centre of mass
    composed = tf.compose_n(p, q, offsets)
    assert len(composed) == len(offsets)
    for (positions, quaternions), offset in zip(composed, offsets, strict=True):
        assert positions.shape == (40, 3) and quaternions.shape == (40, 4)
        for i in range(40):
            expected = tf.compose(Pose(tuple(p[i]), tuple(q[i])), offset)
            np.testing.assert_allclose(positions[i], expected.position_m, atol=1e-12)
            sign = np.sign(quaternions[i] @ np.array(expected.quaternion_xyzw))
            np.testing.assert_allclose(sign * quaternions[i], expected.quaternion_xyzw, atol=1e-12)
    assert tf.compose_n(p, q, []) == []


def test_compose_n_agrees_with_rotate_n_and_quat_mul_n() -> None:
    rng = np.random.default_rng(8)
    p, q = rng.normal(size=(5, 3)), _unit_quaternions(rng, 5)
    offset = Pose((0.3, -0.2, 0.1), tuple(_unit_quaternions(rng, 1)[0]))
    [(positions, quaternions)] = tf.compose_n(p, q, [offset])
    np.testing.assert_allclose(positions, p + tf.rotate_n(q, offset.position_m), atol=1e-12)
    np.testing.assert_allclose(quaternions, tf.quat_mul_n(q, offset.quaternion_xyzw), atol=1e-12)


def test_angle_between_n_equals_angle_between() -> None:
    rng = np.random.default_rng(9)
    q, reference = _unit_quaternions(rng, 50), _unit_quaternions(rng, 1)[0]
    q[0], q[1] = reference, -reference  # the same orientation, either sign
    angles = tf.angle_between_n(q, tuple(reference))
    assert angles.shape == (50,)
    expected = [tf.angle_between(row, reference) for row in q]
    np.testing.assert_allclose(angles, expected, atol=1e-12)
    assert angles[0] == angles[1] and angles[0] < 1e-7


def test_quat_from_rotation_vector() -> None:
    """OpenCV's rvec and UR's rx, ry, rz: pi about x is (1, 0, 0, 0), none the identity, and
    every quaternion is SciPy's ``from_rotvec`` to the last bit (small angles too)."""
    from scipy.spatial.transform import Rotation

    assert tf.quat_from_rotation_vector((np.pi, 0, 0)) == pytest.approx((1, 0, 0, 0), abs=1e-12)
    assert tf.quat_from_rotation_vector((0, 0, 0)) == (0.0, 0.0, 0.0, 1.0)
    rng = np.random.default_rng(3)
    for scale in (1e-6, 5e-4, 0.3, 2.5):
        for rv in rng.normal(0, scale, (200, 3)):
            assert tf.quat_from_rotation_vector(rv) == tuple(Rotation.from_rotvec(rv).as_quat())
