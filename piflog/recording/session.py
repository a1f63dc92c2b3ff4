"""The session record: what a recorder is given (:class:`SessionInfo`), the record it writes
(:class:`~piflog.recording.messages.SessionRecord`), and its copy in a Metadata record at the
end of the file.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal, cast

from isal.isal_zlib import crc32

import piflog
from piflog.errors import InputError
from piflog.model import CameraIntrinsics, Grid
from piflog.recording.messages import SessionRecord, Undecodable, plain_json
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

    def to_record(self) -> SessionRecord:
        """The session record as written (this version of piflog writes it)."""
        return SessionRecord(
            session_id=self.session_id,
            piflog_version=piflog.__version__,
            source=cast(Literal["sim", "real"], self.source),
            created_ns=self.created_ns,
            seed=self.seed,
            grid=self.grid,
            reps=self.reps,
            noise=self.noise,
            scene=None if self.scene is None else plain_json(dict(self.scene)),
            markers=None if self.markers is None else plain_json(dict(self.markers)),
            camera=self.camera,
            blind=self.blind,
            notes=self.notes,
            shard=self.shard,
            extra=plain_json(dict(self.extra)),
        )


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


def session_record_from_copy(copy: dict[str, str] | None) -> SessionRecord | None:
    """The session record its copy holds, or None when the copy is missing, damaged or does
    not decode."""
    payload = session_from_copy(copy)
    try:
        return None if payload is None else SessionRecord.decode(payload)
    except Undecodable:
        return None
