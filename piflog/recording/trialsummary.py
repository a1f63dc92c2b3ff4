"""The per-trial summary: each file's trial-table rows, written by the recorder as the file is
closed, so that the trial table is read without touching a single chunk.

The rows are what the reader would build from the trial's start and outcome messages (the
trial table without the columns that are not the recording's own: ``file`` and the labels,
which come from the sidecar), plus the peaks of the crate marker M3
(:mod:`piflog.displacement`) computed from the trial's poses as it ended. They are stored as
one Arrow IPC file (zstd), an MCAP Attachment named :data:`ATTACHMENT` and indexed in the
summary: other MCAP readers skip it, and its CRC covers it. A file without one (recorded before
it existed, or never closed) is read from its messages as before.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any

import numpy as np
import polars as pl

from piflog.displacement import DETECTIONS, GROUND_TRUTH, series_from_poses, trial_peaks
from piflog.recording.mcapio import SchemaDecodeFailed

ATTACHMENT = "piflog.trial_summary"
MEDIA_TYPE = "application/vnd.apache.arrow.file"

_NOISE_BODIES = ("crate", "bottle")
_NOISE_FIELDS = (
    ("pos_axis", pl.Utf8),
    ("pos_mm", pl.Float64),
    ("rot_axis", pl.Utf8),
    ("rot_deg", pl.Float64),
)

#: The trial table's columns and types (also the columns of ``trials.parquet``).
TRIAL_SCHEMA: dict[str, pl.DataType | type[pl.DataType]] = {
    "file": pl.Utf8,
    "session": pl.Utf8,
    "source": pl.Utf8,
    "trial": pl.Int64,
    "key": pl.Utf8,
    "x_mm": pl.Float64,
    "phi_deg": pl.Float64,
    "rep": pl.Int64,
    "seed": pl.Int64,
    "blind": pl.Boolean,
    "complete": pl.Boolean,
    "success": pl.Boolean,
    "d": pl.Int64,
    "d_recorded": pl.Int64,
    "d_suggested": pl.Int64,
    "label_d": pl.Int64,
    "labels": pl.Int64,
    "label_note": pl.Utf8,
    "max_hole_force_n": pl.Float64,
    "max_crate_force_n": pl.Float64,
    "max_contact_force_n": pl.Float64,
    "crate_disp_mm": pl.Float64,
    "crate_rot_deg": pl.Float64,
    "reason": pl.Utf8,
    "start_ns": pl.Int64,
    "end_ns": pl.Int64,
    **{f"{body}_noise_{name}": dtype for body in _NOISE_BODIES for name, dtype in _NOISE_FIELDS},
}

#: The trial table's columns that come from outside the recording: where it is, and its labels.
NOT_RECORDED = ("file", "label_d", "labels", "label_note")

#: The M3 peaks of a trial with at least two poses of the marker (null otherwise); the columns of
#: analysis' displacement table, ``m3_``-prefixed.
PEAK_SCHEMA: dict[str, pl.DataType | type[pl.DataType]] = {
    "m3_source": pl.Utf8,
    "m3_samples": pl.Int64,
    "m3_peak_mm": pl.Float64,
    "m3_peak_deg": pl.Float64,
    "m3_t_peak_mm_s": pl.Float64,
    "m3_t_peak_deg_s": pl.Float64,
    "m3_floor_mm": pl.Float64,
    "m3_floor_deg": pl.Float64,
    "m3_spikes_mm": pl.Int64,
    "m3_spikes_deg": pl.Int64,
}

#: One row a trial: what the recording says of it.
SUMMARY_SCHEMA: dict[str, pl.DataType | type[pl.DataType]] = {
    **{k: v for k, v in TRIAL_SCHEMA.items() if k not in NOT_RECORDED},
    **PEAK_SCHEMA,
}


def encode(rows: list[dict[str, Any]]) -> bytes:
    """The attachment's bytes: ``rows`` (:data:`SUMMARY_SCHEMA`) as an Arrow IPC file."""
    buffer = io.BytesIO()
    pl.DataFrame(rows, schema=SUMMARY_SCHEMA).write_ipc(buffer, compression="zstd")
    return buffer.getvalue()


def decode(data: bytes, offset: int | None = None) -> pl.DataFrame:
    """The rows of an attachment whose CRC checked out. Raises :class:`SchemaDecodeFailed` when
    it is no Arrow IPC file of :data:`SUMMARY_SCHEMA`'s columns (another writer's, or a later
    piflog's)."""
    try:
        frame = pl.read_ipc(io.BytesIO(data))
    except (pl.exceptions.PolarsError, OSError) as exc:
        raise SchemaDecodeFailed(
            f"trial summary is not an Arrow IPC file ({exc})", offset
        ) from None
    if dict(frame.schema) != SUMMARY_SCHEMA:
        raise SchemaDecodeFailed("trial summary with other columns than piflog's", offset)
    return frame


#: A trial's M3 poses as logged, per source: batches of (times ns, positions m (n, 3),
#: quaternions xyzw (n, 4)).
PoseBatches = dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]


def m3_peaks(poses: PoseBatches) -> dict[str, Any]:
    """The :data:`PEAK_SCHEMA` columns of a trial from its M3 poses, chosen as analysis chooses
    them: the detections when there are at least two, else the ground truth (null columns
    when the chosen source has fewer than two poses)."""
    source = DETECTIONS if _count(poses.get(DETECTIONS, ())) >= 2 else GROUND_TRUTH
    batches = poses.get(source, [])
    if _count(batches) < 2:
        return dict.fromkeys(PEAK_SCHEMA)
    t_ns = np.concatenate([b[0] for b in batches]).astype(np.int64)
    pos = np.concatenate([b[1] for b in batches]).astype(float)
    quat = np.concatenate([b[2] for b in batches]).astype(float)
    peaks = trial_peaks(series_from_poses("", 0, source, t_ns, pos, quat))
    return {
        "m3_source": source,
        "m3_samples": len(t_ns),
        **{f"m3_{name}": value for name, value in peaks.__dict__.items()},
    }


def _count(batches: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> int:
    return sum(len(b[0]) for b in batches)
