"""Rigid transforms on :class:`piflog.model.Pose` (quaternions x, y, z, w), scalar and
vectorised."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from piflog.model import Axis, Pose

Quat = tuple[float, float, float, float]
Vec = tuple[float, float, float]


def quat_mul(a: Sequence[float], b: Sequence[float]) -> Quat:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quat_conj(q: Sequence[float]) -> Quat:
    return (-q[0], -q[1], -q[2], q[3])


def rotate(q: Sequence[float], v: Sequence[float]) -> Vec:
    x, y, z, w = q
    # v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    tx = 2 * (y * v[2] - z * v[1])
    ty = 2 * (z * v[0] - x * v[2])
    tz = 2 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + y * tz - z * ty,
        v[1] + w * ty + z * tx - x * tz,
        v[2] + w * tz + x * ty - y * tx,
    )


def compose(a: Pose, b: Pose) -> Pose:
    """a * b: the pose b given in frame a, expressed in a's parent."""
    r = rotate(a.quaternion_xyzw, b.position_m)
    pa = a.position_m
    return Pose(
        (pa[0] + r[0], pa[1] + r[1], pa[2] + r[2]), quat_mul(a.quaternion_xyzw, b.quaternion_xyzw)
    )


def inverse(a: Pose) -> Pose:
    qi = quat_conj(a.quaternion_xyzw)
    r = rotate(qi, a.position_m)
    return Pose((-r[0], -r[1], -r[2]), qi)


def apply(a: Pose, v: Sequence[float]) -> Vec:
    r = rotate(a.quaternion_xyzw, v)
    return (a.position_m[0] + r[0], a.position_m[1] + r[1], a.position_m[2] + r[2])


def axis_angle(axis: Axis | Sequence[float], angle_rad: float) -> Quat:
    vec = (
        {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}[axis]
        if isinstance(axis, str)
        else axis
    )
    n = math.sqrt(sum(c * c for c in vec))
    s = math.sin(angle_rad / 2) / n
    return (vec[0] * s, vec[1] * s, vec[2] * s, math.cos(angle_rad / 2))


def quat_from_rotation_vector(rv: Sequence[float] | np.ndarray) -> Quat:
    """The unit quaternion of a rotation vector (axis times angle, rad: OpenCV's ``rvec``, UR's
    ``rx, ry, rz``). Below 1e-3 rad the half-angle sine's series, as SciPy's ``from_rotvec``
    (to the last bit)."""
    rx, ry, rz = (float(v) for v in rv)
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle <= 1e-3:
        a2 = angle * angle
        s = 0.5 - a2 / 48 + a2 * a2 / 3840
    else:
        s = math.sin(angle / 2) / angle
    return (rx * s, ry * s, rz * s, math.cos(angle / 2))


def angle_between(a: Sequence[float], b: Sequence[float]) -> float:
    """The rotation angle (rad) between two orientations."""
    d = abs(sum(x * y for x, y in zip(a, b, strict=True)))
    return 2 * math.acos(min(1.0, d))


def matrix_from_quat(q: Sequence[float]) -> np.ndarray:
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_from_matrix(m: np.ndarray) -> Quat:
    m = np.asarray(m, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = (0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s)
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = ((m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s)
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = ((m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s)
    n = math.sqrt(sum(c * c for c in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def interpolate(a: Pose, b: Pose, f: float) -> Pose:
    """Linear in position, spherical-linear in orientation."""
    pos = tuple(x + f * (y - x) for x, y in zip(a.position_m, b.position_m, strict=True))
    qa, qb = np.array(a.quaternion_xyzw), np.array(b.quaternion_xyzw)
    if float(qa @ qb) < 0:
        qb = -qb
    q = qa + f * (qb - qa)  # nlerp: the steps are small
    q /= np.linalg.norm(q)
    return Pose(pos, tuple(float(v) for v in q))  # type: ignore[arg-type]


# --------------------------------------------------------------------------- vectorised


def quat_mul_n(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Row-wise products of (N, 4) or (4,) quaternion arrays."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, float), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def rotate_n(q: ArrayLike, v: ArrayLike) -> np.ndarray:
    """Rotate vectors (N, 3) or (3,) by quaternions (N, 4) or (4,)."""
    q = np.asarray(q, float)
    v = np.asarray(v, float)
    u, w = q[..., :3], q[..., 3:4]
    t = 2 * np.cross(u, v)
    rotated: np.ndarray = v + w * t + np.cross(u, t)  # numpy's stubs type this Any
    return rotated


def angle_between_n(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """The rotation angles (rad) between each orientation of ``a`` (N, 4) and ``b`` (4,)."""
    dots = np.clip(np.abs(np.asarray(a, float) @ np.asarray(b, float)), 0.0, 1.0)
    angles: np.ndarray = 2 * np.arccos(dots)  # numpy's stubs type this Any
    return angles


# A unit quaternion q = (x, y, z, w) rotates v by R(q) v, and each entry of R(q) is a quadratic
# form q^T C q (with x^2 + y^2 + z^2 + w^2 = 1 folded in): _ROTATION_FORMS[i, j] = C for R[i, j].
_ROTATION_FORMS = np.zeros((3, 3, 4, 4))
for _i, _diagonal in enumerate(((1, -1, -1, 1), (-1, 1, -1, 1), (-1, -1, 1, 1))):
    _ROTATION_FORMS[_i, _i] = np.diag(_diagonal)
for (_i, _j), (_a, _b, _sign_ab), (_c, _d, _sign_cd) in (
    ((0, 1), (0, 1, 1), (2, 3, -1)),  # 2 (xy - zw)
    ((0, 2), (0, 2, 1), (1, 3, 1)),  # 2 (xz + yw)
    ((1, 0), (0, 1, 1), (2, 3, 1)),  # 2 (xy + zw)
    ((1, 2), (1, 2, 1), (0, 3, -1)),  # 2 (yz - xw)
    ((2, 0), (0, 2, 1), (1, 3, -1)),  # 2 (xz - yw)
    ((2, 1), (1, 2, 1), (0, 3, 1)),  # 2 (yz + xw)
):
    for _u, _v, _sign in ((_a, _b, _sign_ab), (_c, _d, _sign_cd)):
        _ROTATION_FORMS[_i, _j, _u, _v] = _ROTATION_FORMS[_i, _j, _v, _u] = _sign


def compose_n(
    p: np.ndarray, q: np.ndarray, offsets: Sequence[Pose]
) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses (positions (N, 3), unit quaternions (N, 4)) composed with each of ``offsets`` (one
    fixed pose in their frame, e.g. a marker on a body): one (positions, quaternions) per offset.

    A few array products for all offsets at once (a trial's ground truth needs six of these,
    between physics steps, where every numpy call costs): the rotated offsets are quadratic
    forms in q (one product with q's outer products), and the product with a fixed quaternion
    is linear in q (one matrix product)."""
    q = np.asarray(q, float)
    n, count = len(q), len(offsets)
    if count == 0:
        return []
    positions = np.array([o.position_m for o in offsets], float)  # (O, 3)
    forms = np.einsum("ijab,oj->aboi", _ROTATION_FORMS, positions).reshape(16, 3 * count)
    right = np.empty((4, 4 * count))
    for k, offset in enumerate(offsets):
        cx, cy, cz, cw = offset.quaternion_xyzw
        # q * c = q @ right: rows are q's x, y, z, w; columns the product's (see quat_mul_n)
        right[:, 4 * k : 4 * k + 4] = (
            (cw, -cz, cy, -cx), (cz, cw, -cx, -cy), (-cy, cx, cw, -cz), (cx, cy, cz, cw)
        )  # fmt: skip
    moved = ((q[:, :, None] * q[:, None, :]).reshape(n, 16) @ forms).reshape(n, count, 3)
    turned = (q @ right).reshape(n, count, 4)
    p = np.asarray(p, float)
    return [(p + moved[:, k], turned[:, k]) for k in range(count)]
