"""The labels sidecar (piflog/recording/sidecar.py): what it holds as written and read, and
that it is never taken for a recording."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from recording_samples import write_recording

from piflog.model import OutcomeLabel
from piflog.recording import Label, label_trials, open_dataset, sidecar_path
from piflog.recording.messages import LabelRecord
from piflog.recording.recordfile import open_reader
from piflog.recording.sidecar import read_sidecar

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def recording(tmp_path):
    path = tmp_path / "s.mcap"
    write_recording(path, trials=3, images=1)
    return path


def test_sidecar_labels_validate_against_the_label_schema(recording):
    label_trials(recording, [Label(1, OutcomeLabel(3), "ok"), Label(3, OutcomeLabel(0))])
    schema = json.loads((ROOT / "schemas" / "Label.json").read_text())
    labels = read_sidecar(sidecar_path(recording)).labels
    assert len(labels) == 2 and {label.recording for label in labels} == {"s.mcap"}
    with open_reader(sidecar_path(recording)) as rec:
        written = [json.loads(raw.data) for raw in rec.messages()]
    assert len(written) == 2
    for label in written:  # as written, and as read
        jsonschema.validate(label, schema)
    assert [LabelRecord.from_json(w) for w in written] == labels


def test_sidecars_are_not_taken_for_recordings(recording):
    label_trials(recording, [Label(1, OutcomeLabel(4))])
    for given in (recording.parent, str(recording.parent / "*.mcap")):
        ds = open_dataset([given])
        assert [p.name for p in ds.files] == ["s.mcap"]
        assert ds.trials()["label_d"].to_list() == [4, None, None]
