"""The experiment's vocabulary: action parameters, the search grid, the noise model, outcomes.

Every number here is from the paper, *Applying Peg-in-Hole Actions with a Service Robot*, unless
it says otherwise. Units are named in field names: ``x_mm`` is millimetres, ``phi_deg`` degrees,
``force_n`` newtons.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from decimal import Decimal, InvalidOperation
from enum import IntEnum
from typing import Any, Literal

import numpy as np

from piflog.errors import InputError

Axis = Literal["x", "y", "z"]
AXES: tuple[Axis, Axis, Axis] = ("x", "y", "z")

#: The allowed maximum contact force between the bottle and the crate (paper, section 3.4).
FORCE_LIMIT_N = 150.0

#: d of a success from its highest filtered bottle-crate contact force (N): below the first
#: -> 5 (no contact force), below the second -> 4 (small), below the third -> 3 (medium), else
#: 2 (big). The simulator's verdict and the label suggested from a real wrench both use these.
D_THRESHOLDS_N = (1.0, 10.0, 40.0)


# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True, order=True)
class ActionParams:
    """One parameter set of the Peg-in-Hole action (paper, section 3.2).

    ``x_mm``: signed lateral offset between the hole axis and the centre of the bottle bottom
    when the bottle first touches the hole edge. ``phi_deg``: tilt of the bottle axis from the
    hole axis at the start of the action. Signs are drawn in ``docs/ARCHITECTURE.md``.
    """

    x_mm: float
    phi_deg: float

    def __str__(self) -> str:
        return f"x={_fmt(self.x_mm)},phi={_fmt(self.phi_deg)}"

    @classmethod
    def parse(cls, text: str) -> ActionParams:
        """Parse the one syntax piflog uses for a parameter set: ``x=3.5,phi=5`` (mm, deg)."""
        values = _parse_assignments(text, what="parameter set", example="x=3.5,phi=5")
        try:
            return cls(x_mm=float(values["x"]), phi_deg=float(values["phi"]))
        except ValueError:
            raise InputError(
                f"parameter set {text!r}: x and phi must be numbers, e.g. x=3.5,phi=5"
            ) from None


def _fmt(value: float) -> str:
    """Shortest decimal text of a value: 5.0 -> '5', 3.5 -> '3.5'."""
    return f"{value:g}" if abs(value) < 1e6 else repr(value)


def _parse_assignments(text: str, *, what: str, example: str) -> dict[str, str]:
    parts = [p.strip() for p in text.split(",") if p.strip()]
    values: dict[str, str] = {}
    for part in parts:
        key, sep, value = part.partition("=")
        key = key.strip().lower()
        if not sep or key not in ("x", "phi") or key in values or not value.strip():
            raise InputError(f"{what} {text!r}: expected x=...,phi=... (e.g. {example})")
        values[key] = value.strip()
    if set(values) != {"x", "phi"}:
        raise InputError(f"{what} {text!r}: expected both x and phi (e.g. {example})")
    return values


# --------------------------------------------------------------------------- the grid


def _axis_values(text: str, *, axis: str, spec: str) -> tuple[float, ...]:
    """One axis of a grid spec: ``START:STOP:STEP``, one value, or ``a|b|c``."""

    def number(token: str) -> Decimal:
        try:
            value = Decimal(token.strip())
        except InvalidOperation:
            raise InputError(
                f"grid spec {spec!r}: {axis} has {token.strip()!r}, expected a number"
            ) from None
        if not value.is_finite():
            raise InputError(f"grid spec {spec!r}: {axis} has {token.strip()!r}, not finite")
        return value

    if ":" in text:
        pieces = text.split(":")
        if len(pieces) != 3:
            raise InputError(f"grid spec {spec!r}: {axis} range must be START:STOP:STEP")
        start, stop, step = (number(p) for p in pieces)
        if step <= 0:
            raise InputError(f"grid spec {spec!r}: {axis} step must be > 0")
        if stop < start:
            raise InputError(f"grid spec {spec!r}: {axis} range must have START <= STOP")
        count = int((stop - start) / step) + 1  # exact: Decimal arithmetic
        if count > 10_000:
            raise InputError(f"grid spec {spec!r}: {axis} has {count} values, at most 10000")
        return tuple(float(start + i * step) for i in range(count))
    values = tuple(float(number(v)) for v in text.split("|"))
    if len(set(values)) != len(values):
        raise InputError(f"grid spec {spec!r}: {axis} lists a value twice")
    return tuple(sorted(values))


@dataclass(frozen=True)
class Grid:
    """The search grid: every combination of ``x_mm`` and ``phi_deg`` values."""

    x_mm: tuple[float, ...]
    phi_deg: tuple[float, ...]

    @classmethod
    def paper(cls) -> Grid:
        """The paper's grid: x = -30..30 mm step 5 (13), phi = -44..44 deg step 2 (45).

        The paper states phi in [-45, 45] deg with step 2 and 2925 = 13 x 45 x 5 trials; only
        -44..44 gives 45 values on a 2-degree step, so that is what it must have used.
        """
        return cls.parse("x=-30:30:5,phi=-44:44:2")

    @classmethod
    def coarse(cls) -> Grid:
        """A quick grid: x step 10 mm (7 values), phi step 8 deg (12 values)."""
        return cls.parse("x=-30:30:10,phi=-44:44:8")

    @classmethod
    def parse(cls, spec: str) -> Grid:
        """``paper``, ``coarse``, or ``x=AXIS,phi=AXIS`` with AXIS ``START:STOP:STEP``, ``v`` or
        ``a|b|c`` (mm and deg). A range includes STOP when a step lands on it, never past it."""
        name = spec.strip().lower()
        if name == "paper":
            return cls.paper()
        if name == "coarse":
            return cls.coarse()
        values = _parse_assignments(spec, what="grid spec", example="x=-30:30:5,phi=-44:44:2")
        return cls(
            x_mm=_axis_values(values["x"], axis="x", spec=spec),
            phi_deg=_axis_values(values["phi"], axis="phi", spec=spec),
        )

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.x_mm), len(self.phi_deg))

    def __len__(self) -> int:
        return len(self.x_mm) * len(self.phi_deg)

    def cells(self) -> list[ActionParams]:
        """All cells, x-major (every phi of the first x, then the next x)."""
        return [ActionParams(x, phi) for x in self.x_mm for phi in self.phi_deg]

    def cell(self, params: ActionParams) -> tuple[int, int] | None:
        """(x index, phi index) of the grid's cell at ``params``, None when it is no cell of
        the grid: the values equal to the thousandth (of a mm, of a degree), as
        :func:`trial_seed` keys a cell. The flat x-major index (:meth:`cells`) is
        ``a * len(phi_deg) + b``."""
        a = _position(self.x_mm, params.x_mm)
        b = _position(self.phi_deg, params.phi_deg)
        return None if a is None or b is None else (a, b)

    def to_dict(self) -> dict[str, list[float]]:
        return {"x_mm": list(self.x_mm), "phi_deg": list(self.phi_deg)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Grid:
        return cls(x_mm=tuple(data["x_mm"]), phi_deg=tuple(data["phi_deg"]))


def _position(axis: tuple[float, ...], value: float) -> int | None:
    """The index of ``value`` on a grid axis (to the thousandth), else None."""
    key = round(value * 1000)
    return next((i for i, v in enumerate(axis) if round(v * 1000) == key), None)


# --------------------------------------------------------------------------- noise


@dataclass(frozen=True)
class BodyPerturbation:
    """The pose error applied to one body in one trial (paper, section 3.3).

    A translation of ``pos_mm`` along one axis and a rotation of ``rot_deg`` about one axis,
    both axes of the body's own frame.
    """

    pos_axis: Axis = "x"
    pos_mm: float = 0.0
    rot_axis: Axis = "x"
    rot_deg: float = 0.0


@dataclass(frozen=True)
class Perturbation:
    crate: BodyPerturbation = field(default_factory=BodyPerturbation)
    bottle: BodyPerturbation = field(default_factory=BodyPerturbation)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {"crate": asdict(self.crate), "bottle": asdict(self.bottle)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Perturbation:
        return cls(
            crate=BodyPerturbation(**data["crate"]), bottle=BodyPerturbation(**data["bottle"])
        )


def trial_seed(session_seed: int, params: ActionParams, rep: int) -> int:
    """The noise seed of one trial, derived from (session seed, cell, repetition) only, so that
    results never depend on the number of workers or the order the trials run in.

    The cell enters by value (to the micrometre / micro-degree), so the same cell of two grids
    gets the same noise for the same session seed.
    """
    key = [
        int(session_seed) & 0xFFFFFFFF,
        round(params.x_mm * 1000) & 0xFFFFFFFF,
        round(params.phi_deg * 1000) & 0xFFFFFFFF,
        int(rep) & 0xFFFFFFFF,
    ]
    return int(np.random.SeedSequence(key).generate_state(1, dtype=np.uint32)[0])


# --------------------------------------------------------------------------- outcomes


class OutcomeLabel(IntEnum):
    """The outcome label d of the paper's real-robot verification (section 4.2)."""

    FELL = 0
    FAILURE = 1
    SUCCESS_BIG_FORCE = 2
    SUCCESS_MEDIUM_FORCE = 3
    SUCCESS_SMALL_FORCE = 4
    SUCCESS_NO_FORCE = 5

    @property
    def meaning(self) -> str:
        return _LABEL_MEANINGS[self]

    @property
    def is_success(self) -> bool:
        return self >= OutcomeLabel.SUCCESS_BIG_FORCE

    @classmethod
    def parse(cls, value: object, *, what: str = "label d") -> OutcomeLabel:
        """A label from user input; anything but an integer 0..5 is an :class:`InputError`."""
        text = str(value).strip()
        if not re.fullmatch(r"[0-5]", text):
            raise InputError(f"{what} {text!r}: expected an integer 0..5")
        return cls(int(text))


def label_for(success: bool, max_contact_force_n: float, *, gripped: bool = True) -> OutcomeLabel:
    """The outcome label d of a trial from its verdict and its highest contact force, with the
    thresholds :data:`D_THRESHOLDS_N`: 0 when the grip was lost, 1 for a failure, 2..5 for a
    success by force (big, medium, small, none)."""
    if not gripped:
        return OutcomeLabel.FELL
    if not success:
        return OutcomeLabel.FAILURE
    small, medium, big = D_THRESHOLDS_N
    if max_contact_force_n < small:
        return OutcomeLabel.SUCCESS_NO_FORCE
    if max_contact_force_n < medium:
        return OutcomeLabel.SUCCESS_SMALL_FORCE
    if max_contact_force_n < big:
        return OutcomeLabel.SUCCESS_MEDIUM_FORCE
    return OutcomeLabel.SUCCESS_BIG_FORCE


_LABEL_MEANINGS = {
    OutcomeLabel.FELL: "bottle fell from the gripper",
    OutcomeLabel.FAILURE: "failure, with contact force",
    OutcomeLabel.SUCCESS_BIG_FORCE: "success, with big contact force",
    OutcomeLabel.SUCCESS_MEDIUM_FORCE: "success, with medium contact force",
    OutcomeLabel.SUCCESS_SMALL_FORCE: "success, with small contact force",
    OutcomeLabel.SUCCESS_NO_FORCE: "success, with no contact force",
}


@dataclass(frozen=True)
class TrialOutcome:
    """What a trial ended with.

    ``success`` and ``d`` are None for a real trial recorded without a verdict (labelled later
    with ``piflog label``).

    ``max_contact_force_n`` is the highest (filtered) total contact force between the bottle
    and the crate, the paper's force (section 3.4): the vector sum of the forces on the target
    hole's walls and on the rest of the crate, so a bottle pressing on the deck beside the hole
    counts. ``max_hole_force_n`` and ``max_crate_force_n`` are the two parts' own peaks. Crate
    displacement peaks are filled in when they are known (sim ground truth or marker M3). A
    real trial with a measured wrench fills ``max_contact_force_n`` with its filtered |F| peak
    and ``d_suggested`` with the d :func:`label_for` gives that peak if the trial succeeded
    (what the operator was offered; ``d`` is what they chose).
    """

    success: bool | None
    d: OutcomeLabel | None
    max_hole_force_n: float | None = None
    max_crate_force_n: float | None = None
    max_contact_force_n: float | None = None
    crate_disp_mm: float | None = None
    crate_rot_deg: float | None = None
    reason: str = ""
    d_suggested: OutcomeLabel | None = None

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["d"] = None if self.d is None else int(self.d)
        if self.d_suggested is None:  # only real trials with a wrench have one
            del out["d_suggested"]
        else:
            out["d_suggested"] = int(self.d_suggested)
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrialOutcome:
        return cls(
            success=None if data.get("success") is None else bool(data["success"]),
            d=None if data.get("d") is None else OutcomeLabel(int(data["d"])),
            max_hole_force_n=data.get("max_hole_force_n"),
            max_crate_force_n=data.get("max_crate_force_n"),
            max_contact_force_n=data.get("max_contact_force_n"),
            crate_disp_mm=data.get("crate_disp_mm"),
            crate_rot_deg=data.get("crate_rot_deg"),
            reason=data.get("reason", ""),
            d_suggested=(
                None if data.get("d_suggested") is None else OutcomeLabel(int(data["d_suggested"]))
            ),
        )


# --------------------------------------------------------------------------- geometry


@dataclass(frozen=True)
class Pose:
    """A rigid transform: ``position_m`` (metres) and ``quaternion_xyzw`` (unit, x, y, z, w)."""

    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class CameraIntrinsics:
    """A pinhole camera: image size, 3x3 matrix K (row-major) and distortion coefficients.

    ``distortion_model`` is ROS's name (``plumb_bob`` = OpenCV's k1, k2, p1, p2, k3).
    """

    width: int
    height: int
    k: tuple[float, ...]
    d: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    distortion_model: str = "plumb_bob"
    frame_id: str = "camera"

    @property
    def matrix(self) -> np.ndarray:
        return np.asarray(self.k, dtype=float).reshape(3, 3)

    @property
    def distortion(self) -> np.ndarray:
        return np.asarray(self.d, dtype=float)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CameraIntrinsics:
        return cls(
            width=int(data["width"]),
            height=int(data["height"]),
            k=tuple(float(v) for v in data["k"]),
            d=tuple(float(v) for v in data.get("d", ())),
            distortion_model=str(data.get("distortion_model", "plumb_bob")),
            frame_id=str(data.get("frame_id", "camera")),
        )
