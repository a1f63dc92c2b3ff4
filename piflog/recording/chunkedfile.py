"""The MCAP file of a recording as it is written: which chunk each message goes in, how each
chunk class is compressed, and when the file is flushed and fsynced.

A trial's table and bulk messages are held until it ends and then written in chunks of their
own, each in the operating system once written, so a process killed with SIGKILL keeps every
trial that had ended. ``fsync`` runs at most once per ``fsync_interval_s`` (and at close),
which survives a power cut without paying one fsync per trial. The bytes are written by
:class:`~piflog.recording.mcap.write.McapWriter`, piflog's one MCAP writer.
"""

from __future__ import annotations

import os
import time
from typing import IO

from mcap.writer import CompressionType

import piflog
from piflog.recording import channels as ch
from piflog.recording import trialcolumns
from piflog.recording.channels import Channel, ChunkClass
from piflog.recording.mcap.write import ChunkMessage, McapWriter
from piflog.recording.session import SESSION_METADATA, session_copy
from piflog.recording.trialcolumns import SummaryColumns
from piflog.recording.wire import own_schema

#: Compression per chunk class (zstd at level 1, see mcap.write._zstd_compressor). A simulated
#: trial's bulk chunk (JSON forces, protobuf transforms) shrinks 2.9x (lz4: 2.2x); JPEG frames
#: do not shrink at all and zstd on them made the image write 1.5-3x slower (measured in
#: tests/bench/bench_recording.py, see schemas/README.md).
CHUNK_COMPRESSION: dict[ChunkClass, CompressionType] = {
    "table": CompressionType.ZSTD,
    "bulk": CompressionType.ZSTD,
    "image": CompressionType.NONE,
}

#: A message: (channel, log time in ns, payload, sequence = its trial, 0 outside any trial).
Item = tuple[Channel, int, bytes, int]
#: A camera frame: its payload in parts (see wire.compressed_image_parts), joined only in the file.
ImageItem = tuple[Channel, int, tuple[bytes, ...], int]


class FileWriter:
    """Owns the :class:`McapWriter` of one file; one thread at a time uses it."""

    def __init__(self, stream: IO[bytes], chunk_size: int, fsync_interval_s: float) -> None:
        self._stream = stream
        self._writer = McapWriter(stream, library=f"piflog {piflog.__version__}")
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._held: dict[ChunkClass, list[Item]] = {"table": [], "bulk": []}
        #: the bulk messages' bytes held: past ``chunk_size`` they go out as a chunk of their
        #: own (the table messages, a few small ones a trial, wait for the trial's end)
        self._bulk_bytes = 0
        self._bulk_limit = chunk_size
        self._fsync_interval_s = fsync_interval_s
        self._last_fsync = time.monotonic()
        # Every channel is registered up front: its schema and channel records then go into
        # the first chunk written (the session record's, or a first image chunk), which a
        # linear scan of a torn file needs before any message.
        for channel in ch.ALL:
            if channel is not ch.LABEL:
                self._channel_id(channel)
        self._session_copy: bytes | None = None  # see finish
        #: trial -> the byte offsets of its bulk chunks (the trial summary's ``chunks``)
        self._bulk_chunks: dict[int, list[int]] = {}

    def _channel_id(self, channel: Channel) -> int:
        cid = self._channel_ids.get(channel.topic)
        if cid is not None:
            return cid
        sid = self._schema_ids.get(channel.schema)
        if sid is None:
            schema = own_schema(channel)
            sid = self._writer.add_schema(schema.name, schema.encoding, schema.data)
            self._schema_ids[channel.schema] = sid
        encoding = "json" if channel.is_json else "protobuf"
        cid = self._writer.add_channel(channel.topic, encoding, sid)
        self._channel_ids[channel.topic] = cid
        return cid

    def image_chunk(self, frames: list[ImageItem]) -> None:
        """Write camera frames as one image chunk, at once (the recorder batches them)."""
        messages = [(self._channel_id(c), t, parts, seq) for c, t, parts, seq in frames]
        self._writer.write_chunk(messages, CHUNK_COMPRESSION["image"])

    def message(self, channel: Channel, log_time: int, payload: bytes, sequence: int) -> None:
        """Hold a table or bulk message for its trial's chunks."""
        if channel is ch.SESSION:
            self._session_copy = payload
        self._held[channel.chunk].append((channel, log_time, payload, sequence))
        if channel.chunk == "bulk":
            self._bulk_bytes += len(payload)
            if self._bulk_bytes > self._bulk_limit:  # a long trial: chunks of a bounded size
                self._write_held("bulk")

    def _write_held(self, chunk: ChunkClass) -> None:
        held = self._held[chunk]
        if not held:
            return
        messages: list[ChunkMessage] = [
            (self._channel_id(c), t, (payload,), seq) for c, t, payload, seq in held
        ]
        offset = self._writer.write_chunk(messages, CHUNK_COMPRESSION[chunk])
        if chunk == "bulk" and offset is not None:
            for trial in dict.fromkeys(seq for _, _, _, seq in held):
                self._bulk_chunks.setdefault(trial, []).append(offset)
        if chunk == "bulk":
            self._bulk_bytes = 0
        held.clear()

    def end_trial(self, *, force_sync: bool = False) -> None:
        # bulk, then table, after the trial's image chunks: the outcome (in the table chunk)
        # is what marks a trial complete, so a complete trial has all its data before it
        self._write_held("bulk")
        self._write_held("table")
        now = time.monotonic()
        if force_sync or now - self._last_fsync >= self._fsync_interval_s:
            self._stream.flush()
            os.fsync(self._stream.fileno())
            self._last_fsync = now

    def finish(self, summary: SummaryColumns | None = None) -> None:
        """Write what is held, the trial summary (the recorder's, a row a trial; their bulk
        chunks filled in here), the session copy, the summary and footer."""
        self.end_trial()
        if summary is not None:
            summary.columns["chunks"] = [
                trialcolumns.chunks_text(self._bulk_chunks.get(trial, ()))
                for trial in summary.columns["trial"]
            ]
            trialcolumns.attach(self._writer, summary)
        if self._session_copy is not None:
            # a copy of the session record in a Metadata record, indexed in the summary: the
            # reader finds it there when the first chunk (which holds the record) is damaged
            self._writer.add_metadata(SESSION_METADATA, session_copy(self._session_copy))
        self._writer.finish()
        self._stream.flush()
        os.fsync(self._stream.fileno())
