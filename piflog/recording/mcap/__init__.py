"""piflog's own MCAP reading and writing, at the record level: nothing here knows what a
piflog channel means (that is :mod:`piflog.recording.recordfile` and above).

- :mod:`~piflog.recording.mcap.damage`: the ways a file's bytes can be wrong, and what was
  skipped;
- :mod:`~piflog.recording.mcap.records`: record framing, the magic, the mcap package's
  record parsers;
- :mod:`~piflog.recording.mcap.summary`: the footer and summary section, its CRC, what it
  indexes (contents, summary parts, attachments);
- :mod:`~piflog.recording.mcap.chunks`: a chunk read, decompressed and parsed;
- :mod:`~piflog.recording.mcap.scan`: the linear scan of a file without a usable summary;
- :mod:`~piflog.recording.mcap.reader`: :class:`RecordingReader`, reading messages and chunks;
- :mod:`~piflog.recording.mcap.write`: :class:`McapWriter`.

None of it imports polars, numpy or protobuf at module level (``piflog info`` reads
summaries and attachments without them).
"""
