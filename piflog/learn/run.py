"""`piflog learn` as a library call: the incremental learner driving the simulator's workers.

::

    session = LearnSession.new(Grid.paper(), seed=1)
    summary = run_learning(session, "recordings/learn-1", workers=2)
    summary.result                       # what DIR/learn.json holds

The learner (:mod:`piflog.learn.learner`) decides each round from (seed, round) and the
outcomes of the earlier rounds; this module runs each round's trials on the sweep's workers
(:mod:`piflog.sim.pool`, or Ray actors) and records everything in the ordinary format:

- ``DIR/shard-NNN.mcap``: the trials, one shard per worker (and more per resume), as a sweep
  records them: trial k of the run (rounds in order, each round's requests in order) has the
  clock slot ``base + k * 10 s`` and the seed ``trial_seed(seed, cell, rep)``; the session
  record marks a learning session (``extra.format = piflog.learn/1``, the settings under
  ``extra.learn``).
- ``DIR/rounds-NNN.mcap``: this process's own file of the same session, one message per round
  on ``/piflog/learn/round`` (schema ``LearnRound``), each flushed to disk when decided.
- ``DIR/learn.json``: :meth:`~piflog.learn.learner.Learner.result` once the learner stopped.

``piflog analyze DIR`` and ``piflog view DIR`` read the folder as any other: the rounds file
holds no trial. The same seed gives the same trial table whatever the worker count. A resume
(after a kill -9 or a Ctrl-C) rebuilds the learner from the recorded trials
(:meth:`~piflog.learn.learner.Learner.replay`), runs the interrupted round's missing trials
and goes on: the decisions an uninterrupted run would have made.

Layer: above sim and analysis (it drives the simulator; its learner is built on analysis).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import time
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import polars as pl

from piflog.errors import InputError
from piflog.learn.learner import LearnConfig, Learner, Round, TrialObservation, TrialRequest
from piflog.model import ActionParams, Grid
from piflog.recording import Recorder, open_dataset
from piflog.recording import channels as ch
from piflog.recording.session import encode_json
from piflog.scene import SceneConfig
from piflog.sim.pool import StopFlag, catch_stop_signals
from piflog.sim.sweep import (
    LEARN_FORMAT,
    ShardTask,
    SweepConfig,
    check_new_out_dir,
    clock_origin,
    existing_shards,
    serve_workers,
    trial_perturbation,
    trial_spec,
)
from piflog.sim.trial import TRIAL_SLOT_NS, TrialSpec

ROUNDS_PATTERN = re.compile(r"^rounds-(\d+)\.mcap$")
RESULT_FILE = "learn.json"


@dataclass(frozen=True)
class LearnSession:
    """Everything that decides a learning run (stored in its session record)."""

    grid: Grid
    seed: int
    config: LearnConfig = field(default_factory=LearnConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    session_id: str = field(default_factory=lambda: uuid.uuid4().hex)
    base_ns: int = 0  # the virtual clock's origin (new: the run's last slot ends now)

    @classmethod
    def new(cls, grid: Grid, *, seed: int, **kw: Any) -> LearnSession:
        session = cls(grid=grid, seed=seed, **kw)
        return replace(session, base_ns=clock_origin(session.config.budget))

    def sweep_config(self) -> SweepConfig:
        """The workers' config: a sweep's, its session record marked as a learning run."""
        return SweepConfig(
            grid=self.grid,
            reps=1,  # unused: a learning run's trials come round by round
            seed=self.seed,
            scene=self.scene,
            session_id=self.session_id,
            base_ns=self.base_ns,
            learn={"config": self.config.to_dict()},
        )

    @classmethod
    def from_session(cls, record: dict[str, Any]) -> LearnSession:
        """The session a learning run's record describes (for a resume)."""
        extra = record.get("extra") or {}
        if extra.get("format") != LEARN_FORMAT:
            raise InputError("recording is not a piflog learning session")
        return cls(
            grid=Grid.from_dict(record["grid"]),
            seed=int(record["seed"]),
            config=LearnConfig.from_dict(extra["learn"]["config"]),
            scene=SceneConfig.from_dict(record.get("scene"), where="the recorded scene"),
            session_id=str(record["session_id"]),
            base_ns=int(extra["base_ns"]),
        )


@dataclass(frozen=True)
class LearnSummary:
    out_dir: Path
    result: dict[str, Any]  # learn.json's content (``stopped`` None: interrupted)
    ran: int  # trials run now
    already_done: int  # trials recorded before (a resume)
    elapsed_s: float
    workers: int
    stopped_by: Any = None  # the signal that interrupted the run, if one did

    @property
    def finished(self) -> bool:
        return self.result.get("stopped") is not None


def resume_session(out_dir: str | Path, **requested: Any) -> LearnSession:
    """The learning session recorded in ``out_dir``. ``requested`` values that are not None
    (grid as a Grid, seed, and the LearnConfig fields budget, target, confidence; scene as a
    SceneConfig) must agree with it: a resume makes the decisions the recorded run would."""
    folder = Path(out_dir)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such learning folder to resume")
    sessions = open_dataset(folder).sessions()
    if len(sessions) != 1:
        raise InputError(f"{folder}: holds {len(sessions)} sessions, expected one learning run")
    session = LearnSession.from_session(sessions[0])
    stored: dict[str, Any] = {
        "grid": session.grid,
        "seed": session.seed,
        "scene": session.scene,
        **{k: getattr(session.config, k) for k in ("budget", "target", "confidence")},
    }
    for name, value in requested.items():
        if value is not None and value != stored[name]:
            shown = "another " + name if name in ("grid", "scene") else repr(stored[name])
            raise ResumeMismatchError(name, f"{folder} was recorded with {shown}")
    return session


class ResumeMismatchError(InputError):
    """A setting given to a resume differs from the recorded run's."""

    def __init__(self, name: str, detail: str) -> None:
        self.name = name
        super().__init__(f"{name} differs from the recorded run: {detail}")


def _observation(row: dict[str, Any], config: SweepConfig) -> TrialObservation:
    """A trial-table row (recorded, or fresh from a worker) as the learner's observation,
    with the perturbation its noise seed drew (the control variate's input)."""
    force = row.get("max_contact_force_n")
    return TrialObservation(
        ActionParams(float(row["x_mm"]), float(row["phi_deg"])),
        int(row["rep"]),
        bool(row["success"]),
        None if force is None else float(force),
        trial_perturbation(config, int(row["seed"])),
    )


def _recorded(folder: Path, session: LearnSession) -> tuple[list[TrialObservation], set[int]]:
    """The complete trials of the session in ``folder`` and the rounds already recorded."""
    dataset = open_dataset(folder)
    table = dataset.trials()
    table = table.filter(pl.col("session") == session.session_id)
    config = session.sweep_config()
    observations = [_observation(r, config) for r in table.iter_rows(named=True)]
    rounds: set[int] = set()
    for f in dataset.files:
        if ROUNDS_PATTERN.match(f.name):
            for msg in dataset.messages(f, 0, [ch.LEARN_ROUND.topic]):
                rounds.add(int(msg.data["round"]))
    return observations, rounds


def _next_number(folder: Path, pattern: re.Pattern[str]) -> int:
    found = [int(m.group(1)) for f in folder.iterdir() if (m := pattern.match(f.name))]
    return max(found) + 1 if found else 0


class _Driver:
    """Hands a round's trials to the workers, feeds the results to the learner, decides and
    records the next round when one is complete."""

    def __init__(
        self,
        session: LearnSession,
        learner: Learner,
        rounds_file: Callable[[], Recorder],
        recorded_rounds: set[int],
        workers: int,
        first_shard: int,
        on_trial: Callable[[dict[str, Any]], None] | None,
        on_round: Callable[[Round, Learner], None] | None,
    ) -> None:
        self.session = session
        self.config = session.sweep_config()
        self.learner = learner
        self.rounds_file = rounds_file
        self.recorded_rounds = recorded_rounds
        self.workers = workers
        self.first_shard = first_shard
        self.on_trial = on_trial
        self.on_round = on_round
        self.queue: deque[TrialSpec] = deque()
        self.batch = 1
        self.ran = 0
        self.slots: dict[tuple[float, float, int], int] = {}
        for record in learner.records:  # the replayed rounds: their trials' clock slots
            self._assign_slots(record)

    def _assign_slots(self, record: dict[str, Any]) -> None:
        for chosen in record["chosen"]:
            key = (chosen["x_mm"], chosen["phi_deg"], chosen["rep"])
            self.slots.setdefault(key, len(self.slots))

    def _spec(self, request: TrialRequest) -> TrialSpec:
        p = request.params
        index = self.slots[(p.x_mm, p.phi_deg, request.rep)]
        return trial_spec(self.config, p, request.rep, index)

    def start(self) -> None:
        """Record the replayed rounds not yet on disk, then queue what is to run."""
        for record in self.learner.records:
            if record["round"] not in self.recorded_rounds:
                self._write_record(record)
        self._advance()

    def _write_record(self, record: dict[str, Any]) -> None:
        first = min(
            (self.slots[(c["x_mm"], c["phi_deg"], c["rep"])] for c in record["chosen"]),
            default=record["trials"],
        )
        time_ns = self.session.base_ns + first * TRIAL_SLOT_NS
        rounds_file = self.rounds_file()
        rounds_file.log(ch.LEARN_ROUND, encode_json(record), time_ns=time_ns)
        rounds_file.sync()  # the decision is on disk before its trials run
        self.recorded_rounds.add(int(record["round"]))

    def _advance(self) -> None:
        """Queue the pending round's missing trials, deciding new rounds as needed."""
        while True:
            plan = self.learner.propose()
            if plan.number not in self.recorded_rounds:
                self._assign_slots(plan.record)
                self._write_record(plan.record)
            if not plan.requests:  # stopped
                if self.on_round is not None:
                    self.on_round(plan, self.learner)
                return
            missing = self.learner.missing()
            if missing:
                self.queue.extend(self._spec(r) for r in missing)
                self.batch = max(1, min(8, len(missing) // (2 * self.workers)))
                return
            self.learner.update([])  # pragma: no cover - a round never starts complete

    def next_task(self, worker: int) -> ShardTask | None:
        if not self.queue:
            return None
        specs = [self.queue.popleft() for _ in range(min(self.batch, len(self.queue)))]
        return ShardTask(self.first_shard + worker, specs)

    def on_result(self, _worker: int, rows: list[dict[str, Any]]) -> None:
        plan = self.learner.pending
        for row in rows:
            self.learner.update([_observation(row, self.config)])
            self.ran += 1
            if self.on_trial is not None:
                self.on_trial(row)
        if self.learner.pending is None and plan is not None:  # the round is complete
            if self.on_round is not None:
                self.on_round(plan, self.learner)
            self._advance()


def run_learning(
    session: LearnSession,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    resume: bool = False,
    backend: str = "local",
    on_start: Callable[[Learner], None] | None = None,
    on_trial: Callable[[dict[str, Any]], None] | None = None,
    on_round: Callable[[Round, Learner], None] | None = None,
    stop: StopFlag | None = None,
) -> LearnSummary:
    """Run (or resume) a learning session into ``out_dir``. ``on_start(learner)`` once
    before the first trial (a resumed learner holds the recorded trials); ``on_trial(row)``
    after each trial; ``on_round(round, learner)`` once a round's trials are all in (and for
    the final, empty round). SIGINT and SIGTERM stop cleanly (shards and the rounds file
    closed; ``stopped_by`` names the signal); a caller that handles the signals passes its own
    ``stop``."""
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    if n_workers < 1:
        raise InputError(f"workers {workers}: expected an integer >= 1")
    if backend not in ("local", "ray"):
        raise InputError(f"backend {backend!r}: expected 'local' or 'ray'")
    folder = Path(out_dir)
    flag = stop if stop is not None else StopFlag()
    t0 = time.perf_counter()
    with catch_stop_signals(flag) if stop is None else contextlib.nullcontext(flag):
        observations: list[TrialObservation] = []
        recorded_rounds: set[int] = set()
        if resume:
            observations, recorded_rounds = _recorded(folder, session)
        else:
            check_new_out_dir(folder)
            folder.mkdir()
            session.scene.markers.write(folder / "markers.yaml")
        learner = Learner.replay(
            session.grid, observations, seed=session.seed, config=session.config
        )
        config = session.sweep_config()
        info = replace(
            config.session_info(0), shard=None, created_ns=session.base_ns,
            notes="piflog learn: the round records",
        )  # fmt: skip
        rounds_path = folder / f"rounds-{_next_number(folder, ROUNDS_PATTERN):03d}.mcap"
        first_shard = (existing_shards(folder) or [-1])[-1] + 1
        if on_start is not None:
            on_start(learner)
        with contextlib.ExitStack() as files:
            opened: list[Recorder] = []

            def rounds_file() -> Recorder:
                """This run's rounds file, made when there is a round to record."""
                if not opened:
                    opened.append(files.enter_context(Recorder(rounds_path, info)))
                return opened[0]

            driver = _Driver(
                session, learner, rounds_file, recorded_rounds, n_workers, first_shard,
                on_trial, on_round,
            )  # fmt: skip
            driver.start()
            if driver.queue and not flag.is_set():
                serve_workers(config, folder, n_workers, driver.next_task, driver.on_result,
                              flag, backend)  # fmt: skip
    result = learner.result()
    if learner.done:
        _write_result(folder / RESULT_FILE, result)
    return LearnSummary(
        out_dir=folder,
        result=result,
        ran=driver.ran,
        already_done=len(observations),
        elapsed_s=time.perf_counter() - t0,
        workers=n_workers,
        stopped_by=flag.signal,
    )


def _write_result(path: Path, result: dict[str, Any]) -> None:
    """learn.json, written whole (a temporary file put in place)."""
    text = json.dumps(result, indent=2, allow_nan=False) + "\n"
    if path.exists() and path.read_text("utf-8") == text:
        return  # a resume of a finished run: the same result
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    tmp.write_text(text, "utf-8")
    os.replace(tmp, path)


def read_rounds(out_dir: str | Path) -> list[dict[str, Any]]:
    """Every round record of a learning folder, by round number (the latest copy of each)."""
    folder = Path(out_dir)
    dataset = open_dataset(folder)
    rounds: dict[int, dict[str, Any]] = {}
    for f in dataset.files:
        if ROUNDS_PATTERN.match(f.name):
            for msg in dataset.messages(f, 0, [ch.LEARN_ROUND.topic]):
                rounds[int(msg.data["round"])] = msg.data
    return [rounds[k] for k in sorted(rounds)]
