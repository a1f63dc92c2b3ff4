"""`piflog info`: what recordings hold — sessions, trials, channels, time span, bytes."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from typing import Annotated

import typer

from cli.common import console, warn
from piflog.recording.info import ChannelInfo, recording_info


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
    a warning on stderr says what was lost, and the exit code stays 0.
    """
    info = recording_info(paths)
    warn(info.warnings)
    if as_json:
        console.print_json(json.dumps(info.to_dict()))
        return
    for f in info.files:
        state = "indexed" if f.indexed else "NOT CLOSED (no summary)"
        _line(f"{f.path}  {_size(f.bytes)}, {state}, {f.chunks} chunks")
        _line(f"  session {f.session} ({f.source})")
        _line(
            f"  trials: {f.trials_complete} complete, {f.trials_incomplete} incomplete;"
            f" {f.messages} messages; {_span(f.start_ns, f.end_ns)}"
        )
        _print_channels(f.channels)
    if len(info.files) > 1:
        _line(
            f"total: {len(info.files)} files, {_size(info.bytes)}, "
            f"{len(info.sessions)} session(s), trials {info.trials_complete} complete / "
            f"{info.trials_incomplete} incomplete ({info.trials_in_table} in the trial table, "
            f"a resumed trial once); {_span(info.start_ns, info.end_ns)}"
        )
        _print_channels(info.channels())
    elif info.files:
        _line(f"trial table: {info.trials_in_table} trials")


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

    def stamp(ns: int) -> str:
        return datetime.fromtimestamp(ns / 1e9, UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3]

    return f"{stamp(start_ns)} .. {stamp(end_ns)} UTC ({(end_ns - start_ns) / 1e9:.3f} s)"
