"""The sweep: every (x, phi) cell of a grid, ``reps`` times under noise, each trial recorded.

::

    config = SweepConfig.new(Grid.paper(), reps=5, seed=1)
    summary = run_sweep(config, "recordings/sweep-1", workers=2)

Worker processes (:mod:`piflog.sim.pool`); each builds the scene once and writes MCAP shards
(``shard-NNN.mcap``; every shard carries the same session id and its ``shard`` number). Trial i
of the full trial list (cells x-major, then repetitions) gets the noise seed
``trial_seed(seed, cell, rep)`` and the virtual time slot ``base_ns + i * TRIAL_SLOT_NS``, and
starts from the same saved physics state, so the trial table (start times included) does not
depend on the number of workers or their order.

The virtual clock ends where the sweep started (``base_ns`` = the start minus the sweep's
length), so no log time lies in the future. Each shard holds one unbroken run of trial slots
(:class:`ShardScheduler`), so shards never overlap in time: opened together (Foxglove), they
make one timeline.

Resume: the session record holds everything a run needs (grid, reps, seed, noise, scene, the
clock base), so :func:`resume_config` rebuilds the config from the folder, and :func:`run_sweep`
runs only the trials without a complete copy there, into new shard files.

Stopping: SIGINT or SIGTERM ends the run cleanly (see :mod:`piflog.sim.pool`): every worker
finishes or drops the trial in hand and closes its shard; :attr:`SweepSummary.stopped_by`
names the signal, and a resume runs the rest.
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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from piflog.errors import InputError, RecordingExistsError
from piflog.model import ActionParams, Grid, Perturbation, trial_seed
from piflog.recording import Recorder, SessionInfo, open_dataset
from piflog.scene import SceneConfig
from piflog.sim.pool import StopFlag, WorkerPool, catch_stop_signals
from piflog.sim.ray_backend import serve_on_ray
from piflog.sim.scene import Scene
from piflog.sim.trial import TRIAL_SLOT_NS, TrialResult, TrialSpec, record_trial, run_trial

SHARD_PATTERN = re.compile(r"^shard-(\d+)\.mcap$")
SWEEP_FORMAT = "piflog.sim.sweep/1"
#: A learning session's shards (``piflog learn``): the same trials, chosen round by round.
LEARN_FORMAT = "piflog.learn/1"


@dataclass(frozen=True)
class SweepConfig:
    """Everything that decides a sweep's results (stored in every shard's session record)."""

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
    #: a learning session's own settings (``piflog learn``): its trials are chosen round by
    #: round, not ``reps`` on every cell; the session record then says so
    learn: dict[str, Any] | None = None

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
        the top, where every session keeps them), the sweep's own options under ``extra``."""
        extra: dict[str, Any] = {
            "format": SWEEP_FORMAT if self.learn is None else LEARN_FORMAT,
            "base_ns": self.base_ns,
            "image_rate_hz": self.image_rate_hz,
            "servo": self.servo,
        }
        if self.learn is not None:
            extra["learn"] = self.learn
        return SessionInfo(
            source="sim",
            session_id=self.session_id,
            seed=self.seed,
            grid=self.grid,
            reps=self.reps if self.learn is None else None,
            noise=self.scene.noise,
            scene=self.scene.to_dict(),
            markers=self.scene.markers.to_dict(),
            camera=intrinsics,
            blind=self.blind,
            shard=shard,
            notes="piflog record sim" if self.learn is None else "piflog learn",
            extra=extra,
        )

    @classmethod
    def from_session(cls, session: dict[str, Any]) -> SweepConfig:
        """The config a session record describes (for ``--resume``)."""
        extra = session.get("extra") or {}
        if extra.get("format") == LEARN_FORMAT:
            raise NotASweepError("recording is a learning session, not a sweep", learn=True)
        if extra.get("format") != SWEEP_FORMAT or session.get("source") != "sim":
            raise NotASweepError("recording is not a piflog sim sweep (no sweep record to resume)")
        return cls(
            grid=Grid.from_dict(session["grid"]),
            reps=int(session["reps"]),
            seed=int(session["seed"]),
            scene=SceneConfig.from_dict(session.get("scene"), where="the recorded scene"),
            image_rate_hz=float(extra.get("image_rate_hz", 0.0)),
            servo=bool(extra.get("servo", False)),
            blind=bool(session.get("blind", False)),
            session_id=str(session["session_id"]),
            base_ns=int(extra["base_ns"]),
        )


class NotASweepError(InputError):
    """A folder to resume holds no sweep (``learn``: it holds a learning session)."""

    def __init__(self, message: str, *, learn: bool = False) -> None:
        super().__init__(message)
        self.learn = learn


def trial_spec(config: SweepConfig, params: ActionParams, rep: int, index: int) -> TrialSpec:
    """Trial ``rep`` of set ``params``: its seed ``trial_seed(seed, params, rep)`` and the
    perturbation drawn from it; ``index`` is its slot on the virtual clock."""
    seed = trial_seed(config.seed, params, rep)
    pert = trial_perturbation(config, seed)
    return TrialSpec(params=params, rep=rep, seed=seed, index=index, perturbation=pert)


def trial_perturbation(config: SweepConfig, seed: int) -> Perturbation:
    """The perturbation of the trial whose noise seed is ``seed`` (a trial table's ``seed``)."""
    return config.scene.noise.sample(np.random.default_rng(seed))


def plan_trials(config: SweepConfig) -> list[TrialSpec]:
    """Every trial of the sweep, in the fixed order (cells x-major, repetitions 1..reps), each
    with its seed and perturbation drawn from it."""
    order = ((params, rep) for params in config.grid.cells() for rep in range(1, config.reps + 1))
    return [trial_spec(config, params, rep, i) for i, (params, rep) in enumerate(order)]


def clock_origin(trials: int, now_ns: int | None = None) -> int:
    """The virtual clock's origin for a sweep of ``trials`` starting now: its last slot ends
    now (a log time in the future would put the sweep ahead of everything else a user opens)."""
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

    def handle(self, task: ShardTask, stop: StopFlag | None = None) -> list[dict[str, Any]]:
        """Run a task's trials into its shard; with ``stop`` set, the trials not yet begun are
        dropped (a resume runs them)."""
        if task.shard != self.shard:
            self.open_shard(task.shard, trial_start_ns(self.config, task.specs[0]))
        return self.run_batch(task.specs, stop=stop.is_set if stop is not None else None)

    def run(self, spec: TrialSpec) -> dict[str, Any]:
        return self.run_batch([spec])[0]

    def run_batch(
        self, specs: Sequence[TrialSpec], *, stop: Callable[[], bool] | None = None
    ) -> list[dict[str, Any]]:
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

    def _simulate(self, spec: TrialSpec) -> tuple[TrialResult, dict[str, Any], dict[str, Any]]:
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

    def _simulate_with_servo(
        self, spec: TrialSpec
    ) -> tuple[TrialResult, dict[str, Any], dict[str, Any]]:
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

    @property
    def left(self) -> int:
        return self.end - self.next


class ShardScheduler:
    """Hands out a sweep's trials so that every shard holds one unbroken run of slots.

    The trials to run are cut where their indexes jump (a resume runs the gaps an earlier run
    left) and, until there is one run per worker, the longest run is halved. Each worker takes
    a run, a new shard, and goes through it batch by batch; a worker whose run is done takes
    the next run, or the second half of what is left of the longest one (a new shard again),
    which keeps every worker busy to the end while no two shards interleave in time.
    """

    def __init__(
        self, todo: Sequence[TrialSpec], workers: int, batch: int, first_shard: int = 0
    ) -> None:
        self.batch = max(1, batch)
        self.next_shard = first_shard
        runs: list[_Run] = []
        for i, spec in enumerate(todo):
            if runs and spec.index == todo[i - 1].index + 1:
                runs[-1].end = i + 1
            else:
                runs.append(_Run(todo, i, i + 1))
        while runs and len(runs) < workers:
            longest = max(runs, key=lambda r: r.left)
            if longest.left < 2:
                break
            mid = longest.next + longest.left // 2
            runs.insert(runs.index(longest) + 1, _Run(todo, mid, longest.end))
            longest.end = mid
        self.waiting = deque(runs)
        self.current: dict[int, _Run] = {}

    def next_task(self, worker: int) -> ShardTask | None:
        run = self.current.get(worker)
        if run is None or run.left <= 0:
            run = self._take()
            if run is None:
                self.current.pop(worker, None)
                return None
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
        stolen = _Run(victim.specs, mid, victim.end)
        victim.end = mid
        return stolen


# --------------------------------------------------------------------------- the sweep


@dataclass(frozen=True)
class SweepSummary:
    out_dir: Path | None
    planned: int  # trials in the whole sweep
    already_done: int  # complete before this run (resume)
    ran: int
    successes: int  # over all complete trials
    complete: int
    elapsed_s: float
    workers: int
    seed: int
    session_id: str
    stopped_by: signal.Signals | None = None  # SIGINT / SIGTERM: the run was interrupted

    @property
    def rate(self) -> float:
        """Trials run per second."""
        return self.ran / self.elapsed_s if self.elapsed_s > 0 else 0.0


def check_new_out_dir(folder: Path) -> None:
    """A new sweep's (or learning run's) folder must not exist (piflog never overwrites) and
    needs its parent."""
    if folder.is_dir():
        raise RecordingExistsError(
            f"{folder}: already exists; piflog never overwrites a recording folder"
        )
    if folder.exists():
        raise RecordingExistsError(
            f"{folder}: is a file; a run writes a new folder of shards, and piflog never overwrites"
        )
    if not folder.parent.is_dir():
        raise InputError(f"{folder}: folder {folder.parent} does not exist")


class ResumeConflictError(InputError):
    """An option given to a resume disagrees with the sweep's stored config."""

    def __init__(self, folder: Path, name: str, recorded: str) -> None:
        self.name = name  # the config's name: grid, reps, seed, image_rate_hz
        self.recorded = recorded
        super().__init__(f"{name} conflicts with {folder} (recorded with {recorded})")


def existing_shards(out_dir: Path) -> list[int]:
    return sorted(int(m.group(1)) for f in out_dir.iterdir() if (m := SHARD_PATTERN.match(f.name)))


def resume_config(
    out_dir: str | Path, *, scene: SceneConfig | None = None, **requested: Any
) -> SweepConfig:
    """The config stored in a sweep folder. ``requested`` options that are not None must agree
    with it (grid as a Grid, reps, seed, image_rate_hz; a conflict is a
    :class:`ResumeConflictError`), and so must ``scene`` (a resume runs the recorded scene; a
    conflict is an InputError)."""
    folder = Path(out_dir)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such sweep folder to resume")
    dataset = open_dataset(folder)
    sessions = dataset.sessions()
    if len(sessions) != 1:
        raise InputError(f"{folder}: holds {len(sessions)} sessions, expected one sweep")
    config = SweepConfig.from_session(sessions[0])
    stored = {
        "grid": config.grid,
        "reps": config.reps,
        "seed": config.seed,
        "image_rate_hz": config.image_rate_hz,
    }
    for name, value in requested.items():
        if value is not None and value != stored[name]:
            shown = "the stored grid" if name == "grid" else repr(stored[name])
            raise ResumeConflictError(folder, name, shown)
    if scene is not None and scene != config.scene:
        changed = config.scene.differences(scene)
        shown = "; ".join(changed[:3]) + (
            f"; and {len(changed) - 3} more" if len(changed) > 3 else ""
        )
        raise InputError(
            f"the scene given differs from the one {folder} was recorded with ({shown}: "
            "recorded -> given); a resume runs the recorded scene, so leave the scene out"
        )
    return config


def completed_keys(out_dir: Path, session_id: str) -> set[str]:
    table = open_dataset(out_dir).trials()
    return set(table.filter(table["session"] == session_id)["key"].to_list())


def run_sweep(
    config: SweepConfig,
    out_dir: str | Path | None,
    *,
    workers: int | None = None,
    resume: bool = False,
    backend: str = "local",
    on_start: Callable[[int, int], None] | None = None,
    on_result: Callable[[dict[str, Any]], None] | None = None,
    stop: StopFlag | None = None,
) -> SweepSummary:
    """Run (or resume) a sweep into ``out_dir`` (None with ``config.record`` False: nothing is
    written). ``on_start(to_run, already_done)`` is called once before the first trial,
    ``on_result(row)`` after each completed trial, in the caller's process.

    SIGINT and SIGTERM stop the run cleanly (every shard closed, the trials done kept) and the
    summary's ``stopped_by`` names the signal; a caller that handles the signals itself passes
    its own ``stop`` flag, set when it wants the run to end."""
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    if n_workers < 1:
        raise InputError(f"workers {workers}: expected an integer >= 1")
    if backend not in ("local", "ray"):
        raise InputError(f"backend {backend!r}: expected 'local' or 'ray'")
    specs = plan_trials(config)
    folder = None if out_dir is None else Path(out_dir)
    flag = stop if stop is not None else StopFlag()
    with catch_stop_signals(flag) if stop is None else contextlib.nullcontext(flag):
        done: set[str] = set()
        first_shard = 0
        created = False
        if folder is not None and config.record:
            if resume:
                done = completed_keys(folder, config.session_id)
                shards = existing_shards(folder)
                first_shard = shards[-1] + 1 if shards else 0
            else:
                check_new_out_dir(folder)
                folder.mkdir()
                created = True
                # the scene's markers file, for `piflog record real --markers` / the vision part
                config.scene.markers.write(folder / "markers.yaml")
        todo = [s for s in specs if s.key not in done]
        already = len(specs) - len(todo)
        if on_start is not None:
            on_start(len(todo), already)
        rows: list[dict[str, Any]] = []

        def collect(row: dict[str, Any]) -> None:
            rows.append(row)
            if on_result is not None:
                on_result(row)

        t0 = time.perf_counter()
        n_workers = max(1, min(n_workers, len(todo))) if todo else n_workers
        if todo and not flag.is_set():
            run_trials(config, todo, folder, n_workers, first_shard, collect, flag, backend)
        elapsed = time.perf_counter() - t0
    if created and folder is not None and not existing_shards(folder):
        # stopped before a worker opened its shard: nothing was recorded, leave nothing behind
        (folder / "markers.yaml").unlink(missing_ok=True)
        folder.rmdir()
    if folder is not None and config.record and folder.is_dir() and existing_shards(folder):
        table = open_dataset(folder).trials()
        table = table.filter(table["session"] == config.session_id)
        complete, successes = table.height, int(table["success"].sum())
    elif folder is not None and config.record:
        complete, successes = 0, 0
    else:
        complete, successes = len(rows), sum(bool(r["success"]) for r in rows)
    return SweepSummary(
        out_dir=folder,
        planned=len(specs),
        already_done=already,
        ran=len(rows),
        successes=successes,
        complete=complete,
        elapsed_s=elapsed,
        workers=n_workers,
        seed=config.seed,
        session_id=config.session_id,
        stopped_by=flag.signal,
    )


def run_trials(
    config: SweepConfig,
    todo: Sequence[TrialSpec],
    folder: Path | None,
    workers: int,
    first_shard: int,
    collect: Callable[[dict[str, Any]], None],
    stop: StopFlag,
    backend: str = "local",
) -> None:
    """Run the trials ``todo`` on ``workers`` worker processes (``backend`` "local") or Ray
    actors ("ray"), into shards numbered from ``first_shard`` in ``folder`` (None, or
    ``config.record`` False: nothing is written); ``collect(row)`` here after each. Any list
    of trials will do (a benchmark's points), not only a sweep's plan."""
    scheduler = ShardScheduler(todo, workers, batch_size(config, len(todo), workers), first_shard)

    def on_rows(_worker: int, rows: list[dict[str, Any]]) -> None:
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
    a sweep or a learning run starts its workers."""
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


def batches(config: SweepConfig, todo: Sequence[TrialSpec], workers: int) -> list[list[TrialSpec]]:
    """The trials in batches of :func:`batch_size`, in order."""
    size = batch_size(config, len(todo), workers)
    return [list(todo[i : i + size]) for i in range(0, len(todo), size)]


def default_out_dir(root: str | Path = "recordings") -> Path:
    """``recordings/sweep-<UTC timestamp>``: a rerun never collides."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return Path(root) / f"sweep-{stamp}"
