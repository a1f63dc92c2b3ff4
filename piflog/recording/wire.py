"""The protobuf messages of piflog's Foxglove channels, laid out in wire format: transforms
(one pose or a whole pose series), compressed camera frames and the camera calibration, and
the reading back of a pose written here without parsing the whole message.
"""

from __future__ import annotations

import functools
import struct
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from google.protobuf.message import Message as ProtobufMessage
from mcap.records import Schema
from mcap_protobuf.schema import build_file_descriptor_set

from piflog.errors import InputError, NotARecordingError
from piflog.model import CameraIntrinsics, Pose
from piflog.recording.channels import Channel, json_schema_bytes

_PROTOBUF_TYPES: dict[str, type[ProtobufMessage]] = {
    "foxglove.CameraCalibration": CameraCalibration,
    "foxglove.CompressedImage": CompressedImage,
    "foxglove.FrameTransforms": FrameTransforms,
}


def protobuf_class(schema_name: str) -> type[ProtobufMessage]:
    """The protobuf message class of one of piflog's Foxglove schemas."""
    try:
        return _PROTOBUF_TYPES[schema_name]
    except KeyError:
        raise NotARecordingError(f"unknown protobuf schema {schema_name!r}") from None


def own_schema(channel: Channel) -> Schema:
    """piflog's own schema record for one of its channels (its id 0: a writer gives it one):
    the JSON Schema of ``schemas/``, or the protobuf message's file descriptor set. The one
    way the recorder and ``doctor --recover`` make it."""
    if channel.is_json:
        data = json_schema_bytes(channel.schema)
        return Schema(id=0, name=channel.schema, encoding="jsonschema", data=data)
    descriptors = build_file_descriptor_set(protobuf_class(channel.schema)).SerializeToString()
    return Schema(id=0, name=channel.schema, encoding="protobuf", data=descriptors)


def _timestamp(msg_field: Any, time_ns: int) -> None:
    msg_field.seconds, msg_field.nanos = divmod(int(time_ns), 1_000_000_000)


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
    """The serialized ``foxglove.FrameTransforms`` with one transform ``parent -> child`` per
    pose: :func:`frame_transforms_series_bytes` for one sample."""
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
# The same 67 bytes read back: the tags before each double, then the double
_POSE_READ = struct.Struct("<3sdBdBd3sdBdBdBd")
_POSE_TAGS = _POSE_READ.unpack(_POSE_TEMPLATE)[0::2]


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
        child = _child_field(name)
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


@functools.lru_cache(maxsize=64)
def _child_field(name: str) -> bytes:
    """A FrameTransform's child_frame_id field."""
    return _field(b"\x1a", name.encode())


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


def written_pose(data: bytes, child: str) -> tuple[float, ...] | None:
    """(x, y, z, qx, qy, qz, qw) of ``child``'s transform in a serialized ``FrameTransforms``
    laid out as :func:`frame_transforms_series_bytes` writes it (the child's field, then the
    translation and rotation with every double written), else None: then parse the message.

    Read straight from the bytes, ~10x cheaper than parsing the whole message."""
    name = _child_field(child)
    at = data.find(name)
    if at < 0 or at + len(name) + _POSE_READ.size > len(data):
        return None
    v = _POSE_READ.unpack_from(data, at + len(name))
    if v[0::2] != _POSE_TAGS:
        return None
    return v[1::2]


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
