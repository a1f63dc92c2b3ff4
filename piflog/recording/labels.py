"""Operator labels in a sidecar file: ``NAME.labels.mcap`` beside ``NAME.mcap``.

The recording itself is never rewritten. Each labelling replaces the sidecar as a whole (a new
file holding every earlier label plus the new ones, moved into place atomically), so the history
is kept and a crash mid-way leaves the previous sidecar intact. The latest label wins.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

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

    The caller checks that the trials exist (see :func:`piflog.recording.label_trials`).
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
