"""Each way a chunk's bytes can be wrong is its own DamageError, raised where it is found
(issue 28, point 3): a bad CRC, a bad length, a bad opcode, a decompression error. And the
command line renders the typed warnings: one line each, each text once, the repair of a file
that was not closed."""

from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import pytest
from damage_samples import write_pristine
from mcap.records import ChunkIndex

from piflog.cli.common import warn
from piflog.recording import channels as ch
from piflog.recording.mcap.chunks import read_chunk
from piflog.recording.mcap.damage import (
    DAMAGE_CAUSES,
    BadLength,
    BadOpcode,
    CrcMismatch,
    DamageError,
    DecompressionFailed,
)
from piflog.recording.recordfile import open_reader
from piflog.recording.warnings import DamageWarning, NotClosedWarning


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("causes") / "s.mcap"
    write_pristine(path, trials=2, images=2)
    return path


def chunk_of(path: Path, topic: str) -> ChunkIndex:
    with open_reader(path) as rec:
        assert rec.summary is not None
        cid = next(c.id for c in rec.summary.channels.values() if c.topic == topic)
        return next(ci for ci in rec.summary.chunk_indexes if cid in ci.message_index_offsets)


def read_damaged(path: Path, ci: ChunkIndex, at: int, new: bytes, tmp: Path) -> None:
    data = bytearray(path.read_bytes())
    data[at : at + len(new)] = new
    damaged = tmp / "d.mcap"
    damaged.write_bytes(bytes(data))
    with open(damaged, "rb") as f:
        read_chunk(f, ci)


@pytest.mark.parametrize(
    ("topic", "where", "new", "error"),
    [
        # an image chunk is stored uncompressed: a byte of a frame fails the CRC
        (ch.CAMERA_IMAGE.topic, -40, b"\x00\x01", CrcMismatch),
        # a table chunk's zstd frame: its magic number damaged
        (ch.OUTCOME.topic, "frame", b"\x00\x00\x00\x00", DecompressionFailed),
        # the uncompressed size in the chunk's head
        (ch.OUTCOME.topic, 9 + 16, struct.pack("<Q", 2**40), BadLength),
        # the opcode
        (ch.OUTCOME.topic, 0, b"\x07", BadOpcode),
    ],
)
def test_each_damage_is_raised_as_its_cause(
    rec: Path, tmp_path: Path, topic: str, where: int | str, new: bytes, error: type[DamageError]
) -> None:
    ci = chunk_of(rec, topic)
    if isinstance(where, str):  # the frame, past the head: opcode, length, times, size, crc,
        at = ci.chunk_start_offset + 9 + 36 + len(ci.compression) + 8  # name, records length
    elif where < 0:
        at = ci.chunk_start_offset + ci.chunk_length + where
    else:
        at = ci.chunk_start_offset + where
    with pytest.raises(error) as raised:
        read_damaged(rec, ci, at, new, tmp_path)
    assert isinstance(raised.value, DamageError) and raised.value.kind in DAMAGE_CAUSES


def test_a_bug_is_not_damage() -> None:
    """What is not a decoding failure is no DamageError: it propagates as what it is."""
    from piflog.recording.mcap.chunks import parse_chunk_records

    with pytest.raises(TypeError):
        parse_chunk_records(None)  # type: ignore[arg-type]


def test_the_command_line_renders_typed_warnings(
    rec: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with open_reader(rec) as reader:
        assert reader.damage == []
    from piflog.recording.mcap.damage import Damage

    damage = Damage(100, 50, "chunk CRC mismatch", "chunk", cause="crc")
    typed = DamageWarning(rec, damage, "trial 2 lost")
    torn = NotClosedWarning(rec, complete=2, incomplete=1, torn_bytes=10)
    seen: set[str] = set()
    warn([typed, dataclasses.replace(typed), torn, "a note of the analysis"], seen)
    warn([torn], seen)  # printed before: not again
    lines = capsys.readouterr().err.splitlines()
    assert lines == [
        f"piflog: warning: {rec}: damaged chunk at byte 100 skipped (chunk CRC mismatch): "
        "trial 2 lost",
        f"piflog: warning: {torn.text} (piflog doctor --recover repairs it)",
        "piflog: warning: a note of the analysis",
    ]
    assert str(typed) == typed.text and typed.cause == "crc"
    assert "2 complete trials kept, 1 unfinished trial left out, 10 bytes" in torn.text
