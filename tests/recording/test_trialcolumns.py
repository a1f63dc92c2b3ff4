"""The trial summary's columns without polars: a round trip with nulls, a decode of a few
columns only, and ``piflog info`` on closed recordings loading neither polars nor the reader
(its start is most of its one-second budget, issue 29)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zstandard
from recording_samples import write_recording

from piflog.recording import trialcolumns, trialsummary
from piflog.recording.mcap.damage import SchemaDecodeFailed


def summary_rows() -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for trial in (1, 2, 3):
        row: dict[str, Any] = {}
        for name, kind in trialcolumns.SUMMARY_COLUMNS.items():
            row[name] = {"text": f"{name}-{trial}", "float": trial / 4, "int": trial * 10,
                         "bool": trial % 2 == 1}[kind]  # fmt: skip
        rows.append(row)
    rows[1].update(success=None, d=None, reason=None, m3_peak_mm=None)  # an incomplete trial
    return rows


def test_columns_round_trip_with_their_nulls() -> None:
    rows = summary_rows()
    columns = trialcolumns.decode(trialcolumns.encode(trialcolumns.SummaryColumns.of(rows)))
    assert list(columns) == list(trialcolumns.SUMMARY_COLUMNS)
    success, d = columns["success"], columns["d"]
    assert success.nulls is not None and success.nulls.tolist() == [False, True, False]
    assert (
        d.kind == "int"
        and isinstance(d.values, np.ndarray)
        and d.values[[0, 2]].tolist() == [10, 30]
    )
    assert columns["reason"].values == ["reason-1", None, "reason-3"]
    assert columns["x_mm"].nulls is None  # no null: no mask stored
    assert trialsummary.frame(columns).to_dicts() == rows


def test_a_few_columns_are_decoded_alone_and_a_foreign_layout_is_damage() -> None:
    data = trialcolumns.encode(trialcolumns.SummaryColumns.of(summary_rows()))
    few = trialcolumns.decode(data, names=("complete", "key"))
    assert list(few) == ["key", "complete"]  # in the summary's order
    assert few["key"].values == ["key-1", "key-2", "key-3"]
    line, _, body = zstandard.ZstdDecompressor().decompress(data).partition(b"\n")

    def relaid(header: dict[str, Any]) -> bytes:  # the same columns under another header
        return zstandard.ZstdCompressor().compress(json.dumps(header).encode() + b"\n" + body)

    assert trialcolumns.decode(relaid(json.loads(line)), names=("key",))["key"] == few["key"]
    wider, later = json.loads(line), json.loads(line)
    wider["columns"][3]["layout"] = "<f4"
    later["format"] = "piflog.trial_summary/2"  # a later layout may keep every column's name
    for foreign in (wider, later):
        with pytest.raises(SchemaDecodeFailed, match="not piflog's columns"):
            trialcolumns.decode(relaid(foreign), names=("key",))


_INFO = """
import sys
from piflog.cli.main import main
code = main(["info", *sys.argv[1:]])
heavy = [m for m in ("google.protobuf", "piflog.recording.dataset", "polars") if m in sys.modules]
print(code, " ".join(heavy) or "-")
"""


def test_info_on_closed_recordings_loads_no_polars(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_recording(a, trials=3, images=1)
    write_recording(b, trials=2, images=1, first=3)
    run = subprocess.run([sys.executable, "-c", _INFO, str(tmp_path)], capture_output=True,
                         text=True, check=True, env={"CI": "1", "PATH": ""})  # fmt: skip
    *shown, last = run.stdout.strip().splitlines()
    assert last == "0 -", run.stdout + run.stderr
    assert any("trials: 3 complete, 0 incomplete" in line for line in shown)
    # a file whose trial summary is damaged needs the reader, and the command still sums it up
    old = tmp_path / "damaged"
    old.mkdir()
    write_recording(old / "c.mcap", trials=2, images=1)
    data = bytearray((old / "c.mcap").read_bytes())
    at = data.find(trialcolumns.ATTACHMENT.encode())
    data[at : at + 5] = b"other"  # the attachment's name no longer its index's
    (old / "c.mcap").write_bytes(bytes(data))
    run = subprocess.run([sys.executable, "-c", _INFO, str(old)], capture_output=True,
                         text=True, check=True, env={"CI": "1", "PATH": ""})  # fmt: skip
    assert run.stdout.strip().splitlines()[-1].startswith("0 "), run.stdout
    assert "polars" in run.stdout.strip().splitlines()[-1]
