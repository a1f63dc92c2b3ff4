"""Damaged copies of real recordings, and which trials the damage touched.

A mutation is a list of byte ranges it changed (a truncation: everything from its point on).
:func:`touched_trials` works out from the pristine file's own layout (its chunks' byte ranges
and the trials their messages belong to, the header, the summary, the session copy) which
trials the reader may lose; every other trial must read as in the pristine file.
"""

from __future__ import annotations

import dataclasses
import random
from dataclasses import dataclass, field
from pathlib import Path

from recording_samples import SECOND, log_trial, session

from piflog.model import Grid, trial_seed
from piflog.recording import Recorder
from piflog.recording import channels as ch
from piflog.recording.mcap.chunks import read_chunk
from piflog.recording.recordfile import open_reader
from piflog.recording.session import SESSION_METADATA
from piflog.scene import NoiseModel

KINDS = ("truncate", "flip", "zero", "random_head")


def write_pristine(
    path: Path, trials: int = 3, images: int = 2, session_id: str = "test-session-1"
) -> None:
    """A closed recording of ``trials`` trials on every channel, the same bytes every time
    (a fixed session creation time), so that a seeded mutation hits the same bytes."""
    import numpy as np

    info = dataclasses.replace(session(session_id=session_id), created_ns=1_765_000_000 * SECOND)
    with Recorder(path, info) as rec:
        for i, cell in enumerate(Grid.coarse().cells()[:trials]):
            seed = trial_seed(1, cell, 1)
            noise = NoiseModel().sample(np.random.default_rng(seed))
            with rec.trial(cell, seed=seed, perturbation=noise, time_ns=(i + 1) * SECOND) as t:
                log_trial(t, i + 1, images=images, forces=8)


@dataclass(frozen=True)
class Layout:
    """Where the parts of a pristine recording lie."""

    size: int
    #: (start, end, trials whose messages the chunk holds, holds the session record)
    chunks: tuple[tuple[int, int, frozenset[int], bool], ...]
    summary_start: int
    metadata: tuple[int, int]  # the session copy's Metadata record
    trials: frozenset[int]


def layout(path: Path) -> Layout:
    with open_reader(path) as rec:
        summary = rec.summary
        assert summary is not None and not rec.damage
        chunks = []
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            records = read_chunk(rec._stream, ci)
            sequences = frozenset(getattr(r, "sequence", 0) for r in records) - {0}
            session_id = next(c for c in summary.channels.values() if c.topic == ch.SESSION.topic)
            session = any(getattr(r, "channel_id", None) == session_id.id for r in records)
            start = ci.chunk_start_offset
            chunks.append((start, start + ci.chunk_length, sequences, session))
        (meta,) = [m for m in summary.metadata_indexes if m.name == SESSION_METADATA]
        rec._stream.seek(rec.size - 8 - 29 + 9)
        summary_start = int.from_bytes(rec._stream.read(8), "little")
    trials = frozenset().union(*(c[2] for c in chunks))
    return Layout(rec.size, tuple(chunks), summary_start, (meta.offset, meta.offset + meta.length),
                  trials)  # fmt: skip


@dataclass
class Mutation:
    kind: str
    ranges: list[tuple[int, int]] = field(default_factory=list)  # [start, end) changed

    def __str__(self) -> str:
        return f"{self.kind} {self.ranges[:4]}{'...' * (len(self.ranges) > 4)}"


def mutate(data: bytes, kind: str, rng: random.Random) -> tuple[bytes, Mutation]:
    """A damaged copy of ``data`` of the given kind, and where it was changed."""
    out = bytearray(data)
    m = Mutation(kind)
    if kind == "truncate":
        cut = rng.randrange(8, len(data))
        m.ranges.append((cut, len(data)))
        return bytes(out[:cut]), m
    if kind == "flip":
        for _ in range(rng.randint(1, 19)):
            bit = rng.randrange(len(data) * 8)
            out[bit // 8] ^= 1 << (bit % 8)
            m.ranges.append((bit // 8, bit // 8 + 1))
    elif kind == "zero":
        n = rng.randint(1, 4096)
        at = rng.randrange(0, len(data) - 1)
        end = min(at + n, len(data))
        out[at:end] = bytes(end - at)
        m.ranges.append((at, end))
    else:  # random bytes over bytes 8-72 (the header and the first chunk's head)
        out[8:72] = rng.randbytes(64)
        m.ranges.append((8, 72))
    # a range that changed nothing (a zero over zeros) is no damage
    m.ranges = [(a, b) for a, b in m.ranges if out[a:b] != data[a:b]]
    return bytes(out), m


def touched_trials(lay: Layout, m: Mutation) -> frozenset[int]:
    """The trials that ``m`` may cost: those with a message in a changed chunk, or all of
    them when what the reader needs to read anything is gone (the leading magic; the
    schemas and channels of the first chunk when the summary is gone too; the session record
    and its copy)."""

    def hit(start: int, end: int) -> bool:
        return any(a < end and start < b for a, b in m.ranges)

    summary_ok = not hit(lay.summary_start, lay.size)
    first_ok = not hit(lay.chunks[0][0], lay.chunks[0][1])
    copy_ok = not hit(*lay.metadata)
    session_ok = first_ok or (copy_ok and summary_ok)
    if hit(0, 8) or not (summary_ok or first_ok) or not session_ok:
        return lay.trials
    out: set[int] = set()
    for start, end, trials, _session in lay.chunks:
        if hit(start, end):
            out |= trials
    return frozenset(out)
