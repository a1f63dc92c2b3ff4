"""Recovering a recording: :func:`recover_recording` writes a new, fully indexed file with
every message of every intact chunk, chunk for chunk (so the trial table stays as quick to read
as in the original), and never touches the input. The checks it runs on the way are
:mod:`piflog.recording.doctor`'s."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Message
from mcap.writer import CompressionType

import piflog
from piflog.errors import InputError, RecordingExistsError
from piflog.recording import channels as ch
from piflog.recording import trialcolumns
from piflog.recording.channels import ChunkClass
from piflog.recording.chunkedfile import CHUNK_COMPRESSION
from piflog.recording.doctor import DoctorReport, MessageChecker, Progress, Walk
from piflog.recording.mcap.chunks import ChunkRead
from piflog.recording.mcap.records import check_magic
from piflog.recording.mcap.write import ChunkMessage, McapWriter
from piflog.recording.messages import SessionRecord, Undecodable
from piflog.recording.session import SESSION_METADATA, session_copy, session_from_copy
from piflog.recording.trialsummary import SummaryBuilder
from piflog.recording.wire import own_schema


@dataclass(frozen=True)
class Recovery:
    out: Path
    chunks: int
    messages: int


def recover_recording(
    path: str | os.PathLike[str], out: str | os.PathLike[str], progress: Progress | None = None
) -> tuple[DoctorReport, Recovery]:
    """Check ``path`` and write everything intact to ``out``, a new fully indexed MCAP file.

    ``out`` must not exist (piflog never overwrites); the input is only read. A half-written
    ``out`` is removed if the recovery fails.
    """
    path, out = Path(path), Path(out)
    check_magic(path)
    if out.exists():
        raise RecordingExistsError(f"{out}: already exists; piflog never overwrites a file")
    if not out.parent.is_dir():
        raise InputError(f"{out}: folder {out.parent} does not exist")
    report = DoctorReport(path=path, size=path.stat().st_size)
    walk = Walk(path, report, MessageChecker(report), progress)
    counts = {"chunks": 0, "messages": 0}
    try:
        with open(out, "xb") as stream:
            writer = McapWriter(stream, library=f"piflog {piflog.__version__} (doctor --recover)")
            schema_ids: dict[tuple[str, str, bytes], int] = {}
            channel_ids: dict[int, tuple[Channel, int]] = {}

            checker = walk.checker
            rows = SummaryBuilder()  # the recovered file's trial summary, its own offsets

            def copy(chunk: ChunkRead, messages: list[Message]) -> None:
                batch: list[ChunkMessage] = []
                publish_times: list[int] = []
                for m in messages:
                    cid = _channel_id(writer, checker, m.channel_id, schema_ids, channel_ids)
                    if cid is None:
                        continue
                    batch.append((cid, m.log_time, (m.data,), m.sequence))
                    publish_times.append(m.publish_time)
                if not batch:
                    return
                # one chunk out for each chunk in: the layout stays as it was
                compression = _compression(checker, messages)
                offset = writer.write_chunk(batch, compression, publish_times=publish_times)
                for m in messages:
                    if offset is not None and m.channel_id in checker.channels:
                        topic = checker.channels[m.channel_id].topic
                        rows.add(topic, m.sequence, m.log_time, m.data, offset)
                counts["messages"] += len(batch)
                counts["chunks"] += 1

            walk.run(copy)
            session = _session_record(checker, walk.session_copy)
            if session is not None and checker.session is None:  # restored from its copy
                copy(ChunkRead(0, 0, [session]), [session])
            if session is not None:  # the trial summary and session copy, as the recorder keeps
                _add_trial_summary(writer, rows, session)
                writer.add_metadata(SESSION_METADATA, session_copy(session.data))
            writer.finish()
            stream.flush()
            os.fsync(stream.fileno())
    except BaseException:
        out.unlink(missing_ok=True)
        raise
    return report, Recovery(out, counts["chunks"], counts["messages"])


def _add_trial_summary(writer: McapWriter, rows: SummaryBuilder, session: Message) -> None:
    """A recovered file's trial summary, rebuilt from the messages it keeps."""
    try:
        record = SessionRecord.decode(session.data)
    except Undecodable:
        return  # its trial table is read from the messages then
    trialcolumns.attach(writer, trialcolumns.SummaryColumns.of(rows.rows(record)))


def _session_record(checker: MessageChecker, copy: dict[str, str] | None) -> Message | None:
    """The session record to keep in a recovered file: the one in the file, else its copy."""
    if checker.session is not None:
        return checker.session
    payload = session_from_copy(copy)
    try:
        text = payload.decode() if payload is not None else ""
        created = json.loads(text).get("created_ns")
    except (ValueError, AttributeError, RecursionError):
        return None
    if not isinstance(created, int) or created < 0:
        return None
    channel = next((c for c in checker.channels.values() if c.topic == ch.SESSION.topic), None)
    if channel is None:  # its channel record is lost with the first chunk: piflog's own
        free = max(checker.channels, default=0) + 1
        channel = Channel(id=free, topic=ch.SESSION.topic, message_encoding="json",
                          schema_id=free, metadata={})  # fmt: skip
        checker.channels[free] = channel
        checker.untrusted.add(free)
    return Message(
        channel_id=channel.id,
        sequence=0,
        log_time=created,
        publish_time=created,
        data=text.encode(),
    )


def _compression(checker: MessageChecker, messages: list[Message]) -> CompressionType:
    """The recorder's compression for the chunk class these messages belong to."""
    classes = set()
    for m in messages:
        channel = checker.channels.get(m.channel_id)
        known = ch.BY_TOPIC.get(channel.topic) if channel else None
        classes.add(known.chunk if known else "bulk")
    chunk_class: ChunkClass = "image" if "image" in classes else "bulk"
    if classes == {"table"}:
        chunk_class = "table"
    return CHUNK_COMPRESSION[chunk_class]


def _channel_id(
    writer: McapWriter,
    checker: MessageChecker,
    old_id: int,
    schema_ids: dict[tuple[str, str, bytes], int],
    channel_ids: dict[int, tuple[Channel, int]],
) -> int | None:
    """The recovered file's id for an input channel, registering it (and its schema) once;
    again when the input defines the id anew (a damaged file may hold two files' records)."""
    channel = checker.channels.get(old_id)
    if channel is None:
        return None
    cached = channel_ids.get(old_id)
    if cached is not None and cached[0] == channel:
        return cached[1]
    sid = 0
    if channel.schema_id:
        schema = checker.schemas.get(channel.schema_id)
        known = ch.BY_TOPIC.get(channel.topic)
        if channel.schema_id in checker.untrusted and known is not None:
            schema = own_schema(known)  # the damaged summary's copy may be damaged too
        if schema is None:
            return None
        key = (schema.name, schema.encoding, bytes(schema.data))
        if key not in schema_ids:
            schema_ids[key] = writer.add_schema(schema.name, schema.encoding, schema.data)
        sid = schema_ids[key]
    new_id = writer.add_channel(
        channel.topic, channel.message_encoding, sid, dict(channel.metadata)
    )
    channel_ids[old_id] = (channel, new_id)
    return new_id
