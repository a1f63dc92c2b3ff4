"""The paper's four-step Peg-in-Hole path from (x, phi), as pure functions (section 3.2).

Everything is in the **hole frame** (origin at the centre of the hole's top opening, z up the
hole axis) and describes the **bottle frame** (origin at the centre of the bottle bottom, z up
the bottle axis). Drawing and sign conventions: ``docs/parts/sim.md``.

- ``phi`` > 0 tilts the bottle top towards +x: the bottle's orientation is a rotation by phi
  about the hole's +y axis. Its lowest point is then the bottom rim point on the +x side.
- ``x`` is the lateral offset, along hole x, of the bottle-bottom centre from the hole axis at
  the touch (end of the first linear motion); y is always 0.

Steps (the names are the recorded phases):

1. ``approach``: hold at the start pose: tilted by phi, the bottle's lowest point 50 mm above
   the rim plane, bottom centre at lateral offset x.
2. ``first_linear``: straight down along -z until the bottle first touches the hole edge (in the
   nominal geometry) — or until its lowest point is ``insertion_depth_mm`` below the rim if it
   fits inside the opening without touching.
3. ``circular``: rotation about the contact point (the pivot), about the hole's y axis, until
   phi = 0.
4. ``second_linear``: straight down, axis aligned with the hole, until the bottle bottom is
   ``insertion_depth_mm`` below the rim (no motion if it is already deeper), then a short hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from piflog.model import ActionParams
from piflog.recording.messages import PathPoint
from piflog.scene import DriveConfig, SceneGeometry

PHASES = ("approach", "first_linear", "circular", "second_linear")


@dataclass(frozen=True)
class Touch:
    """Where the first linear motion ends, for phi >= 0 or mirrored for phi < 0.

    ``kind``: ``corner_on_rim`` (the low bottom corner lands on the deck beyond the edge),
    ``side_on_edge`` (the low corner is inside the opening, the bottle side touches the far
    edge), ``face_on_edge`` (the bottom face touches the near edge), ``inside`` (no touch before
    the depth limit; the pivot is the low corner), ``flat`` (phi = 0: the bottom face reaches
    the rim plane, pivot at the bottom centre).
    """

    kind: str
    bottom_z_mm: float  # bottle-bottom centre height at the touch
    pivot_x_mm: float
    pivot_z_mm: float


@dataclass(frozen=True)
class Waypoint:
    phase: str  # the phase that ends at this pose ("approach" ends at the start pose)
    position_mm: tuple[float, float, float]
    tilt_deg: float  # rotation about the hole's +y axis

    @property
    def quaternion_xyzw(self) -> tuple[float, float, float, float]:
        half = math.radians(self.tilt_deg) / 2
        return (0.0, math.sin(half), 0.0, math.cos(half))

    def to_dict(self) -> dict[str, object]:
        return {
            "phase": self.phase,
            "position_m": [round(v / 1000, 9) for v in self.position_mm],
            "quaternion_xyzw": [round(v, 12) for v in self.quaternion_xyzw],
        }

    def to_record(self) -> PathPoint:
        """The waypoint as a trial start records it (metres, to the nanometre)."""
        x, y, z = (round(v / 1000, 9) for v in self.position_mm)
        qx, qy, qz, qw = (round(v, 12) for v in self.quaternion_xyzw)
        return PathPoint(phase=self.phase, position_m=(x, y, z), quaternion_xyzw=(qx, qy, qz, qw))


@dataclass(frozen=True)
class ActionPath:
    params: ActionParams
    touch: Touch
    waypoints: tuple[Waypoint, Waypoint, Waypoint, Waypoint]

    @property
    def upright_x_mm(self) -> float:
        """Lateral offset of the bottle-bottom centre once upright (after the circular motion)."""
        return self.waypoints[2].position_mm[0]

    def to_dicts(self) -> list[dict[str, object]]:
        return [w.to_dict() for w in self.waypoints]

    def to_records(self) -> tuple[PathPoint, ...]:
        return tuple(w.to_record() for w in self.waypoints)


def _rot_y(x: float, z: float, angle_rad: float) -> tuple[float, float]:
    """Rotate the point (x, z) of the xz-plane by ``angle`` about +y."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return (x * c + z * s, -x * s + z * c)


def touch(x_mm: float, phi_deg: float, geom: SceneGeometry) -> Touch:
    """The end of the first linear motion: a 2-D analysis in the hole's xz-plane of a tilted
    rectangle (the bottle) descending onto two quadrants (the deck beyond each edge)."""
    if phi_deg < 0:  # mirror image of the positive case
        t = touch(-x_mm, -phi_deg, geom)
        return Touch(t.kind, t.bottom_z_mm, -t.pivot_x_mm, t.pivot_z_mm)
    r, big_r, depth = geom.bottle_radius_mm, geom.hole_radius_mm, geom.insertion_depth_mm
    phi = math.radians(phi_deg)
    s, c = math.sin(phi), math.cos(phi)
    low_x = x_mm + r * c  # the low bottom corner (+x side); it sits r*sin(phi) below the centre
    high_x = x_mm - r * c
    candidates: list[Touch] = []
    if low_x >= big_r:  # low corner lands on the deck beyond the +x edge
        candidates.append(Touch("corner_on_rim", r * s, low_x, 0.0))
    elif phi > 0:  # low corner inside: the bottle's +x side touches the +x edge
        zc = r * s - (big_r - low_x) * c / s
        candidates.append(Touch("side_on_edge", zc, big_r, 0.0))
    if high_x <= -big_r:  # the bottom face reaches over the -x edge and touches it
        along = (-big_r - x_mm) / c  # position of the edge along the bottom face (negative)
        candidates.append(Touch("face_on_edge", along * s, -big_r, 0.0))
    limit_z = -depth + r * s  # lowest point at the insertion depth
    best = max(candidates, key=lambda t: t.bottom_z_mm, default=None)
    if best is None or best.bottom_z_mm < limit_z:
        if phi == 0:
            zc = 0.0 if best is not None else -depth
            return Touch("flat" if best is not None else "inside", zc, x_mm, zc)
        return Touch("inside", limit_z, low_x, limit_z - r * s)
    if phi == 0:
        return Touch("flat", 0.0, x_mm, 0.0)
    return best


def plan(params: ActionParams, geom: SceneGeometry) -> ActionPath:
    """The four waypoints of the action for one parameter set (nominal geometry)."""
    x, phi_deg = params.x_mm, params.phi_deg
    t = touch(x, phi_deg, geom)
    # start: the bottle's lowest point 50 mm above the rim plane, tilted by phi
    lowest = geom.bottle_radius_mm * math.sin(math.radians(abs(phi_deg)))
    start = Waypoint("approach", (x, 0.0, geom.approach_height_mm + lowest), phi_deg)
    at_touch = Waypoint("first_linear", (x, 0.0, t.bottom_z_mm), phi_deg)
    dx, dz = _rot_y(x - t.pivot_x_mm, t.bottom_z_mm - t.pivot_z_mm, math.radians(-phi_deg))
    up_x, up_z = t.pivot_x_mm + dx, t.pivot_z_mm + dz
    upright = Waypoint("circular", (up_x, 0.0, up_z), 0.0)
    final = Waypoint("second_linear", (up_x, 0.0, min(up_z, -geom.insertion_depth_mm)), 0.0)
    return ActionPath(params, t, (start, at_touch, upright, final))


@dataclass(frozen=True)
class Trajectory:
    """The path sampled at every physics step: the commanded bottle-bottom pose in the hole
    frame after each step (metres, xyzw), its velocity, and the phase index of each step."""

    position_m: np.ndarray  # (N, 3)
    quaternion_xyzw: np.ndarray  # (N, 4)
    velocity_m_s: np.ndarray  # (N, 3)
    angular_velocity_rad_s: np.ndarray  # (N, 3)
    phase: np.ndarray  # (N,) index into PHASES
    dt_s: float

    def __len__(self) -> int:
        return len(self.phase)

    def phase_spans(self) -> list[tuple[int, int, int]]:
        """(phase index, first step, last step) of each phase present."""
        spans = []
        for i in range(len(PHASES)):
            steps = np.flatnonzero(self.phase == i)
            if len(steps):
                spans.append((i, int(steps[0]), int(steps[-1])))
        return spans


def _steps(duration_s: float, dt: float) -> int:
    return max(1, math.ceil(duration_s / dt - 1e-9))


def trajectory(path: ActionPath, drive: DriveConfig) -> Trajectory:
    """Sample the path at the drive's timestep with its speeds."""
    dt = drive.timestep_s
    start, at_touch, upright, final = path.waypoints
    t = path.touch
    pos: list[np.ndarray] = []
    tilt: list[np.ndarray] = []
    phase: list[np.ndarray] = []

    def linear(a: Waypoint, b: Waypoint, index: int, hold_s: float = 0.0) -> None:
        pa, pb = np.array(a.position_mm), np.array(b.position_mm)
        dist = float(np.linalg.norm(pb - pa))
        n = _steps(dist / drive.linear_speed_mm_s, dt) if dist > 1e-9 else 0
        f = np.arange(1, n + 1) / max(n, 1)
        seg = pa + f[:, None] * (pb - pa)
        hold = _steps(hold_s, dt) if hold_s > 0 else 0
        seg = np.vstack([seg, np.repeat(pb[None], hold, axis=0)]) if hold else seg
        pos.append(seg)
        tilt.append(np.full(len(seg), b.tilt_deg))
        phase.append(np.full(len(seg), index))

    # 1 approach: hold at the start pose
    n_hold = _steps(drive.approach_hold_s, dt)
    pos.append(np.repeat(np.array(start.position_mm)[None], n_hold, axis=0))
    tilt.append(np.full(n_hold, start.tilt_deg))
    phase.append(np.zeros(n_hold, dtype=int))
    # 2 first linear motion
    linear(start, at_touch, 1)
    # 3 circular motion about the pivot
    phi = path.params.phi_deg
    if abs(phi) > 1e-12:
        n = _steps(abs(phi) / drive.angular_speed_deg_s, dt)
        psi = phi * (1 - np.arange(1, n + 1) / n)  # tilt goes phi -> 0
        rel_x, rel_z = (
            at_touch.position_mm[0] - t.pivot_x_mm,
            at_touch.position_mm[2] - t.pivot_z_mm,
        )
        a = np.radians(psi - phi)
        xs = t.pivot_x_mm + rel_x * np.cos(a) + rel_z * np.sin(a)
        zs = t.pivot_z_mm - rel_x * np.sin(a) + rel_z * np.cos(a)
        pos.append(np.column_stack([xs, np.zeros(n), zs]))
        tilt.append(psi)
        phase.append(np.full(n, 2))
    # 4 second linear motion, then the final hold
    linear(upright, final, 3, hold_s=drive.final_hold_s)

    p = np.vstack(pos) / 1000.0
    angle = np.radians(np.concatenate(tilt))
    q = np.column_stack(
        [np.zeros_like(angle), np.sin(angle / 2), np.zeros_like(angle), np.cos(angle / 2)]
    )
    previous = np.vstack([np.array(start.position_mm)[None] / 1000.0, p[:-1]])
    vel = (p - previous) / dt
    prev_angle = np.concatenate([[math.radians(start.tilt_deg)], angle[:-1]])
    omega = np.zeros_like(p)
    omega[:, 1] = (angle - prev_angle) / dt
    return Trajectory(p, q, vel, omega, np.concatenate(phase).astype(np.int8), dt)


def interference_mm(
    path: ActionPath, geom: SceneGeometry, drive: DriveConfig | None = None
) -> float:
    """The deepest overlap, along the whole nominal trajectory, between the bottle's outline and
    the crate deck beyond either hole edge, in the hole's xz-plane (0 = the path never presses
    into the crate). Checks the bottle's lower 100 mm: the rest stays far above the deck."""
    traj = trajectory(path, drive or DriveConfig())
    r, big_r = geom.bottle_radius_mm, geom.hole_radius_mm
    # outline points in the bottle frame (x, z), 0.25 mm apart
    face = np.linspace(-r, r, int(2 * r / 0.25) + 1)
    side = np.linspace(0.0, 100.0, 401)
    local = np.vstack(
        [
            np.column_stack([face, np.zeros_like(face)]),
            np.column_stack([np.full_like(side, r), side]),
            np.column_stack([np.full_like(side, -r), side]),
        ]
    )
    centre = traj.position_m[:, [0, 2]] * 1000.0
    angle = 2 * np.arctan2(traj.quaternion_xyzw[:, 1], traj.quaternion_xyzw[:, 3])
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    # rotation by angle about +y: x' = x c + z s, z' = -x s + z c
    px = centre[:, :1] + local[None, :, 0] * c + local[None, :, 1] * s
    pz = centre[:, 1:] - local[None, :, 0] * s + local[None, :, 1] * c
    right = np.minimum(px - big_r, -pz)
    left = np.minimum(-big_r - px, -pz)
    depth = float(max(right.max(), left.max(), 0.0))
    # the edge corners (+-R, 0) inside the bottle rectangle
    for ex in (big_r, -big_r):
        dx, dz = ex - centre[:, 0], 0.0 - centre[:, 1]
        u = dx * np.cos(angle) - dz * np.sin(angle)  # along the bottom face
        w = dx * np.sin(angle) + dz * np.cos(angle)  # along the axis
        inside = np.minimum(r - np.abs(u), w)
        depth = max(depth, float(inside.max()))
    return depth
