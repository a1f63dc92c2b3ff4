"""A piflog recording file opened for reading: :func:`open_reader`, the MCAP reader
(:mod:`piflog.recording.mcap.reader`) with what piflog's channels mean for reading: a trial's
start (and the session record) comes first at a tie in log time, and of a summary failing its
CRC only piflog's own channels stand in for a damaged first chunk."""

from __future__ import annotations

import os

from mcap.records import Schema
from mcap.summary import Summary

from piflog.recording import channels as ch
from piflog.recording.mcap.reader import RecordingReader, open_mcap

# Ties in log time: a trial's start comes before anything else logged at the same instant.
FIRST_AT_TIE = frozenset({ch.SESSION.topic, ch.TRIAL_START.topic})


def open_reader(path: str | os.PathLike[str], *, summary: Summary | None = None) -> RecordingReader:
    """Open a piflog recording (or labels sidecar) for reading: the one way piflog reads one.
    ``summary``: the file's intact summary read before (spares reading it again), else it is
    read and checked here. Raises :class:`NotARecordingError` for a missing file or one that
    is not MCAP."""
    return open_mcap(path, summary=summary, first_at_tie=FIRST_AT_TIE, stand_in=piflog_channels)


def piflog_channels(summary: Summary) -> Summary:
    """What can stand in for a damaged first chunk of a summary that fails its CRC: the
    channels that are piflog's own (topic and encoding as in its channel table; a damaged byte
    could have renamed one), each with piflog's schema name and encoding, and the metadata
    indexes (the session copy carries its own CRC)."""
    out = Summary()
    out.metadata_indexes = summary.metadata_indexes
    for cid, channel in summary.channels.items():
        known = ch.BY_TOPIC.get(channel.topic)
        encoding = "json" if known is not None and known.is_json else "protobuf"
        if known is None or channel.message_encoding != encoding:
            continue
        out.channels[cid] = channel
        schema = summary.schemas.get(channel.schema_id)
        data = (
            ch.json_schema_bytes(known.schema) if known.is_json else schema.data if schema else b""
        )
        out.schemas[channel.schema_id] = Schema(
            id=channel.schema_id,
            name=known.schema,
            encoding="jsonschema" if known.is_json else "protobuf",
            data=data,
        )
    return out
