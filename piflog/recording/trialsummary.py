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
from typing import Any

import polars as pl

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
