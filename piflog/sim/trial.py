"""One simulated Peg-in-Hole trial: noise, the path driven through the compliant drive, forces,
ground truth, the verdict — and writing it into a recording.

:func:`run_trial` is the one trial function every backend (process pool, Ray) calls, in three
parts: :func:`commanded_poses` (the noise -> the poses the robot commands), :func:`drive_path`
(the physics step loop) and :func:`verdict` (the outcome from the final pose and the forces).
It returns a :class:`TrialResult` (plain data), which :func:`record_trial` writes through a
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
from piflog.scene import CratePivot, SceneGeometry
from piflog.sim._pybullet import p
from piflog.sim.meshes import MM
from piflog.sim.path import PHASES, ActionPath, Trajectory, plan, trajectory
from piflog.sim.world import Scene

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


@dataclass(frozen=True)
class CommandedPoses:
    """What the robot commands at every physics step (world frame; arrays (N, 3) and (N, 4)):
    the path planned in the crate pose it believes, the bottle held off by its noise."""

    gripper_position_m: np.ndarray
    gripper_xyzw: np.ndarray
    #: the set point of the bottle's grip point: where the drive pulls it, and how fast
    grip_position_m: np.ndarray
    grip_velocity_m_s: np.ndarray
    bottle_xyzw: np.ndarray
    angular_velocity_rad_s: np.ndarray
    #: the bottle noise: the bottle's true pose in the gripper
    bottle_in_gripper: Pose

    def gripper(self, step: int) -> Pose:
        """The commanded gripper pose at ``step``."""
        position, xyzw = self.gripper_position_m[step].tolist(), self.gripper_xyzw[step].tolist()
        return Pose(tuple(position), tuple(xyzw))


def commanded_poses(
    scene: Scene, spec: TrialSpec, traj: Trajectory, believed_crate: Pose | None = None
) -> CommandedPoses:
    """The trajectory (in the hole frame) as world poses, from the noise: planned in the hole of
    the crate pose the robot believes (``believed_crate``, by default the drawn crate noise's,
    :func:`believed_crate_pose`), with the bottle off by the drawn bottle noise in the gripper.
    """
    if believed_crate is None:
        believed_crate = believed_crate_pose(
            scene.crate_rest,
            scene.hole_in_crate,
            spec.perturbation.crate,
            scene.config.noise.crate_pivot,
        )
    hole = tf.compose(believed_crate, scene.hole_in_crate)
    bottle_noise = perturbation_pose(spec.perturbation.bottle)
    grip = np.array([0.0, 0.0, scene.geom.grip_height_mm * MM])
    q_path = tf.quat_mul_n(hole.quaternion_xyzw, traj.quaternion_xyzw)
    p_path = np.asarray(hole.position_m) + tf.rotate_n(hole.quaternion_xyzw, traj.position_m)
    p_gripper = p_path + tf.rotate_n(q_path, grip)
    q_bottle = tf.quat_mul_n(q_path, bottle_noise.quaternion_xyzw)
    p_bottle = p_path + tf.rotate_n(q_path, bottle_noise.position_m)
    p_grip = p_bottle + tf.rotate_n(q_bottle, grip)
    return CommandedPoses(
        gripper_position_m=p_gripper,
        gripper_xyzw=q_path,
        grip_position_m=p_grip,
        grip_velocity_m_s=np.diff(p_grip, axis=0, prepend=p_grip[:1]) / traj.dt_s,
        bottle_xyzw=q_bottle,
        angular_velocity_rad_s=tf.rotate_n(hole.quaternion_xyzw, traj.angular_velocity_rad_s),
        bottle_in_gripper=bottle_noise,
    )


@dataclass
class DrivenPath:
    """What the physics gave, step by step: the contact forces (N) after each step, and the
    raw body poses at the sampled steps (the tf rate, and the last)."""

    t_ns: np.ndarray  # when each step ends
    hole_n: np.ndarray
    crate_n: np.ndarray
    contact_n: np.ndarray
    sampled: np.ndarray  # the steps with a pose sample
    crate_start: Pose
    crate_position_m: np.ndarray
    crate_xyzw: np.ndarray
    #: the bottle's centre of mass (with ground truth only; else empty)
    bottle_com_position_m: np.ndarray
    bottle_com_xyzw: np.ndarray
    images: list[tuple[int, np.ndarray]]


def drive_path(
    scene: Scene,
    commanded: CommandedPoses,
    dt_s: float,
    *,
    start_ns: int,
    ground_truth: bool,
    image_rate_hz: float,
) -> DrivenPath:
    """Put the bottle in the gripper at the first commanded pose, then drive the commanded
    poses through the compliant drive, one physics step each: forces every step, the crate's
    (and with ``ground_truth`` the bottle's) pose at the tf rate, camera frames at
    ``image_rate_hz`` (0: none)."""
    n, d, cid = len(commanded.gripper_position_m), scene.drive, scene.cid
    scene.hold(commanded.gripper(0), commanded.bottle_in_gripper)
    # step k ends at k * dt exactly (to the ns): 30 Hz ground truth is every 8th 1/240 s step
    t_ns = start_ns + np.round(np.arange(1, n + 1) * dt_s * 1e9).astype(np.int64)
    hole_n = np.zeros(n)
    crate_n = np.zeros(n)
    contact_n = np.zeros(n)
    tf_every = max(1, round(1.0 / (d.tf_rate_hz * dt_s)))
    if tf_every * dt_s > 1.0 / d.tf_rate_hz + 1e-12:
        tf_every -= 1
    img_every = max(1, round(1.0 / (image_rate_hz * dt_s))) if image_rate_hz > 0 else 0
    images: list[tuple[int, np.ndarray]] = []
    crate0 = scene.crate_pose()
    sampled: list[int] = []  # steps with a ground-truth sample (the tf rate, and the last)
    crate_poses: list[tuple[Any, Any]] = []
    bottle_poses: list[tuple[Any, Any]] = []
    get_pose = p.getBasePositionAndOrientation
    step = p.stepSimulation
    drive_step = scene.drive_step
    sample = scene.contact_sample
    pg, qb = commanded.grip_position_m.tolist(), commanded.bottle_xyzw.tolist()
    vg, om = commanded.grip_velocity_m_s.tolist(), commanded.angular_velocity_rad_s.tolist()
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
            gripper = commanded.gripper(k)
            scene.set_gripper(gripper)
            img, _ = scene.render(gripper)
            images.append((int(t_ns[k]), img))
    scene.set_gripper(commanded.gripper(n - 1))
    return DrivenPath(
        t_ns=t_ns,
        hole_n=hole_n,
        crate_n=crate_n,
        contact_n=contact_n,
        sampled=np.array(sampled, dtype=np.int64),
        crate_start=crate0,
        crate_position_m=np.array([c[0] for c in crate_poses]),
        crate_xyzw=np.array([c[1] for c in crate_poses]),
        bottle_com_position_m=np.array([b[0] for b in bottle_poses]),
        bottle_com_xyzw=np.array([b[1] for b in bottle_poses]),
        images=images,
    )


def verdict(
    geom: SceneGeometry,
    bottle_in_hole: Pose,
    *,
    gripped: bool,
    hole_filtered_n: np.ndarray,
    crate_filtered_n: np.ndarray,
    contact_filtered_n: np.ndarray,
    crate_disp_m: float,
    crate_rot_rad: float,
) -> TrialOutcome:
    """The outcome after the second linear motion: success if the grip holds and the bottle
    bottom (``bottle_in_hole``: in the true hole's frame) is ``inside_depth_mm`` below the rim
    within the clearance (+ tolerance) of the hole axis; d from success and the peak filtered
    total force (:func:`~piflog.model.label_for`)."""
    g = geom
    x, y, z = bottle_in_hole.position_m
    radial_mm = math.hypot(x, y) / MM
    inside = (
        z / MM <= -g.inside_depth_mm and radial_mm <= g.hole_clearance_mm + g.inside_tolerance_mm
    )
    success = bool(gripped and inside)
    steps = len(contact_filtered_n)
    max_hole = float(hole_filtered_n.max()) if steps else 0.0
    max_crate = float(crate_filtered_n.max()) if steps else 0.0
    max_contact = float(contact_filtered_n.max()) if steps else 0.0
    label = label_for(success, max_contact, gripped=gripped)
    if not gripped:
        reason = "bottle left the gripper"
    elif success:
        reason = f"bottom {-z / MM:.1f} mm inside, {radial_mm:.1f} mm off the hole axis"
    else:
        reason = (
            f"stuck: bottom {z / MM:+.1f} mm from the rim, {radial_mm:.1f} mm off the hole axis"
        )
    return TrialOutcome(
        success=success,
        d=label,
        max_hole_force_n=round(max_hole, 4),
        max_crate_force_n=round(max_crate, 4),
        max_contact_force_n=round(max_contact, 4),
        crate_disp_mm=round(crate_disp_m / MM, 4),
        crate_rot_deg=round(math.degrees(crate_rot_rad), 4),
        reason=reason,
    )


def crate_excursion(driven: DrivenPath) -> tuple[float, float]:
    """The crate's largest displacement (m) and rotation (rad) from its start pose, over the
    pose samples."""
    start = driven.crate_start
    disp = np.linalg.norm(driven.crate_position_m - np.array(start.position_m), axis=1)
    rotation = tf.angle_between_n(driven.crate_xyzw, start.quaternion_xyzw)
    return float(disp.max()), float(rotation.max())


def run_trial(
    scene: Scene,
    spec: TrialSpec,
    *,
    start_ns: int,
    ground_truth: bool = True,
    image_rate_hz: float = 0.0,
    believed_crate: Pose | None = None,
) -> TrialResult:
    """Run one trial from the saved start state: the commanded poses from the noise
    (:func:`commanded_poses`), driven step by step (:func:`drive_path`), the verdict from the
    final poses and the forces (:func:`verdict`).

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
    d = scene.drive
    path = plan(spec.params, scene.geom)
    traj = trajectory(path, d)
    commanded = commanded_poses(scene, spec, traj, believed_crate)
    driven = drive_path(
        scene,
        commanded,
        traj.dt_s,
        start_ns=start_ns,
        ground_truth=ground_truth,
        image_rate_hz=image_rate_hz,
    )
    t_ns, idx = driven.t_ns, driven.sampled
    frames: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if ground_truth:
        frames = scene.ground_truth_series(
            driven.crate_position_m,
            driven.crate_xyzw,
            driven.bottle_com_position_m,
            driven.bottle_com_xyzw,
            commanded.gripper_position_m[idx],
            commanded.gripper_xyzw[idx],
        )
    window = filter_window(d.force_filter_ms, traj.dt_s)
    hole_f = moving_average(driven.hole_n, window)
    crate_f = moving_average(driven.crate_n, window)
    contact_f = moving_average(driven.contact_n, window)
    crate_disp_m, crate_rot_rad = crate_excursion(driven)
    outcome = verdict(
        scene.geom,
        tf.compose(tf.inverse(scene.hole_pose()), scene.bottle_pose()),
        gripped=scene.gripped,
        hole_filtered_n=hole_f,
        crate_filtered_n=crate_f,
        contact_filtered_n=contact_f,
        crate_disp_m=crate_disp_m,
        crate_rot_rad=crate_rot_rad,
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
        hole_n=driven.hole_n,
        crate_n=driven.crate_n,
        contact_n=driven.contact_n,
        hole_filtered_n=hole_f,
        crate_filtered_n=crate_f,
        contact_filtered_n=contact_f,
        filter=filter_name(d.force_filter_ms),
        tf_t_ns=t_ns[idx] if ground_truth else np.zeros(0, dtype=np.int64),
        tf_frames=frames,
        images=driven.images,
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
        path=result.path.to_records(),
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
