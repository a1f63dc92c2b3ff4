"""Wrench and robot-state sources behind one interface, as :mod:`piflog.vision.sources` is for
cameras.

Sources (``open_wrench(SPEC)``), each yielding :class:`WrenchSample` (force N, torque N·m in
the source's ``frame_id``, optionally the TCP pose and the joint positions):

- ``rtde:HOST[:FREQ]``: a UR controller over RTDE (the ``ur-rtde`` package, extra
  ``piflog[ur]``) at FREQ Hz (default 500): ``getActualTCPForce`` (the TCP wrench, which UR
  expresses in the base frame), ``getActualTCPPose`` and ``getActualQ``;
- ``csv:FILE``: columns ``t_s,fx,fy,fz,tx,ty,tz`` (N, N·m), optionally the TCP pose
  ``x_m,y_m,z_m,qx,qy,qz,qw`` in the base frame; any other sensor, or a replayed log.

Clocks: a source's sample times are on its own clock. ``unix`` (RTDE; a CSV beside a live
camera: t_s in UNIX seconds) is the recording's clock already. ``frames`` (a CSV beside a video
or an image folder) counts from the first frame on the frames' own clock:
:class:`~piflog.sessions.wrench.stream.WrenchStream` adds the first frame's recording time.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import threading
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import numpy as np

from piflog.csvfiles import CsvRow, follow_csv_rows, read_csv_header, read_csv_rows
from piflog.errors import InputError, PiflogError
from piflog.model import Pose
from piflog.transforms import quat_from_rotation_vector

Clock = Literal["unix", "frames"]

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
        tcp = Pose((p[0], p[1], p[2]), quat_from_rotation_vector(p[3:]))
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
    """The source a spec names: ``rtde:HOST[:FREQ]`` or ``csv:FILE`` (``clock``: what a CSV's
    ``t_s`` counts on, see the module docstring). Its errors start ``wrench``: the CLI puts its
    option's dashes before them."""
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
