"""The per-trial summary (issue 29): written at close, read without touching a chunk, equal to
the messages, checked by doctor, rebuilt by --recover, and a damaged or missing one falls back
to the messages with one warning. (A resumed sweep, whose forked workers write it after the
parent read the recording: ``test_damage.py``'s full-disk test.)"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
import zstandard
from mcap.records import AttachmentIndex
from recording_samples import write_recording
from synthetic_scale import write_sweep

from piflog.analysis.displacement import peaks_table, read_series, recorded_peaks
from piflog.model import ActionParams, TrialOutcome
from piflog.recording import Recorder, SessionInfo, open_dataset, trialcolumns
from piflog.recording import trialsummary as ts
from piflog.recording.doctor import check_recording
from piflog.recording.mcap.damage import SchemaDecodeFailed
from piflog.recording.mcap.summary import read_attachment, read_summary_parts
from piflog.recording.recover import recover_recording
from piflog.recording.warnings import DamageWarning, NoTrialSummaryWarning


def summary_index(path: Path) -> AttachmentIndex:
    parts = read_summary_parts(path)
    assert parts is not None
    (index,) = [a for a in parts.summary.attachment_indexes if a.name == trialcolumns.ATTACHMENT]
    return index


def test_the_summary_is_the_trial_table_and_its_peaks(tmp_path: Path) -> None:
    folder = tmp_path / "sweep"
    assert write_sweep(folder, 600, shards=2, workers=1) == 600
    fast, slow = open_dataset(folder), open_dataset(folder, summaries=False)
    table = fast.trials()
    assert table.equals(slow.trials()) and table.height == 600
    assert fast.read_stats.chunks == 0 and slow.read_stats.chunks > 600
    peaks = recorded_peaks(fast, table)
    assert peaks.equals(peaks_table(read_series(slow, table), table))
    assert peaks.height == 600 and (peaks["peak_mm"] > 0).all()
    # the series of a few trials come through the summary's chunk offsets, as the messages say
    few = table.filter(pl.col("trial") <= 3)
    for a, b in zip(read_series(fast, few), read_series(slow, few), strict=True):
        assert (a.file, a.trial) == (b.file, b.trial)
        assert np.array_equal(a.translation_mm, b.translation_mm)


def test_an_old_file_or_a_damaged_summary_falls_back_with_one_warning(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write_recording(path, trials=3, images=1)
    pristine = open_dataset(path).trials()
    index = summary_index(path)
    data = bytearray(path.read_bytes())
    data[index.offset + 60] ^= 0xFF  # inside the attachment: its CRC fails
    path.write_bytes(bytes(data))
    ds = open_dataset(path)
    assert ds.trials().equals(pristine)
    (warning,) = ds.warnings
    assert isinstance(warning, NoTrialSummaryWarning)
    assert f"trial summary damaged at byte {index.offset}" in warning.text
    assert warning.text.endswith("its trial table is read from the messages (slower)")
    report = check_recording(path)
    assert [f.where for f in report.findings] == [f"trial summary at byte {index.offset}"]
    assert "no trial lost" in report.findings[0].cost
    out = tmp_path / "fixed.mcap"
    recover_recording(path, out)
    fixed = open_dataset(out)
    assert fixed.trials().drop("file").equals(pristine.drop("file")) and fixed.warnings == []
    assert fixed.recorded(out) is not None and not check_recording(out).damaged


def test_doctor_finds_a_summary_that_disagrees_with_the_messages(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    with Recorder(path, SessionInfo(source="real")) as rec:
        for rep in (1, 2, 3):
            with rec.trial(ActionParams(0.0, 5.0), rep=rep, time_ns=rep * 10**9) as trial:
                trial.set_outcome(
                    TrialOutcome(success=True, d=None, max_contact_force_n=10.0 * rep),
                    end_ns=rep * 10**9 + 5,
                )
        rec._summary.columns["max_contact_force_n"][1] = 99.0  # as a bug in the recorder would
    index = summary_index(path)
    report = check_recording(path)
    (finding,) = report.findings
    assert finding.where == f"trial summary at byte {index.offset}"
    assert finding.problem == "disagrees with the messages: max_contact_force_n of trial(s) 2"
    rows = ts.frame(trialcolumns.decode(read_attachment(path, index)))
    assert ts.disagreements(rows.filter(pl.col("trial") != 3), rows.to_dicts()) == [
        "trial(s) 3 missing from it"
    ]


def test_another_writers_attachment_is_schema_damage() -> None:
    with pytest.raises(SchemaDecodeFailed, match="not piflog's columns"):
        trialcolumns.decode(b"\x28\xb5\x2f\xfd" + bytes(20))
    with pytest.raises(SchemaDecodeFailed):
        trialcolumns.decode(zstandard.ZstdCompressor().compress(b'{"format": "x", "rows": 1}\n'))


def test_a_damaged_bulk_chunk_found_through_the_summary_costs_only_its_trials(
    tmp_path: Path,
) -> None:
    # the chunk offsets in a summary are followed without the chunk indexes: a chunk damaged
    # there is damage (a warning, its trials' series lost), not an error that stops analyze
    folder = tmp_path / "sweep"
    write_sweep(folder, 6, shards=1, workers=1)
    path = folder / "shard-000.mcap"
    recorded = open_dataset(path).recorded(path)
    assert recorded is not None
    offset = int(recorded.rows.filter(pl.col("trial") == 2)["chunks"].item().split()[0])
    data = bytearray(path.read_bytes())
    data[offset] = 0x07  # the chunk's opcode
    path.write_bytes(bytes(data))
    ds = open_dataset(path)
    series = read_series(ds, ds.trials())
    assert sorted(s.trial for s in series) == [1, 3, 4, 5, 6]
    (warning,) = ds.warnings
    assert isinstance(warning, DamageWarning)
    assert warning.damage.offset == offset and warning.damage.cause == "opcode"
