"""The scene description: a lab's own Peg-in-Hole setup as data.

Five parts, each a frozen dataclass with its unit in every field name and its source in the
field's metadata: :class:`SceneGeometry` (bottle, crate, holes, friction, the action's
distances), :class:`DriveConfig` (the arm's compliant drive, physics step, recording rates),
:class:`NoiseModel` (the paper's pose noise and what the crate's rotation turns
about), :class:`MarkerConfig` (the ArUco markers M1-M3) and :class:`CameraConfig` (the scene
camera). :class:`SceneConfig` holds all five; its text form is the scene file (YAML)::

    piflog scene -o lab.yaml            # the defaults, every number with its source
    piflog record sim --scene lab.yaml

This module is the core layer: no pybullet, OpenCV, mcap or Rerun. The simulator builds its
pybullet scene from it, vision reads its markers, viz draws the crate from its geometry.

Frames (drawn in ``docs/parts/sim.md``):

- ``world``: origin on the table top, z up.
- ``crate``: the crate body's origin = the centre of its bounding box (also its centre of
  mass); x along the crate's long side.
- ``hole``: centre of the target hole's top opening (the rim plane), z up along the hole axis,
  x and y parallel to the crate's. The crate noise turns about it by default
  (``noise.crate_pivot``).
- ``bottle``: centre of the bottle bottom, z along the bottle axis towards the neck.
- ``gripper``: on the bottle axis at ``grip_height_mm`` above the bottle bottom, same axes.
"""

from __future__ import annotations

import difflib
import math
import os
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, TypeVar, get_args, get_origin

import numpy as np

from piflog.errors import InputError, RecordingExistsError
from piflog.model import AXES, BodyPerturbation, Grid, Perturbation

if TYPE_CHECKING:
    import yaml
    from _typeshed import DataclassInstance

#: _build's base and result: the same dataclass
_Built = TypeVar("_Built", bound="DataclassInstance")


def _p(default: Any, source: str) -> Any:
    """A field with its default and where the number comes from (written as a YAML comment)."""
    if isinstance(default, dict):
        return field(default_factory=lambda: dict(default), metadata={"source": source})
    return field(default=default, metadata={"source": source})


#: Tilts of a parameter set stay below this (deg): at 90 the bottle lies on its side.
PHI_LIMIT_DEG = 90.0


def _values(values: list[float]) -> str:
    """``300``, ``-40, 40`` or ``-300, -250, ... 300`` (the first two and the last of many)."""
    text = [f"{v:g}" for v in values]
    return ", ".join(text) if len(text) <= 4 else f"{text[0]}, {text[1]}, ... {text[-1]}"


@dataclass(frozen=True)
class SceneGeometry:
    """Geometry, masses and friction of the Peg-in-Hole scene, and the action's distances."""

    # -- the bottle
    bottle_radius_mm: float = _p(32.5, "a 0.5 l glass bottle, ~65 mm across")
    bottle_height_mm: float = _p(250.0, "a 0.5 l bottle is ~250 mm tall")
    bottle_body_height_mm: float = _p(170.0, "the cylindrical body; shoulder and neck above it")
    bottle_neck_radius_mm: float = _p(14.0, "a crown-cork neck is ~26-28 mm across")
    bottle_mass_kg: float = _p(0.85, "full: ~0.35 kg of glass + 0.5 kg of water")
    grip_height_mm: float = _p(160.0, "the gripper holds the upper body, below the shoulder")
    # -- the crate: a 20 x 0.5 l beverage crate, 4 x 5 round holes
    hole_clearance_mm: float = _p(
        1.8,
        "radial; tuned so that > 2.5 mm lateral error jams (paper 3.3): the solver lets a rim "
        "overlap of up to ~0.9 mm slide in, like a slightly rounded rim",
    )
    hole_wall_mm: float = _p(
        2.5,
        "the deck ring within this of the hole's edge is the hole's wall: contact there is "
        "hole force, contact with the rest of the crate crate force",
    )
    hole_segments: int = _p(24, "the hole is a polygon of this many flats touching the circle")
    hole_rows: int = _p(4, "rows of holes along crate y")
    hole_cols: int = _p(5, "columns of holes along crate x")
    hole_pitch_mm: float = _p(75.0, "70 mm holes + 5 mm webs (real crates: ~75-80 mm)")
    target_row: int = _p(0, "row 0 is at -y, the camera's side")
    target_col: int = _p(4, "col 4 is at +x: a corner hole, 187.5 mm from the crate origin")
    top_thickness_mm: float = _p(30.0, "the top deck that holds the holes")
    guide_depth_mm: float = _p(
        30.0,
        "how deep the target hole's walls reach below the rim: the deck alone (30) or "
        "compartment dividers below it (real crates: up to the floor); measured to change no "
        "verdict at the 30 mm insertion depth (docs/parts/fidelity.md)",
    )
    crate_height_mm: float = _p(300.0, "a Euro crate is ~300 mm high: rim 150 mm above origin")
    crate_wall_mm: float = _p(10.0, "side and end walls of the crate")
    crate_ledge_mm: float = _p(60.0, "handle ends at +-x; marker M2 sits on the +x one")
    crate_mass_kg: float = _p(2.0, "empty plastic crates weigh 1.5-2.2 kg")
    hole_link_mass_kg: float = _p(0.05, "the target hole's deck piece (part of crate_mass_kg)")
    # -- friction (Coulomb coefficients; typical handbook values)
    table_crate_friction: float = _p(0.4, "polypropylene on a laminated table top")
    bottle_crate_friction: float = _p(0.3, "glass on polypropylene")
    # -- the action (paper 3.2)
    approach_height_mm: float = _p(50.0, "paper 3.2: start 5 cm above the touch pose")
    insertion_depth_mm: float = _p(30.0, "second linear motion: bottle bottom this far down")
    inside_depth_mm: float = _p(10.0, "success: the bottom at least this far below the rim ...")
    inside_tolerance_mm: float = _p(1.0, "... and within clearance + this of the hole axis")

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

    @property
    def x_limit_mm(self) -> float:
        """The largest |x| of a parameter set in this geometry: half the hole pitch. Farther
        out, the bottle comes down nearer a neighbouring hole than the target hole."""
        return self.hole_pitch_mm / 2

    def out_of_range(self, x_mm: float, phi_deg: float) -> str | None:
        """Why the set (x, phi) is outside the sets this geometry allows, or None: |x| up to
        :attr:`x_limit_mm`, |phi| below 90 deg (at 90 the bottle lies on its side)."""
        problems = []
        if not abs(x_mm) <= self.x_limit_mm:
            problems.append(f"x = {x_mm:g} mm")
        if not abs(phi_deg) < PHI_LIMIT_DEG:
            problems.append(f"phi = {phi_deg:g} deg")
        if not problems:
            return None
        verb = "are" if len(problems) > 1 else "is"
        return (
            f"set x={x_mm:g},phi={phi_deg:g}: {' and '.join(problems)} {verb} outside "
            f"{self.allowed_sets()}"
        )

    def grid_out_of_range(self, grid: Grid) -> str | None:
        """Why ``grid`` reaches outside the sets this geometry allows (naming its values out of
        range), or None."""
        xs = [x for x in grid.x_mm if not abs(x) <= self.x_limit_mm]
        phis = [p for p in grid.phi_deg if not abs(p) < PHI_LIMIT_DEG]
        problems = []
        if xs:
            problems.append(f"x = {_values(xs)} mm")
        if phis:
            problems.append(f"phi = {_values(phis)} deg")
        if not problems:
            return None
        verb = "are" if len(problems) > 1 or len(xs) + len(phis) > 1 else "is"
        return f"grid: {' and '.join(problems)} {verb} outside {self.allowed_sets()}"

    def allowed_sets(self) -> str:
        """The grid this geometry allows, in words."""
        limit = self.x_limit_mm
        return (
            f"the sets this scene's geometry allows: x from {-limit:g} to {limit:g} mm (half "
            f"the {self.hole_pitch_mm:g} mm hole pitch: farther out, the bottle comes down "
            f"over the next hole), phi between -{PHI_LIMIT_DEG:g} and {PHI_LIMIT_DEG:g} deg "
            "(at 90 the bottle lies on its side)"
        )

    def _unit_problems(self) -> list[tuple[str, str]]:
        """(key, what is wrong) for every mass, length or friction out of its range (by the
        field's unit; the clearance, which may not be 0 either, is checked on its own)."""
        out: list[tuple[str, str]] = []
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.endswith("_kg") and value <= 0:
                out.append((f.name, f"{value:g} kg: a mass must be > 0"))
            elif f.name.endswith("_mm") and f.name != "hole_clearance_mm" and value <= 0:
                out.append((f.name, f"{value:g} mm: expected a length > 0"))
            elif f.name.endswith("_friction") and value < 0:
                out.append((f.name, f"{value:g}: a friction coefficient must be >= 0"))
        return out

    def problems(self) -> list[tuple[str, str]]:
        """(key, what is wrong) for every impossible combination; empty when it can be built."""
        out: list[tuple[str, str]] = []
        if self.hole_clearance_mm <= 0:
            out.append(
                (
                    "hole_clearance_mm",
                    f"{self.hole_clearance_mm:g}: the hole must be wider than the bottle "
                    "(expected a radial clearance > 0 mm)",
                )
            )
        out.extend(self._unit_problems())
        if self.hole_segments < 8 or self.hole_segments % 4:
            out.append(("hole_segments", f"{self.hole_segments}: expected a multiple of 4, >= 8"))
        if self.hole_pitch_mm <= 2 * self.hole_radius_mm:
            out.append(
                (
                    "hole_pitch_mm",
                    f"{self.hole_pitch_mm:g} mm is not above the hole diameter "
                    f"{2 * self.hole_radius_mm:g} mm (bottle radius + clearance, twice)",
                )
            )
        for key, index, count in (
            ("target_row", self.target_row, self.hole_rows),
            ("target_col", self.target_col, self.hole_cols),
        ):
            if not 0 <= index < count:
                out.append((key, f"{index}: the target hole is outside the crate (0..{count - 1})"))
        if self.hole_rows < 1 or self.hole_cols < 1:
            out.append(("hole_rows", "the crate needs at least one row and one column of holes"))
        if 0 < self.crate_mass_kg <= self.hole_link_mass_kg:
            out.append(("hole_link_mass_kg", "must be a part of crate_mass_kg (smaller than it)"))
        if not self.top_thickness_mm <= self.guide_depth_mm <= self.crate_height_mm - 20:
            out.append(
                (
                    "guide_depth_mm",
                    f"{self.guide_depth_mm:g}: expected from top_thickness_mm "
                    f"({self.top_thickness_mm:g}) to crate_height_mm - 20 "
                    f"({self.crate_height_mm - 20:g})",
                )
            )
        if self.bottle_body_height_mm + 30 >= self.bottle_height_mm:
            out.append(
                ("bottle_body_height_mm", "leaves no room for the shoulder (30 mm) and neck")
            )
        if not 0 < self.grip_height_mm < self.bottle_height_mm:
            out.append(("grip_height_mm", "expected a height on the bottle (0 < h < its height)"))
        if self.bottle_neck_radius_mm >= self.bottle_radius_mm:
            out.append(("bottle_neck_radius_mm", "expected a neck narrower than the body"))
        return out


@dataclass(frozen=True)
class DriveConfig:
    """The arm + gripper holding the bottle: a spring-damper (impedance) drive with a force limit.

    The drive pulls the bottle towards the pose the action path commands, through a spring at the
    grip point, a rotational spring about it, and damping. Chosen over a ``JOINT_FIXED``
    constraint with ``maxForce``, whose jam force is simply the limit: with a spring the force
    grows with how far the path presses past the contact.
    """

    stiffness_n_per_m: float = _p(
        4000.0, "a UR5 in compliant mode plus rubber finger pads: ~2.5 mm per 10 N"
    )
    damping_ns_per_m: float = _p(80.0, "~0.7 of critical for the 0.85 kg bottle")
    tilt_stiffness_nm_per_rad: float = _p(60.0, "~1.5 deg for 10 N at the bottle bottom")
    tilt_damping_nms_per_rad: float = _p(0.8, "well damped tilt about the grip point")
    twist_stiffness_nm_per_rad: float = _p(2.0, "about the bottle axis (matters little)")
    twist_damping_nms_per_rad: float = _p(0.03, "about the bottle axis")
    force_limit_n: float = _p(150.0, "the UR5's protective force limit, the paper's 150 N")
    torque_limit_nm: float = _p(25.0, "the drive's torque cap about the grip point")
    slip_distance_mm: float = _p(45.0, "the grip is lost beyond this from the held pose")
    slip_angle_deg: float = _p(25.0, "... or beyond this angle")
    linear_speed_mm_s: float = _p(100.0, "a real arm does such moves at a few cm/s")
    angular_speed_deg_s: float = _p(60.0, "speed of the circular motion")
    approach_hold_s: float = _p(0.05, "settle at the start pose")
    final_hold_s: float = _p(0.15, "settle after the second linear motion, before the verdict")
    timestep_s: float = _p(1.0 / 240.0, "pybullet notes: 1/240 s with 50 iterations holds")
    solver_iterations: int = _p(50, "pybullet notes: agreed with a 1 ms / 150-iteration run")
    collision_margin_mm: float = _p(0.1, "tight fits need small margins (pybullet notes)")
    tf_rate_hz: float = _p(30.0, "ground-truth poses recorded at a camera's rate")
    force_filter_ms: float = _p(20.0, "causal moving average over this window")

    def problems(self) -> list[tuple[str, str]]:
        out = [
            (f.name, f"{getattr(self, f.name):g}: expected >= 0")
            for f in fields(self)
            if getattr(self, f.name) < 0
        ]
        if not 0 < self.timestep_s <= 0.01:
            out.append(("timestep_s", f"{self.timestep_s:g}: expected 0 < step <= 0.01 s"))
        if self.solver_iterations < 1:
            out.append(("solver_iterations", "expected at least 1"))
        for key in ("linear_speed_mm_s", "angular_speed_deg_s", "tf_rate_hz", "force_limit_n"):
            if not getattr(self, key) > 0:
                out.append((key, f"{getattr(self, key):g}: expected > 0"))
        return out


CratePivot = Literal["hole", "crate"]


@dataclass(frozen=True)
class NoiseModel:
    """The paper's pose noise (section 3.3): per trial, for the crate and for the bottle, one
    random axis of X/Y/Z and a normal value along it for the position, and independently one
    random axis and a normal angle about it.

    The paper adds the noise "to the bottle frame and the hole frame": the crate's rotation
    turns about the target hole's frame (``crate_pivot: hole``). ``crate`` turns it about the
    crate origin instead, 187.5 mm from the corner hole, which moves the hole ~10 mm per 3 deg.
    """

    crate_pos_sigma_mm: float = _p(3.5, "paper 3.3: crate position sigma")
    crate_rot_sigma_deg: float = _p(3.0, "paper 3.3: crate rotation sigma")
    bottle_pos_sigma_mm: float = _p(1.0, "paper 3.3: bottle position sigma")
    bottle_rot_sigma_deg: float = _p(0.5, "paper 3.3: bottle rotation sigma")
    crate_pivot: CratePivot = _p(
        "hole", "what the crate noise turns about: hole (paper 3.3: the hole frame) or crate"
    )

    @classmethod
    def none(cls) -> NoiseModel:
        return cls(0.0, 0.0, 0.0, 0.0)

    def sample(self, rng: np.random.Generator) -> Perturbation:
        """Draw one perturbation. The draw order is fixed (crate position axis, value, rotation
        axis, value; then the bottle) so that a seed always gives the same perturbation."""

        def body(pos_sigma: float, rot_sigma: float) -> BodyPerturbation:
            pos_axis = AXES[int(rng.integers(3))]
            pos = float(rng.normal(0.0, pos_sigma)) if pos_sigma > 0 else 0.0
            rot_axis = AXES[int(rng.integers(3))]
            rot = float(rng.normal(0.0, rot_sigma)) if rot_sigma > 0 else 0.0
            return BodyPerturbation(pos_axis, pos, rot_axis, rot)

        crate = body(self.crate_pos_sigma_mm, self.crate_rot_sigma_deg)
        bottle = body(self.bottle_pos_sigma_mm, self.bottle_rot_sigma_deg)
        return Perturbation(crate=crate, bottle=bottle)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def problems(self) -> list[tuple[str, str]]:
        return [
            (f.name, f"{getattr(self, f.name):g}: a standard deviation must be >= 0")
            for f in fields(self)
            if f.name.endswith("_sigma_mm") or f.name.endswith("_sigma_deg")
            if getattr(self, f.name) < 0
        ]


#: What the paper's markers are for; a markers file may name only these roles.
MARKER_ROLES = {"m1": "gripper", "m2": "crate top", "m3": "crate side"}
#: Marker sizes piflog accepts (side of the black square): 5 mm to 0.5 m, so that a size typed
#: in centimetres or millimetres is refused instead of putting markers metres away.
MARKER_SIZE_RANGE_M = (0.005, 0.5)
#: OpenCV's predefined ArUco dictionaries (cv2.aruco.DICT_*).
ARUCO_DICTIONARIES = tuple(
    [f"DICT_{n}X{n}_{k}" for n in (4, 5, 6, 7) for k in (50, 100, 250, 1000)]
    + ["DICT_ARUCO_ORIGINAL", "DICT_ARUCO_MIP_36h12"]
    + [f"DICT_APRILTAG_{t}" for t in ("16h5", "25h9", "36h10", "36h11")]
)


@dataclass(frozen=True)
class MarkerConfig:
    """The ArUco markers: M1 on the gripper, M2 on the crate's top ledge, M3 on the crate side.

    Also the markers file of ``piflog record real --markers`` (the same keys)::

        dictionary: DICT_4X4_50     # a cv2.aruco predefined dictionary
        size_m: 0.05                # side of the black square, metres
        ids: {m1: 1, m2: 2, m3: 3}
        sizes_m: {m3: 0.06}         # optional, per marker
    """

    dictionary: str = _p("DICT_4X4_50", "a small dictionary: robust ids at low resolution")
    size_m: float = _p(0.05, "side of the black square (5 cm)")
    ids: dict[str, int] = _p({"m1": 1, "m2": 2, "m3": 3}, "the id of each role")
    sizes_m: dict[str, float] = _p({}, "per role, where it differs from size_m")

    def problems(self) -> list[tuple[str, str]]:
        out: list[tuple[str, str]] = []
        if self.dictionary not in ARUCO_DICTIONARIES:
            close = difflib.get_close_matches(self.dictionary, ARUCO_DICTIONARIES, n=1)
            hint = f" (did you mean {close[0]}?)" if close else " such as DICT_4X4_50"
            out.append(
                (
                    "dictionary",
                    f"{self.dictionary!r}: expected a cv2.aruco predefined dictionary{hint}",
                )
            )
        lo, hi = MARKER_SIZE_RANGE_M
        if not self.ids:
            out.append(("ids", "expected ids, e.g. {m1: 1, m2: 2, m3: 3}"))
        for role, marker_id in self.ids.items():
            if role not in MARKER_ROLES:
                out.append((f"ids.{role}", _unknown_role(role)))
            if marker_id < 0:
                out.append((f"ids.{role}", f"{marker_id}: expected an id >= 0"))
        if len(set(self.ids.values())) != len(self.ids):
            out.append(("ids", f"{self.ids}: each id may name one marker only"))
        for role, size in [("", self.size_m), *self.sizes_m.items()]:
            key = f"sizes_m.{role}" if role else "size_m"
            if role and role not in MARKER_ROLES:
                out.append((key, _unknown_role(role)))
            elif not lo <= size <= hi:
                out.append(
                    (
                        key,
                        f"{size:g} m: expected the black square's side in metres, "
                        f"{lo * 1000:g} mm to {hi:g} m (a 5 cm marker is 0.05)",
                    )
                )
        return out

    def name_of(self, marker_id: int) -> str:
        """The marker's frame name: ``marker_m1`` for a listed id, ``marker_<id>`` otherwise."""
        for role, listed in self.ids.items():
            if listed == marker_id:
                return f"marker_{role}"
        return f"marker_{marker_id}"

    def size_of(self, marker_id: int) -> float:
        """The side (m) of the marker with this id."""
        for role, listed in self.ids.items():
            if listed == marker_id:
                return self.role_size(role)
        return self.size_m

    def role_size(self, role: str) -> float:
        """The side (m) of the marker of a role (``m1``, ``m2``, ``m3``)."""
        return self.sizes_m.get(role, self.size_m)

    def to_dict(self) -> dict[str, Any]:
        """The markers file's content."""
        return {
            "dictionary": self.dictionary,
            "size_m": self.size_m,
            "ids": dict(self.ids),
            "sizes_m": dict(self.sizes_m),
        }

    @classmethod
    def from_dict(cls, data: Any, *, where: str = "markers") -> MarkerConfig:
        """Markers from a mapping (a markers file, or a scene file's ``markers``); anything
        wrong is an :class:`InputError` naming ``where`` and the key."""
        return _build(cls(), data, where)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> MarkerConfig:
        """Read a markers file (YAML), or a scene file's ``markers`` section: a file whose
        keys are the scene's parts (or that ``piflog scene`` wrote) is read as a whole scene,
        checked as ``--scene`` checks it, and its markers returned."""
        p = Path(path)
        text = _read_text(p, "markers file")
        data = yaml_document(
            text, f"markers file {p}", _expected(MARKERS_FILE, "dictionary, size_m, ids, sizes_m")
        )
        if _is_scene(data, text):
            if isinstance(data, dict) and "markers" not in data:
                raise InputError(
                    f"scene file {p}: has no markers section; expected markers: {{dictionary, "
                    "size_m, ids, sizes_m} (piflog scene --markers -o FILE writes a markers file)"
                )
            return SceneConfig.from_text(text, where=f"scene file {p}").markers
        where = f"markers file {p}"
        _check_complete(data, text, where, MARKERS_FILE, [f.name for f in fields(cls)])
        return cls.from_dict(data, where=where)

    def to_yaml(self) -> str:
        """The markers file's text: every key with its source as a comment, between the
        first line and the end line that say piflog wrote it (so a cut file is told apart)."""
        lines = [
            f"{MARKERS_FILE.header} the ArUco markers M1 (gripper), M2 (crate top) and M3",
            "# (crate side) for `piflog record real --markers FILE`; sizes are the black square's",
            "# side in metres. `piflog scene --markers -o FILE` writes the scene's.",
            *_value_lines(self, ""),
            MARKERS_FILE.end,
        ]
        return "\n".join(lines) + "\n"

    def write(self, path: str | os.PathLike[str]) -> Path:
        """Write the markers file; an existing file is never overwritten."""
        return _write_new(Path(path), self.to_yaml())


def _unknown_role(role: str) -> str:
    close = difflib.get_close_matches(role, list(MARKER_ROLES), n=1, cutoff=0.3)
    hint = f" (did you mean {close[0]}?)" if close else ""
    roles = ", ".join(f"{k} ({v})" for k, v in MARKER_ROLES.items())
    return f"unknown marker role{hint}; expected {roles}"


def role_problem(role: str) -> str | None:
    """None for a marker role piflog knows (m1, m2, m3), else what is wrong with it (with a
    did-you-mean): for whatever takes a role besides the markers file."""
    return None if role in MARKER_ROLES else _unknown_role(role)


@dataclass(frozen=True)
class CameraConfig:
    """The scene camera: a pinhole in front of the crate (-y side), looking down at the target
    hole corner at ~50 deg so that M1, M2 and M3 are all in view."""

    width_px: int = _p(640, "a VGA camera")
    height_px: int = _p(480, "a VGA camera")
    fov_y_deg: float = _p(50.0, "vertical field of view of a typical webcam")
    eye_mm: tuple[float, float, float] = _p(
        (320.0, -580.0, 480.0), "where the camera stands, crate frame"
    )
    target_mm: tuple[float, float, float] = _p(
        (170.0, -120.0, 230.0), "the point it looks at, crate frame"
    )
    near_m: float = _p(0.05, "near clipping plane")
    far_m: float = _p(3.0, "far clipping plane")

    @property
    def focal_px(self) -> float:
        return (self.height_px / 2) / math.tan(math.radians(self.fov_y_deg) / 2)

    def problems(self) -> list[tuple[str, str]]:
        out: list[tuple[str, str]] = []
        if self.width_px < 16 or self.height_px < 16:
            out.append(("width_px", "expected an image of at least 16 x 16 pixels"))
        if not 1 <= self.fov_y_deg <= 170:
            out.append(("fov_y_deg", f"{self.fov_y_deg:g}: expected 1..170 degrees"))
        if not 0 < self.near_m < self.far_m:
            out.append(("near_m", "expected 0 < near_m < far_m"))
        if self.eye_mm == self.target_mm:
            out.append(("target_mm", "the camera must look at a point other than its own"))
        return out


@dataclass(frozen=True)
class SceneConfig:
    """A whole scene: what ``piflog scene`` writes and ``--scene`` reads, and what a sim
    session records."""

    geometry: SceneGeometry = field(default_factory=SceneGeometry)
    drive: DriveConfig = field(default_factory=DriveConfig)
    noise: NoiseModel = field(default_factory=NoiseModel)
    #: the scene's M3 is a 6 cm marker (the side marker that measures crate displacement)
    markers: MarkerConfig = field(default_factory=lambda: MarkerConfig(sizes_m={"m3": 0.06}))
    camera: CameraConfig = field(default_factory=CameraConfig)

    def to_dict(self) -> dict[str, Any]:
        return {part.name: asdict(getattr(self, part.name)) for part in fields(self)}

    @classmethod
    def from_dict(cls, data: Any, *, where: str = "scene") -> SceneConfig:
        """A scene from a mapping of its parts (each optional: defaults fill in); every
        mistake is an :class:`InputError` naming ``where`` and the key."""
        if data is None:
            data = {}
        if not isinstance(data, dict):
            raise InputError(f"{where}: expected a mapping with {_names(cls)}")
        _check_keys(data, [f.name for f in fields(cls)], where, "")
        defaults = cls()
        parts = {
            f.name: _build(getattr(defaults, f.name), data.get(f.name), where, f"{f.name}.")
            for f in fields(cls)
        }
        return cls(**parts)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SceneConfig:
        """Read a scene file (YAML). An empty file is an error (not the defaults), and so is
        one that ``piflog scene`` wrote but that stops before its end line with keys
        missing (a cut file), naming them."""
        p = Path(path)
        return cls.from_text(_read_text(p, "scene file"), where=f"scene file {p}")

    @classmethod
    def from_text(cls, text: str, *, where: str = "scene") -> SceneConfig:
        """A scene from a scene file's text (:meth:`load`; ``where`` names it in errors)."""
        data = yaml_document(text, where, _expected(SCENE_FILE, f"a scene: {_names(cls)}"))
        expected = [f"{part}.{key}" for part, keys in cls().to_dict().items() for key in keys]
        _check_complete(data, text, where, SCENE_FILE, expected)
        return cls.from_dict(data, where=where)

    def to_yaml(
        self, *, header: Sequence[str] = (), comments: Mapping[str, str] | None = None
    ) -> str:
        """The scene file's text: every part and number, each with its source as a comment
        (``comments[part.key]`` instead, where given), between the first line and the end
        line that say piflog wrote it; ``header``: comment lines after the first line."""
        lines = [
            f"{SCENE_FILE.header} a Peg-in-Hole setup (piflog scene -o FILE writes the defaults).",
            *(f"# {line}".rstrip() for line in header),
            "# Units are in the key names (mm, deg, kg, N, s, px, m). Edit, then run",
            "# `piflog record sim --scene FILE`. Keys left out keep their defaults.",
        ]
        for part in fields(self):
            value = getattr(self, part.name)
            lines += ["", f"{part.name}:  # {_first_line(type(value).__doc__)}"]
            lines += _value_lines(value, "  ", comments, f"{part.name}.")
        lines += ["", SCENE_FILE.end]
        return "\n".join(lines) + "\n"

    def write(
        self,
        path: str | os.PathLike[str],
        *,
        header: Sequence[str] = (),
        comments: Mapping[str, str] | None = None,
    ) -> Path:
        """Write the scene file (:meth:`to_yaml`); an existing file is never overwritten."""
        return _write_new(Path(path), self.to_yaml(header=header, comments=comments))

    def numeric_keys(self) -> list[str]:
        """Every ``part.key`` whose value is a number (not a flag): what a fit may vary."""
        return [
            f"{part.name}.{f.name}"
            for part in fields(self)
            for f in fields(getattr(self, part.name))
            if isinstance(getattr(getattr(self, part.name), f.name), int | float)
            and not isinstance(getattr(getattr(self, part.name), f.name), bool)
        ]

    def value(self, key: str) -> Any:
        """The value of ``part.key``; an unknown key is an :class:`InputError` with the
        nearest known one."""
        part, _, name = key.partition(".")
        data = self.to_dict()
        if part not in data or name not in data[part]:
            known = [f"{p}.{k}" for p in data for k in data[p]]
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise InputError(f"scene key {key}: unknown{hint}; expected part.key, e.g. {known[0]}")
        return data[part][name]

    def with_values(self, values: Mapping[str, Any], *, where: str = "scene") -> SceneConfig:
        """This scene with ``part.key`` values replaced, validated as a scene file is."""
        data = self.to_dict()
        for key, value in values.items():
            self.value(key)  # an unknown key is named
            part, _, name = key.partition(".")
            data[part][name] = value
        return SceneConfig.from_dict(data, where=where)

    def differences(self, other: SceneConfig) -> list[str]:
        """``part.key: mine -> theirs`` for every value that differs, in file order."""
        mine, theirs = self.to_dict(), other.to_dict()
        return [
            f"{part}.{key}: {mine[part][key]!r} -> {theirs[part][key]!r}"
            for part in mine
            for key in mine[part]
            if mine[part][key] != theirs[part][key]
        ]


# --------------------------------------------------------------------------- validation


def _names(cls: type) -> str:
    return ", ".join(f.name for f in fields(cls))


def _first_line(doc: str | None) -> str:
    return (doc or "").strip().split("\n\n")[0].replace("\n", " ").replace("    ", " ")


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return list(value)
    return value


def _check_keys(data: dict[Any, Any], valid: list[str], where: str, prefix: str) -> None:
    for key in data:
        if key not in valid:
            close = difflib.get_close_matches(str(key), valid, n=1, cutoff=0.5)
            hint = f" (did you mean {prefix}{close[0]}?)" if close else ""
            raise InputError(
                f"{where}: {prefix}{key}: unknown key{hint}; expected one of {', '.join(valid)}"
            )


def _build(base: _Built, data: Any, where: str, prefix: str = "") -> _Built:
    """``base`` (a dataclass instance: the defaults) with the values of a mapping, checking
    keys, types and ``problems()``."""
    cls = type(base)
    label = prefix.rstrip(".") or "the file"
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise InputError(
            f"{where}: {label}: expected a mapping of {_names(cls)}, got {type(data).__name__}"
        )
    hints = typing.get_type_hints(cls)
    _check_keys(data, [f.name for f in fields(cls)], where, prefix)
    values = {
        key: _typed(value, hints[key], where, f"{prefix}{key}") for key, value in data.items()
    }
    try:
        built = replace(base, **values)
    except (TypeError, ValueError) as exc:  # a dataclass's own check
        raise InputError(f"{where}: {label}: {exc}") from None
    check = getattr(built, "problems", None)
    for key, problem in check() if check is not None else ():
        raise InputError(f"{where}: {prefix}{key}: {problem}")
    return built


def _typed(value: Any, hint: Any, where: str, key: str) -> Any:
    """``value`` as the type ``hint`` says (int, float, str, Literal, tuple of floats, dict),
    or an InputError that names the key, the value and what was expected."""

    def wrong(expected: str) -> InputError:
        return InputError(f"{where}: {key}: {value!r} is not {expected}")

    origin = get_origin(hint)
    if hint in (bool, int, float, str):
        expected = _scalar_problem(value, hint)
        if expected is not None:
            raise wrong(expected)
        return float(value) if hint is float else value
    if origin is Literal:
        choices = get_args(hint)
        if value not in choices:
            raise wrong(" or ".join(repr(c) for c in choices))
        return value
    if origin is tuple:
        items = get_args(hint)
        if not isinstance(value, list | tuple) or len(value) != len(items):
            raise wrong(f"a list of {len(items)} numbers")
        return tuple(
            _typed(v, t, where, f"{key}[{i}]")
            for i, (v, t) in enumerate(zip(value, items, strict=True))
        )
    if origin is dict:
        key_type, value_type = get_args(hint)
        if not isinstance(value, dict):
            raise wrong("a mapping")
        return {
            _typed(k, key_type, where, f"{key} key"): _typed(v, value_type, where, f"{key}.{k}")
            for k, v in value.items()
        }
    if isinstance(hint, types.UnionType):  # pragma: no cover - no such field today
        raise TypeError(f"scene: no rule for the type of {key}")
    raise TypeError(f"scene: no rule for the type {hint!r} of {key}")  # pragma: no cover


def _scalar_problem(value: Any, hint: type) -> str | None:
    """What a bool, int, float or str field expects, when ``value`` is not one (None: it is;
    true and false are no numbers)."""
    if hint is bool:
        return None if isinstance(value, bool) else "true or false"
    if hint is str:
        return None if isinstance(value, str) else "text"
    number = (int, float) if hint is float else int
    if isinstance(value, bool) or not isinstance(value, number):
        return "an integer" if hint is int else "a number"
    if hint is float and not math.isfinite(value):
        return "a finite number"
    return None


@dataclass(frozen=True)
class _FileKind:
    """The first and the last line piflog writes into one kind of its YAML files."""

    header: str
    end: str
    what: str  # "scene", "markers"
    writer: str  # the command that writes one


SCENE_FILE = _FileKind(
    "# piflog scene:", "# end of the piflog scene file", "scene", "piflog scene -o FILE"
)
MARKERS_FILE = _FileKind(
    "# piflog markers:",
    "# end of the piflog markers file",
    "markers",
    "piflog scene --markers -o FILE",
)


def _value_lines(
    value: Any, indent: str, comments: Mapping[str, str] | None = None, prefix: str = ""
) -> list[str]:
    """``key: value  # source`` for every field of a dataclass instance, in flow style
    (``comments[prefix + key]`` instead of the source, where given)."""
    import yaml  # here: reading a recording's scene needs no YAML (a tenth of info's start)

    lines = []
    for f in fields(value):
        text = yaml.safe_dump(
            {f.name: _plain(getattr(value, f.name))},
            default_flow_style=True,
            width=1000,
        ).strip()
        text = text[1:-1] if text.startswith("{") else text
        source = (comments or {}).get(prefix + f.name) or f.metadata.get("source", "")
        lines.append(f"{indent}{text}" + (f"  # {source}" if source else ""))
    return lines


def _is_scene(data: Any, text: str) -> bool:
    """Whether a YAML document given as a markers file is a scene file: ``piflog scene``
    wrote it, or its keys are the scene's parts (and none a markers key)."""
    if _first_line_of(text).startswith(SCENE_FILE.header):
        return True
    if not isinstance(data, dict) or not data:
        return False
    parts = {f.name for f in fields(SceneConfig)}
    marker_keys = {f.name for f in fields(MarkerConfig)}
    keys = {str(k) for k in data}
    return bool(keys & parts) and not keys & marker_keys


def _first_line_of(text: str) -> str:
    return next((line.strip() for line in text.splitlines() if line.strip()), "")


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_text("utf-8")
    except FileNotFoundError:
        raise InputError(f"{what} {path}: not found") from None
    except IsADirectoryError:
        raise InputError(f"{what} {path}: is a folder, expected a YAML file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{what} {path}: not readable ({type(exc).__name__})") from None


def yaml_document(text: str, where: str, expected: str = "YAML settings") -> Any:
    """The YAML document in ``text``; an :class:`InputError` naming ``where`` for an empty
    one (or only comments: the defaults are never taken from a file that holds nothing) and
    for a YAML error, with the line that is broken and why (:func:`yaml_problem`).
    ``expected``: what the file should hold, for the message."""
    import yaml

    if not text.strip():
        raise InputError(f"{where}: empty; expected {expected}")
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"{where}: not valid YAML {yaml_problem(exc, text)}") from None
    if data is None:
        raise InputError(f"{where}: holds only comments; expected {expected}")
    return data


def _expected(kind: _FileKind, keys: str) -> str:
    return f"{keys} ({kind.writer} writes one; '{{}}' is the defaults)"


#: PyYAML's words for what it met, in plain ones.
_YAML_REASONS = {
    "mapping values are not allowed here": "a ':' where no key can start (check the "
    "indentation, or quote a value that holds ': ')",
    "could not find expected ':'": "a key without its ':'",
    "found character '\\t' that cannot start any token": "a tab; YAML indents with spaces only",
}
#: An unclosed bracket or quote: PyYAML notices only where the next thing fails to fit (the
#: next line, or the end of the file), so the line named is the one that opened it.
_UNCLOSED = {
    "while parsing a flow sequence": "this '[' is never closed",
    "while parsing a flow mapping": "this '{' is never closed",
    "while scanning a quoted scalar": "this quote is never closed",
}


def yaml_problem(exc: yaml.YAMLError, text: str) -> str:
    """``at line N ('the line'): why`` for a YAML error in ``text`` (1-based lines): the
    line that is broken, which is not always the one PyYAML stopped at."""
    problem_mark = getattr(exc, "problem_mark", None)
    if problem_mark is None:  # a reader error: a character YAML does not allow
        reason = getattr(exc, "reason", None) or str(exc).splitlines()[0]
        position = getattr(exc, "position", None)
        if isinstance(position, int):
            return f"at line {text.count(chr(10), 0, position) + 1}: {reason}"
        return f"({reason})"
    lines = text.splitlines()
    problem = str(getattr(exc, "problem", "") or "").strip()
    context = str(getattr(exc, "context", "") or "").strip()
    context_mark = getattr(exc, "context_mark", None)
    line = problem_mark.line
    stopped = f"line {problem_mark.line + 1}, column {problem_mark.column + 1}"
    if context in _UNCLOSED and context_mark is not None:
        line = context_mark.line
        met = problem.replace("'<stream end>'", "the end of the file")
        met = met.replace("unexpected end of stream", "the end of the file")
        reason = f"{_UNCLOSED[context]} ({met}, at {stopped})"
    else:
        reason = _YAML_REASONS.get(problem, problem or context)
        if problem.startswith("expected <block end>"):
            reason = (
                "this line does not fit the indentation of the lines above it (expected "
                f"another 'key: value' at their indentation; {problem})"
            )
        if problem == "mapping values are not allowed here":
            before = _previous_line(lines, line)
            if before is not None and ":" not in lines[before] and not _is_item(lines[before]):
                line = before  # 'key value' without its ':' runs on into the next line
                reason = f"a key without its ':' (line {problem_mark.line + 1} continues it)"
    shown = lines[line].strip() if 0 <= line < len(lines) else ""
    if len(shown) > 60:
        shown = shown[:57] + "..."
    return f"at line {line + 1}" + (f" ({shown!r})" if shown else "") + f": {reason}"


def _previous_line(lines: list[str], line: int) -> int | None:
    """The last line before ``line`` that holds more than a comment."""
    for i in range(min(line, len(lines)) - 1, -1, -1):
        if lines[i].strip() and not lines[i].lstrip().startswith("#"):
            return i
    return None


def _is_item(line: str) -> bool:
    return line.lstrip().startswith("- ") or line.strip() == "-"


def _check_complete(data: Any, text: str, where: str, kind: _FileKind, expected: list[str]) -> None:
    """A file piflog wrote (its first line) that stops before its end line, with keys
    missing, was cut short: an error naming the missing keys and the last line. (Keys left
    out of a file with its end line, or of a file piflog did not write, keep their
    defaults; a file from before the end line was written passes while no key is missing.)"""
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines or not lines[0].strip().startswith(kind.header):
        return
    if lines[-1].strip() == kind.end:
        return
    present: set[str] = set()
    if isinstance(data, dict):
        for key, value in data.items():
            present.add(str(key))
            if isinstance(value, dict):
                present.update(f"{key}.{sub}" for sub in value)
    missing = [key for key in expected if key not in present]
    if not missing:
        return
    shown = ", ".join(missing[:4]) + (f" and {len(missing) - 4} more" if len(missing) > 4 else "")
    last = lines[-1].strip()
    last = last[:57] + "..." if len(last) > 60 else last
    raise InputError(
        f"{where}: cut short: it ends at line {len(text.splitlines())} ({last!r}) without the "
        f"end line '{kind.end}' that {kind.writer} writes; missing: {shown}"
    )


def _write_new(path: Path, text: str) -> Path:
    """Write a new file; refuse an existing one (piflog never overwrites)."""
    if not path.parent.is_dir():
        raise InputError(f"{path}: folder {path.parent} does not exist")
    try:
        with open(path, "x", encoding="utf-8") as f:
            f.write(text)
    except FileExistsError:
        raise RecordingExistsError(
            f"{path}: already exists; piflog never overwrites it (choose another name)"
        ) from None
    return path
