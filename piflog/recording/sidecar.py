"""Operator labels in a sidecar file: ``NAME.labels.mcap`` beside ``NAME.mcap``.

The recording itself is never rewritten. Each labelling replaces the sidecar as a whole (a new
file holding every earlier label plus the new ones, moved into place atomically), so the history
is kept and a crash mid-way leaves the previous sidecar intact. The latest label wins. A damaged
sidecar reads as far as it can (with a warning), and labelling never silently replaces it: the
damaged file is kept beside the new one.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Iterable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from mcap.writer import CompressionType

import piflog
from piflog.errors import InputError
from piflog.files import replacing
from piflog.model import OutcomeLabel
from piflog.recording import channels as ch
from piflog.recording.mcap.write import McapWriter
from piflog.recording.messages import LabelRecord, Undecodable
from piflog.recording.recordfile import open_reader

SIDECAR_SUFFIX = ".labels.mcap"


@dataclass(frozen=True)
class Label:
    """An operator's label of a trial (its 1-based position in the recording), to add to the
    sidecar (:func:`add_labels`); the sidecar holds it as a
    :class:`~piflog.recording.messages.LabelRecord`."""

    trial: int
    d: OutcomeLabel
    note: str = ""


def sidecar_path(recording: str | os.PathLike[str]) -> Path:
    p = Path(recording)
    return p.with_name(p.name.removesuffix(".mcap") + SIDECAR_SUFFIX)


@dataclass(frozen=True)
class Sidecar:
    """A labels sidecar as read: its labels (oldest first) and, when it is damaged, one line
    saying so (the labels are then those that could still be read)."""

    path: Path
    labels: list[LabelRecord]
    damage: str | None = None


def read_sidecar(sidecar: Path) -> Sidecar:
    """Every label in a sidecar, oldest first; an absent sidecar has none. A damaged sidecar
    gives the labels that can still be read and a ``damage`` line; it never raises."""
    if not sidecar.exists():
        return Sidecar(sidecar, [])
    labels: list[LabelRecord] = []
    problems: list[str] = []
    try:
        with open_reader(sidecar) as rec:
            for raw in rec.messages([ch.LABEL.topic]):
                try:
                    labels.append(LabelRecord.decode(raw.data))
                except Undecodable:
                    problems.append(f"a label at byte {raw.chunk_offset} does not decode")
            problems += [f"{d.problem} at byte {d.offset}" for d in rec.damage]
            if rec.scan is not None and rec.scan.torn_bytes and not rec.scan.footer:
                problems.append(f"{rec.scan.torn_bytes} bytes torn at its tail")
    except InputError as exc:  # not MCAP at all
        problems.append(str(exc).removeprefix(f"{sidecar}: "))
    labels.sort(key=lambda label: label.labelled_ns)
    damage = None
    if problems:
        damage = (
            f"{sidecar}: labels sidecar damaged ({problems[0]}"
            + (f"; {len(problems) - 1} more problems" if len(problems) > 1 else "")
            + f"): {len(labels)} label{'s' * (len(labels) != 1)} read from it"
        )
    return Sidecar(sidecar, labels, damage)


@dataclass(frozen=True)
class LabelsWritten:
    """What :func:`add_labels` did: the sidecar written, the labels in its history, and where
    a damaged earlier sidecar was kept (with the line saying what was wrong with it)."""

    sidecar: Path
    history: int
    damaged_copy: Path | None = None
    damage: str | None = None


def add_labels(recording: str | os.PathLike[str], labels: Iterable[Label]) -> LabelsWritten:
    """Append ``labels`` to the recording's sidecar.

    The caller checks that the trials exist
    (:func:`~piflog.recording.labels.label_trials` does). A damaged sidecar is
    never silently replaced: it is kept beside it as ``NAME.labels.mcap.damaged-<UTC>``, and
    the new sidecar holds the labels that could be read from it plus the new ones.
    """
    recording = Path(recording)
    sidecar = sidecar_path(recording)
    earlier = read_sidecar(sidecar)
    history = earlier.labels
    now = time.time_ns()
    new = [
        LabelRecord(
            trial=int(label.trial),
            d=int(label.d),
            note=label.note,
            recording=recording.name,
            # strictly increasing, so labels given in one call keep their order
            labelled_ns=max(now + i, (history[-1].labelled_ns + 1 + i) if history else 0),
        )
        for i, label in enumerate(labels)
    ]
    copy = None
    with replacing(sidecar) as tmp:
        with open(tmp, "xb") as stream:
            writer = McapWriter(stream, library=f"piflog {piflog.__version__}")
            sid = writer.add_schema(
                ch.LABEL.schema, "jsonschema", ch.json_schema_bytes(ch.LABEL.schema)
            )
            cid = writer.add_channel(ch.LABEL.topic, "json", sid)
            messages = [
                (cid, label.labelled_ns, (label.encode(),), label.trial)
                for label in [*history, *new]
            ]
            writer.write_chunk(messages, CompressionType.ZSTD)  # one chunk: the whole history
            writer.finish()
        # kept before the new sidecar takes its place
        copy = _keep_damaged(sidecar) if earlier.damage is not None else None
    return LabelsWritten(sidecar, len(history) + len(new), copy, earlier.damage)


def _keep_damaged(sidecar: Path) -> Path:
    """Copy a damaged sidecar to ``NAME.labels.mcap.damaged-<UTC>`` (never over a file)."""
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    for n in range(1000):
        target = sidecar.with_name(f"{sidecar.name}.damaged-{stamp}" + (f"-{n}" if n else ""))
        try:
            with open(sidecar, "rb") as src, open(target, "xb") as dst:
                shutil.copyfileobj(src, dst)
                dst.flush()
                os.fsync(dst.fileno())
            return target
        except FileExistsError:
            continue
    raise InputError(f"{sidecar}: cannot keep the damaged sidecar (too many earlier copies)")
