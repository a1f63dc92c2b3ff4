"""The mcap package's private parts that piflog's chunk writer (piflog/recording/mcapwrite.py)
relies on: they are not mcap's API, so a new mcap version may rename or change them without
notice (pyproject pins mcap below its next major version). Each test says what changed."""

from __future__ import annotations

import inspect
import io
from collections import defaultdict
from importlib.metadata import version

from mcap.reader import make_reader
from mcap.records import Statistics
from mcap.writer import CompressionType, Writer

from piflog.recording.mcapwrite import set_compression, write_chunk

MCAP = f"mcap {version('mcap')}"
WHO = "piflog.recording.mcapwrite"


def started_writer(stream: io.BytesIO) -> Writer:
    writer = Writer(stream, compression=CompressionType.NONE)
    writer.start(profile="", library="test")
    schema = writer.register_schema("s", "jsonschema", b"{}")
    writer.register_channel("/a", "json", schema)
    return writer


def private(writer: Writer, name: str, kind: type, use: str) -> object:
    assert hasattr(writer, name), (
        f"{MCAP}: mcap.writer.Writer no longer has the private attribute {name}, which {WHO} "
        f"{use}; update {WHO} to this mcap version's Writer (or pin mcap below it)"
    )
    value = getattr(writer, name)
    assert isinstance(value, kind), (
        f"{MCAP}: mcap.writer.Writer.{name} is a {type(value).__name__} now, not a "
        f"{kind.__name__}; {WHO} {use}: update it to this mcap version's Writer"
    )
    return value


def test_the_installed_mcap_is_below_the_next_major_version() -> None:
    major = int(version("mcap").split(".")[0])
    assert major == 1, (
        f"{MCAP} is installed: {WHO} relies on mcap 1's private Writer attributes; check them "
        "(this file's tests) before raising the pin in pyproject.toml"
    )


def test_the_writer_attributes_write_chunk_uses_are_there() -> None:
    writer = started_writer(io.BytesIO())
    use = "enters the chunks it writes itself in (write_chunk)"
    stats = private(writer, "_Writer__statistics", Statistics, use)
    assert isinstance(stats, Statistics)
    for field in ("message_start_time", "message_end_time", "message_count", "chunk_count"):
        assert isinstance(getattr(stats, field, None), int), (
            f"{MCAP}: the writer's Statistics has no integer {field}; {WHO}.write_chunk "
            "updates it for each chunk"
        )
    counts = stats.channel_message_counts
    assert isinstance(counts, defaultdict) and counts.default_factory is int, (
        f"{MCAP}: the writer's Statistics.channel_message_counts is a "
        f"{type(counts).__name__}, not a defaultdict(int); {WHO}.write_chunk adds to it "
        "for channels that have no count yet"
    )
    private(writer, "_Writer__chunk_indices", list, use)


def test_the_writer_compression_attribute_is_there() -> None:
    writer = started_writer(io.BytesIO())
    use = "switches between chunks to compress each chunk class its own way (set_compression)"
    private(writer, "_Writer__compression", CompressionType, use)


def test_chunks_written_by_piflog_are_in_the_summary_and_the_compression_switch_works() -> None:
    """The attributes are still the ones the Writer's summary and chunks are made from."""
    stream = io.BytesIO()
    writer = started_writer(stream)
    set_compression(writer, CompressionType.ZSTD)
    writer.add_message(1, 10, b'{"first":1}', 10)
    writer.flush()  # the writer's own chunk, compressed as switched
    write_chunk(writer, stream, [(1, 20, (b'{"second":', b"2}"), 7)], CompressionType.NONE)
    writer.finish()
    summary = make_reader(io.BytesIO(stream.getvalue())).get_summary()
    assert summary is not None and summary.statistics is not None
    compressions = [ci.compression for ci in summary.chunk_indexes]
    assert compressions == ["zstd", ""], (
        f"{MCAP}: the summary lists chunks compressed {compressions}, not ['zstd', ''] (the "
        f"writer's own, after set_compression, then write_chunk's): the Writer no longer "
        f"compresses by _Writer__compression or summarises _Writer__chunk_indices; {WHO} "
        "needs updating"
    )
    stats = summary.statistics
    got = (stats.message_count, stats.chunk_count, dict(stats.channel_message_counts))
    assert got == (2, 2, {1: 2}), (
        f"{MCAP}: the summary's statistics (messages, chunks, per channel) are {got}, not "
        f"(2, 2, {{1: 2}}): the Writer no longer writes _Writer__statistics; {WHO} needs updating"
    )
    assert (stats.message_start_time, stats.message_end_time) == (10, 20)
    reader = make_reader(io.BytesIO(stream.getvalue()), validate_crcs=True)
    messages = [(m.log_time, m.sequence, m.data) for _, _, m in reader.iter_messages()]
    assert messages == [(10, 0, b'{"first":1}'), (20, 7, b'{"second":2}')]


def test_data_section_crcs_stay_off_by_default() -> None:
    """write_chunk's chunks bypass the Writer's data-section CRC, so it must stay off."""
    default = inspect.signature(Writer.__init__).parameters["enable_data_crcs"].default
    assert default is False, (
        f"{MCAP}: Writer(enable_data_crcs=) defaults to {default!r}: the data-section CRC "
        f"would not cover the chunks {WHO}.write_chunk writes itself; pass "
        "enable_data_crcs=False where piflog makes its Writer, or extend write_chunk"
    )
