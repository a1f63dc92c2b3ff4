"""The compliant drive's law, as a pure function: the spring-damper wrench the arm puts on the
bottle at the grip point, from the commanded and the current pose and velocity (no pybullet:
the scene applies it each physics step, :meth:`piflog.sim.world.Scene.drive_step`).

Plain float arithmetic on 3-tuples, not numpy: it runs once per physics step, where numpy's
per-call cost on 3-vectors would be most of a step's time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

from piflog.scene import DriveConfig
from piflog.sim.meshes import MM

GRAVITY = 9.81

Vector = tuple[float, float, float]


class Wrench(NamedTuple):
    """What the drive applies to the bottle, world frame: the force at ``point_m`` (the grip
    point) and the torque."""

    force_n: Vector
    point_m: Vector
    torque_nm: Vector


def drive_wrench(
    drive: DriveConfig,
    mass_kg: float,
    grip_from_com_m: float,
    position_m: Sequence[float],
    orientation_xyzw: Sequence[float],
    velocity_m_s: Sequence[float],
    angular_velocity_rad_s: Sequence[float],
    target_position_m: Sequence[float],
    target_orientation_xyzw: Sequence[float],
    target_velocity_m_s: Sequence[float] = (0.0, 0.0, 0.0),
    target_angular_velocity_rad_s: Sequence[float] = (0.0, 0.0, 0.0),
) -> Wrench | None:
    """The drive's wrench on a bottle whose centre of mass is at ``position_m`` (world), turned
    by ``orientation_xyzw``, moving at ``velocity_m_s`` / ``angular_velocity_rad_s``, held
    ``grip_from_com_m`` up its axis; the target is the grip point's commanded pose and velocity.

    Force: ``K (p* - p) + D (v* - v)`` at the grip point, capped at ``drive.force_limit_n``,
    plus the bottle's weight carried. Torque: a tilt spring-damper and a weak twist one about
    the bottle axis, capped at ``drive.torque_limit_nm``, minus the weight's torque about the
    centre of mass. None when the bottle deviates from the target beyond the slip limits: the
    grip is lost.

    Called once per physics step: the scene passes the arguments by position (a keyword call
    costs ~1 us more, ~2 % of a trial)."""
    d = drive
    pos, q, lin, ang = position_m, orientation_xyzw, velocity_m_s, angular_velocity_rad_s
    grip_pos, orn = target_position_m, target_orientation_xyzw
    grip_vel, omega = target_velocity_m_s, target_angular_velocity_rad_s
    qx, qy, qz, qw = q
    # the bottle axis and the grip point's offset from the centre of mass
    ax = 2 * (qx * qz + qw * qy)
    ay = 2 * (qy * qz - qw * qx)
    az = 1 - 2 * (qx * qx + qy * qy)
    h = grip_from_com_m
    rx, ry, rz = ax * h, ay * h, az * h
    px, py, pz = pos[0] + rx, pos[1] + ry, pos[2] + rz
    # velocity of the grip point: v + w x r
    vx = lin[0] + ang[1] * rz - ang[2] * ry
    vy = lin[1] + ang[2] * rx - ang[0] * rz
    vz = lin[2] + ang[0] * ry - ang[1] * rx
    ex, ey, ez = grip_pos[0] - px, grip_pos[1] - py, grip_pos[2] - pz
    # rotation error: q_target * conj(q) as a rotation vector (world frame)
    tx, ty, tz, tw = orn
    cw = tw * qw + tx * qx + ty * qy + tz * qz
    cx = -tw * qx + tx * qw - ty * qz + tz * qy
    cy = -tw * qy + ty * qw - tz * qx + tx * qz
    cz = -tw * qz + tz * qw - tx * qy + ty * qx
    if cw < 0:
        cw, cx, cy, cz = -cw, -cx, -cy, -cz
    vn = math.sqrt(cx * cx + cy * cy + cz * cz)
    angle = 2 * math.atan2(vn, cw)
    dist = math.sqrt(ex * ex + ey * ey + ez * ez)
    if dist > d.slip_distance_mm * MM or angle > math.radians(d.slip_angle_deg):
        return None
    k, c = d.stiffness_n_per_m, d.damping_ns_per_m
    fx = k * ex + c * (grip_vel[0] - vx)
    fy = k * ey + c * (grip_vel[1] - vy)
    fz = k * ez + c * (grip_vel[2] - vz)
    fn = math.sqrt(fx * fx + fy * fy + fz * fz)
    if fn > d.force_limit_n:
        s = d.force_limit_n / fn
        fx, fy, fz = fx * s, fy * s, fz * s
    scale = angle / vn if vn > 1e-12 else 2.0
    erx, ery, erz = cx * scale, cy * scale, cz * scale
    wx, wy, wz = omega[0] - ang[0], omega[1] - ang[1], omega[2] - ang[2]
    # split rotation error and rate into twist (about the bottle axis) and tilt
    e_ax = erx * ax + ery * ay + erz * az
    w_ax = wx * ax + wy * ay + wz * az
    kt, dt_, ka, da = (
        d.tilt_stiffness_nm_per_rad,
        d.tilt_damping_nms_per_rad,
        d.twist_stiffness_nm_per_rad,
        d.twist_damping_nms_per_rad,
    )
    mx = kt * (erx - e_ax * ax) + dt_ * (wx - w_ax * ax) + (ka * e_ax + da * w_ax) * ax
    my = kt * (ery - e_ax * ay) + dt_ * (wy - w_ax * ay) + (ka * e_ax + da * w_ax) * ay
    mz = kt * (erz - e_ax * az) + dt_ * (wz - w_ax * az) + (ka * e_ax + da * w_ax) * az
    mn = math.sqrt(mx * mx + my * my + mz * mz)
    if mn > d.torque_limit_nm:
        s = d.torque_limit_nm / mn
        mx, my, mz = mx * s, my * s, mz * s
    # the arm carries the bottle's weight: m g up, at the grip point, minus its torque r x mg
    wgt = mass_kg * GRAVITY
    mx -= ry * wgt
    my += rx * wgt
    return Wrench((fx, fy, fz + wgt), (px, py, pz), (mx, my, mz))
