"""The sweep: every (x, phi) cell of a grid, ``reps`` times under noise, each trial recorded.

::

    config = SweepConfig.new(Grid.paper(), reps=5, seed=1)
    summary = run_sweep(config, "recordings/sweep-1", workers=2)

A process pool over the cores; each worker builds the scene once (in the pool initializer) and
writes its own MCAP shard (``shard-NNN.mcap``; every shard carries the same session id and its
``shard`` number). Trial i of the full trial list (cells x-major, then repetitions) gets the noise
seed ``trial_seed(seed, cell, rep)`` and the virtual time slot ``base_ns + i * TRIAL_SLOT_NS``,
and starts from the same saved physics state, so the trial table does not depend on the number
of workers or their order.

Resume: the session record holds everything a run needs (grid, reps, seed, noise, scene, the
clock base), so :func:`resume_config` rebuilds the config from the folder, and :func:`run_sweep`
runs only the trials without a complete copy there, into new shard files.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import re
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from multiprocessing import util as mp_util
from pathlib import Path
from typing import Any

import numpy as np

from piflog.errors import InputError, RecordingExistsError
from piflog.model import ActionParams, Grid, trial_seed
from piflog.recording import Recorder, SessionInfo, open_dataset
from piflog.scene import SceneConfig
from piflog.sim.scene import Scene
from piflog.sim.trial import TRIAL_SLOT_NS, TrialResult, TrialSpec, record_trial, run_trial

SHARD_PATTERN = re.compile(r"^shard-(\d+)\.mcap$")
SWEEP_FORMAT = "piflog.sim.sweep/1"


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

    def __post_init__(self) -> None:
        if self.reps < 1:
            raise InputError(f"reps {self.reps}: expected an integer >= 1")
        if self.image_rate_hz < 0:
            raise InputError(f"image rate {self.image_rate_hz}: expected >= 0 frames per second")

    @classmethod
    def new(cls, grid: Grid, *, reps: int = 5, seed: int = 0, **kw: Any) -> SweepConfig:
        return cls(grid=grid, reps=reps, seed=seed, **kw)

    def session_info(self, shard: int, intrinsics: Any = None) -> SessionInfo:
        """The session record: the whole scene under ``scene`` (and its noise and markers at
        the top, where every session keeps them), the sweep's own options under ``extra``."""
        return SessionInfo(
            source="sim",
            session_id=self.session_id,
            seed=self.seed,
            grid=self.grid,
            reps=self.reps,
            noise=self.scene.noise,
            scene=self.scene.to_dict(),
            markers=self.scene.markers.to_dict(),
            camera=intrinsics,
            blind=self.blind,
            shard=shard,
            notes="piflog record sim",
            extra={
                "format": SWEEP_FORMAT,
                "base_ns": self.base_ns,
                "image_rate_hz": self.image_rate_hz,
                "servo": self.servo,
            },
        )

    @classmethod
    def from_session(cls, session: dict[str, Any]) -> SweepConfig:
        """The config a session record describes (for ``--resume``)."""
        extra = session.get("extra") or {}
        if extra.get("format") != SWEEP_FORMAT or session.get("source") != "sim":
            raise InputError("recording is not a piflog sim sweep (no sweep record to resume)")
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


def plan_trials(config: SweepConfig) -> list[TrialSpec]:
    """Every trial of the sweep, in the fixed order (cells x-major, repetitions 1..reps), each
    with its seed and perturbation drawn from it."""
    specs = []
    for i, (params, rep) in enumerate(
        (params, rep) for params in config.grid.cells() for rep in range(1, config.reps + 1)
    ):
        seed = trial_seed(config.seed, params, rep)
        pert = config.scene.noise.sample(np.random.default_rng(seed))
        specs.append(TrialSpec(params=params, rep=rep, seed=seed, index=i, perturbation=pert))
    return specs


def trial_start_ns(config: SweepConfig, spec: TrialSpec) -> int:
    return config.base_ns + spec.index * TRIAL_SLOT_NS


# --------------------------------------------------------------------------- one worker


class SweepWorker:
    """A scene and (when recording) one shard writer: what each pool worker or Ray actor holds."""

    def __init__(self, config: SweepConfig, shard_path: Path | None, shard: int) -> None:
        self.config = config
        self.scene = Scene(config.scene)
        self.recorder: Recorder | None = None
        self.detector: Any = None
        if config.servo:  # the vision part's detector, configured by the scene's markers file
            from piflog.vision.detect import MarkerDetector

            self.detector = MarkerDetector(config.scene.markers, self.scene.intrinsics)
        if config.record and shard_path is not None:
            info = config.session_info(shard, self.scene.intrinsics)
            self.recorder = Recorder(shard_path, info)
            self.recorder.open()

    def run(self, spec: TrialSpec) -> dict[str, Any]:
        return self.run_batch([spec])[0]

    def run_batch(self, specs: Sequence[TrialSpec]) -> list[dict[str, Any]]:
        """Run trials, then record them all, then return their rows (so a row the caller sees
        is on disk). Recording a batch back to back, not each trial between physics, finds its
        code and data still in the caches: measured, half the recording's cost per trial."""
        done = [self._simulate(spec) for spec in specs]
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
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        self.scene.close()


_worker: SweepWorker | None = None


def _init_worker(config: SweepConfig, out_dir: str | None, counter: Any, first_shard: int) -> None:
    global _worker
    with counter.get_lock():
        k = first_shard + counter.value
        counter.value += 1
    path = Path(out_dir) / f"shard-{k:03d}.mcap" if out_dir is not None else None
    _worker = SweepWorker(config, path, k)
    # closes the shard (summary + indexes) when the pool lets the worker exit
    mp_util.Finalize(_worker, _worker.close, exitpriority=10)


def _run_batch(specs: list[TrialSpec]) -> list[dict[str, Any]]:
    assert _worker is not None, "worker not initialised"
    return _worker.run_batch(specs)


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

    def line(self) -> str:
        rate = self.ran / self.elapsed_s if self.elapsed_s > 0 else 0.0
        share = 100.0 * self.successes / self.complete if self.complete else 0.0
        resumed = (
            f" ({self.already_done} already done, {self.ran} run now)" if self.already_done else ""
        )
        where = f" -> {self.out_dir}" if self.out_dir is not None else ""
        return (
            f"{self.complete}/{self.planned} trials{resumed}, {self.successes} successes "
            f"({share:.1f} %), {self.elapsed_s:.1f} s ({rate:.1f} trials/s, {self.workers} "
            f"workers), seed {self.seed}{where}"
        )


def check_new_out_dir(folder: Path) -> None:
    """A new sweep's folder must not exist (piflog never overwrites) and needs its parent."""
    if folder.exists():
        raise RecordingExistsError(
            f"{folder}: already exists; piflog never overwrites a sweep (use --resume to "
            "finish it, or another -o)"
        )
    if not folder.parent.is_dir():
        raise InputError(f"{folder}: folder {folder.parent} does not exist")


def existing_shards(out_dir: Path) -> list[int]:
    return sorted(int(m.group(1)) for f in out_dir.iterdir() if (m := SHARD_PATTERN.match(f.name)))


def resume_config(
    out_dir: str | Path, *, scene: SceneConfig | None = None, **requested: Any
) -> SweepConfig:
    """The config stored in a sweep folder. ``requested`` options that are not None must agree
    with it (grid as a Grid, reps, seed, image_rate_hz), and so must ``scene`` (a resume runs
    the recorded scene); a conflict is an InputError."""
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
            raise InputError(
                f"--{name.replace('_', '-')} conflicts with {folder} (recorded with {shown}); "
                "leave it out to resume"
            )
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
) -> SweepSummary:
    """Run (or resume) a sweep into ``out_dir`` (None with ``config.record`` False: nothing is
    written). ``on_start(to_run, already_done)`` is called once before the first trial,
    ``on_result(row)`` after each completed trial, in the caller's process."""
    n_workers = (os.cpu_count() or 1) if workers is None else workers
    if n_workers < 1:
        raise InputError(f"workers {workers}: expected an integer >= 1")
    if backend not in ("local", "ray"):
        raise InputError(f"backend {backend!r}: expected 'local' or 'ray'")
    specs = plan_trials(config)
    folder = None if out_dir is None else Path(out_dir)
    done: set[str] = set()
    first_shard = 0
    if folder is not None and config.record:
        if resume:
            done = completed_keys(folder, config.session_id)
            shards = existing_shards(folder)
            first_shard = shards[-1] + 1 if shards else 0
        else:
            check_new_out_dir(folder)
            folder.mkdir()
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
    if todo:
        if backend == "ray":
            from piflog.sim.ray_backend import run_on_ray

            run_on_ray(config, todo, folder, n_workers, first_shard, collect)
        else:
            _run_local(config, todo, folder, n_workers, first_shard, collect)
    elapsed = time.perf_counter() - t0
    if folder is not None and config.record:
        table = open_dataset(folder).trials()
        table = table.filter(table["session"] == config.session_id)
        complete, successes = table.height, int(table["success"].sum())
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
    )


def _run_local(
    config: SweepConfig,
    todo: Sequence[TrialSpec],
    folder: Path | None,
    workers: int,
    first_shard: int,
    collect: Callable[[dict[str, Any]], None],
) -> None:
    ctx = mp.get_context("fork")
    counter = ctx.Value("i", 0)
    out = str(folder) if folder is not None and config.record else None
    pool = ctx.Pool(workers, _init_worker, (config, out, counter, first_shard))
    try:
        for rows in pool.imap_unordered(_run_batch, batches(config, todo, workers)):
            for row in rows:
                collect(row)
        pool.close()  # workers exit normally: their shards are closed with a summary
        pool.join()
    except BaseException:
        pool.terminate()
        pool.join()
        raise


def batches(config: SweepConfig, todo: Sequence[TrialSpec], workers: int) -> list[list[TrialSpec]]:
    """The trials in batches for the workers: up to 8 trials (recorded together, see
    :meth:`SweepWorker.run_batch`), fewer when there are few trials, so that every worker gets
    ~16 batches; one trial a batch with camera frames (``--images``, or the servo's), which
    would wait in memory for the batch."""
    frames = config.image_rate_hz > 0 or config.servo
    size = 1 if frames else max(1, min(8, len(todo) // (workers * 16)))
    return [list(todo[i : i + size]) for i in range(0, len(todo), size)]


def run_inline(
    config: SweepConfig, specs: Sequence[TrialSpec], shard_path: Path | None
) -> list[dict[str, Any]]:
    """Run trials in this process with one scene (tests, small jobs)."""
    worker = SweepWorker(
        replace(config, record=config.record and shard_path is not None), shard_path, 0
    )
    try:
        return [worker.run(s) for s in specs]
    finally:
        worker.close()


def default_out_dir(root: str | Path = "recordings") -> Path:
    """``recordings/sweep-<UTC timestamp>``: a rerun never collides."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return Path(root) / f"sweep-{stamp}"


def cell_of(row: dict[str, Any]) -> ActionParams:
    return ActionParams(float(row["x_mm"]), float(row["phi_deg"]))
