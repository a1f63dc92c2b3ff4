"""The run engine: a planner proposes trials, the runner runs, records and resumes them.

::

    summary = run_planner(planner, config, "recordings/run-1", workers=2)

A *planner* (:class:`Planner`) decides which trials to run: :meth:`~Planner.ask` returns a
:class:`Batch` of trials (set and repetition) with an optional record of the decision, or None
when it is finished; :meth:`~Planner.tell` hands it the rows of finished trials. The runner
asks again only once every trial of the last batch was told, so a planner decides from
complete batches. The grid sweep (:mod:`piflog.sim.sweep`: every cell x reps, one batch) and
the learner (:mod:`piflog.learn.run`: one batch a round) are planners; a new one writes no
recording code.

The runner (:func:`run_planner`) owns everything else:

- the folder: a new one (refused when it exists) or the one to resume; ``markers.yaml``;
- the trials: trial k the planner asks (over the whole session, a resume's included) gets
  the clock slot ``base_ns + k * TRIAL_SLOT_NS`` and the noise seed
  ``trial_seed(seed, cell, rep)``, and starts from the same saved physics state, so the trial
  table does not depend on the number of workers or their order;
- the shards (``shard-NNN.mcap``, every one with the session id and its ``shard`` number),
  written by worker processes (:mod:`piflog.sim.pool`) or Ray actors: within a batch every
  shard holds one unbroken run of slots (:class:`~piflog.sim.shards.ShardScheduler`); a
  worker's shard goes on into its first run of the next batch, so a planner asking round by
  round writes a shard per worker, not one per round;
- the planner's decision records, one message each on the channel it names
  (:attr:`Planner.record_channel`), in ``rounds-NNN.mcap`` of the same session, each on disk
  before its trials run (logged at the slot of the batch's first trial);
- SIGINT / SIGTERM (:class:`~piflog.sim.pool.StopFlag`): every worker finishes or drops the
  trial in hand and closes its shard;
- the resume: the runner asks the planner again from the start and answers every trial
  already recorded in the folder from the recording instead of running it (so a planner
  needs no resume code of its own: the same rows told, the same trials asked), and writes
  only the decision records not on disk yet.

The session record is the config's (:meth:`SweepConfig.session_info`): the planner's format
and settings go in its ``extra`` (``session_format``, ``session_extra``).
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

from piflog.closing import Closing
from piflog.errors import InputError
from piflog.files import check_new_out_dir
from piflog.model import ActionParams
from piflog.recording import Recorder, open_dataset
from piflog.recording.channels import Channel
from piflog.recording.messages import JsonRecord
from piflog.sim.pool import StopFlag, catch_stop_signals
from piflog.sim.run_config import Row, SweepConfig, trial_spec
from piflog.sim.shards import ROUNDS_PATTERN, ShardScheduler, ShardTask, existing_shards
from piflog.sim.trial import TRIAL_SLOT_NS, TrialSpec
from piflog.sim.worker import batch_size, serve_workers

# --------------------------------------------------------------------------- the planner


@dataclass(frozen=True)
class Trial:
    """Run repetition ``rep`` of set ``params`` (its seed: ``trial_seed(seed, params, rep)``)."""

    params: ActionParams
    rep: int

    @property
    def key(self) -> str:  # the trial table's ``key``
        return f"{self.params},rep={self.rep}"


@dataclass(frozen=True)
class Batch:
    """What a planner asks for at once: trials, and the plain record of its decision (JSON,
    logged on the planner's :attr:`~Planner.record_channel`; None: nothing to record). A batch
    without trials may still carry a record (a final decision)."""

    trials: tuple[Trial, ...]
    record: JsonRecord | None = None


class Planner(Protocol):
    """Proposes trials (:meth:`ask`) and is told their outcomes (:meth:`tell`). It must be a
    function of what it was told: a resume asks it again from the start and tells it the
    recorded rows, and expects the same trials asked."""

    @property
    def record_channel(self) -> Channel | None:
        """The channel of the decision records (None: the planner keeps none)."""
        ...

    def ask(self) -> Batch | None:
        """The next batch, or None once finished. Called only when every trial asked before
        has been told."""
        ...

    def tell(self, rows: Sequence[Row]) -> None:
        """Rows of finished trials of the current batch: any order, in one call or several."""
        ...


@dataclass(frozen=True)
class RunStart:
    """Where a run starts, after the resume's replay: ``recorded`` trials told from the
    folder, ``to_run`` trials of the current batch to run."""

    recorded: int
    to_run: int


@dataclass(frozen=True)
class RunSummary:
    out_dir: Path | None
    asked: int  # trials the planner asked for, over the whole session
    recorded: int  # told from the folder (a resume)
    ran: int  # run now
    elapsed_s: float  # running the trials
    workers: int
    finished: bool  # the planner said it was done
    stopped_by: signal.Signals | None = None  # SIGINT / SIGTERM: the run was interrupted


def run_planner(
    planner: Planner,
    config: SweepConfig,
    out_dir: str | Path | None,
    *,
    workers: int | None = None,
    resume: bool = False,
    backend: str = "local",
    on_start: Callable[[RunStart], None] | None = None,
    on_trial: Callable[[Row], None] | None = None,
    stop: StopFlag | None = None,
) -> RunSummary:
    """Run (or resume) ``planner``'s trials into ``out_dir`` (None with ``config.record``
    False: nothing is written). ``on_start`` once before the first trial runs (after the
    resume's replay); ``on_trial(row)`` after each trial, before the planner is told it; both
    in the caller's process.

    SIGINT and SIGTERM stop the run cleanly (every shard closed, the trials done kept) and the
    summary's ``stopped_by`` names the signal; a caller that handles the signals itself passes
    its own ``stop`` flag, set when it wants the run to end."""
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    if n_workers < 1:
        raise InputError(f"workers {workers}: expected an integer >= 1")
    if backend not in ("local", "ray"):
        raise InputError(f"backend {backend!r}: expected 'local' or 'ray'")
    folder = None if out_dir is None or not config.record else Path(out_dir)
    flag = stop if stop is not None else StopFlag()
    created = False
    with catch_stop_signals(flag) if stop is None else contextlib.nullcontext(flag):
        if folder is not None and not resume:
            check_new_out_dir(folder)
            folder.mkdir()
            created = True
            # the scene's markers file, for `piflog record real --markers` / the vision part
            config.scene.markers.write(folder / "markers.yaml")
        with _Engine(planner, config, folder, n_workers, resume=resume) as engine:
            engine.advance()  # the resume's replay, up to the first trial to run
            engine.check_replayed()
            if on_start is not None:
                on_start(RunStart(engine.recorded, engine.outstanding))
            engine.on_trial = on_trial
            t0 = time.perf_counter()
            if engine.outstanding and not flag.is_set():
                serve_workers(
                    config, folder, n_workers, engine.next_task, engine.on_rows, flag, backend
                )
            elapsed = time.perf_counter() - t0
    if created and folder is not None and not existing_shards(folder) and not engine.rounds:
        # stopped before anything was recorded: leave nothing behind
        (folder / "markers.yaml").unlink(missing_ok=True)
        folder.rmdir()
    return RunSummary(
        out_dir=folder,
        asked=engine.asked,
        recorded=engine.recorded,
        ran=engine.ran,
        elapsed_s=elapsed,
        workers=n_workers,
        finished=engine.finished,
        stopped_by=flag.signal,
    )


class _Engine(Closing):
    """Asks the planner, gives each trial its slot, answers recorded trials from the folder,
    hands the rest to the workers (:class:`~piflog.sim.shards.ShardScheduler`), tells the
    planner the rows, and records its decisions."""

    def __init__(
        self,
        planner: Planner,
        config: SweepConfig,
        folder: Path | None,
        workers: int,
        *,
        resume: bool,
    ) -> None:
        self.planner = planner
        self.config = config
        self.folder = folder
        self.workers = workers
        self.channel = planner.record_channel
        self.on_trial: Callable[[Row], None] | None = None
        self.recorded_rows: dict[str, Row] = {}
        self.recorded_decisions = 0
        first_shard = 0
        if folder is not None and resume:
            self.recorded_rows, self.recorded_decisions = self._read_recorded(folder)
            first_shard = (existing_shards(folder) or [-1])[-1] + 1
        self.scheduler = ShardScheduler([], workers, 1, first_shard)
        self.asked_keys: set[str] = set()
        self.asked = 0  # = the next trial's clock slot
        self.decisions = 0
        self.recorded = 0
        self.ran = 0
        self.outstanding = 0  # trials of the current batch not told yet
        self.finished = False
        self.rounds: Recorder | None = None  # this run's rounds file, once it has a record

    def _read_recorded(self, folder: Path) -> tuple[dict[str, Row], int]:
        """The session's complete trials in the folder, and its decision records' count."""
        dataset = open_dataset(folder)
        table = dataset.trials()
        table = table.filter(table["session"] == self.config.session_id)
        rows = {row["key"]: row for row in table.iter_rows(named=True)}
        decisions = 0
        if self.channel is not None:
            for f in dataset.files:
                if ROUNDS_PATTERN.match(f.name):
                    decisions += sum(1 for _ in dataset.messages(f, 0, [self.channel.topic]))
        return rows, decisions

    def close(self) -> None:
        """Close this run's rounds file, once it has one."""
        if self.rounds is not None:
            self.rounds.close()

    def advance(self) -> None:
        """Ask until a batch has trials to run (the recorded ones told at once) or the
        planner is finished."""
        while not self.outstanding:
            batch = self.planner.ask()
            if batch is None:
                self.finished = True
                return
            specs = [self._spec(trial) for trial in batch.trials]
            if batch.record is not None:
                first = specs[0].index if specs else self.asked
                self._record(batch.record, first)
            todo = [s for s in specs if s.key not in self.recorded_rows]
            recorded = [self.recorded_rows.pop(s.key) for s in specs if s.key in self.recorded_rows]
            if recorded:
                self.recorded += len(recorded)
                self.planner.tell(recorded)
            if todo:
                self.outstanding = len(todo)
                self.scheduler.add(todo, batch_size(self.config, len(todo), self.workers))

    def _spec(self, trial: Trial) -> TrialSpec:
        if trial.key in self.asked_keys:
            raise InputError(f"trial {trial.key}: asked for twice")
        self.asked_keys.add(trial.key)
        spec = trial_spec(self.config, trial.params, trial.rep, self.asked)
        self.asked += 1
        return spec

    def check_replayed(self) -> None:
        """Every recorded trial was asked again (else the folder holds another run)."""
        if self.recorded_rows:
            key = sorted(self.recorded_rows)[0]
            raise InputError(
                f"{len(self.recorded_rows)} recorded trial(s), e.g. {key}, were not asked for "
                "by this run's planner: the recording is from another run"
            )

    def _record(self, record: JsonRecord, slot: int) -> None:
        """Log a decision, unless a resume finds it on disk; synced before its trials run."""
        self.decisions += 1
        if self.decisions <= self.recorded_decisions or self.channel is None or self.folder is None:
            return
        if self.rounds is None:
            found = (ROUNDS_PATTERN.match(f.name) for f in self.folder.iterdir())
            number = max((int(m.group(1)) for m in found if m), default=-1)
            info = replace(
                self.config.session_info(0),
                shard=None,
                created_ns=self.config.base_ns,
                notes=f"{self.config.notes}: the round records",
            )
            self.rounds = Recorder(self.folder / f"rounds-{number + 1:03d}.mcap", info)
            self.rounds.open()
        time_ns = self.config.base_ns + slot * TRIAL_SLOT_NS
        self.rounds.log(self.channel, record.encode(), time_ns=time_ns)
        self.rounds.sync()

    def next_task(self, worker: int) -> ShardTask | None:
        return self.scheduler.next_task(worker)

    def on_rows(self, _worker: int, rows: list[Row]) -> None:
        for row in rows:
            self.ran += 1
            if self.on_trial is not None:
                self.on_trial(row)
        self.planner.tell(rows)
        self.outstanding -= len(rows)
        if not self.outstanding:
            self.advance()
