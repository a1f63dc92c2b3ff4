"""Crate displacement from marker M3 on real MCAP files made with the Recorder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from synthetic_sweep import (
    SMALL_MM,
    SPIKE_DEG,
    SPIKE_MM,
    write_real_session,
    write_sim_sweep,
)

from piflog.analysis.displacement import peaks_table, read_series, set_distribution
from piflog.displacement import DETECTIONS, GROUND_TRUTH, series_from_poses, trial_peaks
from piflog.model import Grid
from piflog.recording import open_dataset


def test_translation_is_the_change_of_the_position_vector_length() -> None:
    t = np.array([0, 1, 2, 3]) * 10**8
    # |p| = 0.5, 0.5, 0.505, 0.5 m; the first two samples are the quiet start
    pos = np.array([[0.3, 0.4, 0.0], [0.0, 0.0, 0.5], [0.303, 0.404, 0.0], [0.0, 0.5, 0.0]])
    half = np.radians([0.0, 0.0, 10.0, 90.0]) / 2
    quat = np.stack([np.zeros(4), np.zeros(4), np.sin(half), np.cos(half)], axis=1)
    quat[1] *= -1  # the same rotation, other sign: must not count as a turn
    s = series_from_poses("f", 1, GROUND_TRUTH, t, pos, quat)
    np.testing.assert_allclose(s.translation_mm, [0.0, 0.0, 5.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(s.rotation_deg, [0.0, 0.0, 10.0, 90.0], atol=1e-6)
    np.testing.assert_allclose(s.t_s, [0.0, 0.1, 0.2, 0.3])


def test_sim_ground_truth_and_real_detections(tmp_path: Path) -> None:
    sim = tmp_path / "sim.mcap"
    real = tmp_path / "real.mcap"
    write_sim_sweep(sim, Grid.parse("x=0|5,phi=4|6"), reps=2, poses_per_trial=31)
    write_real_session(real, [(3.5, 5.0, 5), (10.0, -30.0, 1)], reps=3)
    ds = open_dataset([sim, real])
    table = ds.trials()
    series = read_series(ds, table)
    assert len(series) == table.height == 8 + 6
    by_source = {s.source for s in series if s.file == str(sim.resolve())}
    assert by_source == {GROUND_TRUTH}
    assert {s.source for s in series if s.file == str(real.resolve())} == {DETECTIONS}

    peaks = peaks_table(series, table)
    assert peaks.height == 14
    success = {(f, t): ok for f, t, ok in table.select("file", "trial", "success").rows()}
    for row in peaks.iter_rows(named=True):
        failed = not success[(row["file"], row["trial"])]
        expected_mm = SPIKE_MM if failed else SMALL_MM
        tol = 0.05 if row["marker_source"] == GROUND_TRUTH else 1.0  # 0.2 mm tracking noise
        assert row["peak_mm"] == pytest.approx(expected_mm, abs=tol)
        if row["marker_source"] == DETECTIONS:
            assert row["floor_mm"] >= 1.0 and row["floor_deg"] >= 1.0  # mm-precise tracking
        if failed:
            assert row["peak_deg"] == pytest.approx(SPIKE_DEG, abs=0.05)
            assert row["spikes_mm"] == 1 and row["spikes_deg"] == 1
            assert 0.5 < row["t_peak_mm_s"] < 0.65  # 60 % of the ~1 s pose span
    good = peaks.filter((peaks["x_mm"] == 3.5) & (peaks["marker_source"] == DETECTIONS))
    assert (good["spikes_mm"] == 0).all() and (good["peak_deg"] < 1.0).all()

    sets = set_distribution(peaks)
    assert sets.height == 4 + 2
    bad = sets.filter((sets["x_mm"] == 10.0) & (sets["phi_deg"] == -30.0)).row(0, named=True)
    assert bad["trials"] == 3 and bad["peak_mm_median"] > 3.0 and bad["spike_share"] == 1.0


def test_a_trial_without_marker_poses_has_no_series(tmp_path: Path) -> None:
    path = tmp_path / "sim.mcap"
    write_sim_sweep(path, Grid.parse("x=0,phi=0"), reps=2, poses_per_trial=0)
    ds = open_dataset(path)
    assert read_series(ds, ds.trials()) == []


def test_noise_floor_from_the_quiet_part() -> None:
    rng = np.random.default_rng(0)
    n = 200
    t = np.arange(n) * 10**7
    noise = rng.normal(0, 0.0002, n)  # 0.2 mm
    pos = np.array([0.5, 0.0, 0.0]) + np.outer(noise, [1.0, 0.0, 0.0])
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    s = series_from_poses("f", 1, GROUND_TRUTH, t, pos, quat)
    pk = trial_peaks(s)
    # 4 x the robust std of the quiet part: about 4 x 0.2 mm
    assert 0.5 < pk.floor_mm < 1.1
    assert pk.floor_deg == pytest.approx(0.1)  # the ground-truth minimum


def test_m3_poses_read_the_same_from_piflog_bytes_and_from_any_protobuf_writer() -> None:
    """The fast path takes piflog's own layout; a message laid out by protobuf itself (zero
    fields left out, another field order) falls back to parsing and gives the same pose."""
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms

    from piflog.model import Pose
    from piflog.recording.wire import frame_transforms_bytes, written_pose

    pose = Pose((0.25, -0.125, 0.0), (0.0, 0.0, 0.6, 0.8))
    ours = frame_transforms_bytes("world", {"crate": pose, "marker_m3": pose}, 10**9)
    assert written_pose(ours, "marker_m3") == (0.25, -0.125, 0.0, 0.0, 0.0, 0.6, 0.8)
    theirs = FrameTransforms()
    theirs.ParseFromString(ours)
    other = theirs.SerializeToString()  # protobuf leaves the zero z and qx, qy out
    assert other != ours and written_pose(other, "marker_m3") is None
    # a file holding both layouts reads the same poses from each
    import tempfile

    from piflog.model import ActionParams
    from piflog.recording import Recorder, SessionInfo
    from piflog.recording import channels as ch

    path = Path(tempfile.mkdtemp()) / "layouts.mcap"
    with (
        Recorder(path, SessionInfo(source="sim")) as rec,
        rec.trial(ActionParams(0, 0), time_ns=10**9) as trial,
    ):
        rec.log(ch.WORLD_TF, ours, time_ns=10**9, trial=trial.number)
        rec.log(ch.WORLD_TF, other, time_ns=10**9 + 1, trial=trial.number)
    from piflog.analysis.displacement import _read_file_poses

    rows = _read_file_poses(path, {1})[1]["ground_truth"]
    assert [r[1:] for r in rows] == [(0.25, -0.125, 0.0, 0.0, 0.0, 0.6, 0.8)] * 2
