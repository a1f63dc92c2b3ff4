"""Recordings made before piflog wrote its own MCAP files still read unchanged.

``tests/data/recording-v1/`` was written by the code of commit 9859937 (the mcap library's
``Writer`` with piflog's chunk writer beside it): a 6-trial simulated sweep (``piflog record sim
--grid 'x=0|5|10,phi=0|4' --reps 1 --seed 3 --workers 1``) with a labels sidecar of two labels
(``piflog label``), and ``samples.mcap``, 3 trials on every channel with camera frames
(``tests/recording_samples.write_recording``). ``expected.json`` is what that code read from them
(made by running this file: ``python tests/recording/test_recording_v1.py``, then never again).

The same seed must also give the same trial table with the writer of today: the sweep is
recorded again and its table compared with the fixture's, column for column.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from piflog.recording import open_dataset
from piflog.recording.recordfile import open_reader

DATA = Path(__file__).resolve().parents[1] / "data" / "recording-v1"
EXPECTED = DATA / "expected.json"
FILES = ("sim/shard-000.mcap", "samples.mcap")
#: columns that differ between two runs of the same sweep (when and where it ran)
RUN_COLUMNS = {"file", "session", "start_ns", "end_ns"}
SWEEP = ["--grid", "x=0|5|10,phi=0|4", "--reps", "1", "--seed", "3", "--workers", "1"]


def _plain(value: Any) -> Any:
    """A value as JSON keeps it (NaN as a string: JSON has none)."""
    if isinstance(value, float) and math.isnan(value):
        return "nan"
    return value


def trial_rows(folder: Path, name: str) -> list[dict[str, Any]]:
    rows = open_dataset([folder / name]).trials().to_dicts()
    return [{k: _plain(v) for k, v in row.items() if k != "file"} for row in rows]


def observed(folder: Path) -> dict[str, Any]:
    """What the reader reads from the fixture's files: trial tables, labels, and every
    message as stored (topic, log time, sequence, payload digest; by topic, in file order)."""
    out: dict[str, Any] = {}
    for name in FILES:
        ds = open_dataset([folder / name])
        labels = [{k: _plain(v) for k, v in row.items() if k != "file"}
                  for row in ds.labels().to_dicts()]  # fmt: skip
        by_topic: dict[str, list[tuple[int, int, str]]] = {}
        with open_reader(folder / name) as rec:
            assert rec.indexed and not rec.damage
            for m in rec.messages():
                digest = hashlib.sha256(m.data).hexdigest()[:16]
                by_topic.setdefault(m.topic, []).append((m.log_time, m.sequence, digest))
        messages = {
            topic: {
                "count": len(items),
                "digest": hashlib.sha256(json.dumps(sorted(items)).encode()).hexdigest(),
            }
            for topic, items in sorted(by_topic.items())
        }
        out[name] = {
            "trials": trial_rows(folder, name),
            "labels": labels,
            "messages": messages,
            "warnings": [str(w) for w in ds.warnings],
        }
    return out


@pytest.fixture(scope="module")
def expected() -> dict[str, Any]:
    document: dict[str, Any] = json.loads(EXPECTED.read_text())
    return document


def test_the_fixture_is_small() -> None:
    assert sum(p.stat().st_size for p in DATA.rglob("*") if p.is_file()) < 2_000_000


def test_recordings_made_before_read_unchanged(expected: dict[str, Any]) -> None:
    got = observed(DATA)
    for name in FILES:
        assert got[name]["trials"] == expected[name]["trials"], name
        assert got[name]["labels"] == expected[name]["labels"], name
        assert got[name]["messages"] == expected[name]["messages"], name
        # they predate the trial summary: read from their messages, with one warning saying so
        assert expected[name]["warnings"] == [], name
        (warning,) = got[name]["warnings"]
        assert warning == (
            f"{DATA / name}: recorded without a trial summary (made before piflog wrote one): "
            "its trial table is read from the messages (slower)"
        ), name


def test_the_same_seed_gives_the_same_trial_table(tmp_path: Path, expected: dict[str, Any]) -> None:
    out = tmp_path / "sweep"
    subprocess.run(
        [sys.executable, "-m", "piflog.cli.main", "record", "sim", *SWEEP, "-o", str(out)],
        check=True,
        capture_output=True,
    )
    shutil.copy(DATA / "sim" / "shard-000.labels.mcap", out / "shard-000.labels.mcap")
    rows = trial_rows(out, "shard-000.mcap")
    before = expected["sim/shard-000.mcap"]["trials"]
    assert len(rows) == len(before) == 6
    for now, then in zip(rows, before, strict=True):
        assert {k: v for k, v in now.items() if k not in RUN_COLUMNS} == {
            k: v for k, v in then.items() if k not in RUN_COLUMNS
        }


if __name__ == "__main__":  # made once, by the code that wrote the fixture
    EXPECTED.write_text(json.dumps(observed(DATA), indent=1, sort_keys=True) + "\n")
