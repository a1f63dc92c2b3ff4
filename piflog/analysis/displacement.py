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
    DisplacementSeries,
    series_from_poses,
    trial_peaks,
)
from piflog.recording.dataset import Dataset, open_dataset
from piflog.recording.trialsummary import POSE_SOURCES, m3_pose


def read_series(
    dataset: Dataset,
    table: pl.DataFrame,
    *,
    on_file: Callable[[str, int], None] | None = None,
) -> list[DisplacementSeries]:
    """The marker-M3 series of every trial of ``table`` that has at least two M3 poses.

    Each file is read once, both pose channels together, only the chunks of the trials asked
    for (:meth:`Dataset.trial_raw_messages`: through the trial summary's chunk offsets, else
    the MCAP indexes); messages are grouped by trial (the MCAP sequence). ``on_file`` is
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
            # the times as integers: through float64 a time in ns since 1970 loses its last
            # 8 bits (256 ns), and the peaks' times with them
            t_ns = np.array([row[0] for row in rows], dtype=np.int64)
            out.append(series_from_poses(file, trial, source, t_ns, arr[:, 1:4], arr[:, 4:8]))
        if on_file is not None:
            on_file(file, len(trials))
    return out


def _read_file_poses(
    path: Path, wanted: set[int], dataset: Dataset | None = None
) -> dict[int, dict[str, list[tuple[float, ...]]]]:
    """trial -> source -> [(t_ns, x, y, z, qx, qy, qz, qw)] of marker M3. A sample's time is
    its transform's stamp (piflog writes it equal to the message's log time, which the fast
    path takes).

    The two pose channels in file order (half the cost of a log-time-ordered read; each
    trial's poses are sorted by time afterwards), through the dataset's one read path for a
    few trials' chunks; damaged chunks skipped with a warning.
    ``dataset``: the one ``path`` belongs to (else it is opened here).
    """
    if dataset is None:
        dataset = open_dataset(path)
    found: dict[int, dict[str, list[tuple[float, ...]]]] = defaultdict(lambda: defaultdict(list))
    for raw in dataset.trial_raw_messages(path, wanted, list(POSE_SOURCES)):
        pose = m3_pose(raw.data, raw.log_time)
        if pose is not None:
            found[raw.sequence][POSE_SOURCES[raw.topic]].append(pose)
    return found


#: The columns of :func:`peaks_table`: a trial, its set, its M3 series' source and peaks.
PEAK_TABLE_SCHEMA: dict[str, pl.DataType | type[pl.DataType]] = {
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
    return pl.DataFrame(rows, schema=PEAK_TABLE_SCHEMA)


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


#: At most this many sets get a displacement tab of their own (every real set first).
MAX_SET_TABS = 12
#: Above this many simulated trials, only the trials of the sets with a tab of their own get a
#: curve each; every other simulated set gets its median curve (keeps a 2925-trial sweep to
#: ~1200 series instead of ~5850, and the viewer readable) ...
MAX_SIM_CURVES = 600
#: ... and above this many such sets, none gets a median curve either: hundreds of overlaid
#: medians say nothing a reader can see, and the per-cell maps of the median and 90th
#: percentile peaks show every set. Then only the tab sets' series are read at all.
MAX_MEDIAN_CURVES = 60

#: A parameter set as the views name it: (x_mm, phi_deg, blind, session source).
SetKey = tuple[float, float, bool, str]


def tab_sets(sets: pl.DataFrame, peak_cells: Iterable[tuple[float, float]]) -> list[SetKey]:
    """The sets that get a displacement tab: every real set of ``sets`` (:func:`set_distribution`),
    then the simulated cells nearest the map's peaks, at most :data:`MAX_SET_TABS`."""
    real = sets.filter(pl.col("session_source") == "real")
    out: list[SetKey] = [
        (x, p, blind, src)
        for x, p, src, blind in real.select("x_mm", "phi_deg", "session_source", "blind").rows()
    ]
    sim = sets.filter(pl.col("session_source") == "sim")
    tested = set(sim.select("x_mm", "phi_deg").rows())
    out += [(x, p, False, "sim") for x, p in peak_cells if (x, p) in tested]
    return list(dict.fromkeys(out))[:MAX_SET_TABS]


def drawn_trials(peaks: pl.DataFrame, tabs: list[SetKey]) -> pl.DataFrame:
    """The trials (``file``, ``trial``) of ``peaks`` (:func:`peaks_table`) whose M3 series the
    views draw: all of them when the simulated ones are few (:data:`MAX_SIM_CURVES`) or their
    other sets few enough for median curves (:data:`MAX_MEDIAN_CURVES`), else the real trials
    and the tab sets' (so a large sweep reads a few hundred series, not one per trial)."""
    sim = peaks.filter(pl.col("session_source") == "sim")
    tab_cells = pl.DataFrame(
        [(x, p, b) for x, p, b, src in tabs if src == "sim"],
        schema={"x_mm": pl.Float64, "phi_deg": pl.Float64, "blind": pl.Boolean},
        orient="row",
    )
    others = sim.join(tab_cells, on=["x_mm", "phi_deg", "blind"], how="anti")
    other_sets = others.select("x_mm", "phi_deg", "blind").unique().height
    if sim.height <= MAX_SIM_CURVES or other_sets <= MAX_MEDIAN_CURVES:
        return peaks.select("file", "trial")
    drawn = peaks.filter(pl.col("session_source") != "sim")
    drawn = pl.concat([drawn, sim.join(tab_cells, on=["x_mm", "phi_deg", "blind"], how="semi")])
    return drawn.select("file", "trial")


def recorded_peaks(dataset: Dataset, table: pl.DataFrame) -> pl.DataFrame:
    """:func:`peaks_table` of ``table``'s trials: from each file's trial summary (the peaks the
    recorder computed as each trial ended), and for files without one from their poses."""
    parts: list[pl.DataFrame] = []
    for (file,), trials in table.group_by("file", maintain_order=True):
        recorded = dataset.recorded(str(file))
        if recorded is None:
            parts.append(peaks_table(read_series(dataset, trials), trials))
            continue
        peaks = recorded.rows.filter(pl.col("m3_samples").is_not_null()).select(
            "trial", *(pl.col(f"m3_{name}").alias(name) for name in _PEAK_COLUMNS)
        )
        meta = trials.select(
            "file", "trial", "x_mm", "phi_deg", pl.col("source").alias("session_source"), "blind"
        )
        parts.append(
            meta.join(peaks, on="trial", how="inner", maintain_order="left")
            .rename({"source": "marker_source"})
            .select(list(PEAK_TABLE_SCHEMA))
        )
    return pl.concat(parts) if parts else pl.DataFrame(schema=PEAK_TABLE_SCHEMA)


_PEAK_COLUMNS = (
    "source", "samples", "peak_mm", "peak_deg", "t_peak_mm_s", "t_peak_deg_s", "floor_mm",
    "floor_deg", "spikes_mm", "spikes_deg",
)  # fmt: skip
