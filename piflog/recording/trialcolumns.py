"""The trial table's columns and the trial summary's byte layout, without polars.

Each column has a kind (text, float, int, bool). The trial summary (an MCAP Attachment named
:data:`ATTACHMENT`) stores the :data:`SUMMARY_COLUMNS` of every trial of a file, column by
column: a JSON header line naming each column's layout and size, then each column's bytes
(little-endian numbers, a null mask before them when the column has nulls; text as a JSON
array), zstd over it all. :func:`decode` parses only the columns asked for, so that ``piflog
info`` counts trials without polars (whose import alone is half a second) and without parsing
the text columns. :mod:`piflog.recording.trialsummary` makes polars frames of them.
"""

from __future__ import annotations

import time
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, TypeAlias

import numpy as np
import orjson
import zstandard

from piflog.recording.mcap.damage import SchemaDecodeFailed

if TYPE_CHECKING:
    from piflog.recording.mcap.write import McapWriter

ATTACHMENT = "piflog.trial_summary"
MEDIA_TYPE = "application/vnd.piflog.columns+zstd"

Kind: TypeAlias = Literal["text", "float", "int", "bool"]

NOISE_BODIES = ("crate", "bottle")
NOISE_FIELDS: tuple[tuple[str, Kind], ...] = (
    ("pos_axis", "text"),
    ("pos_mm", "float"),
    ("rot_axis", "text"),
    ("rot_deg", "float"),
)

#: The trial table's columns and their kinds (polars types: ``trialsummary.TRIAL_SCHEMA``).
TRIAL_COLUMNS: dict[str, Kind] = {
    "file": "text",
    "session": "text",
    "source": "text",
    "trial": "int",
    "key": "text",
    "x_mm": "float",
    "phi_deg": "float",
    "rep": "int",
    "seed": "int",
    "blind": "bool",
    "complete": "bool",
    "success": "bool",
    "d": "int",
    "d_recorded": "int",
    "d_suggested": "int",
    "label_d": "int",
    "labels": "int",
    "label_note": "text",
    "max_hole_force_n": "float",
    "max_crate_force_n": "float",
    "max_contact_force_n": "float",
    "crate_disp_mm": "float",
    "crate_rot_deg": "float",
    "reason": "text",
    "start_ns": "int",
    "end_ns": "int",
    **{f"{body}_noise_{name}": kind for body in NOISE_BODIES for name, kind in NOISE_FIELDS},
}

#: The trial table's columns that come from outside the recording: where it is, and its labels.
NOT_RECORDED = ("file", "label_d", "labels", "label_note")

#: The M3 peaks of a trial with at least two poses of the marker (null otherwise); the columns of
#: analysis' displacement table, ``m3_``-prefixed.
PEAK_COLUMNS: dict[str, Kind] = {
    "m3_source": "text",
    "m3_samples": "int",
    "m3_peak_mm": "float",
    "m3_peak_deg": "float",
    "m3_t_peak_mm_s": "float",
    "m3_t_peak_deg_s": "float",
    "m3_floor_mm": "float",
    "m3_floor_deg": "float",
    "m3_spikes_mm": "int",
    "m3_spikes_deg": "int",
}

#: One row a trial: what the recording says of it, and where its bulk chunks (forces, poses) are
#: (their byte offsets: the M3 series of a few trials are read without the chunk indexes).
SUMMARY_COLUMNS: dict[str, Kind] = {
    **{k: v for k, v in TRIAL_COLUMNS.items() if k not in NOT_RECORDED},
    **PEAK_COLUMNS,
    "chunks": "text",  # byte offsets, space-separated (parsed only for the trials read)
}

_LAYOUT: dict[Kind, str] = {"float": "<f8", "int": "<i8", "bool": "|b1", "text": "json"}
_FORMAT = "piflog.trial_summary/1"


@dataclass(frozen=True)
class Column:
    """One decoded column: numbers or booleans as an array (``nulls`` marks the missing ones,
    None when none is), or text as a list (None where missing)."""

    kind: Kind
    values: np.ndarray | list[Any]
    nulls: np.ndarray | None = None


def chunks_text(offsets: Iterable[int]) -> str:
    """A trial's ``chunks`` value: the byte offsets of its bulk chunks, space-separated."""
    return " ".join(map(str, offsets))


def chunk_offsets(texts: Iterable[str | None]) -> list[int]:
    """The bulk chunks' byte offsets of trials' ``chunks`` values, each once, in file order."""
    return sorted({int(o) for text in texts if text for o in text.split()})


class SummaryColumns:
    """A trial summary being built: the :data:`SUMMARY_COLUMNS` of each trial added, one list a
    column. The recorder holds one until its file closes: a dict a trial cost it about
    2.5 KB, these lists about a third of that. ``chunks`` may be left out of a row and filled
    in later (the recorder knows a trial's bulk chunks only at close)."""

    def __init__(self) -> None:
        self.columns: dict[str, list[Any]] = {name: [] for name in SUMMARY_COLUMNS}

    @classmethod
    def of(cls, rows: Iterable[Mapping[str, Any]]) -> SummaryColumns:
        summary = cls()
        for row in rows:
            summary.append(row)
        return summary

    def append(self, row: Mapping[str, Any]) -> None:
        """Add a trial's row (each of :data:`SUMMARY_COLUMNS`; ``chunks`` may be missing)."""
        for name, values in self.columns.items():
            values.append(row[name] if name != "chunks" else row.get(name))

    def __len__(self) -> int:
        return len(self.columns["trial"])


def encode(summary: SummaryColumns) -> bytes:
    """The attachment's bytes: the columns of ``summary``. Not written by polars: the recorder
    runs in forked workers, where polars' thread pool (started in the parent by a resume's
    read) would deadlock; numpy, orjson and zstd start no threads."""
    head: list[dict[str, Any]] = []
    parts: list[bytes] = []
    for name, kind in SUMMARY_COLUMNS.items():
        values = summary.columns[name]
        layout = _LAYOUT[kind]
        nulls = any(v is None for v in values)
        if layout == "json":
            data = orjson.dumps(values)
        else:
            filled = [0 if v is None else v for v in values]
            mask = np.array([v is None for v in values], dtype=np.bool_) if nulls else None
            data = (b"" if mask is None else mask.tobytes()) + np.array(filled, layout).tobytes()
        head.append({"name": name, "layout": layout, "nulls": nulls, "size": len(data)})
        parts.append(data)
    header = orjson.dumps({"format": _FORMAT, "rows": len(summary), "columns": head})
    packed: bytes = zstandard.ZstdCompressor(level=3).compress(b"\n".join([header, *parts]))
    return packed


def attach(writer: McapWriter, summary: SummaryColumns) -> None:
    """Write ``summary`` as the trial summary of the file ``writer`` writes (the recorder's at
    close, ``doctor --recover``'s rebuilt one)."""
    now = time.time_ns()
    writer.add_attachment(ATTACHMENT, MEDIA_TYPE, encode(summary), log_time=now, create_time=now)


def decode(
    data: bytes, offset: int | None = None, names: Collection[str] | None = None
) -> dict[str, Column]:
    """The columns of an attachment whose CRC checked out, in :data:`SUMMARY_COLUMNS`' order:
    every one, or those in ``names``. Raises :class:`SchemaDecodeFailed` when the attachment
    does not hold these columns as :func:`encode` lays them out (another writer's, or a later
    piflog's)."""
    try:
        raw = zstandard.ZstdDecompressor().decompress(data)
        line, _, body = raw.partition(b"\n")
        header = orjson.loads(line)
        if header["format"] != _FORMAT:  # a later layout may keep the column names
            raise ValueError(f"format {header['format']!r}, not {_FORMAT!r}")
        rows = header["rows"]
        columns: dict[str, Column] = {}
        at = 0
        for column, (name, kind) in zip(header["columns"], SUMMARY_COLUMNS.items(), strict=True):
            if column["name"] != name or column["layout"] != _LAYOUT[kind]:
                raise ValueError(f"column {column['name']!r} where {name!r} was expected")
            size = column["size"]
            if names is None or name in names:
                columns[name] = _column(name, kind, column["nulls"], body[at : at + size], rows)
            at += size + 1  # the separator
    except (zstandard.ZstdError, orjson.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        problem = f"trial summary is not piflog's columns ({exc})"
        raise SchemaDecodeFailed(problem, offset) from None
    return columns


def _column(name: str, kind: Kind, nulls: bool, chunk: bytes, rows: int) -> Column:
    if kind == "text":
        values = orjson.loads(chunk)
        if not isinstance(values, list) or len(values) != rows:
            raise ValueError(f"column {name!r} does not hold {rows} values")
        return Column(kind, values)
    mask_size = rows if nulls else 0
    array = np.frombuffer(chunk, dtype=_LAYOUT[kind], offset=mask_size, count=rows)
    mask = np.frombuffer(chunk, dtype=np.bool_, count=rows) if nulls else None
    return Column(kind, array, mask)
