"""One typed record per JSON channel: what piflog writes on it, its bytes and back.

Each record is a frozen dataclass whose fields are those of its channel's JSON Schema
(``schemas/NAME.json``, the one description of the format: :meth:`schema` returns it, and
``tests/recording/test_messages.py`` checks every record's fields, required ones and types
against it). ``encode()`` gives exactly the bytes piflog has always written (same key order,
compact JSON; orjson straight from the arrays for the force series); ``decode(bytes)`` checks
what the reader relies on — a required field missing or of the wrong type raises
:class:`Undecodable`, the reader's damage kind ``schema`` — and ignores fields it does not know,
so recordings made before or after a field was added still read.

Free-form parts stay JSON objects (:data:`JsonObject`): the scene, markers and ``extra`` of the
session record, and the learner's own entries in a round record (cells, chosen trials,
verification: ``piflog.learn`` builds and reads them, the schema file describes them).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar, Literal, TypeAlias, TypeVar, cast

import numpy as np
import orjson

from piflog.model import BodyPerturbation, CameraIntrinsics, Grid, Perturbation, TrialOutcome
from piflog.recording import channels as ch
from piflog.recording.channels import Channel, JsonObject
from piflog.recording.mcapio import SchemaDecodeFailed
from piflog.scene import NoiseModel


class Undecodable(SchemaDecodeFailed):
    """A message whose payload does not decode (or lacks what its channel promises)."""


# --------------------------------------------------------------------------- JSON plumbing


def plain_json(value: Any) -> Any:
    """Plain JSON types from numpy values, tuples and dataclasses."""
    if isinstance(value, dict):
        return {str(k): plain_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if hasattr(value, "__dataclass_fields__"):
        return plain_json(asdict(value))
    return value


def _dumps(payload: Mapping[str, Any]) -> bytes:
    """A JSON channel's message as piflog writes it: compact, numpy values as plain JSON."""
    return json.dumps(plain_json(dict(payload)), separators=(",", ":"), allow_nan=False).encode()


def _loads(data: bytes | str, what: str) -> JsonObject:
    # orjson: a third of json's time on the trial table's records; both refuse what piflog
    # never writes (NaN is refused by json.dumps(allow_nan=False) and orjson alike)
    try:
        obj = orjson.loads(data)
    except (orjson.JSONDecodeError, RecursionError) as exc:
        raise Undecodable(f"{what} message is not JSON ({exc})") from None
    if type(obj) is not dict:
        raise Undecodable(f"{what} message is not a JSON object")
    return cast(JsonObject, obj)


def _object(value: Any, what: str) -> JsonObject:
    if type(value) is not dict:
        raise Undecodable(f"{what} message is not a JSON object")
    return cast(JsonObject, value)


# Field readers: ``data[name]`` checked for its type; ``what`` names the channel in the message.
# A required field is read with ``data[name]`` given (missing: :func:`_require`); an optional
# one with ``data.get(name)``, None when absent.

_MISSING = object()


def _require(data: JsonObject, names: tuple[str, ...], what: str) -> None:
    for name in names:
        if name not in data:
            raise Undecodable(f"{what} message without {name}")


def _wrong(name: str, value: Any, expected: str, what: str) -> Undecodable:
    shown = repr(value)
    shown = shown if len(shown) <= 40 else shown[:37] + "..."
    return Undecodable(f"{what} message with {name} {shown} (expected {expected})")


def _int(data: JsonObject, name: str, what: str) -> int:
    value = data.get(name)
    if type(value) is not int:
        raise _wrong(name, value, "an integer", what)
    return value


def _opt_int(data: JsonObject, name: str, what: str) -> int | None:
    value = data.get(name)
    if value is not None and type(value) is not int:
        raise _wrong(name, value, "an integer or null", what)
    return value


def _number(data: JsonObject, name: str, what: str) -> float:
    value = data.get(name)
    if type(value) not in (int, float) or not math.isfinite(cast(float, value)):
        raise _wrong(name, value, "a number", what)
    return cast(float, value)


def _opt_number(data: JsonObject, name: str, what: str) -> float | None:
    value = data.get(name)
    if value is not None and (type(value) not in (int, float) or not math.isfinite(value)):
        raise _wrong(name, value, "a number or null", what)
    return cast("float | None", value)


def _str(data: JsonObject, name: str, what: str, default: Any = _MISSING) -> str:
    value = data.get(name, default)
    if type(value) is not str:
        raise _wrong(name, value, "a string", what)
    return value


def _bool(data: JsonObject, name: str, what: str, default: Any = _MISSING) -> bool:
    value = data.get(name, default)
    if type(value) is not bool:
        raise _wrong(name, value, "true or false", what)
    return value


def _opt_bool(data: JsonObject, name: str, what: str) -> bool | None:
    value = data.get(name)
    if value is not None and type(value) is not bool:
        raise _wrong(name, value, "true, false or null", what)
    return value


def _opt_object(data: JsonObject, name: str, what: str) -> JsonObject | None:
    value = data.get(name)
    if value is not None and type(value) is not dict:
        raise _wrong(name, value, "an object or null", what)
    return cast("JsonObject | None", value)


def _numbers(value: Any, name: str, what: str, length: int | None = None) -> tuple[float, ...]:
    if type(value) is not list or not all(
        type(v) in (int, float) and math.isfinite(v) for v in value
    ):
        raise _wrong(name, value, "a list of numbers", what)
    if length is not None and len(value) != length:
        raise _wrong(name, value, f"{length} numbers", what)
    return tuple(value)


def _opt_numbers(
    data: JsonObject, name: str, what: str, length: int | None = None
) -> tuple[float, ...] | None:
    value = data.get(name)
    return None if value is None else _numbers(value, name, what, length)


def _objects(value: Any, name: str, what: str) -> tuple[JsonObject, ...]:
    if type(value) is not list or not all(type(v) is dict for v in value):
        raise _wrong(name, value, "a list of objects", what)
    return tuple(value)


def _series(value: Any, name: str, what: str, kinds: str = "if", ndim: int = 1) -> np.ndarray:
    """A numeric series as an array: float64 (``kinds`` "if") or int64 (``kinds`` "i")."""
    if type(value) is not list:
        raise _wrong(name, value, "a list of numbers", what)
    try:
        array = np.asarray(value)
    except ValueError:  # ragged
        raise _wrong(name, value, "a list of numbers", what) from None
    if array.size and (array.dtype.kind not in kinds or array.ndim != ndim):
        raise _wrong(name, value, "a list of numbers", what)
    if array.size == 0:
        array = array.reshape((0,) * ndim)
    return array.astype(np.int64 if kinds == "i" else np.float64, copy=False)


def _same_length(arrays: Sequence[np.ndarray | None], what: str) -> None:
    lengths = {len(a) for a in arrays if a is not None}
    if len(lengths) > 1:
        raise Undecodable(f"{what} message with series of different lengths")


R = TypeVar("R", bound="_Record")


class _Record:
    """What every record has: its channel, the bytes, their decoding, its JSON Schema."""

    CHANNEL: ClassVar[Channel]

    def to_json(self) -> JsonObject:
        """The message as a JSON object, keys in the order written."""
        raise NotImplementedError

    def encode(self) -> bytes:
        """The message's bytes, exactly as piflog writes them."""
        return _dumps(self.to_json())

    @classmethod
    def from_json(cls: type[R], data: JsonObject) -> R:
        """The record from a decoded JSON object; raises :class:`Undecodable`."""
        raise NotImplementedError

    @classmethod
    def decode(cls: type[R], data: bytes | str) -> R:
        """The record from a message's bytes; raises :class:`Undecodable` when they are not
        JSON, or a required field is missing or of the wrong type."""
        return cls.from_json(_loads(data, cls.CHANNEL.topic))

    @classmethod
    def schema(cls) -> JsonObject:
        """The channel's JSON Schema (``schemas/NAME.json``)."""
        return ch.json_schema(cls.CHANNEL.schema)


# --------------------------------------------------------------------------- the session


def _grid(value: Any, what: str) -> Grid:
    data = _object(value, what)
    _require(data, ("x_mm", "phi_deg"), what)
    return Grid(
        x_mm=_numbers(data["x_mm"], "grid.x_mm", what),
        phi_deg=_numbers(data["phi_deg"], "grid.phi_deg", what),
    )


_SIGMAS = (
    "crate_pos_sigma_mm",
    "crate_rot_sigma_deg",
    "bottle_pos_sigma_mm",
    "bottle_rot_sigma_deg",
)


def _noise(value: Any, what: str) -> NoiseModel:
    """The recorded noise model; one recorded before ``crate_pivot`` existed turned the crate
    about its origin (``crate``)."""
    data = _object(value, what)
    _require(data, _SIGMAS, what)
    pivot = data.get("crate_pivot", "crate")
    if pivot not in ("hole", "crate"):
        raise _wrong("noise.crate_pivot", pivot, "hole or crate", what)
    return NoiseModel(
        crate_pos_sigma_mm=_number(data, "crate_pos_sigma_mm", what),
        crate_rot_sigma_deg=_number(data, "crate_rot_sigma_deg", what),
        bottle_pos_sigma_mm=_number(data, "bottle_pos_sigma_mm", what),
        bottle_rot_sigma_deg=_number(data, "bottle_rot_sigma_deg", what),
        crate_pivot=pivot,
    )


def _camera(value: Any, what: str) -> CameraIntrinsics:
    data = _object(value, what)
    _require(data, ("width", "height", "k"), what)
    return CameraIntrinsics(
        width=_int(data, "width", what),
        height=_int(data, "height", what),
        # the numbers as written (an int stays one), so that the record encodes as it was
        k=_numbers(data["k"], "camera.k", what),
        d=_numbers(data.get("d", []), "camera.d", what),
        distortion_model=_str(data, "distortion_model", what, "plumb_bob"),
        frame_id=_str(data, "frame_id", what, "camera"),
    )


@dataclass(frozen=True, kw_only=True)
class SessionRecord(_Record):
    """``/piflog/session``: one per file, its first message (``piflog.Session``)."""

    CHANNEL: ClassVar[Channel] = ch.SESSION

    session_id: str
    piflog_version: str
    source: Literal["sim", "real"]
    created_ns: int
    seed: int | None = None
    grid: Grid | None = None
    reps: int | None = None
    noise: NoiseModel | None = None
    scene: JsonObject | None = None
    markers: JsonObject | None = None
    camera: CameraIntrinsics | None = None
    blind: bool
    notes: str = ""
    shard: int | None = None
    extra: JsonObject = field(default_factory=dict)

    def to_json(self) -> JsonObject:
        return {
            "session_id": self.session_id,
            "piflog_version": self.piflog_version,
            "source": self.source,
            "created_ns": self.created_ns,
            "seed": self.seed,
            "grid": None if self.grid is None else self.grid.to_dict(),
            "reps": self.reps,
            "noise": None if self.noise is None else self.noise.to_dict(),
            "scene": None if self.scene is None else plain_json(dict(self.scene)),
            "markers": None if self.markers is None else plain_json(dict(self.markers)),
            "camera": None if self.camera is None else self.camera.to_dict(),
            "blind": self.blind,
            "notes": self.notes,
            "shard": self.shard,
            "extra": plain_json(dict(self.extra)),
        }

    @classmethod
    def from_json(cls, data: JsonObject) -> SessionRecord:
        what = cls.CHANNEL.topic
        _require(data, ("session_id", "piflog_version", "source", "created_ns", "blind"), what)
        source = data["source"]
        if source not in ("sim", "real"):
            raise _wrong("source", source, "sim or real", what)
        grid, noise, camera = data.get("grid"), data.get("noise"), data.get("camera")
        extra = data.get("extra")
        return cls(
            session_id=_str(data, "session_id", what),
            piflog_version=_str(data, "piflog_version", what),
            source=source,
            created_ns=_int(data, "created_ns", what),
            seed=_opt_int(data, "seed", what),
            grid=None if grid is None else _grid(grid, what),
            reps=_opt_int(data, "reps", what),
            noise=None if noise is None else _noise(noise, what),
            scene=_opt_object(data, "scene", what),
            markers=_opt_object(data, "markers", what),
            camera=None if camera is None else _camera(camera, what),
            blind=_bool(data, "blind", what),
            notes=_str(data, "notes", what, ""),
            shard=_opt_int(data, "shard", what),
            extra={} if extra is None else _object(extra, what),
        )


# --------------------------------------------------------------------------- a trial's table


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


# --------------------------------------------------------------------------- bulk channels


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


# --------------------------------------------------------------------------- decisions


@dataclass(frozen=True, kw_only=True)
class LearnRoundRecord(_Record):
    """``/piflog/learn/round``: one round's decision of the incremental learner
    (``piflog.LearnRound``). Typed at the top level; the cells, chosen trials, race rival,
    control variate and verification are the learner's own entries (``piflog.learn`` builds
    and reads them; ``schemas/LearnRound.json`` describes each)."""

    CHANNEL: ClassVar[Channel] = ch.LEARN_ROUND

    round: int
    trials: int
    budget: int
    leader: JsonObject | None
    rivals: tuple[JsonObject, ...]
    separation: JsonObject | None
    chosen: tuple[JsonObject, ...]
    race_rival: JsonObject | None = None
    control_variate: JsonObject | None = None
    phase: Literal["explore", "verify"] | None = None
    verification: JsonObject | None = None
    stop: str | None
    acquisition: str
    bound: str
    confidence: float
    epsilon: float
    target: float | None
    seed: int

    def to_json(self) -> JsonObject:
        out: JsonObject = {
            "round": self.round,
            "trials": self.trials,
            "budget": self.budget,
            "leader": self.leader,
            "rivals": list(self.rivals),
            "separation": self.separation,
            "chosen": list(self.chosen),
            "race_rival": self.race_rival,
            "control_variate": self.control_variate,
        }
        if self.phase is not None:
            out["phase"] = self.phase
        out["verification"] = self.verification
        out["stop"] = self.stop
        out["acquisition"] = self.acquisition
        out["bound"] = self.bound
        out["confidence"] = self.confidence
        out["epsilon"] = self.epsilon
        out["target"] = self.target
        out["seed"] = self.seed
        return out

    @classmethod
    def from_json(cls, data: JsonObject) -> LearnRoundRecord:
        what = cls.CHANNEL.topic
        required = ("round", "trials", "budget", "leader", "rivals", "separation", "chosen")
        _require(data, required, what)
        _require(data, ("stop", "acquisition", "bound", "confidence", "epsilon"), what)
        _require(data, ("target", "seed"), what)
        phase = data.get("phase")
        if phase not in (None, "explore", "verify"):
            raise _wrong("phase", phase, "explore or verify", what)
        stop = data["stop"]
        if stop is not None and type(stop) is not str:
            raise _wrong("stop", stop, "a string or null", what)
        return cls(
            round=_int(data, "round", what),
            trials=_int(data, "trials", what),
            budget=_int(data, "budget", what),
            leader=_opt_object(data, "leader", what),
            rivals=_objects(data["rivals"], "rivals", what),
            separation=_opt_object(data, "separation", what),
            chosen=_objects(data["chosen"], "chosen", what),
            race_rival=_opt_object(data, "race_rival", what),
            control_variate=_opt_object(data, "control_variate", what),
            phase=phase,
            verification=_opt_object(data, "verification", what),
            stop=stop,
            acquisition=_str(data, "acquisition", what),
            bound=_str(data, "bound", what),
            confidence=_number(data, "confidence", what),
            epsilon=_number(data, "epsilon", what),
            target=_opt_number(data, "target", what),
            seed=_int(data, "seed", what),
        )


#: Every JSON channel's record.
JsonRecord: TypeAlias = (
    SessionRecord
    | TrialStartRecord
    | PhaseRecord
    | OutcomeRecord
    | LabelRecord
    | ContactForceRecord
    | WrenchRecord
    | MarkerDetectionsRecord
    | ServoStepRecord
    | LearnRoundRecord
)

RECORD_TYPES: tuple[type[JsonRecord], ...] = (
    SessionRecord,
    TrialStartRecord,
    PhaseRecord,
    OutcomeRecord,
    LabelRecord,
    ContactForceRecord,
    WrenchRecord,
    MarkerDetectionsRecord,
    ServoStepRecord,
    LearnRoundRecord,
)
#: topic -> the record its messages decode to
RECORD_BY_TOPIC: dict[str, type[JsonRecord]] = {r.CHANNEL.topic: r for r in RECORD_TYPES}
