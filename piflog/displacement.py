"""Crate displacement from the crate-side marker M3 (paper, sections 4.2-4.3): the series of a
trial's poses and its peaks, pure numpy.

In the core because both ends compute it: the recorder sums each trial up as it ends (the per-
trial summary), and analysis computes it from the poses of recordings made before that.

Per trial, from the poses of ``marker_m3``: the change of the length of its position vector
``|p(t)| - |p_0|`` (mm) and its orientation change against the start, the quaternion angle
``2 acos(|<q_0, q(t)>|)`` (deg), as time series from the trial's first pose. The start pose
``p_0, q_0`` is the trial's quiet first part (the median length and the sign-aligned mean
quaternion of its first :data:`QUIET_FRACTION` of samples), not the single first pose: one
detection is noisy at the millimetre level and would offset the whole series.

Sources: detections on ``/markers/poses`` (parent ``camera``) when the trial has any, else the
simulator's ground truth on ``/world/tf`` (parent ``world``). Each series says which.

Spikes: the trial's quiet first part (the first :data:`QUIET_FRACTION` of its samples, before
the bottle reaches the crate) gives the noise floor, ``max(K_SIGMA * robust std, minimum)``,
the robust std being 1.4826 * the median absolute deviation about the quiet part's median. The
minimum is :data:`MIN_FLOOR` per source: marker tracking is only millimetre-precise (the
paper), so a detection floor is never under 1 mm / 1 deg; ground truth has no tracking noise,
its floor is 0.1 mm / 0.1 deg. A spike is a run of samples whose deviation from the quiet
median exceeds the floor.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from piflog.transforms import angle_between_n

MARKER = "marker_m3"
DETECTIONS = "detections"
GROUND_TRUTH = "ground_truth"
QUIET_FRACTION = 0.2
K_SIGMA = 4.0
MIN_FLOOR: dict[str, tuple[float, float]] = {DETECTIONS: (1.0, 1.0), GROUND_TRUTH: (0.1, 0.1)}


@dataclass(frozen=True)
class DisplacementSeries:
    """One trial's marker-M3 series: times (s since the first pose), translation change (mm)
    and rotation angle (deg) against the first pose."""

    file: str
    trial: int
    source: str
    t_s: np.ndarray
    translation_mm: np.ndarray
    rotation_deg: np.ndarray


@dataclass(frozen=True)
class DisplacementPeaks:
    peak_mm: float
    peak_deg: float
    t_peak_mm_s: float
    t_peak_deg_s: float
    floor_mm: float
    floor_deg: float
    spikes_mm: int
    spikes_deg: int


def series_from_poses(
    file: str, trial: int, source: str, t_ns: np.ndarray, pos_m: np.ndarray, quat: np.ndarray
) -> DisplacementSeries:
    """The series from raw poses (times in ns, positions in m, quaternions x, y, z, w)."""
    order = np.argsort(t_ns, kind="stable")
    t_ns, pos_m, quat = t_ns[order], pos_m[order], quat[order]
    length = np.linalg.norm(pos_m, axis=1)
    q = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    quiet = _quiet_count(len(q))
    aligned = q[:quiet] * np.sign(q[:quiet] @ q[0] + 1e-300)[:, None]
    q0 = aligned.mean(axis=0)
    q0 /= np.linalg.norm(q0)
    return DisplacementSeries(
        file=file,
        trial=trial,
        source=source,
        t_s=(t_ns - t_ns[0]) / 1e9,
        translation_mm=(length - _median(length[:quiet])) * 1000.0,
        rotation_deg=np.degrees(angle_between_n(q, q0)),
    )


def _median(values: np.ndarray) -> float:
    """The median of a short array (np.median costs ~40 us of overhead per call)."""
    s = np.sort(values)
    n = len(s)
    return float(s[n // 2] if n % 2 else (s[n // 2 - 1] + s[n // 2]) / 2)


def _quiet_count(n: int) -> int:
    """How many first samples make the quiet part (at least 2, at most all)."""
    return min(n, max(2, int(np.ceil(n * QUIET_FRACTION))))


def _floor(values: np.ndarray, minimum: float) -> tuple[float, float]:
    """(median, floor) of a series' quiet first part."""
    quiet = values[: _quiet_count(len(values))]
    median = _median(quiet)
    robust_std = 1.4826 * _median(np.abs(quiet - median))
    return median, max(K_SIGMA * robust_std, minimum)


def _spikes(deviation: np.ndarray, floor: float) -> int:
    above = np.abs(deviation) > floor
    return int(np.count_nonzero(above[1:] & ~above[:-1]) + int(above[0])) if above.size else 0


def trial_peaks(series: DisplacementSeries) -> DisplacementPeaks:
    """Peak translation and rotation (largest absolute value), their times, the noise floors
    and the number of spikes above them (module docstring)."""
    min_mm, min_deg = MIN_FLOOR[series.source]
    med_mm, floor_mm = _floor(series.translation_mm, min_mm)
    med_deg, floor_deg = _floor(series.rotation_deg, min_deg)
    i_mm = int(np.abs(series.translation_mm).argmax())
    i_deg = int(np.abs(series.rotation_deg).argmax())
    return DisplacementPeaks(
        peak_mm=float(abs(series.translation_mm[i_mm])),
        peak_deg=float(abs(series.rotation_deg[i_deg])),
        t_peak_mm_s=float(series.t_s[i_mm]),
        t_peak_deg_s=float(series.t_s[i_deg]),
        floor_mm=floor_mm,
        floor_deg=floor_deg,
        spikes_mm=_spikes(series.translation_mm - med_mm, floor_mm),
        spikes_deg=_spikes(series.rotation_deg - med_deg, floor_deg),
    )
