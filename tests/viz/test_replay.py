"""`piflog view`: recordings made with the Recorder, converted, verified with `rerun rrd verify`
and read back with `rerun.chunk.RrdReader`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
from rerun.chunk import RrdReader
from rrd_helpers import column, rerun_server, rrd_chunks, times_ns, verify
from synthetic_trials import (
    BASE_NS,
    GEOMETRY,
    TRIAL_DURATION_NS,
    TRIAL_SPACING_NS,
    frame_jpeg,
    write_recording,
)

from piflog.cli.main import main
from piflog.model import Grid, OutcomeLabel
from piflog.recording.dataset import open_dataset
from piflog.recording.sidecar import Label, add_labels
from piflog.viz.live import LiveSweep
from piflog.viz.replay import select_trials, write_view

GRID = Grid.parse("x=-10:10:10,phi=0|5")  # 6 trials; trials 3 and 6 fail


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_recording(tmp_path_factory.mktemp("rec") / "sweep.mcap", GRID)


def test_view_one_trial_holds_every_part(recording: Path, run_cli) -> None:
    result = run_cli("view", str(recording), "--trial", "3")
    assert result.returncode == 0, result.stderr
    out = recording.with_name("sweep.trial3.view.rrd")  # named after the selection
    assert f"open it with: rerun {out}" in result.stdout
    verify(out)
    chunks = rrd_chunks(out)
    root = "/trials/trial_0003"
    assert {e for e in chunks if e.startswith("/trials/")} == {
        e for e in chunks if e.startswith(root)
    }, "only the selected trial"

    # camera frames: the recorded JPEG bytes, not re-encoded, on both timelines
    image = f"{root}/scene/camera/image"
    blobs = column(chunks, image, "EncodedImage:blob")
    assert len(blobs) == 8
    assert all(bytes(b[0]) == frame_jpeg() for b in blobs)
    assert column(chunks, image, "EncodedImage:media_type")[0] == ["image/jpeg"]
    assert column(chunks, image, "Pinhole:image_from_camera")
    trial_start = BASE_NS + 3 * TRIAL_SPACING_NS
    log_times = times_ns(chunks, image, "log_time")
    assert log_times[0] == trial_start
    trial_times = np.array(times_ns(chunks, image, "trial_time"))
    assert trial_times[0] == 0 and trial_times.max() < TRIAL_DURATION_NS
    assert np.all(np.diff(trial_times) > 0)

    # detections drawn over the frames: a closed outline per marker, labelled with its id
    outlines = column(chunks, f"{image}/detections", "LineStrips2D:strips")
    assert len(outlines) == 8 and len(outlines[0][0]) == 5
    assert column(chunks, f"{image}/detections", "LineStrips2D:labels")[0] == ["marker_m3 (id 3)"]

    # the 3D scene: primitives sized from the session's scene record, moved by /world/tf
    half = column(chunks, f"{root}/scene/crate/body", "Boxes3D:half_sizes")[0][0]
    assert half == pytest.approx([v / 2000 for v in GEOMETRY.crate_size_mm])
    radii = column(chunks, f"{root}/scene/bottle/body", "Cylinders3D:radii")[0]
    assert radii == pytest.approx([0.033, GEOMETRY.bottle_neck_radius_mm / 1000])  # from the record
    assert len(column(chunks, f"{root}/scene/crate/holes", "Cylinders3D:centers")[0]) == 19
    for frame in ("crate", "hole", "bottle", "camera", "marker_m3"):
        assert len(column(chunks, f"{root}/scene/{frame}", "Transform3D:translation")) == 40
    detected = f"{root}/scene/camera/detected/marker_m3"
    assert len(column(chunks, detected, "Transform3D:translation")) == 8
    assert column(chunks, detected, "TransformAxes3D:axis_length")

    # planned path: one strip per phase; executed path: the bottle's positions
    planned = column(chunks, f"{root}/scene/hole/planned_path", "LineStrips3D:labels")[0]
    assert planned == ["approach", "first_linear", "circular", "second_linear"]
    executed = column(chunks, f"{root}/scene/executed_path", "LineStrips3D:strips")[0]
    assert len(executed[0]) == 40

    # forces: four curves of 200 samples and the 150 N limit over the whole trial
    for name in ("hole_raw", "hole_filtered", "crate_raw", "crate_filtered"):
        assert len(column(chunks, f"{root}/force/{name}", "Scalars:scalars")) == 200
    peak = max(v[0] for v in column(chunks, f"{root}/force/hole_filtered", "Scalars:scalars"))
    assert peak == pytest.approx(162.0, rel=0.01)
    assert column(chunks, f"{root}/force/limit", "Scalars:scalars") == [[150.0], [150.0]]
    limit_t = times_ns(chunks, f"{root}/force/limit", "trial_time")
    assert limit_t == [0, TRIAL_DURATION_NS]

    # phases as spans: each phase, then a reset at the end
    states = column(chunks, f"{root}/phase", "StateChange:state")
    assert [s[0] for s in states] == ["approach", "first_linear", "circular", "second_linear", ""]

    # crate displacement from M3 (the analysis's definition): |p| change against the quiet start
    disp = column(chunks, f"{root}/displacement/detections_mm", "Scalars:scalars")
    disp = [v[0] for v in disp]
    assert len(disp) == 8 and max(disp) - min(disp) == pytest.approx(3.5, abs=0.05)
    assert column(chunks, f"{root}/displacement/ground_truth_mm", "Scalars:scalars")

    # outcome text
    text = column(chunks, f"{root}/outcome", "TextDocument:text")[0][0]
    assert "x = 0 mm, φ = 0°" in text and "d = 1" in text and "no labels given" in text

    # Rerun's own wall-clock timelines are off: log_time is the recording's clock
    timelines = {n for batches in chunks.values() for _, b in batches for n in b.schema.names}
    assert "log_tick" not in timelines
    assert RrdReader(out).blueprints(), "the blueprint is in the file"


def test_view_several_trials_side_by_side_and_overlaid(recording: Path, tmp_path: Path) -> None:
    ds = open_dataset(recording)
    failed = select_trials(ds, failed=True)
    assert [s.trial for s in failed] == [3, 6]
    for layout in ("side", "overlay"):
        out = tmp_path / f"failed.{layout}.rrd"
        summaries = write_view(ds, failed, out, layout=layout)
        assert [s.frames for s in summaries] == [8, 8]
        verify(out)
        chunks = rrd_chunks(out)
        assert {e.split("/")[2] for e in chunks if e.startswith("/trials/")} == {
            "trial_0003",
            "trial_0006",
        }
        names = column(chunks, "/trials/trial_0006/force/hole_filtered", "SeriesLines:names")
        assert names == [["trial 6: hole (filtered)"]]
    cell = select_trials(ds, params=GRID.cells()[4])
    assert [s.trial for s in cell] == [5]


def test_view_shows_label_history(recording: Path, tmp_path: Path) -> None:
    rec = tmp_path / "labelled.mcap"
    rec.write_bytes(recording.read_bytes())
    add_labels(rec, [Label(2, OutcomeLabel.FAILURE, "crate slid")])
    add_labels(rec, [Label(2, OutcomeLabel.SUCCESS_BIG_FORCE, "re-checked video")])
    ds = open_dataset(rec)
    out = tmp_path / "labelled.rrd"
    write_view(ds, select_trials(ds, trial=2), out)
    text = column(rrd_chunks(out), "/trials/trial_0002/outcome", "TextDocument:text")[0][0]
    assert text.index("crate slid") < text.index("re-checked video")
    assert "success: d = 4" in text  # a simulated trial keeps its verdict (issue 13.13)
    assert "the simulator's verdict stays the trial's d" in text
    assert "latest label wins" not in text


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--trial", "99"], "--trial 99: no such trial"),
        (["--trial", "x=3.5,phi=5,rep=1"], "--trial x=3.5,phi=5,rep=1: no trial with this key"),
        (["--trial", "1", "--failed"], "choose one of"),
        ([], "holds 6 trials; choose with"),
        (["--all", "-o", "x.mcap"], "would overwrite a recording"),
        (["--all", "--layout", "grid"], "--layout 'grid'"),
    ],
)
def test_view_bad_input_is_one_line_exit_2(
    recording: Path, capsys: pytest.CaptureFixture[str], args: list[str], expected: str
) -> None:
    before = recording.read_bytes()
    assert main(["view", str(recording), *args]) == 2  # in-process: the CLI's own entry point
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("piflog: error:") and expected in lines[0]
    assert recording.read_bytes() == before


def test_view_missing_path(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["view", str(tmp_path / "nope.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_live_sweep_fills_maps(tmp_path: Path) -> None:
    out = tmp_path / "live.rrd"
    grid = Grid.parse("x=-10:10:10,phi=0|5")
    with LiveSweep(grid, spawn=False, save=out) as live:
        live.trial_done(grid.cells()[0], 1, _outcome(True, 20.0))
        live.trial_done(grid.cells()[0], 2, _outcome(False, 180.0))
        live.trial_done(grid.cells()[5], 1, _outcome(True, 5.0))
    verify(out)
    chunks = rrd_chunks(out)
    maps = column(chunks, f"{live.root}/success_map", "Image:buffer")
    assert len(maps) == 3  # one map per finished trial
    counts = [v[0] for v in column(chunks, f"{live.root}/progress/trials", "Scalars:scalars")]
    assert counts == [1.0, 2.0, 3.0]
    assert live.success_rate()[0, 0] == 0.5 and live.success_rate()[1, 2] == 1.0
    assert np.isnan(live.success_rate()[0, 1])


def _outcome(success: bool, force: float):
    from piflog.model import TrialOutcome

    d = OutcomeLabel.SUCCESS_SMALL_FORCE if success else OutcomeLabel.FAILURE
    return TrialOutcome(success=success, d=d, max_hole_force_n=force, max_contact_force_n=force)


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # a server's --save stream has none
def test_live_camera_with_grid_streams_to_a_running_server(tmp_path: Path) -> None:
    """`record real --rerun --connect URL`: frames as given, detections, maps in a second tab."""
    from synthetic_trials import CAMERA

    from piflog.model import Pose
    from piflog.viz.live import LiveCamera

    received = tmp_path / "received.rrd"
    with rerun_server(received) as url:
        jpeg = frame_jpeg()
        corners = [[1.0, 1.0], [9.0, 1.0], [9.0, 9.0], [1.0, 9.0]]
        grid = Grid.parse("x=0,phi=0|5")
        with LiveCamera(CAMERA, grid=grid, spawn=False, connect=url) as camera:
            for i in range(3):
                t = BASE_NS + i * 33_000_000
                camera.frame(jpeg, t, [{"id": 1, "name": "marker_m1", "corners_px": corners}])
                camera.marker_poses({"marker_m1": Pose((0.0, 0.0, 0.5))}, t)
                camera.servo_step({"distance_m": 0.01 / (i + 1), "error_angle_deg": 1.0}, t)
            camera.frame(np.full((4, 6, 3), 7, np.uint8), BASE_NS + 10**8)  # a raw BGR frame
            camera.trial_done(grid.cells()[1], 1, _outcome(True, 12.0))
    chunks = rrd_chunks(received)
    image = f"{camera.root}/camera/image"
    assert [bytes(b[0]) for b in column(chunks, image, "EncodedImage:blob")] == [jpeg] * 3
    assert len(column(chunks, image, "Image:buffer")[0][0]) == 4 * 6 * 3
    expected = [BASE_NS + i * 33_000_000 for i in range(3)] + [BASE_NS + 10**8]
    assert sorted(times_ns(chunks, image, "log_time")) == expected  # chunks in any order
    assert column(chunks, f"{image}/detections", "LineStrips2D:labels")[0] == ["marker_m1 (id 1)"]
    assert len(column(chunks, f"{camera.root}/servo/distance_mm", "Scalars:scalars")) == 3
    assert camera.sweep is not None
    assert column(chunks, f"{camera.sweep.root}/success_map", "Image:buffer")


def test_view_shows_an_incomplete_trial_as_such(tmp_path: Path) -> None:
    """A trial without an outcome (the robot stopped mid-trial) is still replayable."""
    from piflog.model import ActionParams, Pose
    from piflog.recording import Recorder, SessionInfo

    path = tmp_path / "stopped.mcap"
    with (
        Recorder(path, SessionInfo(source="real")) as rec,
        rec.trial(ActionParams(3.5, 5.0), time_ns=BASE_NS) as trial,
    ):
        trial.log_image(frame_jpeg(), time_ns=BASE_NS + 10)
        trial.log_transforms({"bottle": Pose((0, 0, 0.1))}, time_ns=BASE_NS + 20)
        trial.log_phase("servo", index=0, start_ns=BASE_NS, end_ns=BASE_NS + 30)
    ds = open_dataset(path)
    selected = select_trials(ds)  # one trial: shown without a selector
    assert [s.trial for s in selected] == [1] and "incomplete" in selected[0].view.title
    out = tmp_path / "stopped.view.rrd"
    write_view(ds, selected, out)
    verify(out)
    chunks = rrd_chunks(out)
    text = column(chunks, "/trials/trial_0001/outcome", "TextDocument:text")[0][0]
    assert "incomplete (no outcome)" in text
    assert times_ns(chunks, "/trials/trial_0001/phase", "trial_time") == [0, 30]
    # no force was measured: no curves and no limit line
    assert not any(e.startswith("/trials/trial_0001/force") for e in chunks)
    # a session without a scene record still draws the default scene around its poses
    assert column(chunks, "/trials/trial_0001/scene/crate/body", "Boxes3D:half_sizes")


def test_view_real_session_without_ground_truth_is_the_camera_frame(tmp_path: Path) -> None:
    from synthetic_trials import CAMERA

    from piflog.model import ActionParams, Pose, TrialOutcome
    from piflog.recording import Recorder, SessionInfo
    from piflog.recording import channels as ch

    path = tmp_path / "real.mcap"
    with (
        Recorder(path, SessionInfo(source="real", camera=CAMERA)) as rec,
        rec.trial(ActionParams(3.5, 5.0), time_ns=BASE_NS) as trial,
    ):
        trial.log_image(frame_jpeg(), time_ns=BASE_NS + 10)
        trial.log_transforms(
            {"marker_m2": Pose((0.0, 0.0, 0.6))},
            parent="camera",
            channel=ch.MARKER_POSES,
            time_ns=BASE_NS + 10,
        )
        trial.set_outcome(
            TrialOutcome(success=True, d=OutcomeLabel.SUCCESS_NO_FORCE), end_ns=BASE_NS + 100
        )
    ds = open_dataset(path)
    out = tmp_path / "real.rrd"
    write_view(ds, select_trials(ds), out)
    chunks = rrd_chunks(out)
    root = "/trials/trial_0001/scene"
    import rerun as rr

    rdf = rr.ViewCoordinates.RDF.as_arrow_array().to_pylist()
    assert column(chunks, root, "ViewCoordinates:xyz") == [rdf]  # the camera's optical frame
    assert f"{root}/crate/body" not in chunks  # no ground truth: no simulated bodies
    assert column(chunks, f"{root}/camera/image", "Pinhole:image_from_camera")
    assert len(column(chunks, f"{root}/camera/detected/marker_m2", "Transform3D:translation")) == 1


def test_one_trial_of_many_reads_only_its_chunks(tmp_path: Path) -> None:
    """The replay's read of a trial (its time window, REPLAY_TOPICS) fetches a few chunks of a
    file of many (tests/bench/bench_view.py measures it on 2925 trials)."""
    from piflog.recording.mcap.reader import ReadStats
    from piflog.recording.recordfile import open_reader
    from piflog.viz.trial_data import REPLAY_TOPICS, read_trial

    path = write_recording(tmp_path / "many.mcap", Grid.parse("x=-30:30:5,phi=0|4|8"), frames=2)
    ds = open_dataset(path)
    data = read_trial(ds, str(path), 20)
    assert data.start.trial == 20 and len(data.image_blobs) == 2
    assert data.outcome is not None
    stats = ReadStats()
    with open_reader(path) as rec:
        summary = rec.summary
        assert summary is not None
        start, end = data.start.start_ns, data.outcome.end_ns + 1
        got = list(
            rec.messages(
                REPLAY_TOPICS,
                start_ns=start,
                end_ns=end,
                log_time_order=True,
                stats=stats,
            )
        )
    assert {raw.sequence for raw in got} == {20}
    assert len(summary.chunk_indexes) > 100 and stats.chunks <= 4


def test_view_set_not_tested_lists_the_nearest_sets(
    recording: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["view", str(recording), "--set", "x=3.5,phi=5"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"piflog: error: --set x=3.5,phi=5: no trial with these parameters in {recording}; "
        "nearest tested: x=0,phi=5; x=0,phi=0; x=10,phi=5"
    )


def test_views_are_named_after_their_selection_and_never_replace_another(
    recording: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rec = tmp_path / "sweep.mcap"
    rec.write_bytes(recording.read_bytes())
    assert main(["view", str(rec), "--failed"]) == 0
    assert main(["view", str(rec), "--set", "x=0,phi=5"]) == 0
    assert main(["view", str(rec), "--set", "x=-10,phi=0"]) == 0
    failed, cell = tmp_path / "sweep.failed.view.rrd", tmp_path / "sweep.x0_phi5.view.rrd"
    assert failed.exists() and cell.exists() and (tmp_path / "sweep.x-10_phi0.view.rrd").exists()
    assert {e.split("/")[2] for e in rrd_chunks(failed) if e.startswith("/trials/")} == {
        "trial_0003",
        "trial_0006",
    }
    before = failed.read_bytes()
    capsys.readouterr()
    assert main(["view", str(rec), "--set", "x=0,phi=5", "-o", str(failed)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"piflog: error: {failed}: holds the view of failed trials; a view of set x=0,phi=5 "
        "does not replace it (give another --output, or remove it)"
    ]
    assert failed.read_bytes() == before
    other = tmp_path / "notes.rrd"
    other.write_bytes(b"not a view")
    assert main(["view", str(rec), "--failed", "-o", str(other)]) == 2
    assert "is not a piflog view" in capsys.readouterr().err and other.read_bytes() == b"not a view"
    assert main(["view", str(rec), "--failed"]) == 0  # the same selection is replaced
    verify(failed)


def test_view_trial_by_key(recording: Path, tmp_path: Path) -> None:
    ds = open_dataset(recording)
    row = ds.trials().filter(pl.col("trial") == 5).row(0, named=True)
    out = tmp_path / "k.rrd"
    assert main(["view", str(recording), "--trial", row["key"], "-o", str(out)]) == 0
    assert {e.split("/")[2] for e in rrd_chunks(out) if e.startswith("/trials/")} == {"trial_0005"}
    assert main(["view", str(recording), "--trial", "x=9,phi=9,rep=1", "-o", str(out)]) == 2


def test_spawn_without_a_display_says_so_and_writes_nothing(recording: Path, run_cli) -> None:
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    r = subprocess.run(
        [sys.executable, "-m", "piflog.cli.main", "view", str(recording), "--trial", "2",
         "--spawn"],
        capture_output=True, text=True, env=env, cwd=Path(__file__).resolve().parents[2],
    )  # fmt: skip
    assert r.returncode == 2 and "opened" not in r.stdout
    assert r.stderr.strip().startswith("piflog: error: --spawn: no display")
    assert not recording.with_name("sweep.trial2.view.rrd").exists()


def test_spawn_reports_a_viewer_that_cannot_start(
    recording: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A display is named but none answers: the real viewer binary ends at once, and the error
    says so instead of claiming success."""
    from piflog.cli.common import spawn_viewer
    from piflog.errors import InputError

    out = tmp_path / "s.rrd"
    ds = open_dataset(recording)
    write_view(ds, select_trials(ds, trial=1), out)
    monkeypatch.setenv("DISPLAY", ":97")
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(InputError, match="the Rerun viewer could not start") as err:
        spawn_viewer(out)
    assert str(out) in str(err.value) and "\n" not in str(err.value)


def test_view_real_trial_shows_its_measured_wrench_with_the_limit(tmp_path: Path) -> None:
    """A real trial recorded with a wrench (as record real writes it): |F| raw and filtered
    and the force's components beside the 150 N line; the card gives the suggested d."""
    from synthetic_trials import CAMERA

    from piflog.model import ActionParams, TrialOutcome
    from piflog.recording import Recorder, SessionInfo
    from piflog.sessions.wrench.record import WrenchSeries, record_wrench, suggest_label

    path = tmp_path / "real.mcap"
    n = 400  # 0.8 s at 500 Hz, a 40 N press in the middle
    t = BASE_NS + 1000 + np.arange(n) * 2_000_000
    fz = np.where((np.arange(n) > 150) & (np.arange(n) < 250), 40.0, 0.3)
    series = WrenchSeries(t, np.stack([0 * fz, 0 * fz, fz], 1), np.zeros((n, 3)))
    with (
        Recorder(path, SessionInfo(source="real", camera=CAMERA)) as rec,
        rec.trial(ActionParams(3.5, 5.0), time_ns=BASE_NS) as trial,
    ):
        trial.log_image(frame_jpeg(), time_ns=BASE_NS + 10)
        summary = record_wrench(trial, series, frame_id="base", rate_hz=500)
        trial.set_outcome(
            TrialOutcome(
                success=None,
                d=None,
                max_contact_force_n=summary.peak_n,
                d_suggested=suggest_label(summary.peak_n),
            ),
            end_ns=int(t[-1]) + 1000,
        )
    ds = open_dataset(path)
    out = tmp_path / "real.rrd"
    write_view(ds, select_trials(ds), out)
    verify(out)
    chunks = rrd_chunks(out)
    force = "/trials/trial_0001/force"
    filtered = [v[0] for v in column(chunks, f"{force}/measured_filtered", "Scalars:scalars")]
    raw = [v[0] for v in column(chunks, f"{force}/measured_raw", "Scalars:scalars")]
    assert len(filtered) == len(raw) == n and max(filtered) == pytest.approx(40.0)
    assert max(v[0] for v in column(chunks, f"{force}/fz", "Scalars:scalars")) == 40.0
    assert times_ns(chunks, f"{force}/fz", "log_time") == t.tolist()
    assert column(chunks, f"{force}/limit", "Scalars:scalars") == [[150.0], [150.0]]
    names = column(chunks, f"{force}/fz", "SeriesLines:names")
    assert names == [["Fz (base)"]]
    text = column(chunks, "/trials/trial_0001/outcome", "TextDocument:text")[0][0]
    assert "| suggested d (from the peak force) | 2 |" in text
    assert "| max contact force | 40.0 N" in text
