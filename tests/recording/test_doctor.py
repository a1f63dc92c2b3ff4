"""piflog doctor: damage found where it is, and --recover salvages everything intact."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from recording_samples import SECOND, killed_recording, session, write_recording

from piflog.errors import NotARecordingError, RecordingExistsError
from piflog.recording import Recorder, open_dataset
from piflog.recording import channels as ch
from piflog.recording.doctor import check_recording, recover_recording
from piflog.recording.mcapio import chunk_topics, read_summary


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def same_table(a: Path, b: Path, **kw: bool) -> bool:
    ta = open_dataset(a).trials(**kw).drop("file")
    tb = open_dataset(b).trials(**kw).drop("file")
    return ta.height > 0 and ta.equals(tb)


def summary_of(path: Path):
    with open(path, "rb") as f:
        summary = read_summary(path, f)
    assert summary is not None
    return summary


def test_a_clean_recording_is_clean(tmp_path):
    path = tmp_path / "s.mcap"
    write_recording(path, trials=3, images=2)
    report = check_recording(path)
    assert not report.damaged and report.findings == [] and report.indexed
    summary = summary_of(path)
    assert report.chunks_checked == len(summary.chunk_indexes)
    assert summary.statistics is not None
    assert report.messages_checked == summary.statistics.message_count


def test_a_killed_recording_is_damage_and_recovers_to_the_same_trial_table(tmp_path):
    path = tmp_path / "killed.mcap"
    ended = killed_recording(path, "kill-doctor", after=3)
    before = digest(path)
    report = check_recording(path)
    assert report.damaged and not report.indexed
    assert any("no footer" in f.problem for f in report.findings)
    assert any("trial(s) began and have no outcome" in n for n in report.notes)  # trial 2

    out = tmp_path / "recovered.mcap"
    report2, recovery = recover_recording(path, out)
    assert report2.findings == report.findings
    assert digest(path) == before  # the input is never modified
    assert recovery.out == out and recovery.messages == report.messages_checked
    fixed = check_recording(out)
    assert not fixed.damaged and fixed.indexed
    assert same_table(path, out) and same_table(path, out, include_incomplete=True)
    assert open_dataset(out).trials().height == ended - 1
    ds = open_dataset(out)
    assert ds.warnings == []
    ds.trials()  # read through the indexes: the table chunks only, as in a recorded file
    summary = summary_of(out)
    table_chunks = [
        ci for ci in summary.chunk_indexes if chunk_topics(summary, ci) & set(ch.TABLE_TOPICS)
    ]
    assert ds.read_stats.chunks == len(table_chunks)
    for ci in table_chunks:
        assert ch.CAMERA_IMAGE.topic not in chunk_topics(summary, ci)
    assert {c.compression for c in table_chunks} == {"zstd"}
    image_chunks = [ci for ci in summary.chunk_indexes if ci not in table_chunks]
    assert "" in {c.compression for c in image_chunks}  # images stay uncompressed


def test_a_damaged_chunk_is_found_and_the_rest_recovered(tmp_path):
    path = tmp_path / "s.mcap"
    write_recording(path, trials=4, images=3)
    summary = summary_of(path)
    image_chunk = next(
        ci for ci in summary.chunk_indexes if chunk_topics(summary, ci) == {ch.CAMERA_IMAGE.topic}
    )
    data = bytearray(path.read_bytes())
    data[image_chunk.chunk_start_offset + image_chunk.chunk_length - 40] ^= 0xFF  # in a frame
    path.write_bytes(bytes(data))
    report = check_recording(path)
    assert report.damaged
    (finding,) = report.findings
    assert finding.where == f"chunk at byte {image_chunk.chunk_start_offset}"
    assert "CRC" in finding.problem
    out = tmp_path / "fixed.mcap"
    _, recovery = recover_recording(path, out)
    assert recovery.chunks == len(summary.chunk_indexes) - 1
    assert not check_recording(out).damaged
    assert same_table(path, out)


def test_json_messages_that_break_their_schema_are_damage(tmp_path):
    path = tmp_path / "s.mcap"
    with Recorder(path, session()) as rec:
        bad = b'{"trial": 1, "phase": 5, "index": 0, "start_ns": 1, "end_ns": 2}'
        rec.log(ch.PHASE, bad, time_ns=SECOND, trial=1)
        rec.log(ch.SERVO, b"not json", time_ns=SECOND, trial=1)
        servo = b'{"trial": 2, "iteration": 0, "distance_m": 0.1, "converged": true}'
        rec.log(ch.SERVO, servo, time_ns=SECOND, trial=3)  # valid, but in the wrong trial
        rec.log(ch.CAMERA_IMAGE, b"\xff\xff\xff", time_ns=SECOND)  # not a protobuf message
    report = check_recording(path)
    problems = {f.where: f.problem for f in report.findings}
    assert set(problems) == {
        ch.PHASE.topic + " trial 1",
        ch.SERVO.topic + " trial 1",
        ch.SERVO.topic + " trial 3",
        ch.CAMERA_IMAGE.topic,
    }
    assert problems[ch.SERVO.topic + " trial 3"] == "trial field 2 but MCAP sequence 3"
    assert problems[ch.PHASE.topic + " trial 1"] == "phase: 5 is not of type 'string'"
    assert "not JSON" in problems[ch.SERVO.topic + " trial 1"]
    assert "does not parse" in problems[ch.CAMERA_IMAGE.topic]


def test_bad_input(tmp_path):
    with pytest.raises(NotARecordingError, match="no such file"):
        check_recording(tmp_path / "missing.mcap")
    text = tmp_path / "notes.mcap"
    text.write_text("hello")
    with pytest.raises(NotARecordingError, match="not an MCAP file"):
        check_recording(text)
    path = tmp_path / "s.mcap"
    write_recording(path, trials=1, images=0)
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"keep")
    with pytest.raises(RecordingExistsError):
        recover_recording(path, taken)
    assert taken.read_bytes() == b"keep"
