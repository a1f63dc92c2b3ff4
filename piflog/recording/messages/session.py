"""The session record: what a recording session is (its grid, noise model, camera, scene)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

from piflog.model import CameraIntrinsics, Grid
from piflog.recording import channels as ch
from piflog.recording.channels import Channel, JsonObject
from piflog.recording.messages.codec import (
    _bool,
    _int,
    _number,
    _numbers,
    _object,
    _opt_int,
    _opt_object,
    _Record,
    _require,
    _str,
    _wrong,
    plain_json,
)
from piflog.scene import NoiseModel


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
