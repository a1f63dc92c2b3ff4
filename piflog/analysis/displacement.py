"""Crate displacement from the crate-side marker M3 (paper, sections 4.2-4.3).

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

from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from google.protobuf.message import DecodeError

from piflog.recording import channels as ch
from piflog.recording.reader import Dataset, open_dataset
from piflog.recording.wire import written_pose
from piflog.transforms import angle_between_n

MARKER = "marker_m3"
DETECTIONS = "detections"
GROUND_TRUTH = "ground_truth"
QUIET_FRACTION = 0.2
K_SIGMA = 4.0
MIN_FLOOR: dict[str, tuple[float, float]] = {DETECTIONS: (1.0, 1.0), GROUND_TRUTH: (0.1, 0.1)}
_TOPIC_SOURCE = {ch.MARKER_POSES.topic: DETECTIONS, ch.WORLD_TF.topic: GROUND_TRUTH}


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


def read_series(
    dataset: Dataset,
    table: pl.DataFrame,
    *,
    on_file: Callable[[str, int], None] | None = None,
) -> list[DisplacementSeries]:
    """The marker-M3 series of every trial of ``table`` that has at least two M3 poses.

    Each file is read once, both pose channels together, through the MCAP indexes (only the
    chunks holding them); messages are grouped by trial (the MCAP sequence). ``on_file`` is
    called with (file, trials in it) after each file, for progress bars.
    """
    out: list[DisplacementSeries] = []
    for file, trials in table.group_by("file", maintain_order=True).agg(pl.col("trial")).rows():
        wanted = set(trials)
        found = _read_file_poses(Path(file), wanted, dataset)
        for trial in trials:
            per_source = found.get(trial)
            if not per_source:
                continue
            source = DETECTIONS if len(per_source.get(DETECTIONS, ())) >= 2 else GROUND_TRUTH
            rows = per_source.get(source, [])
            if len(rows) < 2:
                continue
            arr = np.asarray(rows, dtype=float)
            out.append(
                series_from_poses(
                    file, trial, source, arr[:, 0].astype(np.int64), arr[:, 1:4], arr[:, 4:8]
                )
            )
        if on_file is not None:
            on_file(file, len(trials))
    return out


_MARKER_NAME = MARKER.encode()


def _read_file_poses(
    path: Path, wanted: set[int], dataset: Dataset | None = None
) -> dict[int, dict[str, list[tuple[float, ...]]]]:
    """trial -> source -> [(t_ns, x, y, z, qx, qy, qz, qw)] of marker M3. A sample's time is
    its transform's stamp (piflog writes it equal to the message's log time, which the fast
    path takes).

    The two pose channels in file order (half the cost of a log-time-ordered read; each
    trial's poses are sorted by time afterwards), through the dataset's one read path:
    indexed when the file has a summary, else linear; damaged chunks skipped with a warning.
    ``dataset``: the one ``path`` belongs to (else it is opened here).
    """
    if dataset is None:
        dataset = open_dataset(path)
    found: dict[int, dict[str, list[tuple[float, ...]]]] = defaultdict(lambda: defaultdict(list))
    msg = FrameTransforms()  # one message object, parsed into again and again: no allocations
    for raw in dataset.raw_messages(path, list(_TOPIC_SOURCE), log_time_order=False):
        if raw.sequence not in wanted:
            continue
        # as piflog writes it, read straight from the bytes; anything else parsed by protobuf
        fast = written_pose(raw.data, MARKER)
        if fast is not None:
            found[raw.sequence][_TOPIC_SOURCE[raw.topic]].append((raw.log_time, *fast))
            continue
        if _MARKER_NAME not in raw.data:
            continue
        try:
            msg.ParseFromString(raw.data)
        except DecodeError:
            continue  # undecodable: the reader's warning names its chunk

        for tf in msg.transforms:
            if tf.child_frame_id != MARKER:
                continue
            t, r = tf.translation, tf.rotation
            stamp = tf.timestamp.seconds * 1_000_000_000 + tf.timestamp.nanos or raw.log_time
            found[raw.sequence][_TOPIC_SOURCE[raw.topic]].append(
                (stamp, t.x, t.y, t.z, r.x, r.y, r.z, r.w)
            )
            break
    return found


def peaks_table(series: Iterable[DisplacementSeries], trials: pl.DataFrame) -> pl.DataFrame:
    """One row per trial with a series: its set (x_mm, phi_deg), source, blind and peaks."""
    rows: list[dict[str, Any]] = []
    meta = {
        (f, t): (x, p, src, b)
        for f, t, x, p, src, b in trials.select(
            "file", "trial", "x_mm", "phi_deg", "source", "blind"
        ).rows()
    }
    for s in series:
        x, p, src, blind = meta[(s.file, s.trial)]
        pk = trial_peaks(s)
        rows.append(
            {
                "file": s.file,
                "trial": s.trial,
                "x_mm": x,
                "phi_deg": p,
                "session_source": src,
                "blind": blind,
                "marker_source": s.source,
                "samples": len(s.t_s),
                **pk.__dict__,
            }
        )
    schema = {
        "file": pl.Utf8,
        "trial": pl.Int64,
        "x_mm": pl.Float64,
        "phi_deg": pl.Float64,
        "session_source": pl.Utf8,
        "blind": pl.Boolean,
        "marker_source": pl.Utf8,
        "samples": pl.Int64,
        **{name: pl.Float64 for name in ("peak_mm", "peak_deg", "t_peak_mm_s", "t_peak_deg_s")},
        "floor_mm": pl.Float64,
        "floor_deg": pl.Float64,
        "spikes_mm": pl.Int64,
        "spikes_deg": pl.Int64,
    }
    return pl.DataFrame(rows, schema=schema)


def set_distribution(peaks: pl.DataFrame) -> pl.DataFrame:
    """Per parameter set (x_mm, phi_deg, session source, blind): the distribution of the
    trials' peaks (count, median, 90th percentile, max) and the share of trials with a spike."""
    return (
        peaks.group_by("x_mm", "phi_deg", "session_source", "blind")
        .agg(
            pl.len().alias("trials"),
            *[
                agg
                for col in ("peak_mm", "peak_deg")
                for agg in (
                    pl.col(col).median().alias(f"{col}_median"),
                    pl.col(col).quantile(0.9, "linear").alias(f"{col}_p90"),
                    pl.col(col).max().alias(f"{col}_max"),
                )
            ],
            ((pl.col("spikes_mm") > 0) | (pl.col("spikes_deg") > 0)).mean().alias("spike_share"),
        )
        .sort("session_source", "blind", "x_mm", "phi_deg")
    )
