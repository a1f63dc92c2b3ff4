"""Wrench and robot-state sources behind one interface (as :mod:`piflog.vision.sources` is for
cameras), the thread that reads one during a session, and what a trial records of it.

Sources (``open_wrench(SPEC)``), each yielding :class:`WrenchSample` (force N, torque N·m in
the source's ``frame_id``, optionally the TCP pose and the joint positions):

- ``rtde:HOST[:FREQ]``: a UR controller over RTDE (the ``ur-rtde`` package, extra
  ``piflog[ur]``) at FREQ Hz (default 500): ``getActualTCPForce`` (the TCP wrench, which UR
  expresses in the base frame), ``getActualTCPPose`` and ``getActualQ``;
- ``csv:FILE``: columns ``t_s,fx,fy,fz,tx,ty,tz`` (N, N·m), optionally the TCP pose
  ``x_m,y_m,z_m,qx,qy,qz,qw`` in the base frame; any other sensor, or a replayed log.

Clocks: a source's sample times are on its own clock. ``unix`` (RTDE; a CSV beside a live
camera: t_s in UNIX seconds) is the recording's clock already. ``frames`` (a CSV beside a video
or an image folder) counts from the first frame on the frames' own clock: :class:`WrenchStream`
adds the first frame's recording time.

A trial's force: every sample within its ``[start, end]``, the magnitude |F| filtered by the
simulator's causal moving average (:mod:`piflog.forces`, the scene's ``force_filter_ms``), and
its peak, which fills the outcome's ``max_contact_force_n`` and suggests d
(:func:`suggest_label`, the core's :func:`~piflog.model.label_for`). A trial's samples are
taken once the stream covers its span (or has ended or stopped), so a fast replay never closes
a trial before its samples arrive.
"""

from __future__ import annotations

import bisect
import contextlib
import math
import os
import socket
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from piflog.csvfiles import CsvRow, follow_csv_rows, read_csv_header, read_csv_rows
from piflog.errors import InputError, PiflogError
from piflog.forces import filter_name, filter_window, moving_average
from piflog.model import OutcomeLabel, Pose, label_for
from piflog.recording import TrialLog
from piflog.recording import channels as ch
from piflog.scene import DriveConfig

Clock = Literal["unix", "frames"]

#: The simulator's force filter (the scene's default ``force_filter_ms``): real peaks are
#: filtered alike, so that a real peak and a simulated one mean the same.
FILTER_MS = DriveConfig().force_filter_ms

#: Samples per ``/piflog/trial/wrench`` message (0.2 s at 500 Hz).
BATCH_SAMPLES = 100

#: A file replayed at its own pace hands its samples over at most this often (they keep
#: their own times; a trial waits at most this long more for its last ones).
PACE_S = 0.01

#: A live source that delivers nothing for this long while a trial waits for it has stopped.
STALL_S = 1.0

RTDE_PORT = 30004  # the UR controller's RTDE interface
RTDE_DEFAULT_HZ = 500.0
CSV_FORCE = ("t_s", "fx", "fy", "fz", "tx", "ty", "tz")
CSV_POSE = ("x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")
#: No UNIX time in seconds is this small (2001-09-09): a smaller t_s counts from a first frame.
_UNIX_MIN_S = 1e9


class WrenchSourceError(PiflogError):
    """A wrench source failed while a session ran (connection lost, ...)."""


@dataclass(frozen=True)
class WrenchSample:
    """One sample on its source's clock: force (N) and torque (N·m) in the source's frame,
    the TCP pose in the robot's base frame and the joint positions (rad) when it has them."""

    time_ns: int
    force_n: tuple[float, float, float]
    torque_nm: tuple[float, float, float]
    tcp: Pose | None = None
    joints_rad: tuple[float, ...] | None = None


class WrenchSource(Protocol):
    name: str
    frame_id: str  # the frame force and torque are expressed in
    rate_hz: float | None  # nominal sample rate, when known
    clock: Clock
    live: bool  # samples arrive at the source's own pace (a robot), else read from a file
    dropped: int  # samples the source knows it missed

    def samples(self) -> Iterator[WrenchSample]: ...

    def close(self) -> None: ...


# --------------------------------------------------------------------------- UR RTDE


def quaternion_from_rotation_vector(rv: Sequence[float]) -> tuple[float, float, float, float]:
    """A unit quaternion (x, y, z, w) from a rotation vector (axis times angle, rad: UR's
    ``rx, ry, rz``)."""
    rx, ry, rz = (float(v) for v in rv)
    angle = math.sqrt(rx * rx + ry * ry + rz * rz)
    if angle < 1e-12:
        return (0.0, 0.0, 0.0, 1.0)
    s = math.sin(angle / 2) / angle
    return (rx * s, ry * s, rz * s, math.cos(angle / 2))


def rtde_sample(
    time_ns: int,
    tcp_force: Sequence[float],
    tcp_pose: Sequence[float] | None = None,
    joints: Sequence[float] | None = None,
) -> WrenchSample:
    """A sample from what ``RTDEReceiveInterface`` returns: ``getActualTCPForce()`` (Fx, Fy,
    Fz in N, Tx, Ty, Tz in N·m), ``getActualTCPPose()`` (x, y, z in m, then the rotation
    vector rx, ry, rz in rad) and ``getActualQ()`` (joint positions, rad)."""
    if len(tcp_force) != 6:
        raise WrenchSourceError(f"RTDE TCP force has {len(tcp_force)} values, expected 6")
    f = tuple(float(v) for v in tcp_force)
    tcp = None
    if tcp_pose is not None:
        if len(tcp_pose) != 6:
            raise WrenchSourceError(f"RTDE TCP pose has {len(tcp_pose)} values, expected 6")
        p = tuple(float(v) for v in tcp_pose)
        tcp = Pose((p[0], p[1], p[2]), quaternion_from_rotation_vector(p[3:]))
    return WrenchSample(
        int(time_ns),
        (f[0], f[1], f[2]),
        (f[3], f[4], f[5]),
        tcp,
        None if joints is None else tuple(float(q) for q in joints),
    )


@contextlib.contextmanager
def _quiet_stdio() -> Iterator[None]:
    """Silence file descriptors 1 and 2 for a native library that prints on them (ur-rtde
    prints "connect: Connection refused" itself); piflog's own error says what happened."""
    saved = [os.dup(1), os.dup(2)]
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)


def _check_reachable(host: str, port: int, timeout_s: float, what: str) -> None:
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except TimeoutError:
        raise InputError(
            f"{what}: no answer from {host}:{port} (RTDE) within {timeout_s:g} s: is the "
            "controller on and its address right?"
        ) from None
    except OSError as exc:
        reason = exc.strerror or str(exc)
        raise InputError(f"{what}: cannot reach {host}:{port} (RTDE): {reason}") from None


class _RobotClock:
    """Maps the controller's timestamps (s since it started) onto the host's UNIX clock: the
    smallest host-minus-robot offset seen (the least delayed packet), re-anchored when the
    mapped time falls behind the host by more than ``slack_ns`` (a drifting clock)."""

    def __init__(self, slack_ns: int = 20_000_000) -> None:
        self.offset: int | None = None
        self.slack_ns = slack_ns

    def stamp(self, robot_s: float, host_ns: int) -> int:
        robot_ns = round(robot_s * 1e9)
        offset = host_ns - robot_ns
        if self.offset is None or offset < self.offset or offset - self.offset > self.slack_ns:
            self.offset = offset
        return robot_ns + self.offset


class RtdeSource:
    """A UR controller over RTDE: TCP force (base frame), TCP pose and joint positions."""

    clock: Clock = "unix"
    live = True
    frame_id = "base"  # UR reports the TCP wrench in the base frame

    def __init__(
        self,
        host: str,
        frequency_hz: float = RTDE_DEFAULT_HZ,
        *,
        connect_timeout_s: float = 3.0,
    ) -> None:
        self.name = f"rtde:{host}:{frequency_hz:g}"
        self.rate_hz: float | None = float(frequency_hz)
        self.dropped = 0
        self._closed = threading.Event()
        try:
            import rtde_receive
        except ImportError:
            raise InputError(
                f"wrench {self.name}: needs the ur-rtde package: pip install 'piflog[ur]'"
            ) from None
        _check_reachable(host, RTDE_PORT, connect_timeout_s, f"wrench {self.name}")
        try:
            with _quiet_stdio():
                self._rtde = rtde_receive.RTDEReceiveInterface(host, float(frequency_hz))
        except RuntimeError as exc:
            raise InputError(f"wrench {self.name}: RTDE connection failed: {exc}") from None

    def samples(self) -> Iterator[WrenchSample]:
        r = self._rtde
        period = 1.0 / (self.rate_hz or RTDE_DEFAULT_HZ)
        clock = _RobotClock()
        last: float | None = None
        while not self._closed.is_set():
            ts = float(r.getTimestamp())
            if last is not None and ts <= last:  # no new packet yet
                if not r.isConnected():
                    raise WrenchSourceError("connection to the controller lost")
                time.sleep(period / 2)
                continue
            host_ns = time.time_ns()
            if last is not None:
                self.dropped += max(0, round((ts - last) / period) - 1)
            last = ts
            yield rtde_sample(
                clock.stamp(ts, host_ns),
                r.getActualTCPForce(),
                r.getActualTCPPose(),
                r.getActualQ(),
            )

    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        with contextlib.suppress(RuntimeError), _quiet_stdio():
            self._rtde.disconnect()


# --------------------------------------------------------------------------- CSV


class CsvWrenchSource:
    """A CSV of samples (``t_s,fx,fy,fz,tx,ty,tz[,x_m,y_m,z_m,qx,qy,qz,qw]``), ``t_s`` in
    seconds on ``clock`` (see the module docstring).

    On the ``frames`` clock (beside a video or an image folder) the file is a log, read and
    checked whole when opened. On the ``unix`` clock (beside a live camera) it is a sensor's
    log being written: only its header is checked when opened, and its rows are read as they
    are completed (:func:`~piflog.csvfiles.follow_csv_rows`) until the session ends;
    the source is then ``live``, and one that stops growing is a source that stopped. A bad
    row met while following stops the stream with a warning."""

    frame_id = "sensor"

    def __init__(
        self, path: str | os.PathLike[str], *, clock: Clock, follow: bool | None = None
    ) -> None:
        p = Path(path)
        self.path = p
        self.name = f"csv:{p}"
        self.clock = clock
        self.live = clock == "unix" if follow is None else follow
        self.dropped = 0
        self._closed = threading.Event()
        if self.live:
            header = read_csv_header(p, what="wrench", required=CSV_FORCE, optional=CSV_POSE)
            rows: list[CsvRow] = []
        else:
            header, rows = read_csv_rows(p, what="wrench", required=CSV_FORCE, optional=CSV_POSE)
        pose = [c for c in CSV_POSE if c in header]
        if pose and len(pose) != len(CSV_POSE):
            missing = ",".join(c for c in CSV_POSE if c not in header)
            raise InputError(f"wrench {p}: TCP pose columns come together ({missing} missing)")
        self._header = header
        self._columns = [*CSV_FORCE, *pose]
        self._has_pose = bool(pose)
        self._last_t: float | None = None
        if self.live:  # check the rows written so far now, not once the session runs
            for row in follow_csv_rows(
                p, what="wrench", header=header, stop=lambda: False, wait=False
            ):
                self._parse(row)
            self._last_t = None
        values = [self._parse(row) for row in rows]
        self._values = np.asarray(values, dtype=float).reshape(len(values), len(self._columns))
        t = self._values[:, 0]
        self.rate_hz: float | None = 1.0 / float(np.median(np.diff(t))) if len(t) > 1 else None

    def _parse(self, row: CsvRow) -> list[float]:
        """One row's numbers, checked (numbers, finite, after the row before, a UNIX time on
        the unix clock, a non-zero quaternion, then normalised)."""
        p, columns = self.path, self._columns
        try:
            v = [float(row.cells[c]) for c in columns]
        except ValueError:
            raise InputError(
                f"wrench {p}:{row.line}: expected numbers in {','.join(columns)}"
            ) from None
        if not all(math.isfinite(x) for x in v):
            raise InputError(f"wrench {p}:{row.line}: values must be finite")
        if self._last_t is not None and v[0] <= self._last_t:
            raise InputError(
                f"wrench {p}:{row.line}: t_s {v[0]:g} is not after the row before "
                f"({self._last_t:g}): samples in time order expected"
            )
        if self._last_t is None and self.clock == "unix" and v[0] < _UNIX_MIN_S:
            raise InputError(
                f"wrench {p}:{row.line}: t_s {v[0]:g} is not a UNIX time: beside a live camera "
                "t_s is UNIX time in seconds (seconds from the first frame only with a video or "
                "an image folder)"
            )
        self._last_t = v[0]
        if self._has_pose:
            norm = math.sqrt(sum(q * q for q in v[10:14]))
            if norm < 1e-9:
                raise InputError(f"wrench {p}:{row.line}: qx,qy,qz,qw is not a rotation (zero)")
            v[10:14] = [q / norm for q in v[10:14]]
        return v

    def __len__(self) -> int:
        return len(self._values)

    def _sample(self, row: Sequence[float]) -> WrenchSample:
        tcp = (
            Pose((row[7], row[8], row[9]), (row[10], row[11], row[12], row[13]))
            if self._has_pose
            else None
        )
        return WrenchSample(
            round(row[0] * 1e9), (row[1], row[2], row[3]), (row[4], row[5], row[6]), tcp
        )

    def samples(self) -> Iterator[WrenchSample]:
        if not self.live:
            for row in self._values.tolist():
                yield self._sample(row)
            return
        for appended in follow_csv_rows(
            self.path, what="wrench", header=self._header, stop=self._closed.is_set
        ):
            yield self._sample(self._parse(appended))

    def close(self) -> None:
        self._closed.set()


def open_wrench(spec: str, *, clock: Clock = "unix") -> RtdeSource | CsvWrenchSource:
    """``--wrench SRC``: ``rtde:HOST[:FREQ]`` or ``csv:FILE`` (``clock``: what a CSV's ``t_s``
    counts on, see the module docstring)."""
    scheme, sep, rest = spec.strip().partition(":")
    expected = "expected rtde:HOST[:FREQ] or csv:FILE"
    if not sep or not rest:
        raise InputError(f"wrench {spec!r}: {expected}")
    if scheme == "csv":
        return CsvWrenchSource(rest, clock=clock)
    if scheme == "rtde":
        host, _, freq = rest.partition(":")
        frequency = RTDE_DEFAULT_HZ
        if freq:
            try:
                frequency = float(freq)
            except ValueError:
                frequency = float("nan")
            if not 0 < frequency <= 1000:  # NaN fails too
                raise InputError(
                    f"wrench {spec!r}: FREQ {freq!r}: expected a rate in Hz, 0 < FREQ <= 1000 "
                    "(UR: 125 or 500)"
                )
        if not host:
            raise InputError(f"wrench {spec!r}: {expected}")
        return RtdeSource(host, frequency)
    raise InputError(f"wrench {spec!r}: unknown kind {scheme!r}, {expected}")


# --------------------------------------------------------------------------- one trial's samples


@dataclass(frozen=True)
class WrenchSeries:
    """Samples on the recording's clock: times (N,), force and torque (N, 3), the TCP pose
    (positions (N, 3), quaternions (N, 4)) and joints (N, J) where the source has them."""

    t_ns: np.ndarray
    force_n: np.ndarray
    torque_nm: np.ndarray
    tcp_position_m: np.ndarray | None = None
    tcp_quaternion_xyzw: np.ndarray | None = None
    joints_rad: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def magnitude_n(self) -> np.ndarray:
        return np.asarray(np.linalg.norm(self.force_n, axis=1))

    def filtered_n(self, filter_ms: float = FILTER_MS, rate_hz: float | None = None) -> np.ndarray:
        """|F| after the simulator's causal moving average (window from ``rate_hz``, else the
        series' median sample period)."""
        return moving_average(self.magnitude_n, filter_window(filter_ms, self.period_s(rate_hz)))

    def period_s(self, rate_hz: float | None = None) -> float:
        if rate_hz:
            return 1.0 / rate_hz
        if len(self.t_ns) < 2:
            return 0.0
        return float(np.median(np.diff(self.t_ns))) / 1e9

    @classmethod
    def from_samples(cls, samples: Sequence[WrenchSample]) -> WrenchSeries:
        """Samples whose ``time_ns`` is already on the recording's clock."""
        n = len(samples)
        t = np.fromiter((s.time_ns for s in samples), dtype=np.int64, count=n)
        force = np.array([s.force_n for s in samples], dtype=float).reshape(n, 3)
        torque = np.array([s.torque_nm for s in samples], dtype=float).reshape(n, 3)
        pos = quat = joints = None
        if n and all(s.tcp is not None for s in samples):
            pos = np.array([s.tcp.position_m for s in samples if s.tcp is not None], float)
            quat = np.array([s.tcp.quaternion_xyzw for s in samples if s.tcp is not None], float)
        if n and all(s.joints_rad is not None for s in samples):
            widths = {len(s.joints_rad or ()) for s in samples}
            if len(widths) == 1:
                joints = np.array([s.joints_rad for s in samples], float)
        return cls(t, force, torque, pos, quat, joints)


@dataclass(frozen=True)
class WrenchSummary:
    """What a trial recorded of its wrench: samples, and the filtered |F| peak (None without
    a sample)."""

    samples: int
    peak_n: float | None


def suggest_label(peak_n: float | None) -> OutcomeLabel | None:
    """The d a trial's peak force gives if the trial succeeded (the thresholds of the
    simulator's d, :data:`piflog.model.D_THRESHOLDS_N`): the operator confirms or overrides."""
    return None if peak_n is None else label_for(True, peak_n)


def log_tcp_poses(
    trial: TrialLog, t_ns: np.ndarray, positions_m: np.ndarray, quaternions_xyzw: np.ndarray
) -> None:
    """The robot's TCP pose on ``/robot/tcp``: one ``FrameTransforms`` ``base -> tcp`` per
    sample."""
    if len(t_ns):
        trial.log_transform_series(
            t_ns,
            {"tcp": (positions_m, quaternions_xyzw)},
            parent="base",
            channel=ch.TCP_POSES,
        )


def record_wrench(
    trial: TrialLog,
    series: WrenchSeries,
    *,
    frame_id: str,
    rate_hz: float | None = None,
    filter_ms: float = FILTER_MS,
) -> WrenchSummary:
    """Write a trial's samples (messages of :data:`BATCH_SAMPLES`) and TCP poses, and return
    its peak: the highest |F| after the simulator's filter."""
    n = len(series)
    if n == 0:
        return WrenchSummary(0, None)
    filtered = series.filtered_n(filter_ms, rate_hz)
    name = filter_name(filter_ms)
    for a in range(0, n, BATCH_SAMPLES):
        b = min(n, a + BATCH_SAMPLES)
        trial.log_wrench(
            series.t_ns[a:b],
            force_n=series.force_n[a:b],
            torque_nm=series.torque_nm[a:b],
            contact_filtered_n=filtered[a:b],
            frame_id=frame_id,
            filter=name,
            joint_positions_rad=None if series.joints_rad is None else series.joints_rad[a:b],
        )
    if series.tcp_position_m is not None and series.tcp_quaternion_xyzw is not None:
        log_tcp_poses(trial, series.t_ns, series.tcp_position_m, series.tcp_quaternion_xyzw)
    return WrenchSummary(n, round(float(filtered.max()), 4))


# --------------------------------------------------------------------------- the reading thread


@dataclass(frozen=True)
class Taken:
    """A trial's samples, and whether the stream covered its whole span (else it had ended or
    stopped before the trial's end; ``until_ns`` is how far it got)."""

    series: WrenchSeries
    covered: bool
    until_ns: int | None


class WrenchStream(threading.Thread):
    """Reads a wrench source on its own thread; its samples, on the recording's clock, wait in
    a buffer until a trial takes them (:meth:`take`) or they fall between trials.

    A file source is paced to its own times when ``realtime`` (as the frames are), else read
    as fast as possible; a ``frames``-clock source waits for :meth:`set_origin` (the first
    frame's time). Counts: ``delivered`` by the source; ``logged`` into trials; ``idle``
    (between trials, or left at the end); ``late`` (arrived after their trial had been closed,
    or out of time order); the source's own ``dropped``.
    """

    def __init__(self, source: WrenchSource, *, realtime: bool, stall_s: float = STALL_S) -> None:
        super().__init__(name="piflog-wrench", daemon=True)
        self.source = source
        self.realtime = realtime
        self.stall_s = stall_s
        self.delivered = 0
        self.logged = 0
        self.idle = 0
        self.late = 0
        self.warnings: list[str] = []
        self.error: BaseException | None = None
        self.ended = False
        self._cond = threading.Condition()
        self._times: list[int] = []
        self._samples: list[WrenchSample] = []
        self._latest: int | None = None
        self._covered: int | None = None  # no sample will come at or before this time
        self._closed_until: int | None = None
        self._origin: int | None = 0 if source.clock == "unix" else None
        self._origin_set = threading.Event()
        if self._origin is not None:
            self._origin_set.set()
        self._halt = threading.Event()
        self._last_arrival = time.monotonic()
        self._stalled = False

    @property
    def dropped(self) -> int:
        return int(self.source.dropped)

    def set_origin(self, origin_ns: int) -> None:
        """The recording time of t = 0 of a ``frames``-clock source (the first frame's)."""
        if self._origin is None:
            self._origin = int(origin_ns)
            self._origin_set.set()

    def run(self) -> None:
        try:
            while not self._origin_set.wait(0.1):
                if self._halt.is_set():
                    return
            origin = self._origin
            assert origin is not None
            samples = iter(self.source.samples())
            if self.source.live:
                for sample in samples:
                    if self._halt.is_set():
                        break
                    t = origin + sample.time_ns
                    self._publish(sample, t, t)
                return
            # a file: samples due by now go out together, and the thread wakes at most every
            # PACE_S (500 wake-ups a second cost the frames' threads more than the samples do)
            batch: list[tuple[WrenchSample, int, int | None]] = []
            current = next(samples, None)
            while current is not None and not self._halt.is_set():
                upcoming = next(samples, None)
                t = origin + current.time_ns
                if self.realtime and t > time.time_ns():
                    self._publish_all(batch)
                    batch = []
                    if not self._sleep_until(max(t, time.time_ns() + round(PACE_S * 1e9))):
                        break
                covered = None if upcoming is None else origin + upcoming.time_ns - 1
                batch.append((current, t, covered))
                if len(batch) >= BATCH_SAMPLES:
                    self._publish_all(batch)
                    batch = []
                current = upcoming
            self._publish_all(batch)
        except BaseException as exc:
            self.error = exc
            if not self._halt.is_set():
                self._warn(
                    f"wrench source {self.source.name} stopped: {exc}; the trials go on, "
                    "their forces from the samples that came"
                )
        finally:
            with self._cond:
                self.ended = True
                self._cond.notify_all()

    def _sleep_until(self, t_ns: int) -> bool:
        """Wait until the recording's (wall) clock reaches ``t_ns``; False when halted."""
        while True:
            wait = (t_ns - time.time_ns()) / 1e9
            if wait <= 0:
                return True
            if self._halt.wait(min(wait, 0.1)):
                return False

    def _warn(self, text: str) -> None:
        with self._cond:
            self.warnings.append(text)

    def _publish_all(self, batch: Sequence[tuple[WrenchSample, int, int | None]]) -> None:
        if batch:
            with self._cond:
                for sample, t_ns, covered in batch:
                    self._publish(sample, t_ns, covered)

    def _publish(self, sample: WrenchSample, t_ns: int, covered: int | None) -> None:
        with self._cond:
            self.delivered += 1
            now = time.monotonic()
            if self._stalled:
                self._stalled = False
                self.warnings.append(
                    f"wrench source {self.source.name}: samples again after "
                    f"{now - self._last_arrival:.1f} s without"
                )
            self._last_arrival = now
            if (self._latest is not None and t_ns <= self._latest) or (
                self._closed_until is not None and t_ns <= self._closed_until
            ):
                self.late += 1
            else:
                self._latest = t_ns
                self._times.append(t_ns)
                self._samples.append(sample if sample.time_ns == t_ns else _restamped(sample, t_ns))
            self._covered = covered if covered is not None else self._covered
            self._cond.notify_all()

    def take(self, start_ns: int, end_ns: int) -> Taken:
        """The samples within ``[start_ns, end_ns]``, once the stream covers ``end_ns`` (or
        has ended, or stopped: a live source silent for ``stall_s``, warned about once).
        Everything up to ``end_ns`` leaves the buffer; later samples at or before it are
        late."""
        with self._cond:
            while not (self.ended or (self._covered is not None and self._covered >= end_ns)):
                silent = time.monotonic() - self._last_arrival
                if self._stalled or silent > self.stall_s:
                    if not self._stalled:
                        self._stalled = True
                        last = (
                            "none yet"
                            if self._latest is None
                            else f"the last {_ago(self._latest, end_ns)} before this trial's end"
                        )
                        self.warnings.append(
                            f"wrench source {self.source.name}: no sample for "
                            f"{self.stall_s:g} s ({last}): it has stopped; the trials go on, "
                            "their forces from the samples that came"
                        )
                    break
                self._cond.wait(0.02)
            covered = self._covered is not None and self._covered >= end_ns
            until = self._latest
            a = bisect.bisect_left(self._times, start_ns)
            b = bisect.bisect_right(self._times, end_ns)
            taken = self._samples[a:b]
            self.idle += a
            self.logged += b - a
            del self._times[:b], self._samples[:b]
            self._closed_until = max(end_ns, self._closed_until or end_ns)
        return Taken(WrenchSeries.from_samples(taken), covered, until)

    def discard_before(self, t_ns: int) -> None:
        """Samples before ``t_ns`` fall between trials: out of the buffer."""
        with self._cond:
            k = bisect.bisect_left(self._times, t_ns)
            if k:
                self.idle += k
                del self._times[:k], self._samples[:k]

    def finish(self) -> None:
        """Stop reading; samples still buffered count as between trials."""
        self._halt.set()
        self.source.close()
        if self.is_alive():
            self.join(timeout=5)
        with self._cond:
            self.idle += len(self._samples)
            self._times.clear()
            self._samples.clear()

    def counts(self) -> dict[str, Any]:
        return {
            "delivered": self.delivered,
            "logged": self.logged,
            "between_trials": self.idle,
            "late": self.late,
            "dropped": self.dropped,
        }


def _restamped(sample: WrenchSample, t_ns: int) -> WrenchSample:
    return WrenchSample(t_ns, sample.force_n, sample.torque_nm, sample.tcp, sample.joints_rad)


def _ago(t_ns: int, ref_ns: int) -> str:
    return f"{(ref_ns - t_ns) / 1e9:.2f} s"
