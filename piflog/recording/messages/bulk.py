"""The bulk channels' records: contact force and wrench series, marker detections, servo steps."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, cast

import numpy as np
import orjson

from piflog.recording import channels as ch
from piflog.recording.channels import Channel, JsonObject
from piflog.recording.messages.codec import (
    _bool,
    _int,
    _number,
    _numbers,
    _object,
    _opt_number,
    _opt_numbers,
    _Record,
    _require,
    _same_length,
    _series,
    _str,
    _wrong,
)


def _orjson(payload: JsonObject) -> bytes:
    # ~14x faster than json on float lists; the writer checked the values finite
    return orjson.dumps(payload, option=orjson.OPT_SERIALIZE_NUMPY)


@dataclass(frozen=True, kw_only=True, eq=False)
class ContactForceRecord(_Record):
    """``/piflog/trial/contact_force``: a batch of simulated force samples, newtons
    (``piflog.ContactForce``); ``contact_n`` and ``contact_filtered_n`` both or neither. The
    series are numpy arrays (int64 times, float64 forces)."""

    CHANNEL: ClassVar[Channel] = ch.CONTACT_FORCE

    trial: int
    t_ns: np.ndarray
    hole_n: np.ndarray
    crate_n: np.ndarray
    hole_filtered_n: np.ndarray
    crate_filtered_n: np.ndarray
    filter: str
    contact_n: np.ndarray | None = None
    contact_filtered_n: np.ndarray | None = None

    def to_json(self) -> JsonObject:
        out: JsonObject = {
            "trial": self.trial,
            "t_ns": self.t_ns,
            "hole_n": self.hole_n,
            "crate_n": self.crate_n,
            "hole_filtered_n": self.hole_filtered_n,
            "crate_filtered_n": self.crate_filtered_n,
            "filter": self.filter,
        }
        if self.contact_n is not None:
            out["contact_n"] = self.contact_n
        if self.contact_filtered_n is not None:
            out["contact_filtered_n"] = self.contact_filtered_n
        return out

    def encode(self) -> bytes:
        return _orjson(self.to_json())

    @classmethod
    def from_json(cls, data: JsonObject) -> ContactForceRecord:
        what = cls.CHANNEL.topic
        _require(data, ("trial", "t_ns", "hole_n", "crate_n", "hole_filtered_n"), what)
        _require(data, ("crate_filtered_n", "filter"), what)
        contact, contact_filtered = data.get("contact_n"), data.get("contact_filtered_n")
        record = cls(
            trial=_int(data, "trial", what),
            t_ns=_series(data["t_ns"], "t_ns", what, "i"),
            hole_n=_series(data["hole_n"], "hole_n", what),
            crate_n=_series(data["crate_n"], "crate_n", what),
            hole_filtered_n=_series(data["hole_filtered_n"], "hole_filtered_n", what),
            crate_filtered_n=_series(data["crate_filtered_n"], "crate_filtered_n", what),
            filter=_str(data, "filter", what),
            contact_n=None if contact is None else _series(contact, "contact_n", what),
            contact_filtered_n=None
            if contact_filtered is None
            else _series(contact_filtered, "contact_filtered_n", what),
        )
        _same_length(
            [
                record.t_ns,
                record.hole_n,
                record.crate_n,
                record.hole_filtered_n,
                record.crate_filtered_n,
                record.contact_n,
                record.contact_filtered_n,
            ],
            what,
        )
        return record


_WRENCH_SERIES = ("fx_n", "fy_n", "fz_n", "tx_nm", "ty_nm", "tz_nm")


@dataclass(frozen=True, kw_only=True, eq=False)
class WrenchRecord(_Record):
    """``/piflog/trial/wrench``: a batch of a real trial's measured wrench samples in
    ``frame_id`` (``piflog.Wrench``); ``joint_positions_rad`` (N, joints) when the source has
    them. The series are numpy arrays."""

    CHANNEL: ClassVar[Channel] = ch.WRENCH

    trial: int
    t_ns: np.ndarray
    fx_n: np.ndarray
    fy_n: np.ndarray
    fz_n: np.ndarray
    tx_nm: np.ndarray
    ty_nm: np.ndarray
    tz_nm: np.ndarray
    contact_n: np.ndarray
    contact_filtered_n: np.ndarray
    frame_id: str
    filter: str
    joint_positions_rad: np.ndarray | None = None

    @property
    def force_n(self) -> np.ndarray:
        """(N, 3) force samples."""
        return np.column_stack([self.fx_n, self.fy_n, self.fz_n])

    @property
    def torque_nm(self) -> np.ndarray:
        """(N, 3) torque samples."""
        return np.column_stack([self.tx_nm, self.ty_nm, self.tz_nm])

    def to_json(self) -> JsonObject:
        out: JsonObject = {
            "trial": self.trial,
            "t_ns": self.t_ns,
            "fx_n": self.fx_n,
            "fy_n": self.fy_n,
            "fz_n": self.fz_n,
            "tx_nm": self.tx_nm,
            "ty_nm": self.ty_nm,
            "tz_nm": self.tz_nm,
            "contact_n": self.contact_n,
            "contact_filtered_n": self.contact_filtered_n,
            "frame_id": self.frame_id,
            "filter": self.filter,
        }
        if self.joint_positions_rad is not None:
            out["joint_positions_rad"] = self.joint_positions_rad
        return out

    def encode(self) -> bytes:
        return _orjson(self.to_json())

    @classmethod
    def from_json(cls, data: JsonObject) -> WrenchRecord:
        what = cls.CHANNEL.topic
        _require(data, ("trial", "t_ns", *_WRENCH_SERIES, "contact_n", "contact_filtered_n"), what)
        _require(data, ("frame_id", "filter"), what)
        series = {name: _series(data[name], name, what) for name in _WRENCH_SERIES}
        joints = data.get("joint_positions_rad")
        record = cls(
            trial=_int(data, "trial", what),
            t_ns=_series(data["t_ns"], "t_ns", what, "i"),
            fx_n=series["fx_n"],
            fy_n=series["fy_n"],
            fz_n=series["fz_n"],
            tx_nm=series["tx_nm"],
            ty_nm=series["ty_nm"],
            tz_nm=series["tz_nm"],
            contact_n=_series(data["contact_n"], "contact_n", what),
            contact_filtered_n=_series(data["contact_filtered_n"], "contact_filtered_n", what),
            frame_id=_str(data, "frame_id", what),
            filter=_str(data, "filter", what),
            joint_positions_rad=None
            if joints is None
            else _series(joints, "joint_positions_rad", what, ndim=2),
        )
        _same_length(
            [
                record.t_ns,
                *series.values(),
                record.contact_n,
                record.contact_filtered_n,
                record.joint_positions_rad,
            ],
            what,
        )
        return record


@dataclass(frozen=True, kw_only=True)
class DetectedMarker:
    """One ArUco marker found in a frame (an entry of ``MarkerDetections.detections``). The
    pose solve's figures (``reprojection_error_px`` and beside it the two nullable ones) are
    written when it ran; ``size_m``, ``position_m`` and ``quaternion_xyzw`` when known."""

    id: int
    name: str
    corners_px: tuple[tuple[float, float], ...]
    size_m: float | None = None
    position_m: tuple[float, float, float] | None = None
    quaternion_xyzw: tuple[float, float, float, float] | None = None
    reprojection_error_px: float | None = None
    alt_reprojection_error_px: float | None = None
    ambiguity_ratio: float | None = None

    def to_json(self) -> JsonObject:
        out: JsonObject = {
            "id": self.id,
            "name": self.name,
            "corners_px": [list(c) for c in self.corners_px],
        }
        if self.size_m is not None:
            out["size_m"] = self.size_m
        if self.position_m is not None:
            out["position_m"] = list(self.position_m)
        if self.quaternion_xyzw is not None:
            out["quaternion_xyzw"] = list(self.quaternion_xyzw)
        if self.reprojection_error_px is not None:
            out["reprojection_error_px"] = self.reprojection_error_px
            out["alt_reprojection_error_px"] = self.alt_reprojection_error_px
            out["ambiguity_ratio"] = self.ambiguity_ratio
        return out

    @classmethod
    def from_json(cls, value: Any, what: str) -> DetectedMarker:
        data = _object(value, what)
        _require(data, ("id", "name", "corners_px"), what)
        corners = data["corners_px"]
        if type(corners) is not list or len(corners) != 4:
            raise _wrong("corners_px", corners, "4 corners", what)
        return cls(
            id=_int(data, "id", what),
            name=_str(data, "name", what),
            corners_px=tuple(
                cast("tuple[float, float]", _numbers(c, "corners_px", what, 2)) for c in corners
            ),
            size_m=_opt_number(data, "size_m", what),
            position_m=cast(
                "tuple[float, float, float] | None", _opt_numbers(data, "position_m", what, 3)
            ),
            quaternion_xyzw=cast(
                "tuple[float, float, float, float] | None",
                _opt_numbers(data, "quaternion_xyzw", what, 4),
            ),
            reprojection_error_px=_opt_number(data, "reprojection_error_px", what),
            alt_reprojection_error_px=_opt_number(data, "alt_reprojection_error_px", what),
            ambiguity_ratio=_opt_number(data, "ambiguity_ratio", what),
        )


@dataclass(frozen=True, kw_only=True)
class MarkerDetectionsRecord(_Record):
    """``/piflog/markers/detections``: one camera frame's ArUco detections
    (``piflog.MarkerDetections``; their poses also on ``/markers/poses``)."""

    CHANNEL: ClassVar[Channel] = ch.MARKER_DETECTIONS

    trial: int
    frame: int
    image_ns: int
    clahe: bool = True
    detections: tuple[DetectedMarker, ...]

    def to_json(self) -> JsonObject:
        return {
            "trial": self.trial,
            "frame": self.frame,
            "image_ns": self.image_ns,
            "clahe": self.clahe,
            "detections": [d.to_json() for d in self.detections],
        }

    @classmethod
    def from_json(cls, data: JsonObject) -> MarkerDetectionsRecord:
        what = cls.CHANNEL.topic
        _require(data, ("trial", "frame", "image_ns", "detections"), what)
        found = data["detections"]
        if type(found) is not list:
            raise _wrong("detections", found, "a list", what)
        return cls(
            trial=_int(data, "trial", what),
            frame=_int(data, "frame", what),
            image_ns=_int(data, "image_ns", what),
            clahe=_bool(data, "clahe", what, True),
            detections=tuple(DetectedMarker.from_json(d, what) for d in found),
        )


@dataclass(frozen=True, kw_only=True)
class ServoStepRecord(_Record):
    """``/piflog/servo``: one iteration of position-based visual servoing
    (``piflog.ServoStep``); the optional fields are written when given."""

    CHANNEL: ClassVar[Channel] = ch.SERVO

    trial: int
    iteration: int
    distance_m: float
    error_position_m: tuple[float, float, float] | None = None
    error_angle_deg: float | None = None
    step_position_m: tuple[float, float, float] | None = None
    gain: float | None = None
    converged: bool

    def to_json(self) -> JsonObject:
        out: JsonObject = {
            "trial": self.trial,
            "iteration": self.iteration,
            "distance_m": self.distance_m,
        }
        if self.error_position_m is not None:
            out["error_position_m"] = list(self.error_position_m)
        if self.error_angle_deg is not None:
            out["error_angle_deg"] = self.error_angle_deg
        if self.step_position_m is not None:
            out["step_position_m"] = list(self.step_position_m)
        if self.gain is not None:
            out["gain"] = self.gain
        out["converged"] = self.converged
        return out

    @classmethod
    def from_json(cls, data: JsonObject) -> ServoStepRecord:
        what = cls.CHANNEL.topic
        _require(data, ("trial", "iteration", "distance_m", "converged"), what)
        return cls(
            trial=_int(data, "trial", what),
            iteration=_int(data, "iteration", what),
            distance_m=_number(data, "distance_m", what),
            error_position_m=cast(
                "tuple[float, float, float] | None",
                _opt_numbers(data, "error_position_m", what, 3),
            ),
            error_angle_deg=_opt_number(data, "error_angle_deg", what),
            step_position_m=cast(
                "tuple[float, float, float] | None",
                _opt_numbers(data, "step_position_m", what, 3),
            ),
            gain=_opt_number(data, "gain", what),
            converged=_bool(data, "converged", what),
        )
