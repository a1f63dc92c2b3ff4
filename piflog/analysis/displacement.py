"""Crate displacement read from recordings: each trial's marker-M3 series, the table of their
peaks and its distribution per set (paper, sections 4.2-4.3). The method itself (the series from
poses, the quiet start, the noise floor, the spikes) is :mod:`piflog.displacement`.

Sources: detections on ``/markers/poses`` (parent ``camera``) when the trial has any, else the
simulator's ground truth on ``/world/tf`` (parent ``world``). Each series says which.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from piflog.displacement import (
    DETECTIONS,
    GROUND_TRUTH,
    MARKER,
    DisplacementSeries,
    series_from_poses,
    trial_peaks,
)
from piflog.recording.reader import Dataset, open_dataset
from piflog.recording.trialsummary import POSE_SOURCES, m3_pose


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
    for raw in dataset.raw_messages(path, list(POSE_SOURCES), log_time_order=False):
        if raw.sequence not in wanted:
            continue
        pose = m3_pose(raw.data, raw.log_time)
        if pose is not None:
            found[raw.sequence][POSE_SOURCES[raw.topic]].append(pose)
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
