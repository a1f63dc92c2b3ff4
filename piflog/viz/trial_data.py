"""One recorded trial as the replay draws it: its messages gathered by channel, read through
the reader (:meth:`piflog.recording.dataset.Dataset.messages`: only the trial's chunks, its time
window and the topics drawn), and the scene geometry of its session record. No Rerun here:
:mod:`piflog.viz.trial` draws what this gathers.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from piflog.model import CameraIntrinsics
from piflog.recording import channels as ch
from piflog.recording.dataset import Dataset
from piflog.recording.messages import (
    ContactForceRecord,
    MarkerDetectionsRecord,
    OutcomeRecord,
    PhaseRecord,
    TrialStartRecord,
    WrenchRecord,
)
from piflog.scene import SceneGeometry


def scene_geometry(scene: Mapping[str, Any] | None) -> tuple[SceneGeometry, bool]:
    """The simulated geometry a session's scene record describes, and whether the record had
    any of it (False: :class:`SceneGeometry`'s defaults, e.g. for a real session).

    The record is ``SceneGeometry.to_dict()`` itself or holds it under ``"geometry"``; fields
    this version does not know are ignored, so an older or newer record still draws.
    """
    if not scene:
        return SceneGeometry(), False
    nested = scene.get("geometry")
    source: Mapping[str, Any] = nested if isinstance(nested, Mapping) else scene
    known = {f.name for f in fields(SceneGeometry)}
    values: dict[str, Any] = {
        k: v for k, v in source.items() if k in known and isinstance(v, int | float)
    }
    if not values:
        return SceneGeometry(), False
    try:
        geometry = SceneGeometry(**values)
    except TypeError:
        return SceneGeometry(), False
    return (SceneGeometry(), False) if geometry.problems() else (geometry, True)


@dataclass
class Poses:
    """Poses of one frame over time (columns)."""

    t_ns: list[int] = field(default_factory=list)
    translation: list[tuple[float, float, float]] = field(default_factory=list)
    quaternion: list[tuple[float, float, float, float]] = field(default_factory=list)


@dataclass
class TrialData:
    """One trial's messages, gathered by channel (the read is one pass in log-time order)."""

    start: TrialStartRecord
    outcome: OutcomeRecord | None
    image_t_ns: list[int] = field(default_factory=list)
    image_blobs: list[bytes] = field(default_factory=list)
    image_media: list[str] = field(default_factory=list)
    detections: list[MarkerDetectionsRecord] = field(default_factory=list)
    world: dict[str, Poses] = field(default_factory=dict)
    markers: dict[str, Poses] = field(default_factory=dict)
    forces: list[ContactForceRecord] = field(default_factory=list)
    wrench: list[WrenchRecord] = field(default_factory=list)
    phases: list[PhaseRecord] = field(default_factory=list)
    calibration: CameraIntrinsics | None = None
    messages: int = 0

    def end_ns(self) -> int:
        """The trial's end: its outcome's, else the last image or phase end logged."""
        if self.outcome is not None:
            return self.outcome.end_ns
        candidates = [self.start.start_ns + 1, *self.image_t_ns]
        candidates += [p.end_ns for p in self.phases]
        return max(candidates)


_MEDIA_TYPES = {"jpeg": "image/jpeg", "jpg": "image/jpeg", "png": "image/png"}

#: What a replay reads of a trial (servo steps are not drawn).
REPLAY_TOPICS: tuple[str, ...] = (
    ch.TRIAL_START.topic,
    ch.OUTCOME.topic,
    ch.PHASE.topic,
    ch.CONTACT_FORCE.topic,
    ch.WRENCH.topic,
    ch.MARKER_DETECTIONS.topic,
    ch.CAMERA_IMAGE.topic,
    ch.CAMERA_CALIBRATION.topic,
    ch.MARKER_POSES.topic,
    ch.WORLD_TF.topic,
)


def _add_transforms(target: dict[str, Poses], msg: Any, fallback_ns: int) -> None:
    for tf in msg.transforms:
        poses = target.setdefault(tf.child_frame_id, Poses())
        stamp = tf.timestamp.seconds * 1_000_000_000 + tf.timestamp.nanos
        poses.t_ns.append(stamp or fallback_ns)
        t, r = tf.translation, tf.rotation
        poses.translation.append((t.x, t.y, t.z))
        poses.quaternion.append((r.x, r.y, r.z, r.w))


def _intrinsics(cal: Any) -> CameraIntrinsics:
    """From a ``foxglove.CameraCalibration``."""
    return CameraIntrinsics(width=cal.width, height=cal.height, k=tuple(cal.K), d=tuple(cal.D))


def read_trial(ds: Dataset, file: str, trial: int) -> TrialData:
    """Gather one trial's messages: only its chunks are read (time window + topics)."""
    start, outcome = ds.trial_index(file, trial)
    data = TrialData(start=start, outcome=outcome)
    for msg in ds.messages(file, trial, REPLAY_TOPICS):
        data.messages += 1
        record = msg.data
        if isinstance(record, ContactForceRecord):
            data.forces.append(record)
        elif isinstance(record, WrenchRecord):
            data.wrench.append(record)
        elif isinstance(record, MarkerDetectionsRecord):
            data.detections.append(record)
        elif isinstance(record, PhaseRecord):
            data.phases.append(record)
        elif msg.topic == ch.CAMERA_IMAGE.topic:
            image = msg.foxglove  # the Foxglove messages: untyped, as protobuf's classes are
            data.image_t_ns.append(msg.log_time_ns)
            data.image_blobs.append(bytes(image.data))
            data.image_media.append(_MEDIA_TYPES.get(image.format.lower(), "image/jpeg"))
        elif msg.topic == ch.WORLD_TF.topic:
            _add_transforms(data.world, msg.foxglove, msg.log_time_ns)
        elif msg.topic == ch.MARKER_POSES.topic:
            _add_transforms(data.markers, msg.foxglove, msg.log_time_ns)
        elif msg.topic == ch.CAMERA_CALIBRATION.topic:
            data.calibration = _intrinsics(msg.foxglove)
    return data


def outside_calibration(ds: Dataset, file: str) -> CameraIntrinsics | None:
    """The camera calibration logged outside any trial (trial 0; the last one logged), or
    None: only its table chunks are read."""
    calibration = None
    for msg in ds.messages(file, 0, [ch.CAMERA_CALIBRATION.topic]):
        calibration = _intrinsics(msg.data)
    return calibration
