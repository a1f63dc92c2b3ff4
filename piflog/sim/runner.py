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
  shard holds one unbroken run of slots (:class:`ShardScheduler`); a worker's shard goes on
  into its first run of the next batch, so a planner asking round by round writes a shard per
  worker, not one per round;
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
import functools
import os
import re
import signal
import time
import uuid
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from piflog.errors import InputError
from piflog.files import check_new_out_dir
from piflog.model import ActionParams, Grid, Perturbation, trial_seed
from piflog.recording import Recorder, SessionInfo, open_dataset
from piflog.recording.channels import Channel
from piflog.recording.messages import JsonRecord
from piflog.scene import SceneConfig
from piflog.sim.pool import StopFlag, WorkerPool, catch_stop_signals
from piflog.sim.ray_backend import serve_on_ray
from piflog.sim.scene import Scene
from piflog.sim.trial import TRIAL_SLOT_NS, TrialResult, TrialSpec, record_trial, run_trial

SHARD_PATTERN = re.compile(r"^shard-(\d+)\.mcap$")
ROUNDS_PATTERN = re.compile(r"^rounds-(\d+)\.mcap$")
#: The grid sweep's session format (``piflog record sim``), the default.
SWEEP_FORMAT = "piflog.sim.sweep/1"

#: A trial-table row: ``key``, ``x_mm``, ``phi_deg``, ``rep``, ``seed``, ``success``, ``d``
#: and the ``max_*_force_n`` peaks (a recorded row has the table's other columns too).
Row = dict[str, Any]


@dataclass(frozen=True)
class SweepConfig:
    """Everything that decides a run's trials (stored in every shard's session record): the
    simulated trials' settings, named for the sweep (``reps``: its repetitions per cell),
    which was their first user."""

    grid: Grid
    reps: int
    seed: int
    scene: SceneConfig = field(default_factory=SceneConfig)
    image_rate_hz: float = 0.0  # camera frames per second of sim time; 0 = none
    session_id: str = field(default_factory=lambda: uuid.uuid4().hex)
    base_ns: int = field(default_factory=time.time_ns)  # the virtual clock's origin
    record: bool = True  # False: run the physics only (benchmark baseline), write nothing
    servo: bool = False  # visual servoing (piflog.sim.servo) before each action
    blind: bool = False  # servo without the final crate update from M2
    #: what the session record says the run is (``extra.format``) and the planner's own
    #: settings, added under ``extra``; ``notes``: the command that made it
    session_format: str = SWEEP_FORMAT
    session_extra: Mapping[str, Any] = field(default_factory=dict)
    notes: str = "piflog record sim"

    def __post_init__(self) -> None:
        if self.reps < 1:
            raise InputError(f"reps {self.reps}: expected an integer >= 1")
        if self.image_rate_hz < 0:
            raise InputError(f"image rate {self.image_rate_hz}: expected >= 0 frames per second")

    @classmethod
    def new(cls, grid: Grid, *, reps: int = 5, seed: int = 0, **kw: Any) -> SweepConfig:
        kw.setdefault("base_ns", clock_origin(len(grid) * reps))
        return cls(grid=grid, reps=reps, seed=seed, **kw)

    def session_info(self, shard: int, intrinsics: Any = None) -> SessionInfo:
        """The session record: the whole scene under ``scene`` (and its noise and markers at
        the top, where every session keeps them), the run's own options under ``extra``
        (``reps`` only for a sweep: other planners do not run reps on every cell)."""
        extra: dict[str, Any] = {
            "format": self.session_format,
            "base_ns": self.base_ns,
            "image_rate_hz": self.image_rate_hz,
            "servo": self.servo,
            **self.session_extra,
        }
        return SessionInfo(
            source="sim",
            session_id=self.session_id,
            seed=self.seed,
            grid=self.grid,
            reps=self.reps if self.session_format == SWEEP_FORMAT else None,
            noise=self.scene.noise,
            scene=self.scene.to_dict(),
            markers=self.scene.markers.to_dict(),
            camera=intrinsics,
            blind=self.blind,
            shard=shard,
            notes=self.notes,
            extra=extra,
        )


def trial_spec(config: SweepConfig, params: ActionParams, rep: int, index: int) -> TrialSpec:
    """Trial ``rep`` of set ``params``: its seed ``trial_seed(seed, params, rep)`` and the
    perturbation drawn from it; ``index`` is its slot on the virtual clock."""
    seed = trial_seed(config.seed, params, rep)
    pert = trial_perturbation(config, seed)
    return TrialSpec(params=params, rep=rep, seed=seed, index=index, perturbation=pert)


def trial_perturbation(config: SweepConfig, seed: int) -> Perturbation:
    """The perturbation of the trial whose noise seed is ``seed`` (a trial table's ``seed``)."""
    return config.scene.noise.sample(np.random.default_rng(seed))


def clock_origin(trials: int, now_ns: int | None = None) -> int:
    """The virtual clock's origin for a run of ``trials`` starting now: its last slot ends
    now (a log time in the future would put the run ahead of everything else a user opens)."""
    return (time.time_ns() if now_ns is None else now_ns) - trials * TRIAL_SLOT_NS


def trial_start_ns(config: SweepConfig, spec: TrialSpec) -> int:
    return config.base_ns + spec.index * TRIAL_SLOT_NS


def shard_name(shard: int) -> str:
    return f"shard-{shard:03d}.mcap"


# --------------------------------------------------------------------------- one worker


class SweepWorker:
    """A scene and (when recording) the shard it writes: what each worker process or Ray actor
    holds. :meth:`handle` runs a :class:`ShardTask`, opening the task's shard first when it is
    not the one open (a worker that takes over the end of another's run starts a new shard)."""

    def __init__(self, config: SweepConfig, out_dir: Path | None) -> None:
        self.config = config
        self.out_dir = out_dir if config.record else None
        self.scene = Scene(config.scene)
        self.recorder: Recorder | None = None
        self.shard: int | None = None
        self.detector: Any = None
        if config.servo:  # the vision part's detector, configured by the scene's markers file
            from piflog.vision.detect import MarkerDetector

            self.detector = MarkerDetector(config.scene.markers, self.scene.intrinsics)

    def open_shard(self, shard: int, start_ns: int) -> None:
        """Close the open shard and start ``shard``, its session record at ``start_ns`` (the
        slot of its first trial: a shard's messages all lie within its own span)."""
        self.close_shard()
        self.shard = shard
        if self.out_dir is not None:
            info = self.config.session_info(shard, self.scene.intrinsics)
            self.recorder = Recorder(
                self.out_dir / shard_name(shard), replace(info, created_ns=start_ns)
            )
            self.recorder.open()

    def close_shard(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        self.shard = None

    def handle(self, task: ShardTask, stop: StopFlag | None = None) -> list[Row]:
        """Run a task's trials into its shard; with ``stop`` set, the trials not yet begun are
        dropped (a resume runs them)."""
        if task.shard != self.shard:
            self.open_shard(task.shard, trial_start_ns(self.config, task.specs[0]))
        return self.run_batch(task.specs, stop=stop.is_set if stop is not None else None)

    def run(self, spec: TrialSpec) -> Row:
        return self.run_batch([spec])[0]

    def run_batch(
        self, specs: Sequence[TrialSpec], *, stop: Callable[[], bool] | None = None
    ) -> list[Row]:
        """Run trials, then record them all, then return their rows (so a row the caller sees
        is on disk). Recording a batch back to back, not each trial between physics, finds its
        code and data still in the caches: measured, half the recording's cost per trial.
        ``stop()`` true: the trials not yet begun are left out."""
        done = []
        for spec in specs:
            if stop is not None and stop():
                break
            done.append(self._simulate(spec))
        if self.recorder is not None:
            for result, _, record_options in done:
                record_trial(self.recorder, result, **record_options)
        return [row for _, row, _ in done]

    def _simulate(self, spec: TrialSpec) -> tuple[TrialResult, Row, dict[str, Any]]:
        """One trial's physics: its result, its row, and what :func:`record_trial` needs."""
        cfg = self.config
        if cfg.servo:
            return self._simulate_with_servo(spec)
        result = run_trial(
            self.scene,
            spec,
            start_ns=trial_start_ns(cfg, spec),
            ground_truth=cfg.record,
            image_rate_hz=cfg.image_rate_hz if cfg.record else 0.0,
        )
        return result, result.row(), {}

    def _simulate_with_servo(self, spec: TrialSpec) -> tuple[TrialResult, Row, dict[str, Any]]:
        """Servo, then the action. Not blind: the path is planned in the crate pose the servo
        measured from M2 (its error replaces the drawn crate noise, as at the robot); blind:
        in the believed pose the drawn crate noise gives. The bottle noise applies either way."""
        from piflog.sim.servo import log_servo, run_sim_servo

        cfg, start = self.config, trial_start_ns(self.config, spec)
        rate = cfg.image_rate_hz if cfg.record else 0.0
        servo = run_sim_servo(self.scene, self.detector, start_ns=start, blind=cfg.blind)
        believed = None if cfg.blind else servo.crate_pose
        result = run_trial(
            self.scene,
            spec,
            start_ns=servo.end_ns + 1,
            ground_truth=cfg.record,
            image_rate_hz=rate,
            believed_crate=believed,
        )
        clahe = self.detector.settings.clahe
        record_options = {
            "prelude": lambda trial: log_servo(trial, servo, clahe=clahe),
            "start_ns": servo.start_ns,
        }
        row = result.row()
        row["servo_iterations"] = servo.iterations
        row["servo_converged"] = servo.converged
        return result, row, record_options

    def close(self) -> None:
        self.close_shard()
        self.scene.close()


# --------------------------------------------------------------------------- shards


@dataclass(frozen=True)
class ShardTask:
    """Trials for one worker, to record into ``shard``."""

    shard: int
    specs: list[TrialSpec]


@dataclass
class _Run:
    """Trials with consecutive indexes (slots), handed out from ``next`` up to ``end``."""

    specs: Sequence[TrialSpec]
    next: int
    end: int
    shard: int = -1
    batch: int = 0  # the planner's batch it belongs to

    @property
    def left(self) -> int:
        return self.end - self.next


class ShardScheduler:
    """Hands out trials so that, within a batch, every shard holds one unbroken run of slots.

    A batch's trials are cut where their indexes jump (a resume runs the gaps an earlier run
    left) and, until there is one run per worker, the longest run is halved. Each worker takes
    a run and goes through it task by task; a worker whose run is done takes the next run, or
    the second half of what is left of the longest one, into a new shard, which keeps every
    worker busy to the end while no two shards interleave in time. A worker's first run of a
    later batch (:meth:`add`) goes on in the shard it wrote last: its slots all come after.
    """

    def __init__(
        self, todo: Sequence[TrialSpec], workers: int, batch: int, first_shard: int = 0
    ) -> None:
        self.workers = workers
        self.batch = max(1, batch)
        self.next_shard = first_shard
        self.batches = -1
        self.waiting: deque[_Run] = deque()
        self.current: dict[int, _Run] = {}
        self.add(todo)

    def add(self, todo: Sequence[TrialSpec], batch: int | None = None) -> None:
        """Queue the next batch's trials (``batch``: trials a task, else as before)."""
        self.batches += 1
        if batch is not None:
            self.batch = max(1, batch)
        runs: list[_Run] = []
        for i, spec in enumerate(todo):
            if runs and spec.index == todo[i - 1].index + 1:
                runs[-1].end = i + 1
            else:
                runs.append(_Run(todo, i, i + 1, batch=self.batches))
        while runs and len(runs) < self.workers:
            longest = max(runs, key=lambda r: r.left)
            if longest.left < 2:
                break
            mid = longest.next + longest.left // 2
            runs.insert(runs.index(longest) + 1, _Run(todo, mid, longest.end, batch=self.batches))
            longest.end = mid
        self.waiting.extend(runs)

    def next_task(self, worker: int) -> ShardTask | None:
        run = self.current.get(worker)
        if run is None or run.left <= 0:
            previous = run
            run = self._take()
            if run is None:
                return None
            if previous is not None and previous.batch < run.batch:
                run.shard = previous.shard  # the worker's shard goes on: later slots only
            else:
                run.shard = self.next_shard
                self.next_shard += 1
            self.current[worker] = run
        specs = list(run.specs[run.next : min(run.next + self.batch, run.end)])
        run.next += len(specs)
        return ShardTask(run.shard, specs)

    def _take(self) -> _Run | None:
        if self.waiting:
            return self.waiting.popleft()
        busy = [r for r in self.current.values() if r.left > 0]
        if not busy:
            return None
        victim = max(busy, key=lambda r: r.left)
        if victim.left < 2 * self.batch:  # not worth a shard: its worker ends it soon
            return None
        mid = victim.next + victim.left // 2
        stolen = _Run(victim.specs, mid, victim.end, batch=victim.batch)
        victim.end = mid
        return stolen


def existing_shards(out_dir: Path) -> list[int]:
    return sorted(int(m.group(1)) for f in out_dir.iterdir() if (m := SHARD_PATTERN.match(f.name)))


# --------------------------------------------------------------------------- the workers


def run_trials(
    config: SweepConfig,
    todo: Sequence[TrialSpec],
    folder: Path | None,
    workers: int,
    first_shard: int,
    collect: Callable[[Row], None],
    stop: StopFlag,
    backend: str = "local",
) -> None:
    """Run the trials ``todo`` as they are (seeds and slots already set) on ``workers`` worker
    processes (``backend`` "local") or Ray actors ("ray"), into shards numbered from
    ``first_shard`` in ``folder`` (None, or ``config.record`` False: nothing is written);
    ``collect(row)`` here after each. For benchmarks that run their own points;
    :func:`run_planner` is the run engine."""
    scheduler = ShardScheduler(todo, workers, batch_size(config, len(todo), workers), first_shard)

    def on_rows(_worker: int, rows: list[Row]) -> None:
        for row in rows:
            collect(row)

    serve_workers(config, folder, workers, scheduler.next_task, on_rows, stop, backend)


def serve_workers(
    config: SweepConfig,
    folder: Path | None,
    workers: int,
    next_task: Callable[[int], Any | None],
    on_result: Callable[[int, Any], None],
    stop: StopFlag,
    backend: str = "local",
) -> None:
    """:meth:`WorkerPool.run` of ``workers`` sweep workers (:class:`SweepWorker`, writing into
    ``folder``) on worker processes (``backend`` "local") or Ray actors ("ray"): the one place
    the workers start."""
    make_worker = functools.partial(SweepWorker, config, folder)
    if backend == "ray":
        serve_on_ray(make_worker, workers, next_task, on_result, stop)
    else:
        WorkerPool(make_worker, workers, stop).run(next_task, on_result)


def batch_size(config: SweepConfig, trials: int, workers: int) -> int:
    """Trials a worker runs, then records, at a time: up to 8 (recorded together, see
    :meth:`SweepWorker.run_batch`), fewer when there are few trials, so that every worker gets
    ~16 batches; one trial a batch with camera frames (``--images``, or the servo's), which
    would wait in memory for the batch."""
    frames = config.image_rate_hz > 0 or config.servo
    return 1 if frames else max(1, min(8, trials // (workers * 16)))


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


class _Engine:
    """Asks the planner, gives each trial its slot, answers recorded trials from the folder,
    hands the rest to the workers (:class:`ShardScheduler`), tells the planner the rows, and
    records its decisions."""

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

    def __enter__(self) -> _Engine:
        return self

    def __exit__(self, *_exc: object) -> None:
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
