"""The sweep: recording content, determinism across workers, kill -9 + resume, refusals, bad
input, the markers file, rendered frames (real pybullet, real MCAP files, the real CLI)."""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import jsonschema
import numpy as np
import polars as pl
import pytest
import yaml

from piflog.model import Grid
from piflog.recording import channels as ch
from piflog.recording import open_dataset
from piflog.recording.messages import PhaseRecord, ServoStepRecord
from piflog.scene import MarkerConfig, NoiseModel, SceneConfig
from piflog.sim.run_config import SweepConfig
from piflog.sim.shards import ShardScheduler
from piflog.sim.sweep import plan_trials, run_sweep
from piflog.sim.trial import TRIAL_SLOT_NS
from piflog.sim.worker import batch_size

ROOT = Path(__file__).resolve().parents[2]
GRID = "x=-10:10:5,phi=-20:20:10"  # 5 x 5 cells
REPS = 2
SEED = 11
TABLE_COLUMNS = [
    "key",
    "x_mm",
    "phi_deg",
    "rep",
    "seed",
    "success",
    "d",
    "max_hole_force_n",
    "max_crate_force_n",
    "crate_disp_mm",
    "crate_rot_deg",
    *[
        f"{b}_noise_{f}"
        for b in ("crate", "bottle")
        for f in ("pos_axis", "pos_mm", "rot_axis", "rot_deg")
    ],
]


def table(folder: Path) -> pl.DataFrame:
    return open_dataset(folder).trials().select(TABLE_COLUMNS).sort("key")


def shard_spans(folder: Path) -> dict[str, tuple[int, int]]:
    """Each shard's [first, last] log time, from its summary through mcap's own reader (which
    fails on a shard left without one)."""
    from mcap.reader import make_reader

    spans = {}
    for f in sorted(folder.glob("shard-*.mcap")):
        with open(f, "rb") as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            assert summary is not None and summary.statistics is not None, f
            stats = summary.statistics
            assert sum(1 for _ in reader.iter_messages()) == stats.message_count
        spans[f.name] = (stats.message_start_time, stats.message_end_time)
    return spans


def assert_one_timeline(folder: Path, before_ns: int) -> None:
    """Shards never overlap in time, and none ends after ``before_ns`` (no future)."""
    spans = sorted(shard_spans(folder).values())
    assert all(a[1] < b[0] for a, b in itertools.pairwise(spans)), spans
    assert spans[-1][1] <= before_ns


def cli(*args: str, **kw) -> subprocess.CompletedProcess[str]:
    """The real command in a subprocess, as a user runs it."""
    return subprocess.run(
        [sys.executable, "-m", "piflog.cli.main", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
        **kw,
    )


def cli_here(capsys, *args: str) -> subprocess.CompletedProcess[str]:
    """The same entry point in this process (saves the interpreter start for quick refusals)."""
    from piflog.cli.main import main

    capsys.readouterr()
    code = main(list(args))
    out, err = capsys.readouterr()
    return subprocess.CompletedProcess(list(args), code, out, err)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The uninterrupted sweep, 2 workers, through the CLI."""
    out = tmp_path_factory.mktemp("ref") / "sweep"
    t0 = time.time_ns()
    r = cli(
        "record",
        "sim",
        "--grid",
        GRID,
        "--reps",
        str(REPS),
        "--seed",
        str(SEED),
        "--workers",
        "2",
        "-o",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    assert f"{5 * 5 * REPS}/{5 * 5 * REPS} trials" in r.stdout
    assert_one_timeline(out, t0)
    return out


def test_reference_sweep_records_every_trial(reference: Path) -> None:
    ds = open_dataset(reference)
    assert ds.warnings == []
    names = sorted(f.name for f in ds.files)  # one per worker, and one per run taken over
    assert names[:2] == ["shard-000.mcap", "shard-001.mcap"] and len(names) <= 6, names
    markers = yaml.safe_load((reference / "markers.yaml").read_text())
    assert markers == SceneConfig().markers.to_dict()
    sessions = ds.sessions()
    assert len(sessions) == 1  # both shards share one session id
    s = sessions[0]
    assert s.source == "sim" and s.seed == SEED and s.reps == REPS
    assert s.grid == Grid.parse(GRID)
    assert s.noise == NoiseModel()
    assert SceneConfig.from_dict(s.scene) == SceneConfig()  # the whole scene, as run
    assert s.noise.crate_pivot == "hole" and s.camera is not None and s.camera.width == 640
    assert s.markers is not None and s.markers["ids"] == {"m1": 1, "m2": 2, "m3": 3}
    t = ds.trials()
    assert t.height == 50 and t["key"].n_unique() == 50
    assert t["success"].sum() > 0 and (~t["success"]).sum() > 0


def test_one_trial_holds_forces_ground_truth_phases_outcome(reference: Path) -> None:
    ds = open_dataset(reference)
    row = ds.trials().filter(pl.col("key") == "x=0,phi=10,rep=1").row(0, named=True)
    msgs = list(ds.messages(row["file"], row["trial"]))
    by_topic: dict[str, list[Any]] = {}
    for m in msgs:
        by_topic.setdefault(m.topic, []).append(m)
        assert row["start_ns"] <= m.log_time_ns <= row["end_ns"]
        if m.schema.startswith("piflog."):
            assert not isinstance(m.data, bytes)
            jsonschema.validate(json.loads(m.data.encode()), ch.json_schema(m.schema))
    start = by_topic[ch.TRIAL_START.topic][0].data
    assert start.perturbation.crate.pos_axis in "xyz" and len(start.path) == 4
    phases = [m.data.phase for m in by_topic[ch.PHASE.topic]]
    assert phases == ["approach", "first_linear", "circular", "second_linear"]
    forces = by_topic[ch.CONTACT_FORCE.topic]
    assert 1 <= len(forces) <= 4  # batched: one message per phase, not one per step
    t = np.concatenate([f.data.t_ns for f in forces])
    dt = np.diff(t)
    assert np.all(np.abs(dt - 1e9 / 240) <= 1)  # every physics step
    assert forces[0].data.filter.startswith("moving_average_20ms")
    hole = np.concatenate([f.data.hole_filtered_n for f in forces])
    assert max(hole) == pytest.approx(row["max_hole_force_n"], abs=1e-3)
    tfs = by_topic[ch.WORLD_TF.topic]
    times = np.array([m.log_time_ns for m in tfs])
    assert np.diff(times).max() <= 1e9 / 30 + 1  # ground truth at >= 30 Hz
    frames = {tr.child_frame_id for tr in tfs[1].data.transforms}
    assert frames >= {"bottle", "crate", "hole", "gripper", "marker_m1", "marker_m2", "marker_m3"}
    assert {tr.parent_frame_id for tr in tfs[1].data.transforms} == {"world"}
    outcome = by_topic[ch.OUTCOME.topic][0].data
    assert outcome.success is True and outcome.d in (3, 4, 5)


def slots(folder: Path) -> pl.DataFrame:
    """Each trial's start on the virtual clock, as a slot number from the clock's origin."""
    base = open_dataset(folder).sessions()[0].extra["base_ns"]
    t = open_dataset(folder).trials().sort("key")
    return t.select("key", slot=(pl.col("start_ns") - base) / TRIAL_SLOT_NS)


def test_same_table_with_one_worker(reference: Path, tmp_path: Path) -> None:
    config = SweepConfig.new(Grid.parse(GRID), reps=REPS, seed=SEED)
    run_sweep(config, tmp_path / "one", workers=1)
    assert table(tmp_path / "one").equals(table(reference))
    assert slots(tmp_path / "one").equals(slots(reference))  # start times too
    assert [f.name for f in open_dataset(tmp_path / "one").files] == ["shard-000.mcap"]


def interrupt(out: Path, sig: signal.Signals, *, group: bool, after: int = 6):
    """Start the reference sweep into ``out``, send ``sig`` once ``after`` trials are on disk
    (to the process group, as a terminal's Ctrl-C, or to the command alone); returns the
    finished process and its output."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "piflog.cli.main", "record", "sim", "--grid", GRID,
         "--reps", str(REPS), "--seed", str(SEED), "--workers", "2", "-o", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True,
        # a shell running the tests in the background may ignore SIGINT; a terminal does not
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.1)
        try:
            if open_dataset(out).trials().height >= after:
                break
        except Exception:  # folder or shards not there yet
            continue
    assert proc.poll() is None, "the sweep ended before it could be interrupted"
    if group:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)
    return proc.returncode, stdout, stderr


def test_ctrl_c_closes_every_shard_and_resume_finishes_the_sweep(
    reference: Path, tmp_path: Path
) -> None:
    out = tmp_path / "interrupted"
    t0 = time.time_ns()
    code, stdout, stderr = interrupt(out, signal.SIGINT, group=True)
    assert code == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    kept = open_dataset(out)
    assert kept.warnings == []  # every shard has its summary: nothing torn
    partial = kept.trials().height
    assert 0 < partial < 50
    line = [x for x in stderr.splitlines() if x.startswith("piflog: interrupted")]
    assert line == [
        f"piflog: interrupted: {partial} of 50 trials kept, every shard closed; resume with: "
        f"piflog record sim --resume -o {out}"
    ], stderr
    assert f"{partial}/50 trials" in stdout
    shard_spans(out)  # mcap's own reader reads each shard through its summary
    r = cli("record", "sim", "--resume", "-o", str(out), "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert table(out).equals(table(reference))
    assert slots(out).equals(slots(reference))
    assert_one_timeline(out, t0)  # the resumed shards fill the gaps the interrupted ones left


def test_sigterm_to_the_command_alone_stops_cleanly(tmp_path: Path) -> None:
    out = tmp_path / "terminated"
    code, _, stderr = interrupt(out, signal.SIGTERM, group=False)
    assert code == 143, stderr
    assert "Traceback" not in stderr and "piflog: interrupted: " in stderr
    assert open_dataset(out).warnings == []
    assert len(shard_spans(out)) > 0 and open_dataset(out).trials().height > 0


def test_shard_scheduler_gives_each_shard_one_run_of_slots() -> None:
    config = SweepConfig.new(Grid.parse(GRID), reps=REPS, seed=SEED)
    todo = [s for s in plan_trials(config) if not 10 <= s.index < 14]  # a resume's gap
    scheduler = ShardScheduler(todo, workers=3, batch=2, first_shard=4)
    by_shard: dict[int, list[int]] = {}
    worker = 0
    active = {0, 1, 2}
    while active:  # workers ask in turn; one is three times as fast as the others
        for _ in range(3 if worker == 0 else 1):
            task = scheduler.next_task(worker)
            if task is None:
                active.discard(worker)
                break
            by_shard.setdefault(task.shard, []).extend(s.index for s in task.specs)
        worker = (worker + 1) % 3
    handed = sorted(i for indexes in by_shard.values() for i in indexes)
    assert handed == [s.index for s in todo]  # every trial once
    assert min(by_shard) == 4
    for indexes in by_shard.values():  # one unbroken run of slots per shard, in order
        assert indexes == list(range(indexes[0], indexes[0] + len(indexes)))
    assert len(by_shard) > 3  # the fast worker took over the end of the slow ones' runs


def test_kill_9_and_resume_gives_the_same_table(reference: Path, tmp_path: Path) -> None:
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "piflog.cli.main", "record", "sim", "--grid", GRID,
         "--reps", str(REPS), "--seed", str(SEED), "--workers", "2", "-o", str(out)],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    done = 0
    while time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.2)
        try:
            done = open_dataset(out).trials().height
        except Exception:  # folder or shards not there yet
            continue
        if done >= 6:
            break
    assert proc.poll() is None, "the sweep ended before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)  # the CLI and its workers, as a crash would
    proc.wait()
    ds = open_dataset(out)
    partial = ds.trials().height
    assert 0 < partial < 50
    before = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in out.iterdir()}
    r = cli("record", "sim", "--resume", "-o", str(out), "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert "already done" in r.stdout
    after = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in out.iterdir()}
    assert all(after[name] == digest for name, digest in before.items())  # old shards untouched
    assert len(after) > len(before)  # new shards
    assert table(out).equals(table(reference))


def test_batch_size() -> None:
    config = SweepConfig.new(Grid.paper(), reps=5, seed=1)
    todo = plan_trials(config)
    assert batch_size(config, len(todo), 2) == 8 and len(todo) / 8 >= 2 * 16
    # few trials: smaller batches, so both workers get work
    assert batch_size(config, 20, 2) == 1
    # frames of a batch would wait in memory: one trial a batch
    for framed in (
        SweepConfig.new(Grid.paper(), reps=5, seed=1, image_rate_hz=5.0),
        SweepConfig.new(Grid.paper(), reps=5, seed=1, servo=True),
    ):
        assert batch_size(framed, len(todo), 2) == 1


def test_existing_folder_is_refused(reference: Path) -> None:
    before = {f.name: f.stat().st_mtime_ns for f in reference.iterdir()}
    r = cli("record", "sim", "--grid", "coarse", "-o", str(reference))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "already exists" in r.stderr
    assert {f.name: f.stat().st_mtime_ns for f in reference.iterdir()} == before


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--grid", "x=1:0:1,phi=0"], "grid spec"),
        (["--grid", "banana"], "grid spec"),
        (["--reps", "0"], "--reps"),
        (["--workers", "0"], "--workers"),
        (["--backend", "slurm"], "--backend"),
        (["--blind"], "--servo"),
    ],
)
def test_bad_input_one_line_exit_2(capsys, args: list[str], needle: str, tmp_path: Path) -> None:
    r = cli_here(capsys, "record", "sim", *args, "-o", str(tmp_path / "new"))
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and needle in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "new").exists()


def test_resume_refuses_non_dataset_and_conflicts(capsys, reference: Path, tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "a.mcap").write_bytes(b"not an mcap file at all")
    for folder in ("empty", "junk", "missing"):
        r = cli_here(capsys, "record", "sim", "--resume", "-o", str(tmp_path / folder))
        assert r.returncode == 2 and r.stderr.strip().count("\n") == 0, r.stderr
    r = cli_here(capsys, "record", "sim", "--resume", "-o", str(reference), "--seed", str(SEED + 1))
    assert r.returncode == 2 and "--seed conflicts" in r.stderr
    r = cli_here(capsys, "record", "sim", "--resume", "-o", str(reference), "--grid", "coarse")
    assert r.returncode == 2 and "--grid conflicts" in r.stderr
    r = cli_here(
        capsys,
        "record",
        "sim",
        "--resume",
        "-o",
        str(reference),
        "--seed",
        str(SEED),
        "--reps",
        str(REPS),
    )
    assert r.returncode == 0 and "0 run now" in r.stdout  # agreeing options are fine


def test_markers_file(tmp_path: Path) -> None:
    markers = SceneConfig().markers
    path = markers.write(tmp_path / "markers.yaml")
    data = yaml.safe_load(path.read_text())
    assert data["dictionary"] == "DICT_4X4_50" and hasattr(cv2.aruco, data["dictionary"])
    assert data["ids"] == {"m1": 1, "m2": 2, "m3": 3}
    assert data["size_m"] == 0.05 and data["sizes_m"] == {"m3": 0.06}
    assert MarkerConfig.load(path) == markers


def test_images_show_the_three_markers(tmp_path: Path) -> None:
    out = tmp_path / "img"
    r = cli("record", "sim", "--grid", "x=0,phi=20", "--reps", "1", "--seed", "1", "--images",
            "--fps", "4", "--workers", "1", "-o", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    ds = open_dataset(out)
    session = ds.sessions()[0]
    assert session.camera is not None
    k = session.camera.matrix
    assert k[0, 0] > 0 and session.extra["image_rate_hz"] == 4
    row = ds.trials().row(0, named=True)
    frames = [m for m in ds.messages(row["file"], row["trial"], topics=[ch.CAMERA_IMAGE.topic])]
    assert len(frames) >= 4
    img = cv2.imdecode(np.frombuffer(frames[0].foxglove.data, np.uint8), cv2.IMREAD_COLOR)
    assert img is not None and img.shape == (480, 640, 3)
    detector = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), cv2.aruco.DetectorParameters()
    )
    _, ids, _ = detector.detectMarkers(img)
    assert ids is not None and sorted(ids.ravel().tolist()) == [1, 2, 3]
    calib = list(
        open_dataset(out).messages(row["file"], row["trial"], topics=[ch.CAMERA_CALIBRATION.topic])
    )
    assert calib == [] or calib[0].foxglove.width == 640
    info = session.encode().decode()
    assert "image_rate_hz" in info


def test_servo_before_the_action(tmp_path: Path) -> None:
    out = tmp_path / "servo"
    r = cli("record", "sim", "--grid", "x=0,phi=20", "--reps", "1", "--seed", "4", "--servo",
            "--workers", "1", "-o", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    ds = open_dataset(out)
    assert ds.sessions()[0].extra["servo"] is True
    row = ds.trials().row(0, named=True)
    steps = list(ds.messages(row["file"], row["trial"], topics=[ch.SERVO.topic]))
    frames = list(ds.messages(row["file"], row["trial"], topics=[ch.CAMERA_IMAGE.topic]))
    servo_steps = list(ds.records(row["file"], row["trial"], ServoStepRecord))
    assert servo_steps and servo_steps[-1].converged and len(frames) >= len(steps)
    phases = [p.phase for p in ds.records(row["file"], row["trial"], PhaseRecord)]
    assert phases[-4:] == ["approach", "first_linear", "circular", "second_linear"]
    # not blind: the path is planned in the crate pose measured from M2, so the drawn crate
    # noise is gone and the cell inside the geometric band succeeds
    assert row["success"] is True


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # a server's --save stream has none
def test_live_view_fills_the_maps_while_recording(tmp_path: Path, run_cli) -> None:
    """`record sim --connect URL`: every finished trial redraws the maps in the viewer."""
    from rrd_helpers import column, rerun_server, rrd_chunks

    received = tmp_path / "received.rrd"
    out = tmp_path / "live"
    with rerun_server(received) as url:
        r = run_cli(
            "record", "sim", "--grid", "x=0|3.5,phi=0|5", "--reps", "1", "--seed", "3",
            "--workers", "1", "-o", str(out), "--connect", url,
        )  # fmt: skip
    assert r.returncode == 0, r.stderr
    table = open_dataset(out).trials()
    chunks = rrd_chunks(received)
    assert len(column(chunks, "/live/sweep/success_map", "Image:buffer")) == table.height == 4
    assert len(column(chunks, "/live/sweep/force_map", "Image:buffer")) == 4
    done = column(chunks, "/live/sweep/progress/successes", "Scalars:scalars")
    assert done[-1] == [float(table["success"].sum())]
