"""The simulated scene's numbers, each with where it comes from.

Units are in the field names (mm, deg, kg, N). Frames (drawn in ``docs/parts/sim.md``):

- ``world``: origin on the table top, z up.
- ``crate``: the crate body's origin = the centre of its bounding box (also its centre of mass);
  the crate noise rotates about this point. x along the crate's long side.
- ``hole``: centre of the target hole's top opening (the rim plane), z up along the hole axis,
  x and y parallel to the crate's.
- ``bottle``: centre of the bottle bottom, z along the bottle axis towards the neck.
- ``gripper``: on the bottle axis at ``grip_height_mm`` above the bottle bottom, same axes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import yaml

from piflog.errors import InputError


@dataclass(frozen=True)
class SceneGeometry:
    """Geometry, masses and friction of the Peg-in-Hole scene."""

    # -- the bottle: a 0.5 l glass bottle (issue: ~65 mm diameter, ~250 mm tall, neck welcome)
    bottle_radius_mm: float = 32.5
    bottle_height_mm: float = 250.0
    bottle_body_height_mm: float = 170.0  # cylindrical body; shoulder and neck above it
    bottle_neck_radius_mm: float = 14.0  # typical crown-cork neck ~26-28 mm across
    bottle_mass_kg: float = 0.85  # full: ~0.35 kg of glass + 0.5 kg of water
    grip_height_mm: float = 160.0  # gripper holds the upper body, below the shoulder

    # -- the crate: a 20 x 0.5 l beverage crate, 4 x 5 round holes
    hole_clearance_mm: float = 1.8  # radial; tuned so that > 2.5 mm lateral error jams (paper
    # 3.3): the solver lets a rim overlap of up to ~0.9 mm slide in, like a slightly rounded rim
    hole_wall_mm: float = 2.5  # the hole's walls: the deck ring within the web half-width of
    # the edge; contact there is "hole" force, contact with the rest of the crate "crate" force
    hole_segments: int = 24  # the hole wall is a 24-gon whose flats touch the circle
    hole_rows: int = 4  # along crate y
    hole_cols: int = 5  # along crate x
    hole_pitch_mm: float = 75.0  # 70 mm holes + 5 mm webs (real crates: ~75-80 mm pitch)
    target_row: int = 0  # row 0 is at -y (the camera's side), col 4 at +x: a corner hole,
    target_col: int = 4  # 187.5 mm from the crate origin (0.8 deg yaw moves it 2.6 mm)
    top_thickness_mm: float = 30.0  # the top deck that holds the holes (the guide depth)
    crate_height_mm: float = 300.0  # a Euro crate is ~300 mm high: rim 150 mm above origin
    crate_wall_mm: float = 10.0
    crate_ledge_mm: float = 60.0  # handle ends at +-x; marker M2 sits on the +x one
    crate_mass_kg: float = 2.0  # empty plastic crates weigh 1.5-2.2 kg
    hole_link_mass_kg: float = 0.05  # the target hole's deck piece (part of crate_mass_kg)

    # -- friction (Coulomb coefficients; typical handbook values)
    table_crate_friction: float = 0.4  # polypropylene on a laminated table top
    bottle_crate_friction: float = 0.3  # glass on polypropylene

    # -- the action (paper 3.2)
    approach_height_mm: float = 50.0  # start 5 cm above the touch pose
    insertion_depth_mm: float = 30.0  # second linear motion: bottle bottom 30 mm below the rim
    inside_depth_mm: float = 10.0  # success: bottom at least this far below the rim ...
    inside_tolerance_mm: float = 1.0  # ... and within clearance + this of the hole axis

    @property
    def hole_radius_mm(self) -> float:
        return self.bottle_radius_mm + self.hole_clearance_mm

    @property
    def crate_size_mm(self) -> tuple[float, float, float]:
        """Outer size (x, y, z) of the crate."""
        x = self.hole_cols * self.hole_pitch_mm + 2 * self.crate_ledge_mm
        y = self.hole_rows * self.hole_pitch_mm + 2 * self.crate_wall_mm
        return (x, y, self.crate_height_mm)

    def hole_center_mm(self, row: int, col: int) -> tuple[float, float, float]:
        """Centre of a hole's top opening in the crate frame."""
        x = (col - (self.hole_cols - 1) / 2) * self.hole_pitch_mm
        y = (row - (self.hole_rows - 1) / 2) * self.hole_pitch_mm
        return (x, y, self.crate_height_mm / 2)

    @property
    def target_hole_mm(self) -> tuple[float, float, float]:
        return self.hole_center_mm(self.target_row, self.target_col)

    @property
    def bottle_com_height_mm(self) -> float:
        """Centre of mass above the bottle bottom (the water fills the body)."""
        return 0.42 * self.bottle_height_mm

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> SceneGeometry:
        return cls(**_known(cls, data))

    def check(self) -> None:
        if self.hole_segments < 8 or self.hole_segments % 4:
            raise InputError(f"hole_segments {self.hole_segments}: expected a multiple of 4, >= 8")
        if 2 * self.hole_radius_mm >= self.hole_pitch_mm:
            raise InputError("hole pitch must exceed the hole diameter")


@dataclass(frozen=True)
class DriveConfig:
    """The arm + gripper holding the bottle: a spring-damper (impedance) drive with a force limit.

    The drive pulls the bottle towards the pose the action path commands, through a spring at the
    grip point, a rotational spring about it, and damping. The stiffness is that of a UR5 in
    its compliant mode plus rubber finger pads: ~2.5 mm per 10 N at the grip point. The force
    limit is the UR5's default protective force limit, which is also the paper's 150 N.
    Chosen over a ``JOINT_FIXED`` constraint with ``maxForce``, whose jam force is simply the
    limit: with a spring the force grows with how far the path presses past the contact.
    """

    stiffness_n_per_m: float = 4000.0
    damping_ns_per_m: float = 80.0  # ~0.7 of critical for the 0.85 kg bottle
    tilt_stiffness_nm_per_rad: float = 60.0  # ~1.5 deg for 10 N at the bottle bottom
    tilt_damping_nms_per_rad: float = 0.8
    twist_stiffness_nm_per_rad: float = 2.0  # about the bottle axis (matters little)
    twist_damping_nms_per_rad: float = 0.03
    force_limit_n: float = 150.0
    torque_limit_nm: float = 25.0
    # the grip is lost (bottle left the gripper) beyond these deviations from the held pose
    slip_distance_mm: float = 45.0
    slip_angle_deg: float = 25.0
    # speeds along the path (a real arm does such moves at a few cm/s)
    linear_speed_mm_s: float = 100.0
    angular_speed_deg_s: float = 60.0
    approach_hold_s: float = 0.05  # settle at the start pose
    final_hold_s: float = 0.15  # settle after the second linear motion, before the verdict
    # physics (pybullet notes: 1/240 s with 50 iterations and a 0.1 mm margin hold tight fits)
    timestep_s: float = 1.0 / 240.0
    solver_iterations: int = 50
    collision_margin_mm: float = 0.1
    # recording
    tf_rate_hz: float = 30.0
    force_filter_ms: float = 20.0  # causal moving average over this window

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DriveConfig:
        return cls(**_known(cls, data))


@dataclass(frozen=True)
class MarkerConfig:
    """Markers M1 (gripper), M2 (crate top ledge), M3 (crate side), as ArUco DICT_4X4_50."""

    dictionary: str = "DICT_4X4_50"
    size_m: float = 0.05  # side of the black square
    m1: int = 1
    m2: int = 2
    m3: int = 3
    m3_size_m: float = 0.06

    def to_dict(self) -> dict[str, Any]:
        """The markers file's content (the format the vision part reads)."""
        return {
            "dictionary": self.dictionary,
            "size_m": self.size_m,
            "ids": {"m1": self.m1, "m2": self.m2, "m3": self.m3},
            "sizes_m": {"m3": self.m3_size_m},
        }

    def size_of(self, name: str) -> float:
        return self.m3_size_m if name == "m3" else self.size_m


@dataclass(frozen=True)
class CameraConfig:
    """The scene camera: a 640x480 pinhole in front of the crate (-y side), looking down at
    the target hole corner at ~50 deg so that M1, M2 and M3 are all in view."""

    width: int = 640
    height: int = 480
    fov_y_deg: float = 50.0
    # eye and look-at point in the crate frame, mm
    eye_mm: tuple[float, float, float] = (320.0, -580.0, 480.0)
    target_mm: tuple[float, float, float] = (170.0, -120.0, 230.0)
    near_m: float = 0.05
    far_m: float = 3.0

    @property
    def focal_px(self) -> float:
        return (self.height / 2) / math.tan(math.radians(self.fov_y_deg) / 2)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _known(cls: type, data: dict[str, Any]) -> dict[str, Any]:
    names = {f.name for f in fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise InputError(f"scene: unknown {cls.__name__} fields {sorted(unknown)}")
    return {k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()}


def write_markers_yaml(path: str | Path, markers: MarkerConfig | None = None) -> Path:
    """Write the scene's markers file (dictionary, size_m, ids, sizes_m) for the vision part."""
    out = Path(path)
    out.write_text(yaml.safe_dump((markers or MarkerConfig()).to_dict(), sort_keys=False))
    return out
