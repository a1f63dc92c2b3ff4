"""The per-trial summary: each file's trial-table rows, written by the recorder as the file is
closed, so that the trial table is read without touching a single chunk.

The rows are what the reader would build from the trial's start and outcome messages (the
trial table without the columns that are not the recording's own: ``file`` and the labels,
which come from the sidecar), plus the peaks of the crate marker M3
(:mod:`piflog.displacement`) computed from the trial's poses as it ended. They are stored
column by column (:mod:`piflog.recording.trialcolumns`) in an MCAP Attachment indexed in the
summary: other MCAP readers skip it, and its CRC covers it. A file without one (recorded before
it existed, or never closed) is read from its messages as before.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, TypeAlias

import numpy as np
import polars as pl
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from google.protobuf.message import DecodeError

from piflog.displacement import DETECTIONS, GROUND_TRUTH, MARKER, series_from_poses, trial_peaks
from piflog.recording import channels as ch
from piflog.recording.messages import OutcomeRecord, SessionRecord, TrialStartRecord, Undecodable
from piflog.recording.trialcolumns import (
    NOISE_BODIES,
    NOISE_FIELDS,
    NOT_RECORDED,
    PEAK_COLUMNS,
    SUMMARY_COLUMNS,
    TRIAL_COLUMNS,
    Column,
    Kind,
    chunks_text,
)
from piflog.recording.wire import written_pose

#: polars' type of each kind of column
POLARS_TYPE: dict[Kind, type[pl.DataType]] = {
    "text": pl.Utf8,
    "float": pl.Float64,
    "int": pl.Int64,
    "bool": pl.Boolean,
}

#: The trial table's columns and types (also the columns of ``trials.parquet``).
TRIAL_SCHEMA: dict[str, type[pl.DataType]] = {k: POLARS_TYPE[v] for k, v in TRIAL_COLUMNS.items()}

#: A row of the trial table as polars takes it (:data:`TRIAL_SCHEMA`'s columns).
TrialRow: TypeAlias = dict[str, Any]

#: One row a trial of a trial summary (:data:`~piflog.recording.trialcolumns.SUMMARY_COLUMNS`).
SUMMARY_SCHEMA: dict[str, type[pl.DataType]] = {
    k: POLARS_TYPE[v] for k, v in SUMMARY_COLUMNS.items()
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


def frame(columns: Mapping[str, Column]) -> pl.DataFrame:
    """A polars frame of decoded summary columns (:func:`~piflog.recording.trialcolumns.decode`),
    nulls where they were."""
    series = []
    for name, column in columns.items():
        dtype = POLARS_TYPE[column.kind]
        values = pl.Series(name, column.values, dtype=dtype)
        if column.nulls is not None:
            mask = pl.Series(column.nulls)
            values = pl.select(pl.when(mask).then(None).otherwise(values)).to_series().alias(name)
        series.append(values)
    return pl.DataFrame(series)


#: The channels marker M3's poses come from, and which source each is.
POSE_SOURCES = {ch.MARKER_POSES.topic: DETECTIONS, ch.WORLD_TF.topic: GROUND_TRUTH}

#: A trial's M3 poses as logged, per source: batches of (times ns, positions m (n, 3),
#: quaternions xyzw (n, 4)).
PoseBatches = dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]


def m3_peaks(poses: PoseBatches) -> dict[str, Any]:
    """The :data:`~piflog.recording.trialcolumns.PEAK_COLUMNS` of a trial from its M3 poses,
    chosen as analysis chooses them: the detections when there are at least two, else the
    ground truth (null columns when the chosen source has fewer than two poses)."""
    source = DETECTIONS if _count(poses.get(DETECTIONS, ())) >= 2 else GROUND_TRUTH
    batches = poses.get(source, [])
    if _count(batches) < 2:
        return dict.fromkeys(PEAK_COLUMNS)
    t_ns = np.concatenate([b[0] for b in batches]).astype(np.int64)
    pos = np.concatenate([b[1] for b in batches]).astype(float)
    quat = np.concatenate([b[2] for b in batches]).astype(float)
    peaks = trial_peaks(series_from_poses("", 0, source, t_ns, pos, quat))
    return {
        "m3_source": source,
        "m3_samples": len(t_ns),
        **{_PEAK_KEY[name]: value for name, value in peaks.__dict__.items()},
    }


#: a peak's column name (made once: a key made per trial is a string per trial, which a
#: recorder holding its trials' rows until close paid for)
_PEAK_KEY = {name.removeprefix("m3_"): name for name in PEAK_COLUMNS}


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
            pos_axis, pos_mm, rot_axis, rot_deg = _NOISE_KEYS[body]
            row[pos_axis] = values.pos_axis
            row[pos_mm] = values.pos_mm
            row[rot_axis] = values.rot_axis
            row[rot_deg] = values.rot_deg
    return row


#: each body's noise columns, made once (see :data:`_PEAK_KEY`)
_NOISE_KEYS = {
    body: tuple(f"{body}_noise_{name}" for name, _ in NOISE_FIELDS) for body in NOISE_BODIES
}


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
    f"{body}_noise_{name}": None for body in NOISE_BODIES for name, _ in NOISE_FIELDS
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
            row["chunks"] = chunks_text(self._chunks.get(number, ()))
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
