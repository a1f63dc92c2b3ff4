"""The recording format: round trip of every channel, schemas, crash safety, resumed sweeps,
and a trial table read from the small chunks only."""

from __future__ import annotations

import errno
import hashlib
import json
import shutil
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import cv2
import jsonschema
import numpy as np
import pytest
from recording_samples import (
    CAMERA,
    SECOND,
    frame,
    killed_recording,
    log_trial,
    session,
    write_recording,
)

import piflog.recording.mcap.write as mcap_write
from piflog.errors import InputError, RecordingError, RecordingExistsError
from piflog.model import ActionParams, Grid, OutcomeLabel, TrialOutcome, trial_seed
from piflog.recording import Recorder, SessionInfo, open_dataset
from piflog.recording import channels as ch
from piflog.recording.mcap.chunks import chunk_topics
from piflog.recording.messages import PathPoint, PhaseRecord, ServoStepRecord
from piflog.recording.recordfile import open_reader
from piflog.recording.trialsummary import TRIAL_SCHEMA
from piflog.scene import NoiseModel

ROOT = Path(__file__).resolve().parents[2]
TRIAL_TOPICS = {
    ch.TRIAL_START.topic,
    ch.CAMERA_IMAGE.topic,
    ch.CONTACT_FORCE.topic,
    ch.WRENCH.topic,
    ch.TCP_POSES.topic,
    ch.WORLD_TF.topic,
    ch.MARKER_POSES.topic,
    ch.MARKER_DETECTIONS.topic,
    ch.SERVO.topic,
    ch.PHASE.topic,
    ch.OUTCOME.topic,
}


def test_every_channel_round_trips(tmp_path):
    path = tmp_path / "s.mcap"
    cells = write_recording(path, trials=3, images=2)
    ds = open_dataset(path)
    assert ds.warnings == []
    table = ds.trials()
    assert table.columns == list(TRIAL_SCHEMA)
    assert table["trial"].to_list() == [1, 2, 3]
    assert table["x_mm"].to_list() == [c.x_mm for c in cells]
    assert table["phi_deg"].to_list() == [c.phi_deg for c in cells]
    assert table["seed"].to_list() == [trial_seed(1, c, 1) for c in cells]
    assert table["d"].to_list() == [1, 2, 3] and table["success"].to_list() == [False, True, True]
    assert table["source"].unique().to_list() == ["sim"]
    assert table["session"].unique().to_list() == ["test-session-1"]
    noise = NoiseModel().sample(np.random.default_rng(trial_seed(1, cells[1], 1)))
    assert table["crate_noise_pos_mm"][1] == pytest.approx(noise.crate.pos_mm)
    assert table["bottle_noise_rot_axis"][1] == noise.bottle.rot_axis
    assert table["crate_disp_mm"].to_list() == [0.4] * 3

    (sess,) = ds.sessions()
    assert sess.grid == Grid.coarse() and sess.camera == CAMERA
    assert sess.noise == NoiseModel() and sess.notes == "test session"

    messages = list(ds.messages(path, 2))
    assert {m.topic for m in messages} == TRIAL_TOPICS
    assert messages[0].topic == ch.TRIAL_START.topic and messages[-1].topic == ch.OUTCOME.topic
    times = [m.log_time_ns for m in messages]
    assert times == sorted(times) and all(m.trial == 2 for m in messages)
    assert times[0] >= 2 * SECOND and times[-1] < 3 * SECOND
    by_topic: dict[str, list[Any]] = {}
    for m in messages:
        by_topic.setdefault(m.topic, []).append(m.data)

    images = by_topic[ch.CAMERA_IMAGE.topic]
    assert [img.format for img in images] == ["jpeg", "jpeg"]
    assert [img.frame_id for img in images] == ["camera", "camera"]
    decoded = cv2.imdecode(np.frombuffer(images[1].data, np.uint8), cv2.IMREAD_COLOR)
    expected = cv2.imencode(".jpg", frame(21))[1]
    assert images[1].data == expected.tobytes()  # encoded bytes are kept as given
    assert decoded is not None and decoded.shape == (48, 64, 3)
    assert np.abs(decoded.astype(int) - frame(21)).mean() < 8  # arrays are JPEG-encoded
    assert images[0].timestamp.seconds == 2 and images[0].timestamp.nanos == 1000

    forces = by_topic[ch.CONTACT_FORCE.topic][0]
    expected_force = np.abs(np.sin(np.arange(50) / 7.0 + 2)) * 30
    np.testing.assert_allclose(forces.hole_n, expected_force, atol=1e-4)
    assert forces.t_ns[1] - forces.t_ns[0] == 4_166_666
    assert forces.filter == "moving_average_20"

    tfs = by_topic[ch.WORLD_TF.topic]
    assert len(tfs) == 3
    last = {t.child_frame_id: t for t in tfs[2].transforms}
    assert set(last) == {"bottle", "crate", "hole"}
    assert last["bottle"].parent_frame_id == "world"
    assert last["bottle"].translation.x == pytest.approx(0.02)
    assert last["bottle"].rotation.w == 1.0
    (markers,) = by_topic[ch.MARKER_POSES.topic]
    assert {t.child_frame_id for t in markers.transforms} == {"marker_m1", "marker_m3"}
    assert {t.parent_frame_id for t in markers.transforms} == {"camera"}
    assert by_topic[ch.MARKER_DETECTIONS.topic][0].detections[0].name == "m1"
    assert by_topic[ch.SERVO.topic][0].error_position_m == (0.001, 0.0, 0.002)
    assert [p.phase for p in by_topic[ch.PHASE.topic]] == ["approach", "tilt", "insert"]
    outcome = by_topic[ch.OUTCOME.topic][0]
    assert outcome.d == OutcomeLabel.SUCCESS_BIG_FORCE and outcome.success
    assert outcome.max_hole_force_n == pytest.approx(expected_force.max())
    start = by_topic[ch.TRIAL_START.topic][0]
    assert start.key == f"{cells[1]},rep=1" and start.path[0].phase == "approach"

    outside = list(ds.messages(path, 0))  # messages outside any trial
    assert [m.topic for m in outside] == [ch.SESSION.topic, ch.CAMERA_CALIBRATION.topic]
    calib = outside[1].foxglove
    assert (calib.width, calib.height) == (640, 480) and list(calib.K) == list(CAMERA.k)
    assert list(calib.D) == list(CAMERA.d) and calib.distortion_model == "plumb_bob"

    only = list(ds.messages(path, 3, topics=[ch.CONTACT_FORCE.topic]))
    assert [m.topic for m in only] == [ch.CONTACT_FORCE.topic]
    with pytest.raises(InputError, match="no trial 9"):
        list(ds.messages(path, 9))


def test_every_json_message_validates_against_its_schema_file(tmp_path):
    path = tmp_path / "s.mcap"
    write_recording(path, trials=2, images=1)
    seen: set[str] = set()
    validators: dict[str, jsonschema.protocols.Validator] = {}
    with open_reader(path) as rec:
        raws = list(rec.messages())
    for raw in raws:
        if raw.message_encoding != "json":
            assert raw.message_encoding == "protobuf" and raw.schema_name.startswith("foxglove.")
            continue
        name = raw.schema_name.removeprefix("piflog.")
        if name not in validators:
            schema = json.loads((ROOT / "schemas" / f"{name}.json").read_text())
            jsonschema.Draft202012Validator.check_schema(schema)
            validators[name] = jsonschema.Draft202012Validator(schema)
        validators[name].validate(json.loads(raw.data))
        seen.add(raw.topic)
    # labels and learning rounds have files of their own (the sidecar, a learning run's
    # rounds-NNN.mcap): tests/recording/test_labels.py and tests/cli/test_learn_cli.py
    # validate those
    own_files = (ch.LABEL, ch.LEARN_ROUND)
    assert seen == {c.topic for c in ch.ALL if c.is_json and c not in own_files}


def test_schemas_registered_in_the_file_are_the_schema_files(tmp_path):
    path = tmp_path / "s.mcap"
    write_recording(path, trials=1, images=1)
    with open_reader(path) as rec:
        summary = rec.summary
    assert summary is not None
    names = set()
    for schema in summary.schemas.values():
        names.add(schema.name)
        if schema.encoding == "jsonschema":
            file = ROOT / "schemas" / f"{schema.name.removeprefix('piflog.')}.json"
            assert json.loads(schema.data) == json.loads(file.read_text())
    # every channel's schema is in the file (labels live in the sidecar), each JSON one from
    # its schema file
    assert names == {c.schema for c in ch.ALL if c is not ch.LABEL}
    for c in ch.ALL:
        assert (
            not c.is_json
            or (ROOT / "schemas" / f"{c.schema.removeprefix('piflog.')}.json").is_file()
        )
    assert {"foxglove.CompressedImage", "foxglove.FrameTransforms"} <= names
    assert "foxglove.CameraCalibration" in names


def test_trial_table_reads_only_the_table_chunks(tmp_path):
    path = tmp_path / "s.mcap"
    write_recording(path, trials=6, images=8)
    with open_reader(path) as rec:
        summary = rec.summary
    assert summary is not None
    table_chunks = [
        ci for ci in summary.chunk_indexes if chunk_topics(summary, ci) & set(ch.TABLE_TOPICS)
    ]
    image_chunks = [
        ci for ci in summary.chunk_indexes if ch.CAMERA_IMAGE.topic in chunk_topics(summary, ci)
    ]
    assert len(table_chunks) == 7 and len(image_chunks) >= 6  # session + one per trial
    for ci in table_chunks:  # images and bulk data never share a chunk with the table
        assert chunk_topics(summary, ci) <= {c.topic for c in ch.ALL if c.chunk == "table"}
    # a closed file's trial table comes from its trial summary: no chunk is read at all
    ds = open_dataset(path)
    assert ds.trials().height == 6 and ds.recorded(path) is not None
    assert ds.read_stats.chunks == 0
    # read from the messages (a file without a summary), only the table chunks are
    ds = open_dataset(path, summaries=False)
    assert ds.trials().height == 6
    assert ds.read_stats.chunks == len(table_chunks)
    assert ds.read_stats.bytes == sum(ci.chunk_length for ci in table_chunks)
    assert ds.read_stats.bytes < path.stat().st_size / 10


def test_a_dataset_reads_each_file_summary_once(tmp_path, monkeypatch):
    import piflog.recording.mcap.reader as mcap_reader

    path = tmp_path / "s.mcap"
    write_recording(path, trials=3, images=1)
    ds = open_dataset(path)
    ds.trials()
    list(ds.messages(path, 1))  # the first trial's messages read the summary (the table not)
    expected = [list(open_dataset(path).messages(path, n)) for n in (1, 2, 3)]

    def no_second_read(*args, **kwargs):
        raise AssertionError("the summary was read again")

    monkeypatch.setattr(mcap_reader, "read_summary", no_second_read)
    got = [list(ds.messages(path, n)) for n in (1, 2, 3)]
    assert [[(m.topic, m.log_time_ns) for m in t] for t in got] == [
        [(m.topic, m.log_time_ns) for m in t] for t in expected
    ]
    assert all(len(t) > 3 for t in got)


def test_messages_carry_trial_sequence_and_times_within_the_trial(tmp_path):
    path = tmp_path / "s.mcap"
    write_recording(path, trials=3, images=2)
    ds = open_dataset(path)
    spans = {r["trial"]: (r["start_ns"], r["end_ns"]) for r in ds.trials().iter_rows(named=True)}
    with open_reader(path) as rec:
        rec.summary = None  # the linear scan
        for raw in rec.messages():
            if raw.topic in (ch.SESSION.topic, ch.CAMERA_CALIBRATION.topic):
                assert raw.sequence == 0
                continue
            start, end = spans[raw.sequence]
            assert start <= raw.log_time <= end


def test_a_killed_writer_keeps_every_ended_trial(tmp_path):
    path = tmp_path / "killed.mcap"
    ended = killed_recording(path, "kill-session", after=4)
    assert ended >= 4
    ds = open_dataset(path)
    table = ds.trials()
    complete = [n for n in range(1, ended + 1) if n != 2]  # trial 2 ended without an outcome
    assert table["trial"].to_list() == complete
    assert table["d"].to_list() == [n % 6 for n in complete]
    full = ds.trials(include_incomplete=True)
    assert full["trial"].to_list() == list(range(1, ended + 1))
    assert full["complete"].to_list() == [n != 2 for n in range(1, ended + 1)]
    (warning,) = (w.text for w in ds.warnings)
    assert "not closed" in warning and f"{ended - 1} complete trials kept" in warning
    assert "1 unfinished trial left out" in warning
    # the library says what is wrong; the command line adds how to repair it
    assert "doctor" not in warning and "--recover" not in warning
    # every message of an ended trial is there
    assert {m.topic for m in ds.messages(path, ended)} == TRIAL_TOPICS
    assert len([m for m in ds.messages(path, ended) if m.topic == ch.CAMERA_IMAGE.topic]) == 25


def test_a_resumed_sweep_shows_each_trial_once_complete(tmp_path):
    """Shard A (killed) ended trial 2 without an outcome; the resume, shard B of the same
    session, runs that trial again and completes it, and runs again one trial A completed."""
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    cells = Grid.coarse().cells()
    ended = killed_recording(a, "sweep-1", after=3)
    with Recorder(b, session(1, "sweep-1")) as rec:
        for number, cell in ((1, cells[1]), (2, cells[2])):  # A's trials 2 and 3, same keys
            with rec.trial(cell, rep=1, seed=7, time_ns=(100 + number) * SECOND) as t:
                log_trial(t, number, images=1)
    ds = open_dataset([tmp_path])
    table = ds.trials()
    assert table.height == ended
    assert table["key"].n_unique() == ended and table["complete"].all()
    from_b = table.filter(table["file"] == str(b.resolve()))
    assert from_b["key"].to_list() == [f"{cells[1]},rep=1"]  # A's unfinished trial 2
    from_a = table.filter(table["file"] == str(a.resolve()))
    assert f"{cells[2]},rep=1" in from_a["key"].to_list()  # first complete copy wins
    assert ds.trials(include_incomplete=True).height == ended  # completed by the resume
    assert open_dataset(a).trials(include_incomplete=True)["complete"].to_list()[1] is False


def test_recorder_never_overwrites(tmp_path):
    path = tmp_path / "s.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(RecordingExistsError, match="already exists"):
        Recorder(path, session()).open()
    assert path.read_bytes() == b"precious"
    with pytest.raises(InputError, match="does not exist"):
        Recorder(tmp_path / "nope" / "s.mcap", session()).open()


def test_a_camera_thread_and_the_main_thread_log_at_once(tmp_path):
    path = tmp_path / "s.mcap"
    jpeg = cv2.imencode(".jpg", frame(0))[1].tobytes()
    with Recorder(path, session()) as rec, rec.trial(ActionParams(0, 0), time_ns=SECOND) as t:

        def camera() -> None:
            for k in range(200):
                t.log_image(jpeg, time_ns=SECOND + 10 + k)

        thread = threading.Thread(target=camera)
        thread.start()
        for k in range(200):
            t.log_servo_step(
                ServoStepRecord(trial=t.number, iteration=k, distance_m=0.1, converged=False),
                time_ns=SECOND + 10 + k,
            )
        thread.join()
        t.set_outcome(TrialOutcome(None, None), end_ns=2 * SECOND)
    counts: dict[str, int] = {}
    for m in open_dataset(path).messages(path, 1):
        counts[m.topic] = counts.get(m.topic, 0) + 1
    assert counts[ch.CAMERA_IMAGE.topic] == 200 and counts[ch.SERVO.topic] == 200
    row = open_dataset(path).trials().row(0, named=True)
    assert row["success"] is None and row["d"] is None  # a real trial awaiting its label


def test_a_closed_recording_is_byte_stable_when_read(tmp_path):
    path = tmp_path / "s.mcap"
    write_recording(path, trials=2, images=1)
    before = hashlib.sha256(path.read_bytes()).hexdigest()
    ds = open_dataset(path)
    ds.trials()
    list(ds.messages(path, 1))
    assert hashlib.sha256(path.read_bytes()).hexdigest() == before


def test_frame_transforms_bytes_parse_to_the_protobuf_message():
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    from piflog.model import Pose
    from piflog.recording.wire import frame_transforms_bytes

    rng = np.random.default_rng(3)
    for time_ns in (0, 999, SECOND, 1_765_000_000_123_456_789):
        poses = {
            "bottle": Pose(tuple(rng.normal(size=3)), tuple(rng.normal(size=4))),
            "marker_m1": Pose((0.0, -0.0, 1e-300), (0.0, 0.0, 0.0, 1.0)),
        }
        expected = FrameTransforms()
        for child, pose in poses.items():
            tf = expected.transforms.add()
            tf.timestamp.FromNanoseconds(time_ns)
            tf.parent_frame_id, tf.child_frame_id = "world", child
            tf.translation.x, tf.translation.y, tf.translation.z = pose.position_m
            tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = pose.quaternion_xyzw
        got = FrameTransforms()
        got.ParseFromString(frame_transforms_bytes("world", poses, time_ns))
        assert got == expected


def test_a_transform_series_writes_what_protobuf_writes(tmp_path):
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    from piflog.model import Pose
    from piflog.recording.wire import frame_transforms_series_bytes

    rng = np.random.default_rng(4)
    # stamps whose varints differ in length, out of order (the encoder groups them by layout)
    times = np.array([SECOND + 5, 999, 0, 1_765_000_000_123_456_789, 7, SECOND], dtype=np.int64)
    names = ("a", "bb", "marker_" + "m" * 150)  # a child field longer than 127 bytes
    frames = {name: (rng.normal(size=(6, 3)), rng.normal(size=(6, 4))) for name in names}
    series = frame_transforms_series_bytes("world", times, frames)
    for i, t in enumerate(times):
        expected = FrameTransforms()
        for child, (p, q) in frames.items():
            tf = expected.transforms.add()
            tf.timestamp.FromNanoseconds(int(t))
            tf.parent_frame_id, tf.child_frame_id = "world", child
            tf.translation.x, tf.translation.y, tf.translation.z = p[i]
            tf.rotation.x, tf.rotation.y, tf.rotation.z, tf.rotation.w = q[i]
        # no double is zero here, so protobuf writes every field, in the same order
        assert series[i] == expected.SerializeToString()
    frames["a"][0][1, 0] = 0.0  # zeros are written out like any value; the message is the same
    ours = frame_transforms_series_bytes("world", times, frames)[1]
    got = FrameTransforms()
    got.ParseFromString(ours)
    assert len(ours) == len(got.SerializeToString()) + 9  # the zero's tag and 8 bytes
    assert got.transforms[0].translation.x == 0.0 and got.transforms[0].translation.y != 0.0
    assert [t.child_frame_id for t in got.transforms] == list(names)
    keep = np.argsort(times)[:4]
    times = times[keep]
    frames = {n: (p[keep], q[keep]) for n, (p, q) in frames.items() if n != names[2]}
    # through a recording, with a static pose in the first message only
    path = tmp_path / "series.mcap"
    camera = Pose((1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
    with (
        Recorder(path, SessionInfo(source="sim")) as rec,
        rec.trial(ActionParams(0, 0), time_ns=1) as trial,
    ):
        trial.log_transform_series(times + 10, frames, static={"camera": camera})
    messages = list(open_dataset(path).messages(path, 1, ["/world/tf"]))
    children = [[tf.child_frame_id for tf in m.foxglove.transforms] for m in messages]
    assert children == [["a", "bb", "camera"], ["a", "bb"], ["a", "bb"], ["a", "bb"]]
    assert [m.log_time_ns for m in messages] == (times + 10).tolist()
    assert isinstance(messages[0].data, FrameTransforms)


def test_fast_summary_and_chunk_parsing_match_the_mcap_package(tmp_path):
    from mcap.data_stream import ReadDataStream
    from mcap.reader import SeekingReader
    from mcap.records import Chunk
    from mcap.stream_reader import breakup_chunk

    from piflog.recording.mcap.chunks import read_chunk

    path = tmp_path / "s.mcap"
    write_recording(path, trials=3, images=2)
    with open_reader(path) as rec:
        ours = rec.summary
    with open(path, "rb") as f:
        theirs = SeekingReader(f).get_summary()
        assert ours is not None and theirs is not None
        assert ours.chunk_indexes == theirs.chunk_indexes and len(ours.chunk_indexes) >= 8
        assert ours.schemas == theirs.schemas and ours.channels == theirs.channels
        assert ours.statistics == theirs.statistics
        assert {ci.compression for ci in ours.chunk_indexes} == {"zstd", ""}
        for ci in ours.chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)
            expected = breakup_chunk(Chunk.read(ReadDataStream(f)), validate_crc=True)
            assert read_chunk(f, ci, validate_crc=True) == expected


FSYNC_SCRIPT = """
import sys, time
from pathlib import Path
import recording_samples as rs
from piflog.model import Grid
from piflog.recording import Recorder
start = time.monotonic()
with Recorder(Path(sys.argv[1]), rs.session()) as rec:
    for i, cell in enumerate(Grid.paper().cells()[:300]):
        with rec.trial(cell, time_ns=(i + 1) * rs.SECOND) as t:
            rs.log_trial(t, i + 1, images=0, forces=10)
print(time.monotonic() - start)
"""


@pytest.mark.skipif(shutil.which("strace") is None, reason="needs strace to count fsync calls")
def test_fsync_runs_at_most_about_once_a_second(tmp_path):
    """300 trials, each flushed as it ends, but fsync'd at most once a second (and at close)."""
    trace = tmp_path / "trace.txt"
    strace = ["strace", "-f", "-qq", "-e", "trace=fsync,fdatasync", "-o", str(trace)]
    r = subprocess.run(
        [*strace, sys.executable, "-c", FSYNC_SCRIPT, str(tmp_path / "s.mcap")],
        capture_output=True,
        text=True,
        cwd=Path(__file__).parents[1],
        timeout=300,
    )
    if r.returncode != 0 and "ptrace" in r.stderr:
        pytest.skip(f"strace cannot trace here: {r.stderr.strip()}")
    assert r.returncode == 0, r.stderr
    seconds = float(r.stdout.strip().splitlines()[-1])
    fsyncs = sum("fsync(" in line for line in trace.read_text().splitlines())
    assert 1 <= fsyncs <= int(seconds) + 2, (fsyncs, seconds)
    assert open_dataset(tmp_path / "s.mcap").trials().height == 300


def test_a_write_that_fails_as_a_trial_closes_still_closes_the_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # closing the recorder closes its open trial first; when that trial's write fails (the
    # disk is full) the writer thread and the file must close all the same
    rec = Recorder(tmp_path / "full.mcap", session(1))
    rec.open()
    trial = rec.trial(ActionParams(0.0, 0.0), time_ns=SECOND)
    trial.log_phase("approach", index=0, start_ns=SECOND, end_ns=SECOND + 1)

    def disk_full(fd: int, views: Any) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(mcap_write, "_writev_all", disk_full)
    with pytest.raises(RecordingError, match="No space left on device"):
        rec.close()
    assert rec._thread is not None and not rec._thread.is_alive()
    assert rec._file_writer is not None and rec._file_writer._stream.closed


def test_a_message_logged_while_its_trial_closes_is_written_not_lost(tmp_path: Path) -> None:
    # a camera thread logs into a trial while the main thread closes it: the message is
    # either in the file or refused with an error, never dropped unseen
    entered, release = threading.Event(), threading.Event()

    class PausingList(list[Any]):  # the held messages, pausing inside the append
        def append(self, item: Any) -> None:
            super().append(item)
            entered.set()
            release.wait(10)

    path = tmp_path / "race.mcap"
    with Recorder(path, session(1)) as rec:
        trial = rec.trial(ActionParams(0.0, 0.0), time_ns=SECOND)
        trial._held = PausingList()
        late = PhaseRecord(trial=1, phase="late", index=9, start_ns=2 * SECOND, end_ns=3 * SECOND)
        camera = threading.Thread(target=trial._log, args=(ch.PHASE, late.encode(), 2 * SECOND))
        camera.start()
        assert entered.wait(10)
        closer = threading.Thread(target=trial.close)
        closer.start()
        closer.join(0.3)
        assert closer.is_alive()  # close waits for the append in progress
        release.set()
        camera.join(10)
        closer.join(10)
    assert [r.phase for r in open_dataset(path).records(path, 1, PhaseRecord)] == ["late"]


def test_a_trial_s_table_messages_do_not_split_its_bulk_messages_into_many_chunks(
    tmp_path: Path,
) -> None:
    # chunk_size bounds a trial's bulk chunks; its table messages (here a long planned path)
    # wait for the trial's end and must not count towards it (they made one chunk a message)
    path = tmp_path / "s.mcap"
    waypoints = [
        PathPoint(phase="approach", position_m=(0.0, 0.0, i / 1000), quaternion_xyzw=(0, 0, 0, 1))
        for i in range(40)
    ]
    with (
        Recorder(path, session(1), chunk_size=2048) as rec,
        rec.trial(ActionParams(0.0, 0.0), path=waypoints, time_ns=SECOND) as trial,
    ):
        for k in range(20):  # ~3 KB of forces: one split at the 2 KB bound
            trial.log_contact_forces(
                [SECOND + k], hole_n=[1.0], crate_n=[1.0], hole_filtered_n=[1.0],
                crate_filtered_n=[1.0], filter="moving_average_10ms",
            )  # fmt: skip
    recorded = open_dataset(path).recorded(path)
    assert recorded is not None
    assert len(recorded.rows["chunks"][0].split()) == 2
