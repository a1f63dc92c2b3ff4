"""The session record: what it holds (:class:`SessionInfo`), its JSON, and its copy in a
Metadata record at the end of the file.

The same JSON encoding (:func:`encode_json`) serves every JSON channel piflog writes.
"""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from isal.isal_zlib import crc32

import piflog
from piflog.errors import InputError
from piflog.model import CameraIntrinsics, Grid
from piflog.scene import NoiseModel

#: The name of the Metadata record that keeps a copy of the session record (written at close,
#: found through the summary's metadata index when the first chunk is damaged).
SESSION_METADATA = "piflog.session"


@dataclass(frozen=True)
class SessionInfo:
    """What the session record carries: all that analysis and replay need besides the trials."""

    source: str  # "sim" or "real"
    session_id: str = field(default_factory=lambda: uuid.uuid4().hex)
    seed: int | None = None
    grid: Grid | None = None
    reps: int | None = None
    noise: NoiseModel | None = None
    scene: Mapping[str, Any] | None = None
    markers: Mapping[str, Any] | None = None
    camera: CameraIntrinsics | None = None
    blind: bool = False
    notes: str = ""
    shard: int | None = None
    extra: Mapping[str, Any] = field(default_factory=dict)
    created_ns: int = field(default_factory=time.time_ns)

    def __post_init__(self) -> None:
        if self.source not in ("sim", "real"):
            raise InputError(f"session source {self.source!r}: expected 'sim' or 'real'")

    def to_message(self) -> dict[str, Any]:
        return {
            "session_id": self.session_id,
            "piflog_version": piflog.__version__,
            "source": self.source,
            "created_ns": self.created_ns,
            "seed": self.seed,
            "grid": None if self.grid is None else self.grid.to_dict(),
            "reps": self.reps,
            "noise": None if self.noise is None else self.noise.to_dict(),
            "scene": None if self.scene is None else _jsonable(dict(self.scene)),
            "markers": None if self.markers is None else _jsonable(dict(self.markers)),
            "camera": None if self.camera is None else self.camera.to_dict(),
            "blind": self.blind,
            "notes": self.notes,
            "shard": self.shard,
            "extra": _jsonable(dict(self.extra)),
        }


def _jsonable(value: Any) -> Any:
    """Plain JSON types from numpy values, tuples and dataclasses."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if hasattr(value, "__dataclass_fields__"):
        return _jsonable(asdict(value))
    return value


def encode_json(payload: Mapping[str, Any]) -> bytes:
    """A JSON channel's message: compact, numpy values and dataclasses as plain JSON."""
    return json.dumps(_jsonable(dict(payload)), separators=(",", ":"), allow_nan=False).encode()


def session_copy(payload: bytes) -> dict[str, str]:
    """The Metadata record's content that keeps a copy of the session record: the JSON and
    its CRC32 (Metadata records have none of their own)."""
    return {"json": payload.decode(), "crc32": f"{crc32(payload):08x}"}


def session_from_copy(copy: dict[str, str] | None) -> bytes | None:
    """The session record's JSON from its copy, or None when the copy is damaged."""
    if copy is None or "json" not in copy or "crc32" not in copy:
        return None
    payload = copy["json"].encode()
    return payload if f"{crc32(payload):08x}" == copy["crc32"] else None
