"""What a trial records of its wrench: the samples (messages of :data:`BATCH_SAMPLES`), the TCP
poses, and the peak force.

A trial's force: every sample within its ``[start, end]``, the magnitude |F| filtered by the
simulator's causal moving average (:mod:`piflog.forces`, the scene's ``force_filter_ms``), and
its peak, which fills the outcome's ``max_contact_force_n`` and suggests d
(:func:`suggest_label`, the core's :func:`~piflog.model.label_for`). Used by real sessions and
the ROS bag import alike.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from piflog.forces import filter_name, filter_window, moving_average
from piflog.model import OutcomeLabel, label_for
from piflog.recording import TrialLog
from piflog.recording import channels as ch
from piflog.scene import DriveConfig
from piflog.sessions.wrench.sources import WrenchSample

#: The simulator's force filter (the scene's default ``force_filter_ms``): real peaks are
#: filtered alike, so that a real peak and a simulated one mean the same.
FILTER_MS = DriveConfig().force_filter_ms

#: Samples per ``/piflog/trial/wrench`` message (0.2 s at 500 Hz).
BATCH_SAMPLES = 100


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
