"""The workers of a simulated run: a :class:`SweepWorker` (the scene and the shard it writes)
in each worker process or Ray actor, started in one place (:func:`serve_workers`), and
:func:`run_trials` for a benchmark's own points.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from piflog.recording import Recorder
from piflog.sim.pool import StopFlag, WorkerPool
from piflog.sim.ray_backend import serve_on_ray
from piflog.sim.run_config import Row, SweepConfig, trial_start_ns
from piflog.sim.shards import ShardScheduler, ShardTask, shard_name
from piflog.sim.trial import TrialResult, TrialSpec, record_trial, run_trial
from piflog.sim.world import Scene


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
