"""Import a ROS 1 or ROS 2 bag (the ``rosbags`` library, no ROS install) as a piflog recording.

Read: ``sensor_msgs/Image`` or ``CompressedImage`` frames (JPEG kept as is, raw images
JPEG-encoded), ``sensor_msgs/CameraInfo`` (the first one becomes the session's calibration),
and aruco_ros ``geometry_msgs/PoseStamped`` marker poses, each topic named as a marker
(``/aruco/m1/pose=m1`` -> child frame ``marker_m1`` of ``camera`` on ``/markers/poses``).
Trials and labels come from a CSV ``trial,start_s,end_s[,d]`` in seconds from the bag's start
(optional columns ``x_mm``, ``phi_deg`` give each trial's parameter set; ``note`` a note).

Forces: a ``geometry_msgs/WrenchStamped`` topic (a wrist F/T sensor) is recorded into each
trial as ``record real --wrench`` does (``/piflog/trial/wrench``, the filtered peak in the
outcome, the suggested d), and the robot's TCP pose from a ``PoseStamped`` topic or a TF child
frame (``tf2_msgs/TFMessage``) on ``/robot/tcp`` (``base -> tcp``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from piflog.csvfiles import read_csv_rows
from piflog.errors import InputError
from piflog.model import ActionParams, CameraIntrinsics, OutcomeLabel, Pose, TrialOutcome
from piflog.recording import Recorder, SessionInfo, TrialLog
from piflog.recording import channels as ch
from piflog.scene import role_problem
from piflog.sessions.wrench.record import WrenchSeries, log_tcp_poses, record_wrench, suggest_label
from piflog.vision.calibration import CAMERA_FRAME

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
POSE_TYPE = "geometry_msgs/msg/PoseStamped"
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
WRENCH_TYPE = "geometry_msgs/msg/WrenchStamped"
TF_TYPE = "tf2_msgs/msg/TFMessage"
TRIALS_OPTIONAL = ("d", "x_mm", "phi_deg", "note")


@dataclass(frozen=True)
class TrialSpan:
    trial: int
    start_s: float
    end_s: float
    d: OutcomeLabel | None = None
    params: ActionParams = field(default_factory=lambda: ActionParams(0.0, 0.0))
    note: str = ""


@dataclass
class ImportResult:
    path: Path
    trials: int = 0
    images: dict[int, int] = field(default_factory=dict)  # per trial
    poses: dict[int, int] = field(default_factory=dict)
    outside: int = 0  # messages outside every trial, not imported
    wrench: dict[int, int] = field(default_factory=dict)  # wrench samples per trial
    tcp: dict[int, int] = field(default_factory=dict)  # TCP poses per trial
    peak_force_n: dict[int, float] = field(default_factory=dict)
    camera: CameraIntrinsics | None = None
    warnings: list[str] = field(default_factory=list)


def read_trials_csv(path: str | os.PathLike[str]) -> tuple[list[TrialSpan], bool]:
    """The trials CSV; returns the spans and whether it gave parameter sets."""
    p = Path(path)
    header, rows = read_csv_rows(
        p, what="trials", required=("trial", "start_s", "end_s"), optional=TRIALS_OPTIONAL
    )
    if ("x_mm" in header) != ("phi_deg" in header):
        raise InputError(f"trials {p}: x_mm and phi_deg come together (one is missing)")
    has_params = "x_mm" in header
    spans: list[TrialSpan] = []
    for row in rows:
        cell, line = row.cells, row.line
        try:
            trial, start, end = int(cell["trial"]), float(cell["start_s"]), float(cell["end_s"])
            params = (
                ActionParams(float(cell["x_mm"]), float(cell["phi_deg"]))
                if has_params
                else ActionParams(0.0, 0.0)
            )
        except ValueError:
            raise InputError(
                f"trials {p}:{line}: trial must be an integer, start_s/end_s (and x_mm, phi_deg) "
                "numbers"
            ) from None
        if trial != len(spans) + 1:
            raise InputError(f"trials {p}:{line}: trial {trial}, expected {len(spans) + 1}")
        if not 0 <= start <= end or (spans and start <= spans[-1].end_s):
            raise InputError(
                f"trials {p}:{line}: {start}..{end} s must be >= 0, in order, not overlapping"
            )
        d = OutcomeLabel.parse(cell["d"], what=f"trials {p}:{line}: d") if cell.get("d") else None
        spans.append(TrialSpan(trial, start, end, d, params, cell.get("note", "")))
    return spans, has_params


class TopicError(InputError):
    """A topic given for ``what`` (``image``, ``pose``, ``camera_info``) cannot be used."""

    def __init__(self, what: str, detail: str) -> None:
        self.what, self.detail = what, detail
        super().__init__(f"{what.replace('_', ' ')} {detail}")


def parse_pose_topics(specs: Sequence[str]) -> dict[str, str]:
    """``TOPIC=ROLE`` (``/aruco/m1/pose=m1``; roles m1, m2, m3) -> {topic: frame name}."""
    out: dict[str, str] = {}
    for spec in specs:
        topic, sep, name = spec.partition("=")
        name = name.strip().removeprefix("marker_")
        if not sep or not topic.strip() or not name:
            raise TopicError("pose", f"{spec!r}: expected TOPIC=ROLE, e.g. /aruco/m1/pose=m1")
        problem = role_problem(name)
        if problem is not None:
            raise TopicError("pose", f"{spec!r}: {name!r}: {problem}")
        if topic.strip() in out:
            raise TopicError("pose", f"{spec!r}: topic {topic.strip()} is given twice")
        out[topic.strip()] = f"marker_{name}"
    return out


def parse_tcp_topic(spec: str) -> tuple[str, str | None]:
    """``TOPIC`` (a PoseStamped topic) or ``TOPIC=CHILD`` (the child frame ``CHILD`` on a TF
    topic, e.g. ``/tf=tool0``) -> (topic, child or None)."""
    topic, sep, child = spec.partition("=")
    topic, child = topic.strip(), child.strip()
    if not topic or (sep and not child):
        raise TopicError("tcp", f"{spec!r}: expected TOPIC (PoseStamped) or TOPIC=CHILD (TF)")
    return topic, child or None


@dataclass
class _TrialForces:
    """What one trial gathers of the wrench and TCP topics until it is closed."""

    wrench: list[tuple[int, tuple[float, float, float], tuple[float, float, float]]] = field(
        default_factory=list
    )
    tcp: list[tuple[int, tuple[float, ...]]] = field(default_factory=list)

    def series(self) -> WrenchSeries:
        n = len(self.wrench)
        return WrenchSeries(
            np.array([w[0] for w in self.wrench], dtype=np.int64),
            np.array([w[1] for w in self.wrench], dtype=float).reshape(n, 3),
            np.array([w[2] for w in self.wrench], dtype=float).reshape(n, 3),
        )


def _field(msg: Any, *names: str) -> Any:
    """A field by its ROS 2 or ROS 1 name (CameraInfo's ``k`` is ``K`` in ROS 1)."""
    for name in names:
        if hasattr(msg, name):
            return getattr(msg, name)
    raise AttributeError(names[0])


def _intrinsics(msg: Any) -> CameraIntrinsics:
    return CameraIntrinsics(
        width=int(msg.width),
        height=int(msg.height),
        k=tuple(float(v) for v in _field(msg, "k", "K")),
        d=tuple(float(v) for v in _field(msg, "d", "D")) or (0.0,) * 5,
        distortion_model=str(msg.distortion_model or "plumb_bob"),
        frame_id=CAMERA_FRAME,
    )


def _raw_image(msg: Any) -> np.ndarray:
    enc = str(msg.encoding).lower()
    data = np.asarray(msg.data, dtype=np.uint8)
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    rows = data[: h * step].reshape(h, step)
    if enc in ("mono8", "8uc1"):
        return rows[:, :w].copy()
    if enc in ("mono16", "16uc1"):
        img16 = rows[:, : 2 * w].copy().view("<u2" if not msg.is_bigendian else ">u2")
        img8: np.ndarray = (img16 >> 8).astype(np.uint8)  # numpy's stubs type this Any
        return img8
    channels = {"rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4, "8uc3": 3}.get(enc)
    if channels is None:
        raise InputError(
            f"image encoding {msg.encoding!r}: expected mono8, mono16, rgb8, bgr8, rgba8 or bgra8"
        )
    img = rows[:, : w * channels].reshape(h, w, channels)
    conversion = {
        "rgb8": cv2.COLOR_RGB2BGR,
        "rgba8": cv2.COLOR_RGBA2BGR,
        "bgra8": cv2.COLOR_BGRA2BGR,
    }
    return cv2.cvtColor(img, conversion[enc]) if enc in conversion else img.copy()


@dataclass(frozen=True)
class _Topics:
    """The bag's connections to import: images, marker poses (connection id -> marker name),
    wrench, TCP (with its TF child frame), and the CameraInfo ones to read the calibration
    from."""

    image: Any
    poses: dict[int, str]
    wrench: Any
    tcp: Any
    tcp_child: str | None
    info: list[Any]

    def wanted(self, reader: Any) -> list[Any]:
        """The connections whose messages go into the trials, in the bag's order of poses."""
        return (
            ([self.image] if self.image is not None else [])
            + [c for c in reader.connections if c.id in self.poses]
            + [c for c in (self.wrench, self.tcp) if c is not None]
        )


def import_rosbag(
    bag: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    image_topic: str | None,
    pose_topics: Mapping[str, str],
    trials: Sequence[TrialSpan],
    camera_info_topic: str | None = None,
    has_params: bool = True,
    on_progress: Callable[[int, int], None] | None = None,
    wrench_topic: str | None = None,
    tcp_topic: str | None = None,
    tcp_child: str | None = None,
) -> ImportResult:
    """Write the bag's trials into ``output``; ``on_progress(done, total)`` counts messages.
    ``wrench_topic``: WrenchStamped samples; ``tcp_topic``: the TCP pose (PoseStamped, or the
    transform to ``tcp_child`` on a TFMessage topic)."""
    bag_path = Path(bag)
    if not bag_path.exists():
        raise InputError(f"bag {bag_path}: not found (a ROS 1 .bag file or a ROS 2 bag folder)")
    result = ImportResult(Path(output))
    if not has_params:
        result.warnings.append(
            "the trials CSV has no x_mm,phi_deg columns: trials recorded with x=0, phi=0"
        )
    reader = _open_bag(bag_path)
    try:
        topics = _topics(
            reader, image_topic, pose_topics, wrench_topic, tcp_topic, tcp_child, camera_info_topic
        )
        result.camera = _first_camera(reader, topics.info)
        if result.camera is None:
            result.warnings.append("the bag has no sensor_msgs/CameraInfo: no calibration recorded")
        wanted = topics.wanted(reader)
        if not wanted:
            raise InputError(
                "nothing to import: give an image topic, marker pose topics or a wrench topic"
            )
        t0 = int(reader.start_time)
        _check_spans(trials, (int(reader.end_time) - t0) / 1e9)
        session = SessionInfo(
            source="real",
            created_ns=t0,  # the session record and calibration at the bag's start, not now
            camera=result.camera,
            notes=f"imported from ROS bag {bag_path.name}",
            extra={
                "imported_from": str(bag_path),
                "image_topic": image_topic,
                "pose_topics": dict(pose_topics),
                **({} if topics.wrench is None else {"wrench_topic": wrench_topic}),
                **({} if topics.tcp is None else {"tcp_topic": tcp_topic, "tcp_child": tcp_child}),
            },
        )
        with Recorder(output, session) as rec:
            writer = _BagTrials(rec, reader, topics, trials, t0, result)
            try:
                total = sum(c.msgcount for c in wanted)
                for done, (conn, t, raw) in enumerate(reader.messages(connections=wanted), 1):
                    if on_progress is not None and (done % 100 == 0 or done == total):
                        on_progress(done, total)
                    writer.take(conn, t, raw)
                writer.finish()
                result.warnings.extend(_gaps(result, trials, topics, wrench_topic, tcp_topic))
            finally:
                writer.drop()
    finally:
        reader.close()
    return result


def _open_bag(bag_path: Path) -> Any:
    from rosbags.highlevel import AnyReader, AnyReaderError

    try:
        reader = AnyReader([bag_path])
        reader.open()
    except (AnyReaderError, OSError, ValueError) as exc:
        raise InputError(f"bag {bag_path}: not a readable ROS 1 or ROS 2 bag ({exc})") from None
    return reader


def _topics(
    reader: Any,
    image_topic: str | None,
    pose_topics: Mapping[str, str],
    wrench_topic: str | None,
    tcp_topic: str | None,
    tcp_child: str | None,
    camera_info_topic: str | None,
) -> _Topics:
    """The named topics' connections, each checked to be in the bag with the expected type."""
    by_topic = {c.topic: c for c in reader.connections}

    def connection(topic: str, types: Sequence[str], what: str) -> Any:
        conn = by_topic.get(topic)
        if conn is None:
            raise TopicError(
                what, f"{topic}: not in the bag (topics: {', '.join(sorted(by_topic))})"
            )
        if conn.msgtype not in types:
            raise TopicError(what, f"{topic}: type {conn.msgtype}, expected {' or '.join(types)}")
        return conn

    image_conn = connection(image_topic, IMAGE_TYPES, "image") if image_topic else None
    pose_conns = {connection(t, (POSE_TYPE,), "pose").id: name for t, name in pose_topics.items()}
    wrench_conn = connection(wrench_topic, (WRENCH_TYPE,), "wrench") if wrench_topic else None
    tcp_conn = None
    if tcp_topic:
        tcp_conn = connection(tcp_topic, (POSE_TYPE, TF_TYPE), "tcp")
        if tcp_conn.msgtype == TF_TYPE and not tcp_child:
            raise TopicError(
                "tcp", f"{tcp_topic}: a TF topic: name the TCP's child frame, {tcp_topic}=tool0"
            )
        if tcp_conn.msgtype == POSE_TYPE and tcp_child:
            raise TopicError(
                "tcp", f"{tcp_topic}={tcp_child}: a PoseStamped topic has no child frames"
            )
    if camera_info_topic:
        info_conns = [connection(camera_info_topic, (CAMERA_INFO_TYPE,), "camera_info")]
    else:
        info_conns = [c for c in reader.connections if c.msgtype == CAMERA_INFO_TYPE][:1]
    return _Topics(image_conn, pose_conns, wrench_conn, tcp_conn, tcp_child, info_conns)


def _first_camera(reader: Any, info_conns: list[Any]) -> CameraIntrinsics | None:
    """The first CameraInfo's intrinsics (None without one)."""
    # (rosbags reads every connection when given none: a bag without CameraInfo)
    for _, _, raw in reader.messages(connections=info_conns) if info_conns else ():
        return _intrinsics(reader.deserialize(raw, info_conns[0].msgtype))
    return None


def _check_spans(trials: Sequence[TrialSpan], duration_s: float) -> None:
    for span in trials:
        if span.start_s > duration_s:
            raise InputError(
                f"trials: trial {span.trial} ({span.start_s:g}..{span.end_s:g} s) starts after "
                f"the bag ends ({duration_s:.3f} s after its first message; times are seconds "
                "from the bag's start)"
            )


class _BagTrials:
    """The bag's messages, in time order, into the recording's trials: a message inside a
    trial's window goes to that trial, one outside every window is counted in
    ``result.outside``; a trial ends once a message comes after its window (or at the end),
    a trial with no message still recorded."""

    def __init__(
        self,
        rec: Recorder,
        reader: Any,
        topics: _Topics,
        trials: Sequence[TrialSpan],
        t0: int,
        result: ImportResult,
    ) -> None:
        self.rec = rec
        self.reader = reader
        self.topics = topics
        self.trials = trials
        self.spans = [(t0 + round(s.start_s * 1e9), t0 + round(s.end_s * 1e9), s) for s in trials]
        self.result = result
        self.k = 0  # the window the next message may fall in
        self.trial: TrialLog | None = None
        self.forces = _TrialForces()
        self.wrench_frame = "sensor"

    def take(self, conn: Any, t: int, raw: bytes) -> None:
        """One message of ``conn`` at ``t`` (``raw``: as the bag holds it)."""
        spans = self.spans
        while self.k < len(spans) and t > spans[self.k][1]:
            self._close_next()
        if self.k >= len(spans) or t < spans[self.k][0]:
            self.result.outside += 1
            return
        start_ns, _, span = spans[self.k]
        if self.trial is None:
            self.trial = self.rec.trial(span.params, rep=_rep(self.trials, span), time_ns=start_ns)
        self._log(self.trial, span, conn, t, self.reader.deserialize(raw, conn.msgtype))

    def finish(self) -> None:
        """The trials after the last message."""
        while self.k < len(self.spans):
            self._close_next()

    def drop(self) -> None:
        """Close a trial left open by an error."""
        if self.trial is not None:
            self.trial.close()

    def _log(self, trial: TrialLog, span: TrialSpan, conn: Any, t: int, msg: Any) -> None:
        topics, result = self.topics, self.result
        if topics.image is not None and conn.id == topics.image.id:
            _log_image(trial, msg, conn.msgtype, t)
            result.images[span.trial] = result.images.get(span.trial, 0) + 1
        elif topics.wrench is not None and conn.id == topics.wrench.id:
            f, tau = msg.wrench.force, msg.wrench.torque
            self.forces.wrench.append((t, (f.x, f.y, f.z), (tau.x, tau.y, tau.z)))
            self.wrench_frame = str(msg.header.frame_id) or self.wrench_frame
        elif topics.tcp is not None and conn.id == topics.tcp.id:
            self.forces.tcp.extend(_tcp_poses(msg, t, topics.tcp_child))
        else:
            p, q = msg.pose.position, msg.pose.orientation
            pose = Pose((p.x, p.y, p.z), (q.x, q.y, q.z, q.w))
            trial.log_transforms(
                {topics.poses[conn.id]: pose},
                parent=CAMERA_FRAME,
                channel=ch.MARKER_POSES,
                time_ns=t,
            )
            result.poses[span.trial] = result.poses.get(span.trial, 0) + 1

    def _close_next(self) -> None:
        """End the window ``k``'s trial (opened now if no message fell in it)."""
        start_ns, end_ns, span = self.spans[self.k]
        if self.trial is None:  # a trial with no message: still a trial
            self.trial = self.rec.trial(span.params, rep=_rep(self.trials, span), time_ns=start_ns)
        trial, result, forces = self.trial, self.result, self.forces
        d = span.d
        peak, suggested = None, None
        if self.topics.wrench is not None:
            summary = record_wrench(trial, forces.series(), frame_id=self.wrench_frame)
            peak, suggested = summary.peak_n, suggest_label(summary.peak_n)
            result.wrench[span.trial] = summary.samples
            if peak is not None:
                result.peak_force_n[span.trial] = peak
        if forces.tcp:
            poses = np.array([p for _, p in forces.tcp], dtype=float)
            times = np.array([t for t, _ in forces.tcp], dtype=np.int64)
            log_tcp_poses(trial, times, poses[:, :3], poses[:, 3:])
            result.tcp[span.trial] = len(times)
        self.forces = _TrialForces()
        trial.set_outcome(
            TrialOutcome(
                success=None if d is None else d.is_success,
                d=d,
                max_contact_force_n=peak,
                reason=span.note,
                d_suggested=suggested,
            ),
            end_ns=end_ns,
        )
        trial.close()
        self.trial = None
        result.trials += 1
        self.k += 1


def _gaps(
    result: ImportResult,
    trials: Sequence[TrialSpan],
    topics: _Topics,
    wrench_topic: str | None,
    tcp_topic: str | None,
) -> list[str]:
    """The warnings for what the trials' windows missed: wrench samples, TCP poses, or any
    message at all."""
    warnings = []
    if topics.wrench is not None:
        no_force = [s.trial for s in trials if not result.wrench.get(s.trial)]
        if no_force:
            warnings.append(
                f"{wrench_topic}: no wrench sample in the window of "
                f"{'trial' if len(no_force) == 1 else 'trials'} "
                f"{', '.join(map(str, no_force))}: no force recorded"
            )
    if topics.tcp is not None and not result.tcp:
        child = topics.tcp_child
        what = f"a transform to {child}" if child else "a pose"
        warnings.append(f"{tcp_topic}: no trial window holds {what}: no TCP pose recorded")
    empty = [
        s.trial
        for s in trials
        if not result.images.get(s.trial)
        and not result.poses.get(s.trial)
        and not result.wrench.get(s.trial)
    ]
    if empty:
        warnings.append(
            f"trials {', '.join(map(str, empty))}: no image or marker pose in their "
            "window (recorded empty)"
            if len(empty) > 1
            else f"trial {empty[0]}: no image or marker pose in its window (recorded empty)"
        )
    return warnings


def _tcp_poses(msg: Any, t: int, child: str | None) -> list[tuple[int, tuple[float, ...]]]:
    """(time, (x, y, z, qx, qy, qz, qw)) of a PoseStamped, or of each transform to ``child``
    in a TFMessage (its parent taken as the robot's base)."""
    if child is None:
        p, q = msg.pose.position, msg.pose.orientation
        return [(t, (p.x, p.y, p.z, q.x, q.y, q.z, q.w))]
    out: list[tuple[int, tuple[float, ...]]] = []
    for tf in msg.transforms:
        if tf.child_frame_id == child:
            p, q = tf.transform.translation, tf.transform.rotation
            out.append((t, (p.x, p.y, p.z, q.x, q.y, q.z, q.w)))
    return out


def _rep(trials: Sequence[TrialSpan], span: TrialSpan) -> int:
    """The repetition of a trial's parameter set: 1 + earlier trials with the same set."""
    return 1 + sum(1 for s in trials if s.trial < span.trial and s.params == span.params)


def _log_image(trial: TrialLog, msg: Any, msgtype: str, t: int) -> None:
    if msgtype.endswith("CompressedImage"):
        fmt = str(msg.format).lower()
        data = bytes(np.asarray(msg.data, dtype=np.uint8))
        if "jpeg" in fmt or "jpg" in fmt:
            trial.log_image(data, format="jpeg", time_ns=t)
        elif "png" in fmt:
            trial.log_image(data, format="png", time_ns=t)
        else:
            image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if image is None:
                raise InputError(f"compressed image format {msg.format!r}: cannot decode")
            trial.log_image(image, time_ns=t)
    else:
        trial.log_image(_raw_image(msg), time_ns=t)
