"""`piflog info`: what recordings hold — sessions, trials, channels, time span, bytes."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from typing import Annotated

import typer

from piflog.recording.info import ChannelInfo, LabelsInfo, recording_info
from piflog.recording.messages import SessionRecord

from .common import console, plural, warn


def command(
    paths: Annotated[
        list[str],
        typer.Argument(
            help="Recordings: .mcap files, folders (every .mcap below) or globs.",
            show_default=False,
        ),
    ],
    as_json: Annotated[
        bool, typer.Option("--json", help="Print one JSON document (for scripts) instead.")
    ] = False,
) -> None:
    """Show what recordings hold, per file and in total.

    Per file: session and source, trials complete / incomplete, every
    channel with its schema, encoding and message count, the time span,
    the number of chunks and the size. --json prints it all for scripts.

    A file whose writer was killed (no summary) is read by a linear scan;
    a warning on stderr says what was lost, and the exit code stays 0. So
    does damage: a damaged chunk is skipped with one warning naming the
    trials it held. The labels sidecar of a recording is shown with it;
    NAME.labels.mcap given by itself shows the labels of NAME.mcap.
    """
    info = recording_info(paths)
    warn(info.warnings)
    if as_json:
        console.print_json(json.dumps(info.to_dict()))
        return
    for s in info.sidecars:
        _line(f"{s.sidecar}: labels of {s.recording}")
        _print_labels(s)
    for record in info.session_records:
        _line(_session_line(record))
    for f in info.files:
        state = "indexed" if f.indexed else "NOT CLOSED (no summary)"
        _line(f"{f.path}  {_size(f.bytes)}, {state}, {plural(f.chunks, 'chunk')}")
        _line(f"  session {f.session} ({f.source})")
        _line(
            f"  trials: {f.trials_complete} complete, {f.trials_incomplete} incomplete;"
            f" {plural(f.messages, 'message')}; {_span(f.start_ns, f.end_ns)}"
        )
        _print_channels(f.channels)
        if f.labels is not None:
            _line(f"  labels in {f.labels.sidecar}:")
            _print_labels(f.labels)
    if len(info.files) > 1:
        # a trial of a resumed sweep is in two files and once in the table
        once = ", a resumed trial once" * (info.trials_in_table != info.trials_complete)
        _line(
            f"total: {plural(len(info.files), 'file')}, {_size(info.bytes)}, "
            f"{plural(len(info.sessions), 'session')}, trials {info.trials_complete} complete / "
            f"{info.trials_incomplete} incomplete ({info.trials_in_table} in the trial table"
            f"{once}); {_span(info.start_ns, info.end_ns)}"
        )
        _print_channels(info.channels())
    elif info.files:
        _line(f"trial table: {plural(info.trials_in_table, 'trial')}")


def _print_labels(labels: LabelsInfo, shown: int = 10) -> None:
    """How many labels, of how many trials, and the latest of the history (oldest first)."""
    n, trials = labels.labels, labels.trials
    _line(f"  {plural(n, 'label')} of {plural(trials, 'trial')} (the latest wins)")
    history = labels.history[-shown:]
    if len(labels.history) > shown:
        _line(f"  ... {len(labels.history) - shown} earlier labels")
    for h in history:
        note = f"  {h.note}" if h.note else ""
        stamp = _stamp(h.labelled_ns)
        _line(f"    {stamp} UTC  trial {h.trial}  d={h.d}{note}")


def _session_line(session: SessionRecord) -> str:
    """One line per session: what it is, its grid and its noise (a sim session's scene)."""
    parts = [f"session {session.session_id} ({session.source})"]
    grid, reps = session.grid, session.reps
    learn = session.extra.get("learn")
    if grid:
        cells = f"grid {len(grid.x_mm)} x {len(grid.phi_deg)} cells"
        if learn:  # a learning run chooses its trials round by round: no reps, a budget
            budget = learn.get("config", {}).get("budget")
            parts.append(f"{cells}, learning run (budget {budget} trials)")
        else:
            parts.append(f"{cells}, {reps} reps")
    if session.seed is not None:
        parts.append(f"seed {session.seed}")
    noise = session.noise
    if noise:  # (recorded before the pivot existed: read as crate)
        parts.append(
            f"noise crate {noise.crate_pos_sigma_mm:g} mm / {noise.crate_rot_sigma_deg:g}° "
            f"about the {noise.crate_pivot}, bottle {noise.bottle_pos_sigma_mm:g} mm / "
            f"{noise.bottle_rot_sigma_deg:g}°"
        )
    if session.scene:
        parts.append("scene recorded (--json shows it)")
    return ": ".join(parts[:1]) + (": " + "; ".join(parts[1:]) if len(parts) > 1 else "")


def _line(text: str) -> None:
    console.print(text, markup=False, soft_wrap=True)


def _print_channels(channels: list[ChannelInfo] | tuple[ChannelInfo, ...]) -> None:
    """A plain aligned table: never cuts a topic short, whatever the terminal's width."""
    rows = [("topic", "schema", "encoding", "messages")] + [
        (c.topic, c.schema, f"{c.message_encoding} / {c.schema_encoding}", str(c.messages))
        for c in channels
    ]
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    for row in rows:
        _line(
            f"  {row[0]:<{widths[0]}}  {row[1]:<{widths[1]}}  {row[2]:<{widths[2]}}"
            f"  {row[3]:>{widths[3]}}"
        )


def _size(n: int) -> str:
    value = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if value < 1024 or unit == "GiB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    return f"{n} B"


def _span(start_ns: int | None, end_ns: int | None) -> str:
    if start_ns is None or end_ns is None:
        return "no messages"

    span = (end_ns - start_ns) / 1e9
    return f"{_stamp(start_ns)} .. {_stamp(end_ns)} UTC ({span:.3f} s)"


def _stamp(ns: int) -> str:
    return datetime.fromtimestamp(ns / 1e9, UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]
