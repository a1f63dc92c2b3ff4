"""One simulated Peg-in-Hole trial: noise, the path driven through the compliant drive, forces,
ground truth, the verdict — and writing it into a recording.

:func:`run_trial` is the one trial function every backend (process pool, Ray) calls; it returns
a :class:`TrialResult` (plain data), which :func:`record_trial` writes through a
:class:`~piflog.recording.TrialLog`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from piflog import transforms as tf
from piflog.forces import filter_name, filter_window, moving_average
from piflog.model import (
    ActionParams,
    BodyPerturbation,
    Perturbation,
    Pose,
    TrialOutcome,
    label_for,
)
from piflog.recording import Recorder, TrialLog
from piflog.scene import CratePivot
from piflog.sim._pybullet import p
from piflog.sim.meshes import MM
from piflog.sim.path import PHASES, ActionPath, plan, trajectory
from piflog.sim.scene import Scene

#: Virtual clock: trial i of a sweep starts at base + i * TRIAL_SLOT_NS (a trial lasts < 5 s).
TRIAL_SLOT_NS = 10_000_000_000


@dataclass(frozen=True)
class TrialSpec:
    """What one trial needs: the cell, repetition, its seed and drawn perturbation, and its
    index in the sweep's full trial list (for the virtual clock)."""

    params: ActionParams
    rep: int
    seed: int
    index: int
    perturbation: Perturbation

    @property
    def key(self) -> str:
        return f"{self.params},rep={self.rep}"


@dataclass
class TrialResult:
    spec: TrialSpec
    outcome: TrialOutcome
    path: ActionPath
    start_ns: int
    end_ns: int
    phases: list[tuple[str, int, int]]  # (phase, start_ns, end_ns)
    t_ns: np.ndarray  # one sample per physics step
    hole_n: np.ndarray
    crate_n: np.ndarray
    contact_n: np.ndarray  # the total bottle-crate force (the paper's force)
    hole_filtered_n: np.ndarray
    crate_filtered_n: np.ndarray
    contact_filtered_n: np.ndarray
    filter: str
    #: ground truth at the tf rate: sample times and frame -> (positions (S, 3), quats (S, 4))
    tf_t_ns: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    tf_frames: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    images: list[tuple[int, np.ndarray]] = field(default_factory=list)
    camera: Pose | None = None

    def row(self) -> dict[str, Any]:
        """The trial's line of the trial table (what determinism is checked on)."""
        o = self.outcome
        return {
            "key": self.spec.key,
            "x_mm": self.spec.params.x_mm,
            "phi_deg": self.spec.params.phi_deg,
            "rep": self.spec.rep,
            "seed": self.spec.seed,
            "success": o.success,
            "d": None if o.d is None else int(o.d),
            "max_hole_force_n": o.max_hole_force_n,
            "max_crate_force_n": o.max_crate_force_n,
            "max_contact_force_n": o.max_contact_force_n,
            "outcome": o.to_dict(),
        }


def perturbation_pose(noise: BodyPerturbation) -> Pose:
    """A body perturbation as a transform in that body's frame: translation along one axis,
    rotation about one axis (both through the body's origin)."""
    t = [0.0, 0.0, 0.0]
    t["xyz".index(noise.pos_axis)] = noise.pos_mm * MM
    return Pose((t[0], t[1], t[2]), tf.axis_angle(noise.rot_axis, math.radians(noise.rot_deg)))


def believed_crate_pose(
    crate_rest: Pose, hole_in_crate: Pose, noise: BodyPerturbation, pivot: CratePivot
) -> Pose:
    """The crate pose the robot believes (world) when the crate noise N is its pose error.

    The crate rests where it is; the robot plans in a crate that is off by N. The paper adds
    the noise "to the hole frame": with ``pivot="hole"`` N acts in the target hole's frame
    (crate_rest * H * N^-1 * H^-1, H = the hole in the crate), so a rotation error turns the
    believed hole about its own centre. ``pivot="crate"`` turns it about the crate origin
    (crate_rest * N^-1), which also shifts a corner hole ~10 mm per 3 deg."""
    error = tf.inverse(perturbation_pose(noise))
    if pivot == "crate":
        return tf.compose(crate_rest, error)
    return tf.compose(
        tf.compose(tf.compose(crate_rest, hole_in_crate), error), tf.inverse(hole_in_crate)
    )


def run_trial(
    scene: Scene,
    spec: TrialSpec,
    *,
    start_ns: int,
    ground_truth: bool = True,
    image_rate_hz: float = 0.0,
    believed_crate: Pose | None = None,
) -> TrialResult:
    """Run one trial from the saved start state.

    ``believed_crate``: the crate pose the robot plans the path in (world), e.g. the one visual
    servoing measured from M2; by default the drawn crate noise decides it (below).

    Noise: the crate noise N_c is realised as the error of the crate pose the robot believes
    (:func:`believed_crate_pose`, about the hole or the crate origin as the scene's
    ``noise.crate_pivot`` says) while the crate rests flat on the table. The bottle-to-hole
    relative pose is exactly that of a crate perturbed by N_c, without a crate floating above
    or sunk into the table. The bottle noise N_b is the bottle's pose error in the gripper
    (about the bottle frame's origin).
    """
    scene.reset()
    g, d, cid = scene.geom, scene.drive, scene.cid
    path = plan(spec.params, g)
    traj = trajectory(path, d)
    n = len(traj)
    if believed_crate is None:
        believed_crate = believed_crate_pose(
            scene.crate_rest,
            scene.hole_in_crate,
            spec.perturbation.crate,
            scene.config.noise.crate_pivot,
        )
    hole = tf.compose(believed_crate, scene.hole_in_crate)
    bottle_noise = perturbation_pose(spec.perturbation.bottle)
    grip = np.array([0.0, 0.0, g.grip_height_mm * MM])
    # commanded poses in the world, every step: gripper, and the bottle's grip point set point
    q_path = tf.quat_mul_n(hole.quaternion_xyzw, traj.quaternion_xyzw)
    p_path = np.asarray(hole.position_m) + tf.rotate_n(hole.quaternion_xyzw, traj.position_m)
    p_gripper = p_path + tf.rotate_n(q_path, grip)
    q_bottle = tf.quat_mul_n(q_path, bottle_noise.quaternion_xyzw)
    p_bottle = p_path + tf.rotate_n(q_path, bottle_noise.position_m)
    p_grip = p_bottle + tf.rotate_n(q_bottle, grip)
    v_grip = np.diff(p_grip, axis=0, prepend=p_grip[:1]) / traj.dt_s
    omega = tf.rotate_n(hole.quaternion_xyzw, traj.angular_velocity_rad_s)
    first = Pose(tuple(p_gripper[0]), tuple(q_path[0]))
    scene.hold(first, bottle_noise)

    # step k ends at k * dt exactly (to the ns): 30 Hz ground truth is every 8th 1/240 s step
    t_ns = start_ns + np.round(np.arange(1, n + 1) * traj.dt_s * 1e9).astype(np.int64)
    hole_n = np.zeros(n)
    crate_n = np.zeros(n)
    contact_n = np.zeros(n)
    tf_every = max(1, round(1.0 / (d.tf_rate_hz * traj.dt_s)))
    if tf_every * traj.dt_s > 1.0 / d.tf_rate_hz + 1e-12:
        tf_every -= 1
    img_every = max(1, round(1.0 / (image_rate_hz * traj.dt_s))) if image_rate_hz > 0 else 0
    images: list[tuple[int, np.ndarray]] = []
    crate0 = scene.crate_pose()
    sampled: list[int] = []  # steps with a ground-truth sample (the tf rate, and the last)
    crate_poses: list[tuple[Any, Any]] = []
    bottle_poses: list[tuple[Any, Any]] = []
    get_pose = p.getBasePositionAndOrientation
    step = p.stepSimulation
    drive_step = scene.drive_step
    sample = scene.contact_sample
    pg, qb, vg, om = p_grip.tolist(), q_bottle.tolist(), v_grip.tolist(), omega.tolist()
    gp, gq = p_gripper.tolist(), q_path.tolist()
    for k in range(n):
        drive_step(pg[k], qb[k], vg[k], om[k])
        step(physicsClientId=cid)
        c = sample()
        hole_n[k] = c.hole_n
        crate_n[k] = c.crate_n
        contact_n[k] = c.total_n
        if k % tf_every == 0 or k == n - 1:  # raw poses now, derived frames after the loop
            sampled.append(k)
            crate_poses.append(get_pose(scene.crate, physicsClientId=cid))
            if ground_truth:
                bottle_poses.append(get_pose(scene.bottle, physicsClientId=cid))
        if img_every and k % img_every == 0:
            gripper = Pose(tuple(gp[k]), tuple(gq[k]))
            scene.set_gripper(gripper)
            img, _ = scene.render(gripper)
            images.append((int(t_ns[k]), img))

    scene.set_gripper(Pose(tuple(gp[-1]), tuple(gq[-1])))
    crate_p = np.array([c[0] for c in crate_poses])
    crate_q = np.array([c[1] for c in crate_poses])
    max_disp = float(np.linalg.norm(crate_p - np.array(crate0.position_m), axis=1).max())
    dots = np.clip(np.abs(crate_q @ np.array(crate0.quaternion_xyzw)), 0.0, 1.0)
    max_rot = float(2 * np.arccos(dots).max())
    idx = np.array(sampled, dtype=np.int64)
    frames: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if ground_truth:
        frames = scene.ground_truth_series(
            crate_p,
            crate_q,
            np.array([b[0] for b in bottle_poses]),
            np.array([b[1] for b in bottle_poses]),
            p_gripper[idx],
            q_path[idx],
        )
    window = filter_window(d.force_filter_ms, traj.dt_s)
    hole_f = moving_average(hole_n, window)
    crate_f = moving_average(crate_n, window)
    contact_f = moving_average(contact_n, window)
    # the verdict: the bottle bottom relative to the true hole, after the second linear motion
    rel = tf.compose(tf.inverse(scene.hole_pose()), scene.bottle_pose())
    x, y, z = rel.position_m
    radial_mm = math.hypot(x, y) / MM
    inside = (
        z / MM <= -g.inside_depth_mm and radial_mm <= g.hole_clearance_mm + g.inside_tolerance_mm
    )
    gripped = scene.gripped
    success = bool(gripped and inside)
    max_hole = float(hole_f.max()) if n else 0.0
    max_crate = float(crate_f.max()) if n else 0.0
    max_contact = float(contact_f.max()) if n else 0.0
    label = label_for(success, max_contact, gripped=gripped)
    if not gripped:
        reason = "bottle left the gripper"
    elif success:
        reason = f"bottom {-z / MM:.1f} mm inside, {radial_mm:.1f} mm off the hole axis"
    else:
        reason = (
            f"stuck: bottom {z / MM:+.1f} mm from the rim, {radial_mm:.1f} mm off the hole axis"
        )
    outcome = TrialOutcome(
        success=success,
        d=label,
        max_hole_force_n=round(max_hole, 4),
        max_crate_force_n=round(max_crate, 4),
        max_contact_force_n=round(max_contact, 4),
        crate_disp_mm=round(max_disp / MM, 4),
        crate_rot_deg=round(math.degrees(max_rot), 4),
        reason=reason,
    )
    phases = [
        (PHASES[i], int(t_ns[a - 1]) if a > 0 else start_ns, int(t_ns[b]))
        for i, a, b in traj.phase_spans()
    ]
    return TrialResult(
        spec=spec,
        outcome=outcome,
        path=path,
        start_ns=start_ns,
        end_ns=int(t_ns[-1]),
        phases=phases,
        t_ns=t_ns,
        hole_n=hole_n,
        crate_n=crate_n,
        contact_n=contact_n,
        hole_filtered_n=hole_f,
        crate_filtered_n=crate_f,
        contact_filtered_n=contact_f,
        filter=filter_name(d.force_filter_ms),
        tf_t_ns=t_ns[idx] if ground_truth else np.zeros(0, dtype=np.int64),
        tf_frames=frames,
        images=images,
        camera=scene.camera_pose() if ground_truth else None,
    )


def record_trial(
    rec: Recorder,
    result: TrialResult,
    *,
    # vision part (piflog/sim/servo.py): messages logged before the action, e.g. the servo
    # phase, and the trial's start when it begins before the action does
    prelude: Callable[[TrialLog], None] | None = None,
    start_ns: int | None = None,
) -> None:
    """Write one trial: start (params, rep, seed, perturbation, planned path), phases, forces
    (one message per phase, every physics step), ground truth on /world/tf, frames, outcome."""
    spec = result.spec
    with rec.trial(
        spec.params,
        rep=spec.rep,
        seed=spec.seed,
        key=spec.key,
        perturbation=spec.perturbation,
        path=result.path.to_dicts(),
        time_ns=result.start_ns if start_ns is None else start_ns,
    ) as trial:
        if prelude is not None:
            prelude(trial)
        t = result.t_ns
        for index, (phase, start, end) in enumerate(result.phases):
            trial.log_phase(phase, index=index, start_ns=start, end_ns=end)
            sel = (t > start) & (t <= end)
            if sel.any():
                trial.log_contact_forces(
                    t[sel],
                    hole_n=result.hole_n[sel],
                    crate_n=result.crate_n[sel],
                    hole_filtered_n=result.hole_filtered_n[sel],
                    crate_filtered_n=result.crate_filtered_n[sel],
                    contact_n=result.contact_n[sel],
                    contact_filtered_n=result.contact_filtered_n[sel],
                    filter=result.filter,
                )
        if result.tf_frames:
            trial.log_transform_series(
                result.tf_t_ns,
                result.tf_frames,
                parent="world",
                static=None if result.camera is None else {"camera": result.camera},
            )
        for time_ns, image in result.images:
            trial.log_image(image, time_ns=time_ns)
        trial.set_outcome(result.outcome, end_ns=result.end_ns)
