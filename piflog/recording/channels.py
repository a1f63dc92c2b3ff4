"""The channels of a piflog recording: topic, schema, encoding and which chunks they go in.

``schemas/README.md`` documents each channel for people; this module is the same table for code.

Chunk classes keep the trial table fast to read: the Python MCAP writer puts every topic into the
current chunk, so the recorder writes each class in chunks of its own. ``table`` chunks (session,
trial start, phases, outcome) are tiny and are all the trial table reads; ``bulk`` chunks hold
per-step and per-frame data; ``image`` chunks hold camera frames, uncompressed (JPEG does not
shrink, and zstd on it made the image write 1.5-3x slower). Measured figures and the
reasons are in ``schemas/README.md``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any, Literal, TypeAlias

#: A free-form JSON object as :func:`json.loads` returns it: a JSON Schema; in a record
#: (:mod:`piflog.recording.messages`) the session's scene, markers and extra, and the
#: learner's own entries in a round record. Everything else in a record is a typed field.
JsonObject: TypeAlias = dict[str, Any]

ChunkClass = Literal["table", "bulk", "image"]


@dataclass(frozen=True)
class Channel:
    topic: str
    schema: str  # "piflog.X" (JSON Schema in schemas/X.json) or "foxglove.X" (protobuf)
    chunk: ChunkClass

    @property
    def is_json(self) -> bool:
        return self.schema.startswith("piflog.")


SESSION = Channel("/piflog/session", "piflog.Session", "table")
TRIAL_START = Channel("/piflog/trial/start", "piflog.TrialStart", "table")
PHASE = Channel("/piflog/trial/phase", "piflog.Phase", "table")
OUTCOME = Channel("/piflog/trial/outcome", "piflog.Outcome", "table")
LABEL = Channel("/piflog/label", "piflog.Label", "table")
CONTACT_FORCE = Channel("/piflog/trial/contact_force", "piflog.ContactForce", "bulk")
MARKER_DETECTIONS = Channel("/piflog/markers/detections", "piflog.MarkerDetections", "bulk")
SERVO = Channel("/piflog/servo", "piflog.ServoStep", "bulk")
CAMERA_CALIBRATION = Channel("/camera/calibration", "foxglove.CameraCalibration", "table")
CAMERA_IMAGE = Channel("/camera/image", "foxglove.CompressedImage", "image")
MARKER_POSES = Channel("/markers/poses", "foxglove.FrameTransforms", "bulk")
WORLD_TF = Channel("/world/tf", "foxglove.FrameTransforms", "bulk")
LEARN_ROUND = Channel("/piflog/learn/round", "piflog.LearnRound", "table")
WRENCH = Channel("/piflog/trial/wrench", "piflog.Wrench", "bulk")
TCP_POSES = Channel("/robot/tcp", "foxglove.FrameTransforms", "bulk")

ALL: tuple[Channel, ...] = (
    SESSION,
    TRIAL_START,
    PHASE,
    OUTCOME,
    LABEL,
    CONTACT_FORCE,
    MARKER_DETECTIONS,
    SERVO,
    CAMERA_CALIBRATION,
    CAMERA_IMAGE,
    MARKER_POSES,
    WORLD_TF,
    LEARN_ROUND,
    WRENCH,
    TCP_POSES,
)
BY_TOPIC: dict[str, Channel] = {c.topic: c for c in ALL}

#: What the trial table reads: nothing else is decoded to build it.
TABLE_TOPICS: tuple[str, ...] = (SESSION.topic, TRIAL_START.topic, OUTCOME.topic)


@cache
def json_schema(name: str) -> JsonObject:
    """The JSON Schema of a piflog channel, ``name`` as ``piflog.Outcome`` or ``Outcome``."""
    short = name.removeprefix("piflog.")
    text = resources.files("piflog").joinpath("schemas", f"{short}.json").read_text("utf-8")
    schema: JsonObject = json.loads(text)
    return schema


@cache
def json_schema_bytes(name: str) -> bytes:
    return json.dumps(json_schema(name), separators=(",", ":")).encode()
