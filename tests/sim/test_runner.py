"""The run engine with a planner of its own (neither the sweep nor the learner): real pybullet
trials on 2 workers, recorded as shards, a stop mid-run and a resume that gives the planner
exactly the missing trials, its decision records in the rounds file."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import polars as pl

from piflog.model import ActionParams, Grid
from piflog.recording import channels as ch
from piflog.recording import open_dataset
from piflog.recording.messages import LearnRoundRecord
from piflog.sim.pool import StopFlag
from piflog.sim.run_config import Row, SweepConfig
from piflog.sim.runner import Batch, RunStart, Trial, run_planner
from piflog.sim.trial import TRIAL_SLOT_NS

SETS = (ActionParams(0.0, -36.0), ActionParams(5.0, 20.0))
ROUNDS = 3
PER_ROUND = 3  # per set


class RoundsOfEach:
    """Every set PER_ROUND more times a round, ROUNDS rounds; records each round's
    successes so far."""

    record_channel = ch.LEARN_ROUND  # any JSON channel: the runner logs what it is given

    def __init__(self) -> None:
        self.round = 0
        self.told: list[str] = []  # keys in the order told
        self.successes = 0

    def ask(self) -> Batch | None:
        if self.round == ROUNDS:
            return None
        first = self.round * PER_ROUND + 1
        trials = tuple(Trial(p, rep) for p in SETS for rep in range(first, first + PER_ROUND))
        record = round_record(self.round, self.successes)
        self.round += 1
        return Batch(trials, record=record)

    def tell(self, rows: Sequence[Row]) -> None:
        self.told.extend(row["key"] for row in rows)
        self.successes += sum(bool(row["success"]) for row in rows)


def config() -> SweepConfig:
    grid = Grid.parse("x=0|5,phi=-36|20")
    return SweepConfig.new(grid, reps=1, seed=5, session_format="test.rounds/1", notes="test")


def round_record(number: int, successes: int) -> LearnRoundRecord:
    """A decision record (the successes so far in its ``trials``): the runner logs it as given."""
    return LearnRoundRecord(
        round=number, trials=successes, budget=1, leader=None, rivals=(), separation=None,
        chosen=(), stop=None, acquisition="ttts", bound="b", confidence=0.9, epsilon=0.0,
        target=None, seed=0,
    )  # fmt: skip


def rounds_in(folder: Path) -> list[LearnRoundRecord]:
    ds = open_dataset(folder)
    return [
        record
        for f in ds.files
        if f.name.startswith("rounds-")
        for record in ds.records(f, 0, LearnRoundRecord)
    ]


def test_a_planner_runs_records_stops_and_resumes(tmp_path: Path) -> None:
    cfg = config()
    total = ROUNDS * PER_ROUND * len(SETS)
    out = tmp_path / "run"
    stop = StopFlag()
    seen: list[str] = []

    def on_trial(row: Row) -> None:
        seen.append(row["key"])
        if len(seen) == 8:  # mid-run, in the second round
            stop.set()

    first = RoundsOfEach()
    summary = run_planner(first, cfg, out, workers=2, on_trial=on_trial, stop=stop)
    assert not summary.finished and 8 <= summary.ran < total
    ds = open_dataset(out)
    assert ds.warnings == [] and all(f.name.startswith(("shard-", "rounds-")) for f in ds.files)
    kept = ds.trials()
    assert kept.height == summary.ran and sorted(kept["key"]) == sorted(first.told)
    (session,) = ds.sessions()
    assert session.extra["format"] == "test.rounds/1" and session.reps is None

    # the resume: the recorded trials are told, not run; only the missing ones run
    again = RoundsOfEach()
    starts: list[RunStart] = []
    ran: list[str] = []
    resumed = run_planner(
        again, cfg, out, workers=2, resume=True, on_start=starts.append,
        on_trial=lambda row: ran.append(row["key"]),
    )  # fmt: skip
    assert resumed.finished and resumed.recorded == kept.height
    assert starts[0].recorded == kept.height
    every = {t.key for b in range(ROUNDS) for t in _batch(b).trials}
    assert sorted(ran) == sorted(every - set(kept["key"]))  # exactly the missing trials
    assert sorted(again.told) == sorted(every)  # the planner heard of every trial once

    table = open_dataset(out).trials()
    assert table.height == total and table["key"].n_unique() == total
    # trial k the planner asked for has clock slot k, whatever ran when
    order = [t.key for b in range(ROUNDS) for t in _batch(b).trials]
    slots = table.select("key", slot=(pl.col("start_ns") - cfg.base_ns) // TRIAL_SLOT_NS)
    assert dict(slots.iter_rows()) == {key: k for k, key in enumerate(order)}

    # one decision record per round, written once (the resume found the first two on disk)
    records = rounds_in(out)
    assert [r.round for r in records] == list(range(ROUNDS))
    before = {t.key for b in range(ROUNDS - 1) for t in _batch(b).trials}
    assert records[-1].trials == table.filter(pl.col("key").is_in(before))["success"].sum()
    names = sorted(f.name for f in out.iterdir())
    assert [n for n in names if n.startswith("rounds-")] == ["rounds-000.mcap", "rounds-001.mcap"]
    assert len([n for n in names if n.startswith("shard-")]) >= 3  # the resume's shards new


def _batch(number: int) -> Batch:
    planner = RoundsOfEach()
    planner.round = number
    batch = planner.ask()
    assert batch is not None
    return batch
