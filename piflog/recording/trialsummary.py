"""The per-trial summary: each file's trial-table rows, written by the recorder as the file is
closed, so that the trial table is read without touching a single chunk.

The rows are what the reader would build from the trial's start and outcome messages (the
trial table without the columns that are not the recording's own: ``file`` and the labels,
which come from the sidecar), plus the peaks of the crate marker M3
(:mod:`piflog.displacement`) computed from the trial's poses as it ended. They are stored as
JSON lines (zstd), an MCAP Attachment named :data:`ATTACHMENT` and indexed in the
summary: other MCAP readers skip it, and its CRC covers it. A file without one (recorded before
it existed, or never closed) is read from its messages as before.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, TypeAlias

import numpy as np
import orjson
import polars as pl
import zstandard
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from google.protobuf.message import DecodeError

from piflog.displacement import DETECTIONS, GROUND_TRUTH, MARKER, series_from_poses, trial_peaks
from piflog.recording import channels as ch
from piflog.recording.mcapio import SchemaDecodeFailed
from piflog.recording.messages import OutcomeRecord, SessionRecord, TrialStartRecord, Undecodable
from piflog.recording.wire import written_pose

ATTACHMENT = "piflog.trial_summary"
MEDIA_TYPE = "application/vnd.piflog.columns+zstd"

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

#: A row of the trial table as polars takes it (:data:`TRIAL_SCHEMA`'s columns).
TrialRow: TypeAlias = dict[str, Any]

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

#: One row a trial: what the recording says of it, and where its bulk chunks (forces, poses) are
#: (their byte offsets: the M3 series of a few trials are read without the chunk indexes).
SUMMARY_SCHEMA: dict[str, pl.DataType | type[pl.DataType]] = {
    **{k: v for k, v in TRIAL_SCHEMA.items() if k not in NOT_RECORDED},
    **PEAK_SCHEMA,
    "chunks": pl.Utf8,  # byte offsets, space-separated (parsed only for the trials read)
}


def summary_row(
    session: SessionRecord,
    start: TrialStartRecord,
    outcome: OutcomeRecord | None,
    poses: PoseBatches,
) -> TrialRow:
    """A trial's row of the summary as the recorder makes it when the trial ends (``chunks``
    is filled in when the file is closed)."""
    row = trial_row("", session, start.trial, start, outcome)
    for name in NOT_RECORDED:
        del row[name]
    row.update(m3_peaks(poses))
    return row


#: How each column type is laid out: numbers and booleans as little-endian arrays (a null mask
#: before them when the column has nulls), text as a JSON array.
_LAYOUT: dict[Any, str] = {pl.Float64: "<f8", pl.Int64: "<i8", pl.Boolean: "|b1", pl.Utf8: "json"}
_FORMAT = "piflog.trial_summary/1"


def encode(rows: list[TrialRow]) -> bytes:
    """The attachment's bytes: ``rows`` column by column (:data:`SUMMARY_SCHEMA`), a JSON
    header line naming each column's layout and size, then the columns' bytes; zstd over it
    all. Not written by polars: the recorder runs in forked workers, where polars' thread pool
    (started in the parent by a resume's read) would deadlock; numpy, orjson and zstd start
    no threads. Read back in a few milliseconds per 10,000 trials (:func:`decode`)."""
    head: list[dict[str, Any]] = []
    parts: list[bytes] = []
    for name, dtype in SUMMARY_SCHEMA.items():
        values = [row[name] for row in rows]
        layout = _LAYOUT[dtype]
        nulls = any(v is None for v in values)
        if layout == "json":
            data = orjson.dumps(values)
        else:
            filled = [0 if v is None else v for v in values]
            mask = np.array([v is None for v in values], dtype=np.bool_) if nulls else None
            data = (b"" if mask is None else mask.tobytes()) + np.array(filled, layout).tobytes()
        head.append({"name": name, "layout": layout, "nulls": nulls, "size": len(data)})
        parts.append(data)
    header = orjson.dumps({"format": _FORMAT, "rows": len(rows), "columns": head})
    packed: bytes = zstandard.ZstdCompressor(level=3).compress(b"\n".join([header, *parts]))
    return packed


def decode(data: bytes, offset: int | None = None) -> pl.DataFrame:
    """The rows of an attachment whose CRC checked out. Raises :class:`SchemaDecodeFailed` when
    they are not :data:`SUMMARY_SCHEMA`'s columns as :func:`encode` lays them out (another
    writer's, or a later piflog's)."""
    try:
        raw = zstandard.ZstdDecompressor().decompress(data)
        line, _, body = raw.partition(b"\n")
        header = orjson.loads(line)
        rows = header["rows"]
        columns = []
        at = 0
        for column, (name, dtype) in zip(header["columns"], SUMMARY_SCHEMA.items(), strict=True):
            if column["name"] != name or column["layout"] != _LAYOUT[dtype]:
                raise ValueError(f"column {column['name']!r} where {name!r} was expected")
            chunk = body[at : at + column["size"]]
            at += column["size"] + 1  # the separator
            columns.append(_column(name, dtype, column, chunk, rows))
    except (zstandard.ZstdError, orjson.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        problem = f"trial summary is not piflog's columns ({exc})"
        raise SchemaDecodeFailed(problem, offset) from None
    return pl.DataFrame(columns)


def _column(name: str, dtype: Any, column: dict[str, Any], chunk: bytes, rows: int) -> pl.Series:
    if column["layout"] == "json":
        values = orjson.loads(chunk)
        if len(values) != rows:
            raise ValueError(f"column {name!r} has {len(values)} values for {rows} rows")
        return pl.Series(name, values, dtype=dtype)
    mask_size = rows if column["nulls"] else 0
    array = np.frombuffer(chunk, dtype=column["layout"], offset=mask_size, count=rows)
    series = pl.Series(name, array, dtype=dtype)
    if mask_size:
        mask = pl.Series(np.frombuffer(chunk, dtype=np.bool_, count=rows))
        series = pl.select(pl.when(mask).then(None).otherwise(series)).to_series().alias(name)
    return series


#: The channels marker M3's poses come from, and which source each is.
POSE_SOURCES = {ch.MARKER_POSES.topic: DETECTIONS, ch.WORLD_TF.topic: GROUND_TRUTH}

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


def trial_row(
    file: str,
    session: SessionRecord,
    number: int,
    start: TrialStartRecord,
    outcome: OutcomeRecord | None,
) -> TrialRow:
    """A trial's row of the trial table: its start, its outcome (None: incomplete) and its
    file's session record."""
    row: TrialRow = {
        "file": file,
        "session": session.session_id,
        "source": session.source,
        "trial": number,
        "key": start.key,
        "x_mm": float(start.x_mm),
        "phi_deg": float(start.phi_deg),
        "rep": start.rep,
        "seed": start.seed,
        "blind": start.blind,
        "complete": outcome is not None,
    }
    if outcome is None:
        row.update(_NO_OUTCOME)
    else:
        row.update(
            success=outcome.success,
            d=outcome.d,
            d_recorded=outcome.d,
            d_suggested=outcome.d_suggested,
            label_d=None,
            labels=0,
            label_note="",
            max_hole_force_n=outcome.max_hole_force_n,
            max_crate_force_n=outcome.max_crate_force_n,
            max_contact_force_n=outcome.max_contact_force_n,
            crate_disp_mm=outcome.crate_disp_mm,
            crate_rot_deg=outcome.crate_rot_deg,
            reason=outcome.reason,
        )
    row["start_ns"] = start.start_ns
    row["end_ns"] = None if outcome is None else outcome.end_ns
    noise = start.perturbation
    if noise is None:
        row.update(_NO_NOISE)
    else:
        for body, values in (("crate", noise.crate), ("bottle", noise.bottle)):
            row[f"{body}_noise_pos_axis"] = values.pos_axis
            row[f"{body}_noise_pos_mm"] = values.pos_mm
            row[f"{body}_noise_rot_axis"] = values.rot_axis
            row[f"{body}_noise_rot_deg"] = values.rot_deg
    return row


#: the columns of an incomplete trial's row that its outcome would fill
_NO_OUTCOME: TrialRow = {
    "success": None,
    "d": None,
    "d_recorded": None,
    "d_suggested": None,
    "label_d": None,
    "labels": 0,
    "label_note": "",
    "max_hole_force_n": None,
    "max_crate_force_n": None,
    "max_contact_force_n": None,
    "crate_disp_mm": None,
    "crate_rot_deg": None,
    "reason": "",
}
_NO_NOISE: TrialRow = {
    f"{body}_noise_{name}": None for body in _NOISE_BODIES for name, _ in _NOISE_FIELDS
}


def m3_pose(
    data: bytes, log_time: int
) -> tuple[int, float, float, float, float, float, float, float] | None:
    """(time ns, x, y, z, qx, qy, qz, qw) of marker M3 in a serialized ``FrameTransforms``, or
    None when it holds none (or does not parse). As piflog writes it the pose is read straight
    from the bytes and its time is the message's; anything else is parsed, its stamp kept."""
    fast = written_pose(data, MARKER)
    if fast is not None:
        return (log_time, *fast)  # type: ignore[return-value]  # 7 floats by construction
    if _MARKER_NAME not in data:
        return None
    msg = FrameTransforms()
    try:
        msg.ParseFromString(data)
    except DecodeError:
        return None  # undecodable: the reader's warning names its chunk
    for tf in msg.transforms:
        if tf.child_frame_id == MARKER:
            t, r = tf.translation, tf.rotation
            stamp = tf.timestamp.seconds * 1_000_000_000 + tf.timestamp.nanos or log_time
            return (stamp, t.x, t.y, t.z, r.x, r.y, r.z, r.w)
    return None


_MARKER_NAME = MARKER.encode()


class SummaryBuilder:
    """A file's trial summary rebuilt from its messages, fed in file order: ``doctor`` checks
    a file's summary against it and writes it into a recovered file."""

    def __init__(self) -> None:
        self._starts: dict[int, TrialStartRecord] = {}
        self._outcomes: dict[int, OutcomeRecord] = {}
        self._poses: dict[int, PoseBatches] = {}
        self._chunks: dict[int, list[int]] = {}

    def add(self, topic: str, sequence: int, log_time: int, data: bytes, chunk: int) -> None:
        """One message of trial ``sequence`` (0: none), in the chunk at byte ``chunk``."""
        if not sequence:
            return
        try:
            if topic == ch.TRIAL_START.topic:
                self._starts[sequence] = TrialStartRecord.decode(data)
            elif topic == ch.OUTCOME.topic:
                self._outcomes[sequence] = OutcomeRecord.decode(data)
        except Undecodable:
            return  # damage: doctor reports it where it checks the message
        channel = ch.BY_TOPIC.get(topic)
        if channel is not None and channel.chunk == "bulk":
            chunks = self._chunks.setdefault(sequence, [])
            if not chunks or chunks[-1] != chunk:
                chunks.append(chunk)
        source = POSE_SOURCES.get(topic)
        pose = None if source is None else m3_pose(data, log_time)
        if source is not None and pose is not None:
            batch = (np.array([pose[0]], np.int64), np.array([pose[1:4]]), np.array([pose[4:]]))
            self._poses.setdefault(sequence, {}).setdefault(source, []).append(batch)

    def rows(self, session: SessionRecord) -> list[TrialRow]:
        """One row a trial that has a start, in trial order, as the recorder writes them."""
        out = []
        for number in sorted(self._starts):
            row = summary_row(
                session, self._starts[number], self._outcomes.get(number),
                self._poses.get(number, {}),
            )  # fmt: skip
            row["chunks"] = " ".join(map(str, self._chunks.get(number, ())))
            out.append(row)
        return out


def disagreements(recorded: pl.DataFrame, rebuilt: list[TrialRow]) -> list[str]:
    """Where a file's trial summary and the one rebuilt from its messages differ (a trial
    missing from one, or the columns whose values differ), as short phrases."""
    other = pl.DataFrame(rebuilt, schema=SUMMARY_SCHEMA)
    found: list[str] = []
    mine, theirs = set(recorded["trial"].to_list()), set(other["trial"].to_list())
    for what, trials in (
        ("only in the summary", mine - theirs),
        ("missing from it", theirs - mine),
    ):
        if trials:
            found.append(f"trial(s) {_listed(sorted(trials))} {what}")
    both = recorded.join(other, on="trial", how="inner", suffix="_messages")
    for column in SUMMARY_SCHEMA:
        if column == "trial":
            continue
        differ = both.filter(~pl.col(column).eq_missing(pl.col(f"{column}_messages")))
        if differ.height:
            found.append(f"{column} of trial(s) {_listed(differ['trial'].to_list())}")
    return found


def _listed(numbers: list[int]) -> str:
    return ", ".join(map(str, numbers[:5])) + (", ..." if len(numbers) > 5 else "")
