"""`piflog record real` end to end: a video the test renders, real MCAP files read back, the
interactive prompts driven through a pty, Ctrl-C mid-trial."""

from __future__ import annotations

import os
import pty
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from synthetic_markers import default_intrinsics, random_scene, render

from piflog.recording import open_dataset
from piflog.recording.messages import MarkerDetectionsRecord
from piflog.scene import MarkerConfig
from piflog.sessions.plan import read_plan
from piflog.vision.calibration import write_ros_yaml

ROOT = Path(__file__).resolve().parents[2]
K = default_intrinsics()
CONFIG = MarkerConfig()


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A 30 fps MJPG video of 120 frames (three markers each), calibration, markers, plan."""
    d = tmp_path_factory.mktemp("real")
    rng = np.random.default_rng(5)
    writer = cv2.VideoWriter(str(d / "video.avi"), cv2.VideoWriter.fourcc(*"MJPG"), 30, (640, 480))
    for _ in range(120):
        frame = render(K, random_scene(rng, K, [1, 2, 3]), CONFIG, supersample=2)
        writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
    writer.release()
    # a 15 s video for the operator tests: the source runs from the start, prompts or not
    writer = cv2.VideoWriter(str(d / "long.avi"), cv2.VideoWriter.fourcc(*"MJPG"), 30, (640, 480))
    loop = [render(K, random_scene(rng, K, [1, 2, 3]), CONFIG, supersample=2) for _ in range(15)]
    for i in range(450):
        writer.write(cv2.cvtColor(loop[i % len(loop)], cv2.COLOR_GRAY2BGR))
    writer.release()
    write_ros_yaml(K, d / "camera.yaml")
    CONFIG.write(d / "markers.yaml")
    (d / "plan.csv").write_text("x_mm,phi_deg,trials\n3.5,5,2\n-10,-30,1\n")
    return d


def base_args(d: Path, out: Path, video: str = "video.avi") -> list[str]:
    return [
        "record",
        "real",
        "--source",
        str(d / video),
        "--calib",
        str(d / "camera.yaml"),
        "--markers",
        str(d / "markers.yaml"),
        "--plan",
        str(d / "plan.csv"),
        "-o",
        str(out),
    ]


def frames_per_trial(path: Path) -> dict[int, int]:
    ds = open_dataset([path])
    return {
        int(t): sum(1 for _ in ds.messages(path, int(t), ["/camera/image"]))
        for t in ds.trials()["trial"]
    }


def test_scripted_session_with_labels_and_segments(inputs, tmp_path, run_cli):
    out = tmp_path / "s.mcap"
    (tmp_path / "labels.csv").write_text("trial,d,note\n1,5,clean\n2,1,\n3,0,fell\n")
    (tmp_path / "seg.csv").write_text("trial,start_frame,end_frame\n1,0,29\n2,40,59\n3,70,119\n")
    r = run_cli(
        *base_args(inputs, out),
        "--labels",
        str(tmp_path / "labels.csv"),
        "--segments",
        str(tmp_path / "seg.csv"),
        "--fast",
    )
    assert r.returncode == 0, r.stderr
    table = open_dataset([out]).trials()
    assert table["x_mm"].to_list() == [3.5, 3.5, -10.0]
    assert table["phi_deg"].to_list() == [5.0, 5.0, -30.0]
    assert table["rep"].to_list() == [1, 2, 1]
    assert table["d"].to_list() == [5, 1, 0]
    assert table["success"].to_list() == [True, False, False]
    assert table["source"].to_list() == ["real"] * 3
    assert frames_per_trial(out) == {1: 30, 2: 20, 3: 50}
    # every frame's three markers went on /markers/poses, camera -> marker_m*
    ds = open_dataset([out])
    poses = list(ds.messages(out, 2, ["/markers/poses"]))
    dets = list(ds.messages(out, 2, ["/piflog/markers/detections"]))
    assert len(poses) == len(dets) == 20
    children = {tf.child_frame_id for m in poses for tf in m.foxglove.transforms}
    assert children == {"marker_m1", "marker_m2", "marker_m3"}
    assert {tf.parent_frame_id for m in poses for tf in m.foxglove.transforms} == {"camera"}
    found = list(ds.records(out, 2, MarkerDetectionsRecord))
    assert [d.frame for d in found] == list(range(40, 60))
    assert all(len(d.detections) == 3 for d in found)
    # the video's own JPEG bytes are logged, not re-encoded
    image = next(ds.messages(out, 1, ["/camera/image"])).foxglove
    cap = cv2.VideoCapture(str(inputs / "video.avi"))
    cap.set(cv2.CAP_PROP_FORMAT, -1)
    ok, raw = cap.read()
    assert ok and image.data == raw.tobytes() and image.format == "jpeg"
    session = ds.sessions()[0]
    assert session.markers is not None and session.markers["ids"] == {"m1": 1, "m2": 2, "m3": 3}
    assert session.camera is not None and session.camera.k[0] == 600.0 and not session.blind


def test_realtime_frames_per_trial_drops_nothing(inputs, tmp_path, run_cli):
    out = tmp_path / "rt.mcap"
    t0 = time.monotonic()
    r = run_cli(*base_args(inputs, out), "--no-prompt", "--frames-per-trial", "30", "--blind")
    elapsed = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    assert "0 dropped" in r.stderr and "warning" not in r.stderr
    assert elapsed >= 90 / 30  # paced: 90 frames at 30 fps
    table = open_dataset([out]).trials()
    assert table["d"].to_list() == [None, None, None] and table["blind"].to_list() == [True] * 3
    assert frames_per_trial(out) == {1: 30, 2: 30, 3: 30}


def test_shuffle_is_seeded(inputs):
    a = read_plan(inputs / "plan.csv", shuffle_seed=3)
    assert a == read_plan(inputs / "plan.csv", shuffle_seed=3)
    assert sorted(map(str, (t.params for t in a))) == sorted(
        map(str, (t.params for t in read_plan(inputs / "plan.csv")))
    )


def test_bad_inputs_are_one_line_errors_and_nothing_is_lost(inputs, tmp_path, run_cli):
    out = tmp_path / "keep.mcap"
    out.write_bytes(b"precious")
    r = run_cli(*base_args(inputs, out), "--no-prompt", "--frames-per-trial", "10")
    assert r.returncode == 2 and "never overwrites" in r.stderr and out.read_bytes() == b"precious"
    new = tmp_path / "new.mcap"
    (tmp_path / "labels.csv").write_text("trial,d\n7,5\n")
    cases = [
        (["--labels", str(tmp_path / "labels.csv"), "--frames-per-trial", "10"], "trial 7"),
        (["--no-prompt"], "--frames-per-trial"),
        (["--fast"], "--fast"),
    ]
    for extra, needle in cases:
        r = run_cli(*base_args(inputs, new), *extra)
        assert r.returncode == 2, (extra, r.stderr)
        assert needle in r.stderr and "Traceback" not in r.stderr
        assert len(r.stderr.strip().splitlines()) == 1
        assert not new.exists()
    r = run_cli(
        *[a if a != str(inputs / "video.avi") else "nope.avi" for a in base_args(inputs, new)]
    )
    assert r.returncode == 2 and "source nope.avi: no such file" in r.stderr
    r = run_cli(*[a if a != str(inputs / "video.avi") else "7" for a in base_args(inputs, new)])
    assert r.returncode == 2 and r.stderr.strip() == (
        "piflog: error: source 7: no camera with that index can be opened"
    )


class Pty:
    """The CLI on a pseudo-terminal, as an operator would run it."""

    def __init__(self, args: list[str]) -> None:
        master, slave = pty.openpty()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "piflog.cli.main", *args],
            stdin=slave,
            stdout=slave,
            stderr=slave,
            cwd=ROOT,
            close_fds=True,
            env={**os.environ, "COLUMNS": "200"},
            # a shell running the tests in the background may ignore SIGINT; an operator's
            # terminal does not
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )
        os.close(slave)
        self.master = master
        self.seen = ""

    def expect(self, text: str, timeout: float = 30) -> str:
        deadline = time.monotonic() + timeout
        while text not in self.seen:
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"no {text!r} in output:\n{self.seen}")
            ready, _, _ = select.select([self.master], [], [], left)
            if ready:
                try:
                    chunk = os.read(self.master, 4096).decode(errors="replace")
                except OSError:
                    chunk = ""
                if not chunk and self.proc.poll() is not None:
                    raise AssertionError(f"exited before {text!r}:\n{self.seen}")
                self.seen += chunk
        before, _, self.seen = self.seen.partition(text)
        return before + text

    def send(self, text: str) -> None:
        os.write(self.master, text.encode())

    def finish(self, timeout: float = 30) -> int:
        deadline = time.monotonic() + timeout
        try:
            while time.monotonic() < deadline:
                ready, _, _ = select.select([self.master], [], [], 0.2)
                if ready:
                    try:
                        chunk = os.read(self.master, 4096).decode(errors="replace")
                    except OSError:
                        break
                    if not chunk:
                        break
                    self.seen += chunk
                elif self.proc.poll() is not None:
                    break
            return self.proc.wait(max(1.0, deadline - time.monotonic()))
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            os.close(self.master)


def test_interactive_prompts_reask_bad_labels(inputs, tmp_path):
    out = tmp_path / "live.mcap"
    (tmp_path / "one.csv").write_text("x_mm,phi_deg,trials\n3.5,5,2\n")
    args = base_args(inputs, out, "long.avi")
    args[args.index(str(inputs / "plan.csv"))] = str(tmp_path / "one.csv")
    term = Pty(args)
    for answers in (["7", "x", "4"], ["", "2"]):
        assert "x = 3.5 mm, phi = 5 deg" in term.expect("Press Enter to start")
        term.send("\n")
        term.expect("press Enter to stop")
        time.sleep(0.4)
        term.send("\n")
        prompt = term.expect("d [0-5]:")
        assert (
            "bottle fell from the gripper" in prompt and "success, with no contact force" in prompt
        )
        for answer in answers[:-1]:
            term.send(answer + "\n")
            term.expect("is not a label")
            term.expect("d [0-5]:")
        term.send(answers[-1] + "\n")
    assert term.finish() == 0, term.seen
    table = open_dataset([out]).trials()
    assert table["d"].to_list() == [4, 2]
    assert table["rep"].to_list() == [1, 2]
    counts = frames_per_trial(out)
    assert all(n >= 5 for n in counts.values()), counts  # ~0.4 s at 30 fps each


def test_ctrl_c_mid_trial_keeps_finished_trials(inputs, tmp_path):
    out = tmp_path / "int.mcap"
    term = Pty(base_args(inputs, out, "long.avi"))
    term.expect("Press Enter to start")
    term.send("\n")
    term.expect("press Enter to stop")
    time.sleep(0.3)
    term.send("\n")
    term.expect("d [0-5]:")
    term.send("5\n")
    term.expect("Press Enter to start")
    term.send("\n")
    term.expect("press Enter to stop")
    time.sleep(0.5)
    term.proc.send_signal(signal.SIGINT)
    assert term.finish() == 130, term.seen
    assert "every finished trial is kept" in term.seen
    ds = open_dataset([out])
    assert not ds.warnings  # closed with its summary, nothing torn
    table = ds.trials()
    assert table["trial"].to_list() == [1] and table["d"].to_list() == [5]
    full = ds.trials(include_incomplete=True)
    assert full["trial"].to_list() == [1, 2] and full["complete"].to_list() == [True, False]


def test_image_folder_source_keeps_jpeg_bytes_and_messages_match_schemas(inputs, tmp_path, run_cli):
    import json

    import jsonschema

    folder = tmp_path / "frames"
    folder.mkdir()
    rng = np.random.default_rng(9)
    for i in range(12):
        frame = render(K, random_scene(rng, K, [1, 2]), CONFIG, supersample=2)
        cv2.imwrite(str(folder / f"f{i:03d}.jpg"), frame)
    out = tmp_path / "folder.mcap"
    args = base_args(inputs, out)
    args[args.index(str(inputs / "video.avi"))] = str(folder)
    r = run_cli(*args, "--no-prompt", "--frames-per-trial", "4", "--fast")
    assert r.returncode == 0, r.stderr
    assert frames_per_trial(out) == {1: 4, 2: 4, 3: 4}
    ds = open_dataset([out])
    first = next(ds.messages(out, 1, ["/camera/image"])).foxglove
    assert first.data == (folder / "f000.jpg").read_bytes()
    schema = json.loads((ROOT / "schemas" / "MarkerDetections.json").read_text())
    dets = list(ds.records(out, 2, MarkerDetectionsRecord))
    for message in dets:
        jsonschema.validate(message.to_json(), schema)
    assert [d.name for d in dets[0].detections] == ["marker_m1", "marker_m2"]


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # a server's --save stream has none
def test_live_view_streams_frames_and_maps(inputs, tmp_path, run_cli):
    """`record real --connect URL`: every logged frame reaches the viewer, and the labelled
    trials fill the maps."""
    from rrd_helpers import column, rerun_server, rrd_chunks

    out = tmp_path / "live.mcap"
    (tmp_path / "labels.csv").write_text("trial,d\n1,5\n2,4\n3,1\n")
    received = tmp_path / "received.rrd"
    with rerun_server(received) as url:
        r = run_cli(
            *base_args(inputs, out),
            "--labels",
            str(tmp_path / "labels.csv"),
            "--frames-per-trial",
            "10",
            "--fast",
            "--connect",
            url,
        )
    assert r.returncode == 0, r.stderr
    assert sum(frames_per_trial(out).values()) == 30
    chunks = rrd_chunks(received)
    frames = column(chunks, "/live/real/camera/image", "EncodedImage:blob")
    assert len(frames) == 30
    labels = column(chunks, "/live/real/camera/image/detections", "LineStrips2D:labels")
    assert {"marker_m1 (id 1)", "marker_m2 (id 2)", "marker_m3 (id 3)"} <= set(labels[0])
    assert column(chunks, "/live/real/sweep/success_map", "Image:buffer")


def write_video(path: Path, frames: list[np.ndarray], size: tuple[int, int] = (640, 480)) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 30, size)
    for frame in frames:
        writer.write(frame if frame.ndim == 3 else cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
    writer.release()
    return path


def replace_arg(args: list[str], old: str, new: str) -> list[str]:
    return [new if a == old else a for a in args]


def test_source_ending_before_the_plan_names_the_trials_left_out(inputs, tmp_path, run_cli):
    """A plan of 6 trials, 30 frames each, from a 120-frame video: trials 5-6 and their labels
    are not recorded, and the command says so."""
    (tmp_path / "six.csv").write_text("x_mm,phi_deg,trials\n3.5,5,4\n-10,-30,2\n")
    (tmp_path / "labels.csv").write_text("trial,d\n1,5\n2,4\n3,1\n4,5\n5,2\n6,0\n")
    out = tmp_path / "short.mcap"
    args = replace_arg(base_args(inputs, out), str(inputs / "plan.csv"), str(tmp_path / "six.csv"))
    r = run_cli(*args, "--labels", str(tmp_path / "labels.csv"), "--frames-per-trial", "30",
                "--fast")  # fmt: skip
    assert r.returncode == 0, r.stderr
    warnings = [line for line in r.stderr.splitlines() if line.startswith("piflog: warning")]
    assert len(warnings) == 1, r.stderr
    assert (
        "the source ended after 4 of the plan's 6 trials: trials 5-6 (x=-10,phi=-30)"
        in (warnings[0])
    )
    assert "their labels (trials 5-6) are not recorded either" in warnings[0]
    assert "4 of 6 planned trials kept (4 labelled); plan trials 5-6 not recorded" in r.stderr
    assert open_dataset([out]).trials().height == 4


def test_no_markers_seen_is_warned_and_counted(inputs, tmp_path, run_cli):
    blank = write_video(tmp_path / "blank.avi", [np.full((480, 640), 128, np.uint8)] * 20)
    (tmp_path / "two.csv").write_text("x_mm,phi_deg,trials\n3.5,5,2\n")
    out = tmp_path / "blank.mcap"
    args = replace_arg(base_args(inputs, out), str(inputs / "video.avi"), str(blank))
    args = replace_arg(args, str(inputs / "plan.csv"), str(tmp_path / "two.csv"))
    r = run_cli(*args, "--no-prompt", "--frames-per-trial", "10", "--fast")
    assert r.returncode == 0, r.stderr
    assert "piflog: warning: no marker seen in any of the 20 frames logged" in r.stderr
    assert "20 frames logged, 0 with markers" in r.stderr
    assert "frames with markers per trial: 1: 0/10, 2: 0/10" in r.stderr
    # markers in some trials only: the trial without is named
    rng = np.random.default_rng(2)
    marked = [render(K, random_scene(rng, K, [1, 2]), CONFIG, supersample=2) for _ in range(10)]
    mixed = write_video(tmp_path / "mixed.avi", marked + [np.full((480, 640), 128, np.uint8)] * 10)
    out2 = tmp_path / "mixed.mcap"
    args = replace_arg(base_args(inputs, out2), str(inputs / "video.avi"), str(mixed))
    args = replace_arg(args, str(inputs / "plan.csv"), str(tmp_path / "two.csv"))
    r = run_cli(*args, "--no-prompt", "--frames-per-trial", "10", "--fast")
    assert r.returncode == 0, r.stderr
    warnings = [line for line in r.stderr.splitlines() if line.startswith("piflog: warning")]
    assert warnings == ["piflog: warning: trial 2: no marker seen in its 10 frames"], r.stderr
    assert "frames with markers per trial: 1: 10/10, 2: 0/10" in r.stderr


def test_interactive_warns_before_asking_d_when_no_marker_was_seen(inputs, tmp_path):
    blank = write_video(tmp_path / "blank.avi", [np.full((480, 640), 128, np.uint8)] * 150)
    (tmp_path / "one.csv").write_text("x_mm,phi_deg,trials\n3.5,5,1\n")
    out = tmp_path / "blank.mcap"
    args = replace_arg(base_args(inputs, out), str(inputs / "video.avi"), str(blank))
    term = Pty(replace_arg(args, str(inputs / "plan.csv"), str(tmp_path / "one.csv")))
    term.expect("Press Enter to start")
    term.send("\n")
    term.expect("press Enter to stop")
    time.sleep(0.3)
    term.send("\n")
    before = term.expect("d [0-5]:")
    assert "(0 with markers)" in before and "Warning: no marker was seen in this trial" in before
    term.send("1\n")
    assert term.finish() == 0, term.seen


def piflog_here(capsys, *args: str) -> tuple[int, str]:
    """The CLI's own entry point in this process (refusals need no interpreter of their own)."""
    from piflog.cli.main import main

    capsys.readouterr()
    code = main(list(args))
    return code, capsys.readouterr().err


def test_a_refused_source_leaves_no_recording(inputs, tmp_path, capsys):
    small = write_video(
        tmp_path / "small.avi", [np.full((240, 320), 90, np.uint8)] * 10, size=(320, 240)
    )
    out = tmp_path / "r.mcap"
    args = base_args(inputs, out)
    code, err = piflog_here(capsys, *replace_arg(args, str(inputs / "video.avi"), str(small)),
                            "--no-prompt", "--frames-per-trial", "5", "--fast")  # fmt: skip
    assert code == 2 and err.strip() == (
        f"piflog: error: source {small}: frames are 320x240, the calibration is for 640x480: "
        "calibrate at the camera's resolution"
    )
    assert not out.exists()
    code, err = piflog_here(capsys, *args, "--no-prompt", "--frames-per-trial", "10", "--fast")
    assert code == 0, err  # the same -o, the right video
    assert open_dataset([out]).trials().height == 3


@pytest.mark.parametrize(
    ("markers", "needle"),
    [
        ("ids: {m1: 1, m2: 2, m_3: 3}\n", "ids.m_3: unknown marker role (did you mean m3?)"),
        ("size_m: 5\n", "size_m: 5 m: expected the black square's side in metres"),
        ("size_m: 0.05\nsizes_m: {m3: 60}\n", "sizes_m.m3: 60 m"),
    ],
)
def test_marker_file_mistakes_are_one_line_errors(inputs, tmp_path, capsys, markers, needle):
    (tmp_path / "markers.yaml").write_text(markers)
    out = tmp_path / "m.mcap"
    args = replace_arg(base_args(inputs, out), str(inputs / "markers.yaml"),
                       str(tmp_path / "markers.yaml"))  # fmt: skip
    code, err = piflog_here(capsys, *args, "--no-prompt", "--frames-per-trial", "10", "--fast")
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and needle in err, err
    assert str(tmp_path / "markers.yaml") in err and not out.exists()


def test_missing_video_says_no_such_file(inputs, tmp_path, capsys):
    out, gone = tmp_path / "x.mcap", tmp_path / "gone.avi"
    args = replace_arg(base_args(inputs, out), str(inputs / "video.avi"), str(gone))
    code, err = piflog_here(capsys, *args, "--no-prompt", "--frames-per-trial", "10")
    assert code == 2
    assert err.strip() == (
        f"piflog: error: source {gone}: no such file or folder (expected a video or images)"
    )


def test_unreachable_live_view_is_one_warning(inputs, tmp_path, run_cli):
    out = tmp_path / "l.mcap"
    r = run_cli(*base_args(inputs, out), "--no-prompt", "--frames-per-trial", "30", "--fast",
                "--connect", "rerun+http://127.0.0.1:9/proxy")  # fmt: skip
    assert r.returncode == 0, r.stderr
    warnings = [line for line in r.stderr.splitlines() if "warning" in line.lower()]
    assert warnings == [
        "piflog: warning: no Rerun viewer reachable at rerun+http://127.0.0.1:9/proxy "
        "(Connection refused): recording without the live view"
    ], r.stderr
    assert open_dataset([out]).trials().height == 3


def test_one_camera_frame_id_whatever_the_calibration_calls_the_camera(inputs, tmp_path, run_cli):
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    write_ros_yaml(K, tmp_path / "named.yaml", camera_name="sim_camera")
    out = tmp_path / "frames.mcap"
    args = replace_arg(base_args(inputs, out), str(inputs / "camera.yaml"),
                       str(tmp_path / "named.yaml"))  # fmt: skip
    r = run_cli(*args, "--no-prompt", "--frames-per-trial", "2", "--fast")
    assert r.returncode == 0, r.stderr
    frames: dict[str, set[str]] = {}
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(
            topics=["/camera/calibration", "/camera/image", "/markers/poses"]
        ):
            ids = (
                {tf.parent_frame_id for tf in msg.transforms}
                if channel.topic == "/markers/poses"
                else {msg.frame_id}
            )
            frames.setdefault(channel.topic, set()).update(ids)
    assert frames == {
        t: {"camera"} for t in ("/camera/calibration", "/camera/image", "/markers/poses")
    }


# --------------------------------------------------------------------------- --target: the stop
# rule live (the bound of `piflog verify`, computed by the CLI after each label)

BOUND_LINE = re.compile(
    r"^(x=\S+,phi=\S+): (\d+)/(\d+), at least (\d\.\d\d), at most (\d\.\d\d) — (\w+)(.*)$"
)


def check_bound_lines(lines: list[str], outcomes: dict[str, list[bool]], target: float) -> None:
    """Each told line against verify_sequence on that set's outcomes so far: the counts, the
    decision, the bounds rounded outwards, the further trials."""
    from piflog.analysis.verify import verify_sequence

    seen: dict[str, int] = {}
    for line in lines:
        m = BOUND_LINE.match(line)
        assert m is not None, line
        name = m[1]
        seen[name] = seen.get(name, 0) + 1
        v = verify_sequence(outcomes[name][: seen[name]], target, 0.95)
        assert (int(m[2]), int(m[3]), m[6]) == (v.successes, v.trials, v.decision), line
        assert float(m[4]) <= v.lower_bound < float(m[4]) + 0.01, line
        assert float(m[5]) - 0.01 < v.upper_bound <= float(m[5]), line
        more = f", ~{v.more_trials} more" if v.decision == "continue" else ""
        assert m[7] == more, line
    assert seen == {name: len(o) for name, o in outcomes.items()}


def test_target_tells_each_sets_bound_and_a_scripted_session_goes_on(inputs, tmp_path, run_cli):
    """A video cut by --frames-per-trial, labelled from a CSV: at target 0.5 the first set is
    certified after its 6th success, the second refuted after its 8th failure (trial 16); the
    session says so and records its 17th trial too."""
    (tmp_path / "plan.csv").write_text("x_mm,phi_deg,trials\n3.5,5,8\n-10,-30,9\n")
    labels = "".join(f"{t},{5 if t <= 8 else 1}\n" for t in range(1, 18))
    (tmp_path / "labels.csv").write_text("trial,d\n" + labels)
    out = tmp_path / "target.mcap"
    args = replace_arg(base_args(inputs, out), str(inputs / "plan.csv"), str(tmp_path / "plan.csv"))
    r = run_cli(*args, "--labels", str(tmp_path / "labels.csv"), "--frames-per-trial", "1",
                "--fast", "--target", "0.5")  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    told = [line for line in lines if BOUND_LINE.match(line)]
    check_bound_lines(told, {"x=3.5,phi=5": [True] * 8, "x=-10,phi=-30": [False] * 9}, 0.5)
    assert told[5].endswith("— certified") and told[15].endswith("— refuted")
    decided = [line for line in lines if line.startswith("Every set of the plan is decided")]
    assert decided == [
        "Every set of the plan is decided after trial 16 (x=3.5,phi=5: certified; "
        "x=-10,phi=-30: refuted); the session records the rest of its cuts."
    ]
    assert lines.index(decided[0]) == lines.index(told[15]) + 1
    assert "warning" not in r.stderr
    assert open_dataset([out]).trials().height == 17


def next_bound_line(term: Pty) -> str:
    """The next line the stop rule told (the terminal's echo of the label comes first)."""
    while True:
        line = term.expect("\n").strip()
        if BOUND_LINE.match(line):
            return line


def test_target_offers_the_operator_to_stop_once_every_set_is_decided(inputs, tmp_path):
    """At target 0.3 three successes certify the plan's one set: asked whether to stop, the
    operator stops after 3 of 5 planned trials (no trial is reported missing), or goes on,
    and is not asked again."""
    (tmp_path / "five.csv").write_text("x_mm,phi_deg,trials\n3.5,5,5\n")
    for answers in (["maybe", ""], ["n"]):
        out = tmp_path / f"stop-{answers[-1] or 'y'}.mcap"
        args = replace_arg(base_args(inputs, out, "long.avi"), str(inputs / "plan.csv"),
                           str(tmp_path / "five.csv"))  # fmt: skip
        term = Pty([*args, "--target", "0.3"])
        told = []
        for i in range(1, 6):
            before = term.expect("Press Enter to start")
            assert i <= 4 or "stop the session now" not in before  # asked once
            term.send("\n")
            term.expect("press Enter to stop")
            time.sleep(0.2)
            term.send("\n")
            term.expect("d [0-5]:")
            term.send("5\n")
            told.append(next_bound_line(term))
            if i != 3:
                continue
            asked = term.expect("stop the session now? [Y/n] ")
            assert "Every set of the plan is decided (x=3.5,phi=5: certified)" in asked
            for answer in answers[:-1]:
                term.send(answer + "\n")
                term.expect("answer y (stop) or n (go on with the plan)")
                term.expect("stop the session now? [Y/n] ")
            term.send(answers[-1] + "\n")
            if answers[-1] == "":  # Enter: yes
                break
        check_bound_lines(told, {"x=3.5,phi=5": [True] * len(told)}, 0.3)
        assert told[2].endswith("— certified")
        assert term.finish() == 0, term.seen
        assert "stop the session now" not in term.seen
        trials = open_dataset([out]).trials()
        if answers[-1] == "":
            assert trials.height == 3
            assert "3 of 5 planned trials kept (3 labelled)" in term.seen
            assert "not recorded" not in term.seen and "warning" not in term.seen.lower()
        else:
            assert trials.height == 5


def test_target_needs_a_plan_and_a_probability(inputs, tmp_path, capsys):
    out = tmp_path / "t.mcap"
    args = [a for a in base_args(inputs, out) if a not in ("--plan", str(inputs / "plan.csv"))]
    code, err = piflog_here(capsys, *args, "--target", "0.9", "--no-prompt",
                            "--frames-per-trial", "10")  # fmt: skip
    assert code == 2 and len(err.strip().splitlines()) == 1 and "'--plan'" in err, err
    code, err = piflog_here(capsys, *base_args(inputs, out), "--target", "1.5", "--no-prompt",
                            "--frames-per-trial", "10")  # fmt: skip
    assert code == 2 and err.strip() == (
        "piflog: error: --target 1.5: expected a success probability, 0 < P < 1"
    )
    assert not out.exists()
