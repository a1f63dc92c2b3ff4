"""Operator labels in a sidecar file: ``NAME.labels.mcap`` beside ``NAME.mcap``.

The recording itself is never rewritten. Each labelling replaces the sidecar as a whole (a new
file holding every earlier label plus the new ones, moved into place atomically), so the history
is kept and a crash mid-way leaves the previous sidecar intact. The latest label wins.
"""

from __future__ import annotations

import csv
import json
import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from piflog.errors import InputError
from piflog.model import OutcomeLabel
from piflog.recording import channels as ch
from piflog.recording.mcapio import ScanReport, check_magic, iter_linear

SIDECAR_SUFFIX = ".labels.mcap"


@dataclass(frozen=True)
class Label:
    trial: int
    d: OutcomeLabel
    note: str = ""


def sidecar_path(recording: str | os.PathLike[str]) -> Path:
    p = Path(recording)
    return p.with_name(p.name.removesuffix(".mcap") + SIDECAR_SUFFIX)


def read_labels(sidecar: Path) -> list[dict[str, Any]]:
    """Every label in a sidecar, oldest first; an absent sidecar has none."""
    if not sidecar.exists():
        return []
    check_magic(sidecar)
    with open(sidecar, "rb") as stream:
        labels = [
            json.loads(raw.data) for raw in iter_linear(stream, ScanReport(), [ch.LABEL.topic])
        ]
    return sorted(labels, key=lambda label: int(label["labelled_ns"]))


def add_labels(recording: str | os.PathLike[str], labels: Iterable[Label]) -> Path:
    """Append ``labels`` to the recording's sidecar; returns the sidecar's path.

    The caller checks that the trials exist (:func:`label_trials` does).
    """
    recording = Path(recording)
    sidecar = sidecar_path(recording)
    history = read_labels(sidecar)
    now = time.time_ns()
    new = [
        {
            "trial": int(label.trial),
            "d": int(label.d),
            "note": label.note,
            "recording": recording.name,
            # strictly increasing, so labels given in one call keep their order
            "labelled_ns": max(
                now + i, (int(history[-1]["labelled_ns"]) + 1 + i) if history else 0
            ),
        }
        for i, label in enumerate(labels)
    ]
    tmp = sidecar.with_name(f".{sidecar.name}.{os.getpid()}.tmp")
    with open(tmp, "xb") as stream:
        writer = Writer(stream, compression=CompressionType.ZSTD)
        writer.start(profile="", library="piflog")
        sid = writer.register_schema(
            ch.LABEL.schema, "jsonschema", ch.json_schema_bytes(ch.LABEL.schema)
        )
        cid = writer.register_channel(ch.LABEL.topic, "json", sid)
        for label in [*history, *new]:
            t = int(label["labelled_ns"])
            writer.add_message(cid, t, json.dumps(label).encode(), t, sequence=int(label["trial"]))
        writer.finish()
        stream.flush()
        os.fsync(stream.fileno())
    os.replace(tmp, sidecar)
    return sidecar


def read_labels_csv(path: str | os.PathLike[str]) -> list[Label]:
    """Labels from a CSV file with the header ``trial,d[,note]`` (trial: 1-based position in
    the recording, d: 0..5). Every row is checked before any is returned."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file (expected a CSV with header trial,d[,note])")
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"{path}: cannot read as CSV ({exc})") from None
    header = [h.strip().lower() for h in rows[0]] if rows else []
    if header not in (["trial", "d"], ["trial", "d", "note"]):
        raise InputError(f"{path}: header {','.join(header)!r}: expected trial,d or trial,d,note")
    labels: list[Label] = []
    for line, row in enumerate(rows[1:], start=2):
        if not any(cell.strip() for cell in row):
            continue  # blank line
        if len(row) != len(header):
            raise InputError(f"{path}:{line}: {len(row)} fields, expected {len(header)}")
        trial = row[0].strip()
        if not trial.isdigit() or int(trial) < 1:
            raise InputError(f"{path}:{line}: trial {trial!r}: expected an integer >= 1")
        d = OutcomeLabel.parse(row[1], what=f"{path}:{line}: d")
        labels.append(Label(int(trial), d, row[2].strip() if len(row) > 2 else ""))
    if not labels:
        raise InputError(f"{path}: no label rows below the header trial,d[,note]")
    return labels


def label_trials(recording: str | os.PathLike[str], labels: Sequence[Label]) -> Path:
    """Check that ``recording`` is a piflog recording holding every labelled trial, then append
    the labels to its sidecar; returns the sidecar's path. Nothing is written if one is wrong."""
    from piflog.recording.reader import read_index  # the reader imports this module

    recording = Path(recording)
    known = set(read_index(recording).starts)
    for label in labels:
        if label.trial not in known:
            span = f"1..{max(known)}" if known else "none"
            raise InputError(
                f"{recording}: no trial {label.trial} (the recording has trials {span})"
            )
    return add_labels(recording, labels)
