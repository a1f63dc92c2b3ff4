"""The operator's labels (piflog/recording/labels.py): latest wins, history kept, recording
untouched; labels from a CSV file."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from recording_samples import SECOND, log_trial, write_recording

from piflog.errors import InputError
from piflog.model import Grid, OutcomeLabel
from piflog.recording import (
    Label,
    Recorder,
    SessionInfo,
    label_trials,
    open_dataset,
    read_labels_csv,
    sidecar_path,
)

ROOT = Path(__file__).resolve().parents[2]


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def recording(tmp_path):
    path = tmp_path / "s.mcap"
    write_recording(path, trials=3, images=1)
    return path


@pytest.fixture
def real_recording(tmp_path):
    """Three real trials (the operator's d recorded as 1, 2, 3)."""
    path = tmp_path / "r.mcap"
    info = SessionInfo(source="real", session_id="real-session")
    with Recorder(path, info) as rec:
        for number, cell in enumerate(Grid.coarse().cells()[:3], start=1):
            with rec.trial(cell, time_ns=number * SECOND) as t:
                log_trial(t, number, images=1)
    return path


def test_relabel_twice_latest_wins_history_kept(real_recording):
    recording = real_recording
    before = digest(recording)
    assert open_dataset(recording).trials()["d"].to_list() == [1, 2, 3]
    written = label_trials(recording, [Label(2, OutcomeLabel.SUCCESS_SMALL_FORCE, "first look")])
    assert written.sidecar == sidecar_path(recording) == recording.with_name("r.labels.mcap")
    assert written.history == 1 and written.damaged_copy is None
    label_trials(recording, [Label(2, OutcomeLabel.FELL, "video shows it fell")])
    assert digest(recording) == before  # the recording is never rewritten

    ds = open_dataset(recording)
    row = ds.trials().row(1, named=True)
    assert (row["d"], row["d_recorded"], row["success"]) == (0, 2, False)
    assert (row["label_d"], row["labels"], row["label_note"]) == (0, 2, "video shows it fell")
    others = ds.trials().filter(ds.trials()["trial"] != 2)
    assert others["labels"].to_list() == [0, 0] and others["d"].to_list() == [1, 3]
    assert others["label_d"].to_list() == [None, None]

    history = ds.labels()
    assert history["trial"].to_list() == [2, 2]
    assert history["d"].to_list() == [4, 0]
    assert history["note"].to_list() == ["first look", "video shows it fell"]
    assert history["labelled_ns"].is_sorted()

    label_trials(recording, [Label(2, OutcomeLabel.SUCCESS_NO_FORCE), Label(3, OutcomeLabel(1))])
    table = open_dataset(recording).trials()
    assert table["d"].to_list() == [1, 5, 1] and table["labels"].to_list() == [0, 3, 1]
    assert table["success"].to_list() == [False, True, False]
    assert digest(recording) == before


def test_a_label_on_a_simulated_trial_keeps_the_simulators_verdict(recording):
    """Issue 13.13: the label is recorded and shown beside the verdict, which stays the sim's
    (and so the analysis, which reads success, uses the simulator's verdict)."""
    label_trials(recording, [Label(1, OutcomeLabel.SUCCESS_NO_FORCE, "looks fine")])
    label_trials(recording, [Label(2, OutcomeLabel.FELL)])
    table = open_dataset(recording).trials()
    assert table["d"].to_list() == [1, 2, 3] == table["d_recorded"].to_list()
    assert table["success"].to_list() == [False, True, True]  # the simulator's
    assert table["label_d"].to_list() == [5, 0, None]
    assert table["labels"].to_list() == [1, 1, 0]
    assert table["label_note"].to_list() == ["looks fine", "", ""]


def test_unknown_trial_writes_nothing(recording):
    with pytest.raises(InputError, match=r"no trial 4 \(the recording has trials 1\.\.3\)"):
        label_trials(recording, [Label(1, OutcomeLabel(2)), Label(4, OutcomeLabel(2))])
    assert not sidecar_path(recording).exists()


def test_labels_from_csv(tmp_path):
    csv = tmp_path / "labels.csv"
    csv.write_text('trial,d,note\n1,5,clean\n3,2,\n\n2,0,"fell, badly"\n')
    assert read_labels_csv(csv) == [
        Label(1, OutcomeLabel(5), "clean"),
        Label(3, OutcomeLabel(2), ""),
        Label(2, OutcomeLabel(0), "fell, badly"),
    ]
    short = tmp_path / "short.csv"
    short.write_text("trial,d\n2,4\n")
    assert read_labels_csv(short) == [Label(2, OutcomeLabel(4))]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("trial,label\n1,2\n", r"bad\.csv: header 'trial,label', expected trial,d\[,note\]"),
        ("", "expected trial,d"),
        ("trial,d\n", r"bad\.csv: no rows below the header trial,d$"),
        ("trial,d\n1,6\n", r"bad\.csv:2: d '6': expected an integer 0\.\.5"),
        ("trial,d\n1,2\n0,2\n", r"bad\.csv:3: trial '0'"),
        ("trial,d\none,2\n", "trial 'one'"),
        ("trial,d\n1,2,extra\n", r"bad\.csv:2: 3 fields, expected 2"),
    ],
)
def test_bad_csv_is_an_input_error(tmp_path, text, message):
    csv = tmp_path / "bad.csv"
    csv.write_text(text)
    with pytest.raises(InputError, match=message):
        read_labels_csv(csv)
