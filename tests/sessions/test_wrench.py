"""Wrench sources and `record real --wrench`: the RTDE adapter's conversion and error path, CSV
streams beside a real video (aligned to its frames), a stream that stops, the label suggested
from the peak force. Real videos, real MCAP files read back."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import jsonschema
import numpy as np
import pytest
from synthetic_markers import default_intrinsics, random_scene, render

from piflog.errors import InputError
from piflog.forces import moving_average
from piflog.model import ActionParams, OutcomeLabel
from piflog.recording import SessionInfo, open_dataset
from piflog.recording import channels as ch
from piflog.recording.messages import WrenchRecord
from piflog.recording.recordfile import open_reader
from piflog.scene import MarkerConfig
from piflog.sessions.plan import PlannedTrial
from piflog.sessions.real import record_real
from piflog.sessions.wrench.record import suggest_label
from piflog.sessions.wrench.sources import (
    Clock,
    CsvWrenchSource,
    RtdeSource,
    WrenchSample,
    WrenchSourceError,
    open_wrench,
    rtde_sample,
)
from piflog.sessions.wrench.stream import WrenchStream
from piflog.vision.calibration import write_ros_yaml
from piflog.vision.detect import MarkerDetector
from piflog.vision.sources import VideoSource

ROOT = Path(__file__).resolve().parents[2]
K = default_intrinsics()
CONFIG = MarkerConfig()
FPS = 30
RATE = 500  # wrench samples per second


def write_wrench_csv(path: Path, t_s: np.ndarray, force: np.ndarray, pose: bool = True) -> None:
    cols = "t_s,fx,fy,fz,tx,ty,tz" + (",x_m,y_m,z_m,qx,qy,qz,qw" if pose else "")
    lines = [cols]
    for k, (t, f) in enumerate(zip(t_s, force, strict=True)):
        row = f"{t:.6f},{0.6 * f:.4f},0,{0.8 * f:.4f},0.01,-0.02,0.003"
        if pose:
            row += f",{0.3 + k * 1e-5:.6f},0.1,0.4,0,0,0.3826834,0.9238795"
        lines.append(row)
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A 3 s 30 fps MJPG video, calibration, markers, a plan of 3 trials, and a 500 Hz CSV
    wrench on the video's clock: 0.5 N everywhere, a 100 ms plateau of 30 N from frame 15's
    time on, and one 80 N sample exactly at frame 75's time (the alignment probe)."""
    d = tmp_path_factory.mktemp("wrench")
    rng = np.random.default_rng(3)
    loop = [render(K, random_scene(rng, K, [1, 2, 3]), CONFIG, supersample=2) for _ in range(6)]
    writer = cv2.VideoWriter(str(d / "video.avi"), cv2.VideoWriter.fourcc(*"MJPG"), FPS, (640, 480))
    for i in range(90):
        writer.write(cv2.cvtColor(loop[i % len(loop)], cv2.COLOR_GRAY2BGR))
    writer.release()
    write_ros_yaml(K, d / "camera.yaml")
    CONFIG.write(d / "markers.yaml")
    (d / "plan.csv").write_text("x_mm,phi_deg,trials\n3.5,5,2\n-10,-30,1\n")
    t = np.arange(0, 3.2, 1 / RATE)
    force = np.full(t.size, 0.5)
    force[(t >= 15 / FPS) & (t < 15 / FPS + 0.1)] = 30.0
    force[np.argmin(np.abs(t - 75 / FPS))] = 80.0
    write_wrench_csv(d / "wrench.csv", t, force)
    return d


def args(d: Path, out: Path, *extra: str) -> list[str]:
    return [
        "record",
        "real",
        "--source",
        str(d / "video.avi"),
        "--calib",
        str(d / "camera.yaml"),
        "--markers",
        str(d / "markers.yaml"),
        "--plan",
        str(d / "plan.csv"),
        "-o",
        str(out),
        *extra,
    ]


# --------------------------------------------------------------------------- the RTDE adapter


def test_rtde_sample_conversion():
    s = rtde_sample(
        123,
        [1.0, -2.0, 30.0, 0.1, 0.2, -0.3],
        [0.4, 0.1, 0.3, 0.0, 0.0, math.pi / 2],
        [0.0, -1.57, 1.57, 0.0, 1.57, 0.0],
    )
    assert s.time_ns == 123
    assert s.force_n == (1.0, -2.0, 30.0) and s.torque_nm == (0.1, 0.2, -0.3)
    assert s.tcp is not None and s.tcp.position_m == (0.4, 0.1, 0.3)
    h = math.sqrt(0.5)
    assert s.tcp.quaternion_xyzw == pytest.approx((0.0, 0.0, h, h))
    assert s.joints_rad == (0.0, -1.57, 1.57, 0.0, 1.57, 0.0)
    assert rtde_sample(1, [0.0] * 6).tcp is None
    with pytest.raises(WrenchSourceError, match="6"):
        rtde_sample(1, [])  # what a disconnected interface returns


def test_rtde_unreachable_host_is_one_line_exit_2(inputs, tmp_path, run_cli):
    out = tmp_path / "r.mcap"
    r = run_cli(*args(inputs, out, "--wrench", "rtde:127.0.0.1:500", "--no-prompt",
                      "--frames-per-trial", "30"))  # fmt: skip
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert lines == [
        "piflog: error: --wrench rtde:127.0.0.1:500: cannot reach 127.0.0.1:30004 (RTDE): "
        "Connection refused"
    ], r.stderr
    assert r.stdout == "" and not out.exists()


def test_rtde_host_that_does_not_answer_is_an_input_error():
    t0 = time.monotonic()
    # whether the network refuses, times out or a middlebox answers and hangs up: one error
    with pytest.raises(InputError, match=r"wrench rtde:10\.255\.255\.1:500: "):
        RtdeSource("10.255.255.1", connect_timeout_s=0.3)
    assert time.monotonic() - t0 < 5


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("rtde:", "expected rtde:HOST"),
        ("rtde:robot:fast", "FREQ 'fast'"),
        ("rtde:robot:0", "FREQ '0'"),
        ("ftdi:/dev/x", "unknown kind 'ftdi'"),
        ("wrench.csv", "expected rtde:HOST"),
    ],
)
def test_bad_wrench_specs(spec, message):
    with pytest.raises(InputError, match=message):
        open_wrench(spec)


def test_csv_errors_name_the_file_and_line(tmp_path):
    p = tmp_path / "w.csv"
    cases = [
        ("t,fx,fy,fz,tx,ty,tz\n0,1,2,3,4,5,6\n", "header 't,fx"),
        ("t_s,fx,fy,fz,tx,ty,tz\n0,1,2,x,4,5,6\n", ":2: expected numbers"),
        ("t_s,fx,fy,fz,tx,ty,tz\n0,1,2,3,4,5,6\n0,1,2,3,4,5,6\n", ":3: t_s 0 is not after"),
        ("t_s,fx,fy,fz,tx,ty,tz,x_m,y_m\n0,1,2,3,4,5,6,1,2\n", "come together"),
        ("t_s,fx,fy,fz,tx,ty,tz,x_m,y_m,z_m,qx,qy,qz,qw\n0,1,2,3,4,5,6,0,0,0,0,0,0,0\n", "zero"),
        ("t_s,fx,fy,fz,tx,ty,tz\n0,1,2,nan,4,5,6\n", "finite"),
    ]
    for text, message in cases:
        p.write_text(text)
        with pytest.raises(InputError, match=message):
            CsvWrenchSource(p, clock="frames")
    p.write_text("t_s,fx,fy,fz,tx,ty,tz\n0.5,1,2,3,4,5,6\n")
    with pytest.raises(InputError, match="not a UNIX time"):
        CsvWrenchSource(p, clock="unix")


# --------------------------------------------------------------------------- record real --wrench


def test_record_real_with_a_csv_wrench_aligned_to_the_frames(inputs, tmp_path, run_cli):
    out = tmp_path / "w.mcap"
    (tmp_path / "labels.csv").write_text("trial,d\n1,3\n2,5\n3,1\n")
    wrench, labels = f"csv:{inputs / 'wrench.csv'}", str(tmp_path / "labels.csv")
    r = run_cli(*args(inputs, out, "--wrench", wrench, "--labels", labels,
                      "--frames-per-trial", "30", "--fast"))  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "wrench: 1452 samples recorded in trials" in r.stderr, r.stderr
    assert "0 dropped, 0 late" in r.stderr
    ds = open_dataset(out)
    table = ds.trials()
    # trial 1 holds the 30 N plateau (filtered: its 10-sample average reaches 30 N), trial 3
    # the lone 80 N sample (one of ten in the 20 ms average: 8 N + 0.45 N)
    peaks = table["max_contact_force_n"].to_list()
    assert peaks[0] == pytest.approx(30.0, abs=1e-3)
    assert peaks[1] == pytest.approx(0.5, abs=1e-3)
    assert peaks[2] == pytest.approx(8.45, abs=1e-3)
    assert table["d_suggested"].to_list() == [3, 5, 4]
    assert table["d"].to_list() == [3, 5, 1]  # the labels given win; the suggestion is kept
    samples = np.loadtxt(inputs / "wrench.csv", delimiter=",", skiprows=1)
    for trial, first_frame in ((1, 0), (2, 30), (3, 60)):
        msgs = list(ds.messages(out, trial, [ch.WRENCH.topic, ch.CAMERA_IMAGE.topic]))
        images = [m.log_time_ns for m in msgs if m.topic == ch.CAMERA_IMAGE.topic]
        batches = [m.data for m in msgs if isinstance(m.data, WrenchRecord)]
        t = np.concatenate([b.t_ns for b in batches])
        assert all(len(b.t_ns) <= 100 for b in batches)
        assert images[0] <= t.min() and t.max() <= images[-1]
        # every CSV row within the trial's frames' own time span is there, nothing else
        lo, hi = first_frame / FPS, (first_frame + 29) / FPS
        expected = samples[(samples[:, 0] >= lo - 1e-9) & (samples[:, 0] <= hi + 1e-9)]
        assert len(t) == len(expected)
        fz = np.concatenate([b.fz_n for b in batches])
        assert fz == pytest.approx(expected[:, 3], abs=1e-4)
        assert {b.frame_id for b in batches} == {"sensor"}
        assert {b.filter for b in batches} == {"moving_average_20ms_causal"}
        tcp = list(ds.messages(out, trial, [ch.TCP_POSES.topic]))
        assert len(tcp) == len(t)
        tf = tcp[0].foxglove.transforms[0]
        assert (tf.parent_frame_id, tf.child_frame_id) == ("base", "tcp")
        assert tf.rotation.z == pytest.approx(0.3826834, abs=1e-6)
    # the alignment probe: the 80 N sample sits at frame 75's image within one sample period
    msgs = list(ds.messages(out, 3, [ch.WRENCH.topic, ch.CAMERA_IMAGE.topic]))
    frame75 = [m.log_time_ns for m in msgs if m.topic == ch.CAMERA_IMAGE.topic][15]
    batches = [m.data for m in msgs if isinstance(m.data, WrenchRecord)]
    t = np.concatenate([b.t_ns for b in batches])
    raw = np.concatenate([b.contact_n for b in batches])
    assert abs(int(t[np.argmax(raw)]) - frame75) <= 1e9 / RATE
    # every JSON message is valid against its schema
    validators: dict[str, Any] = {}
    with open_reader(out) as rec:
        raws = list(rec.messages())
    for raw_msg in raws:
        if raw_msg.message_encoding == "json":
            name = raw_msg.schema_name.removeprefix("piflog.")
            schema = json.loads((ROOT / "schemas" / f"{name}.json").read_text())
            validators.setdefault(name, jsonschema.Draft202012Validator(schema))
            validators[name].validate(json.loads(raw_msg.data))
    assert "Wrench" in validators
    session = ds.sessions()[0]
    assert session.extra["wrench"]["clock"] == "frames"
    assert session.extra["wrench"]["rate_hz"] == pytest.approx(RATE)


def test_realtime_replay_aligns_samples_with_frames(inputs, tmp_path):
    """At real-time pace (frames and samples each paced to their own clock, in two threads)
    the probe still lands within one sample period of its frame."""
    out = tmp_path / "rt.mcap"
    result = record_real(
        out,
        SessionInfo(source="real"),
        VideoSource(inputs / "video.avi", realtime=True),
        MarkerDetector(CONFIG, K),
        [PlannedTrial(ActionParams(0, 0), 1)],
        frames_per_trial=90,
        queue_depth=90,  # a loaded machine's slow detection drops no frame: this is about time
        wrench=CsvWrenchSource(inputs / "wrench.csv", clock="frames"),
    )
    assert result.frames_dropped == 0 and result.wrench is not None
    assert result.wrench["late"] == 0 and result.wrench["dropped"] == 0
    ds = open_dataset(out)
    msgs = list(ds.messages(out, 1, [ch.WRENCH.topic, ch.CAMERA_IMAGE.topic]))
    images = [m.log_time_ns for m in msgs if m.topic == ch.CAMERA_IMAGE.topic]
    batches = [m.data for m in msgs if isinstance(m.data, WrenchRecord)]
    t = np.concatenate([b.t_ns for b in batches])
    raw = np.concatenate([b.contact_n for b in batches])
    assert len(t) == result.wrench["logged"] == round(89 / FPS * RATE) + 1
    assert abs(int(t[np.argmax(raw)]) - images[75]) <= 1e9 / RATE


class StoppingRobot:
    """A live source (as a robot's stream is) that delivers ``seconds`` of 500 Hz samples on
    the UNIX clock and then goes silent without ending: a cable pulled mid-session."""

    clock: Clock = "unix"  # typed as WrenchSource's attributes, which a source must match
    live = True
    frame_id = "base"
    rate_hz: float | None = float(RATE)
    name = "robot that stops"

    def __init__(self, seconds: float, force_n: float = 12.0) -> None:
        self.dropped = 0
        self.seconds = seconds
        self.force_n = force_n
        self._closed = threading.Event()

    def samples(self) -> Iterator[WrenchSample]:
        t0 = time.time_ns()
        for k in range(round(self.seconds * RATE)):
            due = t0 + k * 1_000_000_000 // RATE
            while time.time_ns() < due:
                time.sleep(0.0005)
            yield WrenchSample(due, (0.0, 0.0, self.force_n), (0.0, 0.0, 0.0))
        self._closed.wait()  # silent, not ended

    def close(self) -> None:
        self._closed.set()


def test_a_source_that_stops_mid_session_is_one_warning_and_the_trials_go_on(inputs, tmp_path):
    out = tmp_path / "stop.mcap"
    result = record_real(
        out,
        SessionInfo(source="real"),
        VideoSource(inputs / "video.avi", realtime=True),
        MarkerDetector(CONFIG, K),
        [PlannedTrial(ActionParams(0, 0), r) for r in (1, 2, 3)],
        frames_per_trial=30,
        queue_depth=90,  # every frame waits its turn on a loaded machine: this is about forces
        wrench=StoppingRobot(1.5),
        wrench_stall_s=0.3,
    )
    assert result.complete_trials == 3
    stopped = [w for w in result.warnings if "it has stopped" in w]
    assert len(stopped) == 1 and "robot that stops" in stopped[0]
    assert any(w.startswith("trial 3: no wrench sample") for w in result.warnings)
    table = open_dataset(out).trials()
    peaks = table["max_contact_force_n"].to_list()
    assert peaks[0] == pytest.approx(12.0) and peaks[2] is None
    assert [t.wrench_samples > 0 for t in result.trials] == [True, True, False]


def test_operator_takes_or_overrides_the_suggested_label(inputs, tmp_path):
    """The prompt offers the d of the peak force; Enter takes it, a digit overrides it; both
    the suggestion and the final label are recorded."""
    out = tmp_path / "ask.mcap"
    said: list[str] = []
    labels = iter(["", "1"])  # trial 1 takes the suggestion, trial 2 overrides it

    def ask(prompt: str) -> str:
        """Answers by prompt; a prompt the session should not ask fails with the dialogue."""
        said.append(prompt)
        if prompt.startswith("Press Enter to start"):
            time.sleep(0.2)  # no operator is quicker, and the stream is flowing by then
            return ""
        if prompt.startswith("Recording"):
            time.sleep(0.6)
            return ""
        label = next(labels, None)
        assert prompt.startswith("d [0-5, Enter = ") and label is not None, said
        return label

    result = record_real(
        out,
        SessionInfo(source="real"),
        VideoSource(inputs / "video.avi", realtime=True),
        MarkerDetector(CONFIG, K),
        [PlannedTrial(ActionParams(0, 0), r) for r in (1, 2)],
        ask=ask,
        tell=said.append,
        wrench=StoppingRobot(30.0, force_n=25.0),
    )
    assert said.count("d [0-5, Enter = 3]: ") == 2
    assert any("Suggested from the peak force 25.0 N" in s for s in said)
    table = open_dataset(out).trials()
    assert table["d_suggested"].to_list() == [3, 3]
    assert table["d"].to_list() == [3, 1]
    assert [t.d for t in result.trials] == [OutcomeLabel(3), OutcomeLabel(1)]


def test_one_filter_and_one_threshold_table_for_sim_and_real():
    import piflog.sim.trial as sim_trial

    assert vars(sim_trial)["moving_average"] is moving_average  # imported there, not exported
    assert [suggest_label(f) for f in (0.5, 5.0, 20.0, 60.0, None)] == [5, 4, 3, 2, None]
    x = np.array([0.0, 10.0, 10.0, 10.0])
    assert moving_average(x, 2).tolist() == [0.0, 5.0, 10.0, 10.0]


class SlowToConnectRobot(StoppingRobot):
    """A live source whose first sample comes ``connect_s`` after it is asked (a robot's
    controller answering late, or a reading thread the machine runs late)."""

    def __init__(self, seconds: float, connect_s: float) -> None:
        super().__init__(seconds)
        self.connect_s = connect_s

    def samples(self) -> Iterator[WrenchSample]:
        time.sleep(self.connect_s)
        yield from super().samples()


def test_a_source_late_to_start_is_not_a_stopped_one():
    """Silence counts while a trial waits: a stream built long before its first sample is not
    called stopped the moment a trial asks for it."""
    stream = WrenchStream(SlowToConnectRobot(2.0, connect_s=0.2), realtime=True, stall_s=0.3)
    time.sleep(0.5)  # the session sets up: longer than stall_s, nothing read yet
    stream.start()
    now = time.time_ns()
    taken = stream.take(now + 200_000_000, now + 400_000_000)
    stream.finish()
    assert taken.covered and len(taken.series) >= 90
    assert not stream.warnings


def started_csv_stream(tmp_path: Path, *, realtime: bool) -> tuple[WrenchStream, int, int]:
    """A started stream over 1 s of 2 N samples at 500 Hz on the frames' clock, its origin
    set now: (stream, origin ns, samples)."""
    p = tmp_path / "w.csv"
    t = np.arange(0, 1.0, 1 / RATE)
    write_wrench_csv(p, t, np.full(t.size, 2.0), pose=False)
    stream = WrenchStream(CsvWrenchSource(p, clock="frames"), realtime=realtime)
    stream.start()
    origin = time.time_ns()
    stream.set_origin(origin)
    return stream, origin, t.size


def test_a_frame_after_a_trial_stops_leaves_its_samples_to_take(tmp_path):
    """Between a trial's stop and its take() the detection thread may see a later frame and
    discard what lies before it: the trial's own samples stay (CI lost them all once)."""
    stream, origin, samples = started_csv_stream(tmp_path, realtime=False)
    deadline = time.monotonic() + 5
    while stream.delivered < samples and time.monotonic() < deadline:
        time.sleep(0.01)
    start, end = origin + 200_000_000, origin + 400_000_000
    stream.discard_before(origin + 100_000_000)  # between trials: these go
    stream.hold_from(start)
    stream.discard_before(origin + 900_000_000)  # a frame after the stop, before the take
    taken = stream.take(start, end)
    stream.discard_before(origin + 900_000_000)  # taken: the hold is gone
    stream.finish()
    assert taken.covered and len(taken.series) == 101
    assert stream.counts()["between_trials"] == samples - 101


def test_take_waits_until_the_stream_covers_the_trial(tmp_path):
    """A trial closed before its samples arrive gets them all: the stream is paced to real
    time, and take() returns only once it has read past the trial's end."""
    stream, origin, _ = started_csv_stream(tmp_path, realtime=True)
    t0 = time.monotonic()
    taken = stream.take(origin + 100_000_000, origin + 400_000_000)
    waited = time.monotonic() - t0
    stream.finish()
    assert taken.covered and len(taken.series) == 151
    assert waited >= 0.39
    c = stream.counts()  # the 50 before the trial, and what came after it until finish()
    assert c["between_trials"] >= 50 and c["delivered"] == c["logged"] + c["between_trials"]


def test_csv_beside_a_live_camera_is_followed_as_it_grows(tmp_path):
    """On the UNIX clock a CSV is a sensor's log being written: rows are read as their lines
    are completed; when it stops growing the stream has stopped (one warning); a bad line
    stops the stream with its error."""
    p = tmp_path / "live.csv"
    p.write_text("t_s,fx,fy,fz,tx,ty,tz\n")
    source = CsvWrenchSource(p, clock="unix")
    assert source.live
    stream = WrenchStream(source, realtime=True, stall_s=0.3)
    stream.start()
    t0 = time.time()

    def write() -> None:
        with open(p, "a") as f:
            for k in range(150):  # 0.3 s at 500 Hz, each line in two writes as a logger may
                line = f"{t0 + k / RATE:.6f},0,0,{5.0 if 50 <= k < 100 else 0.5},0,0,0\n"
                f.write(line[:9])
                f.flush()
                f.write(line[9:])
                f.flush()
                time.sleep(1 / RATE)

    writer = threading.Thread(target=write)
    writer.start()
    taken = stream.take(round((t0 - 0.5 / RATE) * 1e9), round((t0 + 99.5 / RATE) * 1e9))
    writer.join()
    later = stream.take(round((t0 + 99.5 / RATE) * 1e9), round((t0 + 10) * 1e9))
    assert taken.covered and len(taken.series) == 100
    assert taken.series.force_n[:, 2].max() == 5.0
    assert not later.covered and len(later.series) == 50
    assert sum("it has stopped" in w for w in stream.warnings) == 1
    with open(p, "a") as f:
        f.write("1,2\n")
    deadline = time.monotonic() + 5
    while stream.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    stream.finish()
    assert isinstance(stream.error, InputError) and "2 fields, expected 7" in str(stream.error)
    assert any("stopped: wrench" in w for w in stream.warnings)
