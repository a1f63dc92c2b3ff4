"""One file's trials (piflog/recording/index.py): the error for a trial a recording does not
hold names the trials it does, gaps and all."""

from __future__ import annotations

from pathlib import Path

import pytest
from recording_samples import write_recording

from piflog.errors import InputError
from piflog.recording import open_dataset
from piflog.recording.index import no_trial, read_index


def test_the_missing_trial_s_message_names_the_runs_the_recording_holds() -> None:
    def text(known: list[int]) -> str:
        return str(no_trial("r.mcap", 9, known))

    assert text([1, 2, 3]) == "r.mcap: no trial 9 (the recording has trials 1..3)"
    assert text([1, 2, 4]) == "r.mcap: no trial 9 (the recording has trials 1..2, 4)"
    assert text([5]) == "r.mcap: no trial 9 (the recording has trial 5)"
    assert text([]) == "r.mcap: no trial 9 (the recording has no readable trial)"
    many = text(list(range(1, 40, 2)))  # 20 runs of one: the first six, and how many
    assert many.endswith("has trials 1, 3, 5, 7, 9, 11, ... (20 runs))")


def test_a_trial_lost_to_damage_is_not_said_to_be_held(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    write_recording(path, trials=4)
    offset = read_index(path).start_offsets[3]
    data = bytearray(path.read_bytes())
    data[offset + 60] ^= 0xFF  # inside trial 3's table chunk
    path.write_bytes(bytes(data))
    ds = open_dataset(path, summaries=False)
    assert ds.trials()["trial"].to_list() == [1, 2, 4]
    with pytest.raises(InputError, match=r"no trial 3 \(the recording has trials 1\.\.2, 4\)"):
        ds.trial_index(path, 3)
