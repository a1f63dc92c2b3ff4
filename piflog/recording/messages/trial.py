"""The records of a trial's table: its start (and path), its phases, its outcome, and an
operator's label."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, ClassVar, cast

from piflog.model import BodyPerturbation, Perturbation, TrialOutcome
from piflog.recording import channels as ch
from piflog.recording.channels import Channel, JsonObject
from piflog.recording.messages.codec import (
    _bool,
    _int,
    _number,
    _numbers,
    _object,
    _opt_bool,
    _opt_int,
    _opt_number,
    _Record,
    _require,
    _str,
    _wrong,
    plain_json,
)


@dataclass(frozen=True, kw_only=True)
class PathPoint:
    """A planned waypoint of a trial's action, in the hole frame (``TrialStart.path``)."""

    phase: str
    position_m: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float]

    def to_json(self) -> JsonObject:
        return {
            "phase": self.phase,
            "position_m": list(self.position_m),
            "quaternion_xyzw": list(self.quaternion_xyzw),
        }

    @classmethod
    def from_json(cls, value: Any, what: str) -> PathPoint:
        data = _object(value, what)
        _require(data, ("phase", "position_m", "quaternion_xyzw"), what)
        position = _numbers(data["position_m"], "path position_m", what, 3)
        quaternion = _numbers(data["quaternion_xyzw"], "path quaternion_xyzw", what, 4)
        return cls(
            phase=_str(data, "phase", what),
            position_m=cast("tuple[float, float, float]", position),
            quaternion_xyzw=cast("tuple[float, float, float, float]", quaternion),
        )


_BODY_FIELDS = ("pos_axis", "pos_mm", "rot_axis", "rot_deg")


def _body(value: Any, body: str, what: str) -> BodyPerturbation:
    data = _object(value, what)
    _require(data, _BODY_FIELDS, what)
    pos_axis, rot_axis = data["pos_axis"], data["rot_axis"]
    for name, axis in (("pos_axis", pos_axis), ("rot_axis", rot_axis)):
        if axis not in ("x", "y", "z"):
            raise _wrong(f"perturbation.{body}.{name}", axis, "x, y or z", what)
    return BodyPerturbation(
        pos_axis=pos_axis,
        pos_mm=_number(data, "pos_mm", what),
        rot_axis=rot_axis,
        rot_deg=_number(data, "rot_deg", what),
    )


@dataclass(frozen=True, kw_only=True)
class TrialStartRecord(_Record):
    """``/piflog/trial/start``: a trial's parameters, seed and perturbation
    (``piflog.TrialStart``)."""

    CHANNEL: ClassVar[Channel] = ch.TRIAL_START

    trial: int
    key: str
    x_mm: float
    phi_deg: float
    rep: int
    seed: int | None = None
    blind: bool
    perturbation: Perturbation | None = None
    path: tuple[PathPoint, ...] | None = None
    start_ns: int

    def to_json(self) -> JsonObject:
        return {
            "trial": self.trial,
            "key": self.key,
            "x_mm": self.x_mm,
            "phi_deg": self.phi_deg,
            "rep": self.rep,
            "seed": self.seed,
            "blind": self.blind,
            "perturbation": None if self.perturbation is None else self.perturbation.to_dict(),
            "path": None if self.path is None else [p.to_json() for p in self.path],
            "start_ns": self.start_ns,
        }

    @classmethod
    def from_json(cls, data: JsonObject) -> TrialStartRecord:
        what = cls.CHANNEL.topic
        _require(data, ("trial", "key", "x_mm", "phi_deg", "rep", "blind", "start_ns"), what)
        noise, path = data.get("perturbation"), data.get("path")
        perturbation = None
        if noise is not None:
            noise = _object(noise, what)
            _require(noise, ("crate", "bottle"), what)
            perturbation = Perturbation(
                crate=_body(noise["crate"], "crate", what),
                bottle=_body(noise["bottle"], "bottle", what),
            )
        if path is not None and type(path) is not list:
            raise _wrong("path", path, "a list or null", what)
        return cls(
            trial=_int(data, "trial", what),
            key=_str(data, "key", what),
            x_mm=_number(data, "x_mm", what),
            phi_deg=_number(data, "phi_deg", what),
            rep=_int(data, "rep", what),
            seed=_opt_int(data, "seed", what),
            blind=_bool(data, "blind", what),
            perturbation=perturbation,
            path=None if path is None else tuple(PathPoint.from_json(p, what) for p in path),
            start_ns=_int(data, "start_ns", what),
        )


@dataclass(frozen=True, kw_only=True)
class PhaseRecord(_Record):
    """``/piflog/trial/phase``: one phase of a trial as a time span (``piflog.Phase``)."""

    CHANNEL: ClassVar[Channel] = ch.PHASE

    trial: int
    phase: str
    index: int
    start_ns: int
    end_ns: int

    def to_json(self) -> JsonObject:
        return {
            "trial": self.trial,
            "phase": self.phase,
            "index": self.index,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
        }

    @classmethod
    def from_json(cls, data: JsonObject) -> PhaseRecord:
        what = cls.CHANNEL.topic
        _require(data, ("trial", "phase", "index", "start_ns", "end_ns"), what)
        return cls(
            trial=_int(data, "trial", what),
            phase=_str(data, "phase", what),
            index=_int(data, "index", what),
            start_ns=_int(data, "start_ns", what),
            end_ns=_int(data, "end_ns", what),
        )


@dataclass(frozen=True, kw_only=True)
class OutcomeRecord(_Record):
    """``/piflog/trial/outcome``: how a trial ended; it is complete once this is written
    (``piflog.Outcome``). ``d_suggested`` is written only when there is one."""

    CHANNEL: ClassVar[Channel] = ch.OUTCOME

    trial: int
    success: bool | None
    d: int | None
    max_hole_force_n: float | None = None
    max_crate_force_n: float | None = None
    max_contact_force_n: float | None = None
    crate_disp_mm: float | None = None
    crate_rot_deg: float | None = None
    reason: str = ""
    d_suggested: int | None = None
    start_ns: int
    end_ns: int

    @classmethod
    def of(cls, trial: int, outcome: TrialOutcome, *, start_ns: int, end_ns: int) -> OutcomeRecord:
        """The record of ``outcome`` (numpy values as plain numbers)."""
        d, suggested = outcome.d, outcome.d_suggested

        def plain(value: float | None) -> float | None:
            return None if value is None else cast(float, plain_json(value))

        return cls(
            trial=trial,
            success=None if outcome.success is None else cast(bool, plain_json(outcome.success)),
            d=None if d is None else int(d),
            max_hole_force_n=plain(outcome.max_hole_force_n),
            max_crate_force_n=plain(outcome.max_crate_force_n),
            max_contact_force_n=plain(outcome.max_contact_force_n),
            crate_disp_mm=plain(outcome.crate_disp_mm),
            crate_rot_deg=plain(outcome.crate_rot_deg),
            reason=outcome.reason,
            d_suggested=None if suggested is None else int(suggested),
            start_ns=start_ns,
            end_ns=end_ns,
        )

    def to_json(self) -> JsonObject:
        out: JsonObject = {
            "trial": self.trial,
            "success": self.success,
            "d": self.d,
            "max_hole_force_n": self.max_hole_force_n,
            "max_crate_force_n": self.max_crate_force_n,
            "max_contact_force_n": self.max_contact_force_n,
            "crate_disp_mm": self.crate_disp_mm,
            "crate_rot_deg": self.crate_rot_deg,
            "reason": self.reason,
        }
        if self.d_suggested is not None:  # only real trials with a wrench have one
            out["d_suggested"] = self.d_suggested
        out["start_ns"] = self.start_ns
        out["end_ns"] = self.end_ns
        return out

    @classmethod
    def from_json(cls, data: JsonObject) -> OutcomeRecord:
        what = cls.CHANNEL.topic
        _require(data, ("trial", "success", "d", "start_ns", "end_ns"), what)
        return cls(
            trial=_int(data, "trial", what),
            success=_opt_bool(data, "success", what),
            d=_opt_int(data, "d", what),
            max_hole_force_n=_opt_number(data, "max_hole_force_n", what),
            max_crate_force_n=_opt_number(data, "max_crate_force_n", what),
            max_contact_force_n=_opt_number(data, "max_contact_force_n", what),
            crate_disp_mm=_opt_number(data, "crate_disp_mm", what),
            crate_rot_deg=_opt_number(data, "crate_rot_deg", what),
            reason=_str(data, "reason", what, ""),
            d_suggested=_opt_int(data, "d_suggested", what),
            start_ns=_int(data, "start_ns", what),
            end_ns=_int(data, "end_ns", what),
        )


@dataclass(frozen=True, kw_only=True)
class LabelRecord(_Record):
    """``/piflog/label`` in the sidecar ``NAME.labels.mcap``: an operator's label of a trial
    (``piflog.Label``); the latest wins. Written as the sidecar always has been: by
    :func:`json.dumps` with its default separators."""

    CHANNEL: ClassVar[Channel] = ch.LABEL

    trial: int
    d: int
    note: str
    recording: str
    labelled_ns: int

    def to_json(self) -> JsonObject:
        return {
            "trial": self.trial,
            "d": self.d,
            "note": self.note,
            "recording": self.recording,
            "labelled_ns": self.labelled_ns,
        }

    def encode(self) -> bytes:
        return json.dumps(self.to_json()).encode()

    @classmethod
    def from_json(cls, data: JsonObject) -> LabelRecord:
        what = cls.CHANNEL.topic
        _require(data, ("trial", "d", "note", "recording", "labelled_ns"), what)
        d = _int(data, "d", what)
        if not 0 <= d <= 5:  # the table takes it as an OutcomeLabel
            raise _wrong("d", d, "0..5", what)
        return cls(
            trial=_int(data, "trial", what),
            d=d,
            note=_str(data, "note", what),
            recording=_str(data, "recording", what),
            labelled_ns=_int(data, "labelled_ns", what),
        )
