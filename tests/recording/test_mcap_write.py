"""piflog's own MCAP writer (piflog/recording/mcap/write.py) as other readers see its files.

Every file piflog writes (a recording, a labels sidecar, a recovered file) is read back by the
mcap package's reader (indexed through the summary and linearly, CRCs validated), its summary
compared with what was written (statistics counts, chunk indexes, metadata index, summary
offsets), and checked by ``rerun mcap check``.
"""

from __future__ import annotations

import io
import shutil
import struct
import subprocess
import sys
import zlib
from collections import Counter
from pathlib import Path

import pytest
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Footer, Message, MessageIndex, SummaryOffset
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from recording_samples import write_recording

from piflog.model import OutcomeLabel
from piflog.recording import Label, add_labels
from piflog.recording.doctor import check_recording
from piflog.recording.mcap.write import McapWriter
from piflog.recording.recover import recover_recording
from piflog.recording.session import SESSION_METADATA
from piflog.recording.sidecar import sidecar_path

RERUN = Path(sys.executable).with_name("rerun")


def small_file() -> bytes:
    stream = io.BytesIO()
    writer = McapWriter(stream, library="test")
    sid = writer.add_schema("s", "jsonschema", b"{}")
    a = writer.add_channel("/a", "json", sid)
    writer.write_chunk([(a, 10, (b'{"first":1}',), 0)], CompressionType.ZSTD)
    b = writer.add_channel("/b", "json", sid, {"k": "v"})  # a channel added between chunks
    writer.write_chunk(
        [(a, 30, (b'{"second":', b"2}"), 7), (b, 20, (b"{}",), 7)],
        CompressionType.NONE,
        publish_times=[31, 21],
    )
    writer.write_chunk([(b, 40, (b"[]",), 8)], CompressionType.LZ4)
    writer.add_metadata("m", {"x": "y"})
    writer.finish()
    return stream.getvalue()


def test_the_mcap_package_reads_what_the_writer_writes() -> None:
    data = small_file()
    reader = make_reader(io.BytesIO(data), validate_crcs=True)
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    stats = summary.statistics
    assert (stats.message_count, stats.chunk_count, stats.schema_count, stats.channel_count,
            stats.metadata_count, stats.attachment_count) == (4, 3, 1, 2, 1, 0)  # fmt: skip
    assert dict(stats.channel_message_counts) == {1: 2, 2: 2}
    assert (stats.message_start_time, stats.message_end_time) == (10, 40)
    assert [ci.compression for ci in summary.chunk_indexes] == ["zstd", "", "lz4"]
    assert [(ci.message_start_time, ci.message_end_time) for ci in summary.chunk_indexes] == [
        (10, 10),
        (20, 30),
        (40, 40),
    ]
    assert [sorted(ci.message_index_offsets) for ci in summary.chunk_indexes] == [[1], [1, 2], [2]]
    assert summary.channels[2].metadata == {"k": "v"}
    assert [m.name for m in summary.metadata_indexes] == ["m"]
    assert [m.metadata for m in reader.iter_metadata()] == [{"x": "y"}]
    messages = [
        (c.topic, m.log_time, m.publish_time, m.sequence, m.data)
        for _, c, m in reader.iter_messages(log_time_order=False)
    ]
    assert messages == [
        ("/a", 10, 10, 0, b'{"first":1}'),
        ("/a", 30, 31, 7, b'{"second":2}'),
        ("/b", 20, 21, 7, b"{}"),
        ("/b", 40, 40, 8, b"[]"),
    ]
    # each chunk's message index, read through the chunk index, finds its messages
    for ci in summary.chunk_indexes:
        for cid, offset in ci.message_index_offsets.items():
            records = list(StreamReader(io.BytesIO(data[offset:]), skip_magic=True).records)
            assert isinstance(records[0], MessageIndex)
            assert records[0].channel_id == cid
    # linearly, CRCs validated: the schema and channels inside the first chunks
    stream = StreamReader(io.BytesIO(data), emit_chunks=True, validate_crcs=True)
    linear = [type(r).__name__ for r in stream.records]
    assert linear[:2] == ["Header", "Chunk"] and linear[-1] == "Footer"
    assert linear.count("Chunk") == 3 and linear.count("MessageIndex") == 4
    inside = [type(r).__name__ for r in StreamReader(io.BytesIO(data)).records]
    assert inside[:5] == ["Header", "Schema", "Channel", "Message", "MessageIndex"]
    assert inside[5:7] == ["Channel", "Message"]


def test_the_summary_offsets_and_crc_are_what_the_spec_says() -> None:
    data = small_file()
    records = list(StreamReader(io.BytesIO(data), validate_crcs=True).records)
    offsets = [r for r in records if isinstance(r, SummaryOffset)]
    assert [o.group_opcode for o in offsets] == [
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.STATISTICS,
        Opcode.CHUNK_INDEX,
        Opcode.METADATA_INDEX,
    ]
    for offset in offsets:  # each group holds records of its opcode, and only those
        pos, end = offset.group_start, offset.group_start + offset.group_length
        while pos < end:
            opcode, length = struct.unpack_from("<BQ", data, pos)
            assert opcode == offset.group_opcode
            pos += 9 + length
        assert pos == end
    footer = records[-1]
    assert isinstance(footer, Footer)
    assert footer.summary_start == offsets[0].group_start
    assert footer.summary_offset_start == offsets[-1].group_start + offsets[-1].group_length
    footer_at = len(data) - 8 - (9 + 20)
    assert data[footer.summary_offset_start : footer_at].count(bytes([Opcode.SUMMARY_OFFSET]))
    # the CRC of the summary section up to the footer's own CRC field, as the spec says
    assert zlib.crc32(data[footer.summary_start : footer_at + 9 + 16]) == footer.summary_crc


def test_a_channel_no_chunk_took_is_still_in_the_data_section() -> None:
    stream = io.BytesIO()
    writer = McapWriter(stream, library="test")
    writer.add_channel("/lone", "json", 0)
    writer.finish()
    records = StreamReader(io.BytesIO(stream.getvalue()), emit_chunks=True).records
    assert [type(r).__name__ for r in records][:3] == ["Header", "Channel", "DataEnd"]
    summary = make_reader(io.BytesIO(stream.getvalue())).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.chunk_count == 0 and summary.channels[1].topic == "/lone"


@pytest.fixture(scope="module")
def piflog_files(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """A recording with frames, its labels sidecar, and its doctor --recover copy."""
    folder = tmp_path_factory.mktemp("written")
    recording = folder / "rec.mcap"
    write_recording(recording, 3, images=3)
    add_labels(recording, [Label(2, OutcomeLabel(3), "note"), Label(1, OutcomeLabel(5))])
    recovered = folder / "recovered.mcap"
    recover_recording(recording, recovered)
    return [recording, sidecar_path(recording), recovered]


def test_piflog_files_read_the_same_through_the_mcap_package(piflog_files: list[Path]) -> None:
    for path in piflog_files:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None, path
            stats = summary.statistics
            indexed = [(m.channel_id, m.log_time, m.sequence, m.data)
                       for _, _, m in reader.iter_messages(log_time_order=False)]  # fmt: skip
        assert stats.message_count == len(indexed), path
        assert dict(stats.channel_message_counts) == dict(Counter(m[0] for m in indexed)), path
        assert stats.chunk_count == len(summary.chunk_indexes) > 0, path
        assert stats.channel_count == len(summary.channels), path
        assert stats.schema_count == len(summary.schemas), path
        assert stats.message_start_time == min(m[1] for m in indexed), path
        assert stats.message_end_time == max(m[1] for m in indexed), path
        with open(path, "rb") as f:
            linear = [(r.channel_id, r.log_time, r.sequence, r.data)
                      for r in StreamReader(f, validate_crcs=True).records
                      if isinstance(r, Message)]  # fmt: skip
        assert sorted(linear) == sorted(indexed), path
        if path.name != "rec.labels.mcap":
            assert [m.name for m in summary.metadata_indexes] == [SESSION_METADATA], path
        assert not check_recording(path).damaged, path


@pytest.mark.skipif(not RERUN.exists() and shutil.which("rerun") is None, reason="no rerun")
def test_rerun_mcap_check_passes_piflog_files(piflog_files: list[Path]) -> None:
    rerun = str(RERUN) if RERUN.exists() else "rerun"
    for path in piflog_files:
        done = subprocess.run([rerun, "mcap", "check", str(path)], capture_output=True, text=True)
        assert done.returncode == 0, (path, done.stdout, done.stderr)
        rows = [line for line in done.stdout.splitlines() if line.startswith(("ok", "warn", "err"))]
        assert rows and all(line.startswith("ok") for line in rows), done.stdout
