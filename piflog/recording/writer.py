"""Writing a recording: one :class:`Recorder` per MCAP file, one :class:`TrialLog` per trial.

::

    with Recorder("recordings/s1.mcap", SessionInfo(source="real")) as rec:
        rec.log_calibration(intrinsics)
        with rec.trial(ActionParams(3.5, 5.0), rep=1) as trial:
            trial.log_image(jpeg_bytes)
            trial.set_outcome(TrialOutcome(success=True, d=OutcomeLabel.SUCCESS_NO_FORCE))

One writer thread owns the file; every ``log_*`` call only encodes and enqueues, so a camera
thread and the main thread can log into the same trial at once.

Crash safety: a trial's table and bulk messages are held until it ends and then written in
chunks of their own, each ended with ``flush()``, so a process killed with SIGKILL keeps every
trial that had ended. ``fsync`` runs at most once per ``fsync_interval_s`` (and at close), which
survives a power cut without paying one fsync per trial.
"""

from __future__ import annotations

import functools
import json
import os
import queue
import threading
import time
import uuid
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import numpy as np
import orjson
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from google.protobuf.message import Message as ProtobufMessage
from mcap.writer import CompressionType, Writer
from mcap_protobuf.schema import register_schema

import piflog
from piflog.errors import InputError, RecordingError, RecordingExistsError
from piflog.model import (
    ActionParams,
    CameraIntrinsics,
    Grid,
    Perturbation,
    Pose,
    TrialOutcome,
)
from piflog.recording import channels as ch
from piflog.recording.channels import Channel, ChunkClass
from piflog.recording.mcapio import SESSION_METADATA, session_copy
from piflog.recording.mcapwrite import set_compression, write_chunk
from piflog.scene import NoiseModel

_PROTOBUF_TYPES: dict[str, type[ProtobufMessage]] = {
    "foxglove.CameraCalibration": CameraCalibration,
    "foxglove.CompressedImage": CompressedImage,
    "foxglove.FrameTransforms": FrameTransforms,
}

#: Compression per chunk class (zstd at level 1, see mcapwrite._zstd_compressor). A simulated
#: trial's bulk chunk (JSON forces, protobuf transforms) shrinks 2.9x (lz4: 2.2x); JPEG frames
#: do not shrink at all and zstd on them made the image write 1.5-3x slower (measured in
#: tests/bench/bench_recording.py, see schemas/README.md).
CHUNK_COMPRESSION: dict[ChunkClass, CompressionType] = {
    "table": CompressionType.ZSTD,
    "bulk": CompressionType.ZSTD,
    "image": CompressionType.NONE,
}


#: Camera frames are handed to the writer thread in batches of about this many bytes.
IMAGE_BATCH_BYTES = 4 * 1024 * 1024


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
    return json.dumps(_jsonable(dict(payload)), separators=(",", ":"), allow_nan=False).encode()


def _timestamp(msg_field: Any, time_ns: int) -> None:
    msg_field.seconds, msg_field.nanos = divmod(int(time_ns), 1_000_000_000)


def frame_transforms(parent: str, poses: Mapping[str, Pose], time_ns: int) -> FrameTransforms:
    """A ``foxglove.FrameTransforms`` with one transform ``parent -> child`` per pose."""
    msg = FrameTransforms()
    msg.ParseFromString(frame_transforms_bytes(parent, poses, time_ns))
    return msg


def _varint(value: int) -> bytes:
    out = bytearray()
    while value > 0x7F:
        out.append((value & 0x7F) | 0x80)
        value >>= 7
    out.append(value)
    return bytes(out)


def _field(tag: bytes, payload: bytes) -> bytes:
    return tag + _varint(len(payload)) + payload


# foxglove.FrameTransform: timestamp = 1, parent_frame_id = 2, child_frame_id = 3,
# translation = 4 (Vector3: x, y, z = 1, 2, 3), rotation = 5 (Quaternion: x, y, z, w = 1..4);
# doubles are fixed64 fields (wire type 1): tags 0x09, 0x11, 0x19, 0x21.


def frame_transforms_bytes(parent: str, poses: Mapping[str, Pose], time_ns: int) -> bytes:
    """The serialized ``foxglove.FrameTransforms`` of ``poses`` (see :func:`frame_transforms`):
    :func:`frame_transforms_series_bytes` for one sample."""
    frames = {
        child: (np.array([pose.position_m], float), np.array([pose.quaternion_xyzw], float))
        for child, pose in poses.items()
    }
    return frame_transforms_series_bytes(parent, [time_ns], frames)[0]


def _timestamp_bytes(time_ns: int) -> bytes:
    """The fields of a ``google.protobuf.Timestamp`` (zero fields left out, as protobuf does)."""
    if time_ns < 0:
        raise InputError(f"time {time_ns} ns: expected >= 0")
    seconds, nanos = divmod(time_ns, 1_000_000_000)
    return _seconds_field(seconds) + (b"\x10" + _varint(nanos) if nanos else b"")


@functools.lru_cache(maxsize=16)
def _seconds_field(seconds: int) -> bytes:
    """A Timestamp's seconds field (cached: a series' samples share their second)."""
    return b"\x08" + _varint(seconds) if seconds else b""


# A transform's translation and rotation (67 bytes): the Vector3 and Quaternion fields, each
# double after its tag; the template holds the tags, the doubles are filled in.
_POSE_TEMPLATE = (
    b"\x22\x1b" + b"\x09" + bytes(8) + b"\x11" + bytes(8) + b"\x19" + bytes(8)  # translation
    + b"\x2a\x24" + b"\x09" + bytes(8) + b"\x11" + bytes(8) + b"\x19" + bytes(8)  # rotation
    + b"\x21" + bytes(8)
)  # fmt: skip
_POSE_DOUBLES_AT = np.array([3, 12, 21, 32, 41, 50, 59])  # where x, y, z, qx, qy, qz, qw go


@functools.lru_cache(maxsize=64)
def _series_layout(
    parent: str, names: tuple[str, ...], stamp_size: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The byte layout of a ``FrameTransforms`` of ``names`` whose timestamp fields take
    ``stamp_size`` bytes: the message with zero stamps and doubles, and the indexes where the
    stamp (once per transform) and the 7 doubles of each transform go."""
    parent_field = _field(b"\x12", parent.encode())
    template, stamp_at, doubles_at = bytearray(), [], []
    for name in names:
        # a FrameTransform: 0x0a len, then [0x0a stamp_size stamp][parent][child][pose]
        child = _field(b"\x1a", name.encode())
        body_size = 2 + stamp_size + len(parent_field) + len(child) + len(_POSE_TEMPLATE)
        template += b"\x0a" + _varint(body_size) + b"\x0a" + _varint(stamp_size)
        stamp_at.append(len(template) + np.arange(stamp_size))
        template += bytes(stamp_size) + parent_field + child
        doubles_at.append(len(template) + _POSE_DOUBLES_AT[:, None] + np.arange(8))
        template += _POSE_TEMPLATE
    return (
        np.frombuffer(bytes(template), dtype=np.uint8),
        np.concatenate(stamp_at),
        np.concatenate(doubles_at).ravel(),
    )


def frame_transforms_series_bytes(
    parent: str,
    t_ns: Sequence[int] | np.ndarray,
    frames: Mapping[str, tuple[np.ndarray, np.ndarray]],
) -> list[bytes]:
    """The serialized ``foxglove.FrameTransforms`` of every sample of a pose series: message i
    holds, for each child, the pose ``frames[child] = (positions (S, 3), quaternions (S, 4))``
    at row i, stamped ``t_ns[i]``.

    Written straight in protobuf's wire format, by numpy: messages whose timestamps encode to
    the same length have the same layout, so each such group is one byte array, a template
    with the stamps and doubles filled in by two indexed copies (a simulated trial logs ~50 of
    these messages of 8 transforms; packing them field by field in Python cost more than the
    rest of its recording). Doubles are written even when zero (a protobuf writer would leave
    them out); a reader gets the same message.
    """
    times = np.asarray(t_ns, dtype=np.int64).reshape(-1)
    names = tuple(frames)
    values = np.empty((len(times), len(names), 7), dtype="<f8")
    for b, name in enumerate(names):
        positions, quaternions = (np.asarray(a, dtype=float) for a in frames[name])
        if positions.shape != (len(times), 3) or quaternions.shape != (len(times), 4):
            raise InputError(f"pose series {name}: expected ({len(times)}, 3) and (.., 4) arrays")
        values[:, b, :3] = positions
        values[:, b, 3:] = quaternions
    value_bytes = values.view(np.uint8).reshape(len(times), -1)
    stamps = [_timestamp_bytes(t) for t in times.tolist()]
    groups: dict[int, list[int]] = {}
    for i, stamp in enumerate(stamps):
        groups.setdefault(len(stamp), []).append(i)
    out = [b""] * len(times)
    for stamp_size, rows in groups.items():
        template, stamp_at, doubles_at = _series_layout(parent, names, stamp_size)
        grid = np.empty((len(rows), len(template)), dtype=np.uint8)
        grid[:] = template
        stamp_grid = np.frombuffer(b"".join(stamps[i] for i in rows), dtype=np.uint8)
        grid[:, stamp_at] = np.tile(stamp_grid.reshape(len(rows), stamp_size), len(names))
        grid[:, doubles_at] = value_bytes if len(rows) == len(times) else value_bytes[rows]
        flat, size = grid.tobytes(), len(template)
        for j, i in enumerate(rows):
            out[i] = flat[j * size : (j + 1) * size]
    return out


def compressed_image_parts(
    data: bytes, *, format: str, frame_id: str, time_ns: int
) -> tuple[bytes, bytes]:
    """A serialized ``foxglove.CompressedImage`` as (head, data): the message is ``head + data``.

    The frame's bytes are never copied here; the writer copies them once, into the file.
    Fields: timestamp = 1, frame_id = 4, format = 3, data = 2 (data last, any order is valid).
    """
    head = b"".join(
        (
            _field(b"\x0a", _timestamp_bytes(int(time_ns))),
            _field(b"\x22", frame_id.encode()) if frame_id else b"",
            _field(b"\x1a", format.encode()) if format else b"",
            b"\x12",
            _varint(len(data)),
        )
    )
    return head, data


def camera_calibration(intrinsics: CameraIntrinsics, time_ns: int) -> CameraCalibration:
    msg = CameraCalibration()
    _timestamp(msg.timestamp, time_ns)
    msg.frame_id = intrinsics.frame_id
    msg.width, msg.height = intrinsics.width, intrinsics.height
    msg.distortion_model = intrinsics.distortion_model
    msg.D.extend(intrinsics.d)
    msg.K.extend(intrinsics.k)
    msg.R.extend((1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0))
    k = intrinsics.k
    msg.P.extend((k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0))
    return msg


# --------------------------------------------------------------------------- the writer thread

# Queue items: (channel, log_time_ns, payload, sequence) for a message, a list of them for a
# trial's held messages (one queue operation per trial, not per message), a _Marker for control.
_Item = tuple[Channel, int, bytes, int]
# A camera frame: its payload in parts (see compressed_image_parts), joined only in the file.
_ImageItem = tuple[Channel, int, tuple[bytes, ...], int]


@dataclass(frozen=True)
class _Images:
    """A batch of camera frames for the writer thread."""

    items: list[_ImageItem]


@dataclass(frozen=True)
class _Marker:
    kind: str  # "trial_end" | "close" | "sync" | "abort"
    done: threading.Event | None = None


class _FileWriter:
    """Owns the MCAP ``Writer``; runs only on the writer thread."""

    def __init__(self, stream: IO[bytes], chunk_size: int, fsync_interval_s: float) -> None:
        self._stream = stream
        self._writer = Writer(stream, chunk_size=chunk_size, compression=CompressionType.NONE)
        self._writer.start(profile="", library=f"piflog {piflog.__version__}")
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._held: dict[ChunkClass, list[tuple[Channel, int, bytes, int]]] = {
            "table": [],
            "bulk": [],
        }
        self._held_bytes = 0
        self._held_limit = chunk_size
        self._images: list[tuple[int, int, tuple[bytes, ...], int]] = []  # id, time, parts, seq
        self._images_bytes = 0
        self._fsync_interval_s = fsync_interval_s
        self._last_fsync = time.monotonic()
        # Every channel is registered up front: its schema and channel records then go into
        # the first chunk (with the session record), before any image chunk, which this
        # writer writes itself (see write_chunk) and which a linear scan of a torn file can
        # only read if it knows the channel already.
        for channel in ch.ALL:
            if channel is not ch.LABEL:
                self._channel_id(channel)
        self._records_written = False  # see _write_held
        self._session_copy: bytes | None = None  # see finish

    def _channel_id(self, channel: Channel) -> int:
        cid = self._channel_ids.get(channel.topic)
        if cid is not None:
            return cid
        sid = self._schema_ids.get(channel.schema)
        if sid is None:
            if channel.is_json:
                sid = self._writer.register_schema(
                    channel.schema, "jsonschema", ch.json_schema_bytes(channel.schema)
                )
            else:
                sid = register_schema(self._writer, _PROTOBUF_TYPES[channel.schema])
            self._schema_ids[channel.schema] = sid
        encoding = "json" if channel.is_json else "protobuf"
        cid = self._writer.register_channel(channel.topic, encoding, sid)
        self._channel_ids[channel.topic] = cid
        return cid

    def _add(self, channel: Channel, log_time: int, payload: bytes, sequence: int) -> None:
        self._writer.add_message(
            self._channel_id(channel), log_time, payload, publish_time=log_time, sequence=sequence
        )

    def images(self, items: list[_ImageItem]) -> None:
        for channel, log_time, parts, sequence in items:
            self._images.append((self._channel_id(channel), log_time, parts, sequence))
            self._images_bytes += sum(len(part) for part in parts)
            if self._images_bytes >= self._held_limit:
                self._write_images()

    def message(self, channel: Channel, log_time: int, payload: bytes, sequence: int) -> None:
        if channel is ch.SESSION:
            self._session_copy = payload
        if channel.chunk == "image":
            self.images([(channel, log_time, (payload,), sequence)])
            return
        self._held[channel.chunk].append((channel, log_time, payload, sequence))
        self._held_bytes += len(payload)
        if self._held_bytes > self._held_limit:  # a long trial: bound the memory it holds
            self._write_held("bulk")

    def _write_held(self, chunk: ChunkClass) -> None:
        held = self._held[chunk]
        if not held:
            return
        self._write_images()  # end the image chunk in progress
        if self._records_written:
            # one chunk straight to the file, as for images: the mcap writer's per-message
            # Python was most of the recording's time per simulated trial
            messages: list[tuple[int, int, tuple[bytes, ...], int]] = [
                (self._channel_id(c), t, (payload,), seq) for c, t, payload, seq in held
            ]
            write_chunk(self._writer, self._stream, messages, CHUNK_COMPRESSION[chunk])
        else:
            # the first chunk (the session record's) goes through the mcap writer: it also
            # carries the schema and channel records registered at open, which a linear scan
            # needs before any message
            set_compression(self._writer, CHUNK_COMPRESSION[chunk])
            for item in held:
                self._add(*item)
            self._writer.flush()
            self._records_written = True
        self._held_bytes -= sum(len(item[2]) for item in held)
        held.clear()

    def _write_images(self) -> None:
        write_chunk(self._writer, self._stream, self._images, CHUNK_COMPRESSION["image"])
        self._images.clear()
        self._images_bytes = 0

    def end_trial(self, *, force_sync: bool = False) -> None:
        # images, then bulk, then table: the outcome (in the table chunk) is what marks a
        # trial complete, so a complete trial has all its data before it in the file
        self._write_images()
        self._write_held("bulk")
        self._write_held("table")
        now = time.monotonic()
        if force_sync or now - self._last_fsync >= self._fsync_interval_s:
            self._writer.flush()
            os.fsync(self._stream.fileno())
            self._last_fsync = now

    def finish(self) -> None:
        self.end_trial()
        if self._session_copy is not None:
            # a copy of the session record in a Metadata record, indexed in the summary: the
            # reader finds it there when the first chunk (which holds the record) is damaged
            self._writer.add_metadata(SESSION_METADATA, session_copy(self._session_copy))
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())


class Recorder:
    """Writes one MCAP recording. Refuses to overwrite: the file must not exist.

    Use as a context manager; closing writes the summary and indexes. ``chunk_size`` bounds the
    image chunks and the bulk data held for a long trial.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        session: SessionInfo,
        *,
        chunk_size: int = 4 * 1024 * 1024,
        fsync_interval_s: float = 1.0,
        queue_size: int = 4096,
    ) -> None:
        self.path = Path(path)
        self.session = session
        self._chunk_size = chunk_size
        self._fsync_interval_s = fsync_interval_s
        self._queue: queue.Queue[_Item | list[_Item] | _Images | _Marker] = queue.Queue(
            maxsize=queue_size
        )
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._trial_count = 0
        self._open_trial: TrialLog | None = None
        self._lock = threading.Lock()
        self._closed = False
        # Camera frames go to the writer thread in batches of about IMAGE_BATCH_BYTES: one
        # queue hand-over per frame made the two threads fight for the GIL and doubled the
        # CPU time of writing images. Frames are not on disk before their chunk ends anyway.
        self._images: list[_ImageItem] = []
        self._images_bytes = 0
        self._images_lock = threading.Lock()
        # held by whoever writes to the file: the writer thread, or a closing trial that finds
        # the writer idle and writes its own chunks (no hand-over between threads)
        self._io_lock = threading.Lock()
        self._file_writer: _FileWriter | None = None

    # -- life cycle

    def __enter__(self) -> Recorder:
        self.open()
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def open(self) -> None:
        if not self.path.parent.is_dir():
            raise InputError(f"{self.path}: folder {self.path.parent} does not exist")
        try:
            stream = open(self.path, "xb")  # noqa: SIM115 (the writer thread closes it); "x": never overwrite
        except FileExistsError:
            raise RecordingExistsError(
                f"{self.path}: already exists; piflog never overwrites a recording"
            ) from None
        file_writer = _FileWriter(stream, self._chunk_size, self._fsync_interval_s)
        self._file_writer = file_writer
        self._thread = threading.Thread(
            target=self._run, args=(file_writer, stream), name=f"piflog-writer:{self.path.name}"
        )
        self._thread.daemon = True
        self._thread.start()
        now = self.session.created_ns
        self._put((ch.SESSION, now, encode_json(self.session.to_message()), 0))
        if self.session.camera is not None:
            self.log_calibration(self.session.camera, time_ns=now)
        self._put(_Marker("trial_end"))  # the session record reaches the disk at once

    def _run(self, file_writer: _FileWriter, stream: IO[bytes]) -> None:
        try:
            while True:
                item = self._queue.get()
                with self._io_lock:
                    if isinstance(item, _Marker):
                        if item.kind == "abort":  # writing failed elsewhere: just stop
                            return
                        if item.kind == "close":
                            file_writer.finish()
                            return
                        file_writer.end_trial(force_sync=item.kind == "sync")
                        if item.done is not None:
                            item.done.set()
                    elif isinstance(item, _Images):
                        file_writer.images(item.items)
                    elif isinstance(item, list):
                        for message in item:
                            file_writer.message(*message)
                    else:
                        file_writer.message(*item)
                    self._queue.task_done()
        except BaseException as exc:  # kept and raised on the caller's thread
            self._error = exc
            while True:  # unblock producers and any waiter
                try:
                    item = self._queue.get_nowait()
                except queue.Empty:
                    break
                if isinstance(item, _Marker) and item.done is not None:
                    item.done.set()
        finally:
            with self._io_lock:
                stream.close()

    def _check(self) -> None:
        if self._error is not None:
            raise RecordingError(f"{self.path}: writing failed: {self._error}") from self._error
        if self._thread is None or self._closed:
            raise RecordingError(f"{self.path}: recorder is not open")

    def _put(self, item: _Item | list[_Item] | _Images | _Marker) -> None:
        self._check()
        while True:
            try:
                self._queue.put(item, timeout=0.5)
                return
            except queue.Full:
                self._check()

    def _put_image(self, item: _ImageItem) -> None:
        with self._images_lock:
            self._images.append(item)
            self._images_bytes += sum(len(part) for part in item[2])
            if self._images_bytes >= IMAGE_BATCH_BYTES:
                self._put_images()

    def _put_images(self) -> None:
        """Hand the batched frames to the writer thread (call with ``_images_lock`` held)."""
        if self._images:
            batch, self._images, self._images_bytes = self._images, [], 0
            self._put(_Images(batch))

    def _flush_images(self) -> None:
        with self._images_lock:
            self._put_images()

    def sync(self) -> None:
        """Write everything logged so far and fsync it; returns once it is on disk."""
        done = threading.Event()
        self._flush_images()
        self._put(_Marker("sync", done))
        while not done.wait(0.5):
            self._check()
        self._check()

    def close(self) -> None:
        """Write the summary and close the file. Safe to call twice."""
        if self._closed or self._thread is None:
            return
        if self._open_trial is not None:
            self._open_trial.close()
        if self._error is None:
            self._flush_images()
            self._queue.put(_Marker("close"))
        elif self._thread.is_alive():
            # a write failed on a closing trial's thread (:meth:`_write_now`): the writer
            # thread still waits for work; without this it waited forever
            self._queue.put(_Marker("abort"))
        self._thread.join()
        self._closed = True
        if self._error is not None:
            raise RecordingError(f"{self.path}: writing failed: {self._error}") from self._error

    # -- logging

    @property
    def trial_count(self) -> int:
        """Trials begun in this file so far."""
        return self._trial_count

    def log(self, channel: Channel, payload: bytes, *, time_ns: int, trial: int = 0) -> None:
        """Low-level: enqueue one encoded message (``trial`` 0 = outside any trial)."""
        if channel.chunk == "image":
            self._check()
            self._put_image((channel, int(time_ns), (payload,), trial))
        else:
            self._put((channel, int(time_ns), payload, trial))

    def log_calibration(self, intrinsics: CameraIntrinsics, *, time_ns: int | None = None) -> None:
        t = time.time_ns() if time_ns is None else time_ns
        msg = camera_calibration(intrinsics, t)
        self.log(ch.CAMERA_CALIBRATION, msg.SerializeToString(), time_ns=t)

    def trial(
        self,
        params: ActionParams,
        *,
        rep: int = 1,
        seed: int | None = None,
        key: str | None = None,
        blind: bool | None = None,
        perturbation: Perturbation | None = None,
        path: Sequence[Mapping[str, Any]] | None = None,
        time_ns: int | None = None,
    ) -> TrialLog:
        """Begin the next trial. ``key`` identifies it within the session (default
        ``x=..,phi=..,rep=..``); a resumed sweep writes the same key again in a new file."""
        self._check()
        with self._lock:
            if self._open_trial is not None:
                raise RecordingError(f"{self.path}: trial {self._open_trial.number} is still open")
            if rep < 1:
                raise InputError(f"rep {rep}: expected an integer >= 1")
            self._trial_count += 1
            start = time.time_ns() if time_ns is None else int(time_ns)
            log = TrialLog(
                self,
                number=self._trial_count,
                params=params,
                rep=rep,
                start_ns=start,
            )
            self._open_trial = log
        start_msg = {
            "trial": log.number,
            "key": key or f"{params},rep={rep}",
            "x_mm": float(params.x_mm),
            "phi_deg": float(params.phi_deg),
            "rep": int(rep),
            "seed": seed,
            "blind": self.session.blind if blind is None else bool(blind),
            "perturbation": None if perturbation is None else perturbation.to_dict(),
            "path": None if path is None else list(path),
            "start_ns": start,
        }
        log._log(ch.TRIAL_START, encode_json(start_msg), start)
        return log

    def _trial_closed(self, log: TrialLog, held: list[_Item]) -> None:
        with self._lock:
            if self._open_trial is log:
                self._open_trial = None
        # Wait until the trial's chunks are written and flushed to the OS: once the trial has
        # ended for the caller, a SIGKILL can no longer lose it. (A sweep keeps every core
        # busy, so overlapping the write with the next trial would gain nothing.)
        self._flush_images()
        if self._write_now(held):
            return
        done = threading.Event()
        self._put(held)
        self._put(_Marker("trial_end", done))
        while not done.wait(0.5):
            self._check()
        self._check()

    def _write_now(self, held: list[_Item]) -> bool:
        """Write a closing trial's chunks on the calling thread if the writer thread has
        nothing queued or in hand (the usual case in a sweep): the same writes in the same
        order, without waking another thread and waiting for it. False: queue them instead."""
        with self._io_lock:
            writer = self._file_writer
            if writer is None or self._error is not None or self._queue.unfinished_tasks:
                return False
            try:
                for message in held:
                    writer.message(*message)
                writer.end_trial()
            except BaseException as exc:
                self._error = exc
                raise RecordingError(f"{self.path}: writing failed: {exc}") from exc
        return True


class TrialLog:
    """Logs one trial. Made by :meth:`Recorder.trial`; a context manager.

    Times are MCAP log times in ns; each ``time_ns`` defaults to now. A simulator passes its own
    clock. The trial is complete once :meth:`set_outcome` has been called.
    """

    def __init__(
        self, recorder: Recorder, *, number: int, params: ActionParams, rep: int, start_ns: int
    ) -> None:
        self._rec = recorder
        self.number = number
        self.params = params
        self.rep = rep
        self.start_ns = start_ns
        self.frames = 0
        self._outcome_written = False
        self._closed = False
        # Table and bulk messages wait here until the trial ends (list.append is atomic, so a
        # camera thread may log at the same time); images go to the writer at once.
        self._held: list[_Item] = []

    def __enter__(self) -> TrialLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    @property
    def complete(self) -> bool:
        return self._outcome_written

    def close(self) -> None:
        """End the trial: its messages are written and flushed to the OS before this returns
        (so it survives a SIGKILL; fsync follows within ``fsync_interval_s``). Without an
        outcome the trial stays incomplete (the reader leaves it out unless asked)."""
        if self._closed:
            return
        self._closed = True
        held, self._held = self._held, []
        self._rec._trial_closed(self, held)

    def _log(self, channel: Channel, payload: bytes, time_ns: int | None) -> int:
        if self._closed:
            raise RecordingError(f"trial {self.number} is closed")
        t = time.time_ns() if time_ns is None else int(time_ns)
        if channel.chunk == "image":
            self._rec.log(channel, payload, time_ns=t, trial=self.number)
        else:
            self._held.append((channel, t, payload, self.number))
        return t

    def _json(self, channel: Channel, payload: Mapping[str, Any], time_ns: int | None) -> int:
        return self._log(channel, encode_json({"trial": self.number, **payload}), time_ns)

    def log_image(
        self,
        image: bytes | np.ndarray,
        *,
        format: str = "jpeg",
        time_ns: int | None = None,
        frame_id: str = "camera",
        jpeg_quality: int = 90,
    ) -> int:
        """Log a camera frame: encoded bytes (``format`` names them) or a BGR/gray array, which
        is JPEG-encoded here. Returns the frame's log time."""
        if isinstance(image, np.ndarray):
            import cv2

            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
            if not ok:
                raise RecordingError("JPEG encoding of a frame failed")
            data, format = buf.tobytes(), "jpeg"
        else:
            data = bytes(image)
        if self._closed:
            raise RecordingError(f"trial {self.number} is closed")
        t = time.time_ns() if time_ns is None else int(time_ns)
        parts = compressed_image_parts(data, format=format, frame_id=frame_id, time_ns=t)
        self._rec._put_image((ch.CAMERA_IMAGE, t, parts, self.number))
        self.frames += 1
        return t

    def log_transforms(
        self,
        poses: Mapping[str, Pose],
        *,
        parent: str = "world",
        channel: Channel = ch.WORLD_TF,
        time_ns: int | None = None,
    ) -> int:
        """Log ``parent -> child`` transforms: ground truth on ``/world/tf`` (parent ``world``),
        marker detections on ``/markers/poses`` (parent ``camera``)."""
        t = time.time_ns() if time_ns is None else int(time_ns)
        return self._log(channel, frame_transforms_bytes(parent, poses, t), t)

    def log_transform_series(
        self,
        t_ns: Sequence[int] | np.ndarray,
        frames: Mapping[str, tuple[np.ndarray, np.ndarray]],
        *,
        parent: str = "world",
        channel: Channel = ch.WORLD_TF,
        static: Mapping[str, Pose] | None = None,
    ) -> None:
        """Log a series of ``parent -> child`` transforms at once: one ``FrameTransforms`` per
        sample time, ``frames[child] = (positions (S, 3) m, quaternions (S, 4) xyzw)``; the
        ``static`` poses (bodies that do not move) only in the first message. The messages are
        those :meth:`log_transforms` would write sample by sample."""
        payloads = frame_transforms_series_bytes(parent, t_ns, frames)
        if static and payloads:
            # serialized messages concatenate into one: the repeated transforms append
            payloads[0] += frame_transforms_bytes(parent, static, int(t_ns[0]))
        for t, payload in zip(t_ns, payloads, strict=True):
            self._log(channel, payload, int(t))

    def log_contact_forces(
        self,
        t_ns: Sequence[int] | np.ndarray,
        *,
        hole_n: Sequence[float] | np.ndarray,
        crate_n: Sequence[float] | np.ndarray,
        hole_filtered_n: Sequence[float] | np.ndarray,
        crate_filtered_n: Sequence[float] | np.ndarray,
        filter: str,
        contact_n: Sequence[float] | np.ndarray | None = None,
        contact_filtered_n: Sequence[float] | np.ndarray | None = None,
    ) -> int:
        """Log a batch of force samples (newtons): many physics steps in one message, values
        kept to 0.1 mN; ``contact_n`` is the total bottle-crate force (both or neither of the
        contact series). Encoded by orjson straight from the arrays (~14x faster than json on
        these float lists; the values were checked finite, which orjson would not do)."""
        times = np.asarray(t_ns, dtype=np.int64)
        if (contact_n is None) != (contact_filtered_n is None):
            raise InputError("contact forces: give both contact_n and contact_filtered_n")
        given = [hole_n, crate_n, hole_filtered_n, crate_filtered_n]
        if contact_n is not None and contact_filtered_n is not None:
            given += [contact_n, contact_filtered_n]
        series = [np.round(np.asarray(s, dtype=float), 4) for s in given]
        if times.ndim != 1 or any(s.shape != times.shape for s in series):
            raise InputError("contact forces: every series must be 1-D and as long as t_ns")
        if not all(np.isfinite(s).all() for s in series):
            raise InputError("contact forces: values must be finite")
        payload = {
            "trial": self.number,
            "t_ns": times,
            "hole_n": series[0],
            "crate_n": series[1],
            "hole_filtered_n": series[2],
            "crate_filtered_n": series[3],
            "filter": str(filter),
        }
        if len(series) == 6:
            payload["contact_n"] = series[4]
            payload["contact_filtered_n"] = series[5]
        data = orjson.dumps(payload, option=orjson.OPT_SERIALIZE_NUMPY)
        return self._log(ch.CONTACT_FORCE, data, int(times[0]) if len(times) else None)

    def log_wrench(
        self,
        t_ns: Sequence[int] | np.ndarray,
        *,
        force_n: np.ndarray,
        torque_nm: np.ndarray,
        contact_filtered_n: Sequence[float] | np.ndarray,
        frame_id: str,
        filter: str,
        joint_positions_rad: np.ndarray | None = None,
    ) -> int:
        """Log a batch of measured wrench samples (``/piflog/trial/wrench``): ``force_n`` and
        ``torque_nm`` (N, 3) in ``frame_id``, the filtered force magnitude beside the raw one
        (``contact_n`` = |F|, computed here); values kept to 0.1 mN (mN·m). Encoded by orjson
        straight from the arrays, as :meth:`log_contact_forces`."""
        times = np.asarray(t_ns, dtype=np.int64)
        force = np.asarray(force_n, dtype=float)
        torque = np.asarray(torque_nm, dtype=float)
        filtered = np.asarray(contact_filtered_n, dtype=float)
        n = len(times)
        if (
            times.ndim != 1
            or force.shape != (n, 3)
            or torque.shape != (n, 3)
            or (filtered.shape != (n,))
        ):
            raise InputError("wrench: t_ns (N,), force and torque (N, 3), filtered (N,) expected")
        joints = None if joint_positions_rad is None else np.asarray(joint_positions_rad, float)
        if joints is not None and (joints.ndim != 2 or len(joints) != n):
            raise InputError("wrench: joint positions must be (N, joints)")
        arrays = [force, torque, filtered, *([] if joints is None else [joints])]
        if not all(np.isfinite(a).all() for a in arrays):
            raise InputError("wrench: values must be finite")
        payload: dict[str, Any] = {
            "trial": self.number,
            "t_ns": times,
            "fx_n": np.round(force[:, 0], 4),
            "fy_n": np.round(force[:, 1], 4),
            "fz_n": np.round(force[:, 2], 4),
            "tx_nm": np.round(torque[:, 0], 4),
            "ty_nm": np.round(torque[:, 1], 4),
            "tz_nm": np.round(torque[:, 2], 4),
            "contact_n": np.round(np.linalg.norm(force, axis=1), 4),
            "contact_filtered_n": np.round(filtered, 4),
            "frame_id": str(frame_id),
            "filter": str(filter),
        }
        if joints is not None:
            payload["joint_positions_rad"] = np.round(joints, 6)
        data = orjson.dumps(payload, option=orjson.OPT_SERIALIZE_NUMPY)
        return self._log(ch.WRENCH, data, int(times[0]) if n else None)

    def log_phase(self, phase: str, *, index: int, start_ns: int, end_ns: int) -> int:
        payload = {"phase": phase, "index": index, "start_ns": start_ns, "end_ns": end_ns}
        return self._json(ch.PHASE, payload, start_ns)

    def log_detections(
        self,
        *,
        frame: int,
        image_ns: int,
        detections: Iterable[Mapping[str, Any]],
        clahe: bool = True,
    ) -> int:
        """Log one frame's ArUco detections (JSON; log their poses with :meth:`log_transforms`
        on ``/markers/poses`` as well). A frame with no detection is logged too."""
        payload = {
            "frame": frame,
            "image_ns": image_ns,
            "clahe": clahe,
            "detections": [dict(d) for d in detections],
        }
        return self._json(ch.MARKER_DETECTIONS, payload, image_ns)

    def log_servo_step(self, step: Mapping[str, Any], *, time_ns: int | None = None) -> int:
        return self._json(ch.SERVO, step, time_ns)

    def set_outcome(self, outcome: TrialOutcome, *, end_ns: int | None = None) -> int:
        """Write the outcome: the trial is complete. Call it once, last."""
        if self._outcome_written:
            raise RecordingError(f"trial {self.number}: outcome already written")
        end = time.time_ns() if end_ns is None else int(end_ns)
        payload = {**outcome.to_dict(), "start_ns": self.start_ns, "end_ns": end}
        t = self._json(ch.OUTCOME, payload, end)
        self._outcome_written = True
        return t
