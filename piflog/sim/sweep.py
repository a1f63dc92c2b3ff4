"""The sweep: every (x, phi) cell of a grid, ``reps`` times under noise, each trial recorded.

::

    config = SweepConfig.new(Grid.paper(), reps=5, seed=1)
    summary = run_sweep(config, "recordings/sweep-1", workers=2)

A planner over the run engine (:mod:`piflog.sim.runner`, which runs, records and resumes):
:class:`SweepPlanner` asks for the whole trial list at once, cells x-major, then
repetitions, so trial i of it gets the noise seed ``trial_seed(seed, cell, rep)`` and the
virtual time slot ``base_ns + i * TRIAL_SLOT_NS``, whatever the number of workers.

The virtual clock ends where the sweep started (``base_ns`` = the start minus the sweep's
length), so no log time lies in the future. Each shard holds one unbroken run of trial slots
(:class:`~piflog.sim.shards.ShardScheduler`), so shards never overlap in time: opened together
(Foxglove), they make one timeline.

Resume: the session record holds everything a run needs (grid, reps, seed, noise, scene, the
clock base), so :func:`resume_config` rebuilds the config from the folder, and :func:`run_sweep`
runs only the trials without a complete copy there, into new shard files.

Stopping: SIGINT or SIGTERM ends the run cleanly (see :mod:`piflog.sim.pool`): every worker
finishes or drops the trial in hand and closes its shard; :attr:`SweepSummary.stopped_by`
names the signal, and a resume runs the rest.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from piflog.errors import InputError
from piflog.recording import open_dataset
from piflog.recording.messages import SessionRecord
from piflog.scene import SceneConfig
from piflog.sim.pool import StopFlag
from piflog.sim.run_config import SWEEP_FORMAT, Row, SweepConfig, trial_spec
from piflog.sim.runner import Batch, RunStart, Trial, run_planner
from piflog.sim.shards import existing_shards
from piflog.sim.trial import TrialSpec


def sweep_trials(config: SweepConfig) -> list[Trial]:
    """Every trial of the sweep, in the fixed order: cells x-major, repetitions 1..reps."""
    return [
        Trial(params, rep) for params in config.grid.cells() for rep in range(1, config.reps + 1)
    ]


def plan_trials(config: SweepConfig) -> list[TrialSpec]:
    """Every trial of the sweep in its order, each with its seed, the perturbation drawn from
    it and its clock slot (its place in the order)."""
    return [trial_spec(config, t.params, t.rep, i) for i, t in enumerate(sweep_trials(config))]


class SweepPlanner:
    """The grid sweep as a planner: one batch, every trial of the sweep; no decision records."""

    record_channel = None

    def __init__(self, config: SweepConfig) -> None:
        self.trials = sweep_trials(config)
        self.asked = False

    def ask(self) -> Batch | None:
        if self.asked:
            return None
        self.asked = True
        return Batch(tuple(self.trials))

    def tell(self, rows: Sequence[Row]) -> None:
        """Nothing to decide: the sweep's plan is fixed."""


def session_config(session: SessionRecord) -> SweepConfig:
    """The config a sweep's session record describes (for ``--resume``)."""
    extra = session.extra
    if session.source == "sim" and extra.get("format") not in (None, SWEEP_FORMAT):
        raise NotASweepError(
            f"recording is a {extra['format']} session, not a sweep",
            recorded_format=extra["format"],
        )
    if extra.get("format") != SWEEP_FORMAT or session.source != "sim":
        raise NotASweepError("recording is not a piflog sim sweep (no sweep record to resume)")
    if session.grid is None or session.reps is None or session.seed is None:
        raise NotASweepError("recording's sweep record lacks its grid, reps or seed")
    return SweepConfig(
        grid=session.grid,
        reps=session.reps,
        seed=session.seed,
        scene=SceneConfig.from_dict(session.scene, where="the recorded scene"),
        image_rate_hz=float(extra.get("image_rate_hz", 0.0)),
        servo=bool(extra.get("servo", False)),
        blind=session.blind,
        session_id=session.session_id,
        base_ns=int(extra["base_ns"]),
    )


class NotASweepError(InputError):
    """A folder to resume holds no sweep; ``recorded_format``: the session format of the run
    it holds instead (another planner's, e.g. ``piflog.learn/1``), if any."""

    def __init__(self, message: str, *, recorded_format: str | None = None) -> None:
        super().__init__(message)
        self.recorded_format = recorded_format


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


class ResumeConflictError(InputError):
    """An option given to a resume disagrees with the sweep's stored config."""

    def __init__(self, folder: Path, name: str, recorded: str) -> None:
        self.name = name  # the config's name: grid, reps, seed, image_rate_hz
        self.recorded = recorded
        super().__init__(f"{name} conflicts with {folder} (recorded with {recorded})")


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
    config = session_config(sessions[0])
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
    planner = SweepPlanner(config)
    planned = len(planner.trials)
    wanted = (os.cpu_count() or 1) if workers is None else workers
    # no worker without a trial to run (it would build its scene for nothing)
    n_workers = min(wanted, planned) if wanted >= 1 and planned else wanted
    rows: list[dict[str, Any]] = []

    def started(start: RunStart) -> None:
        if on_start is not None:
            on_start(start.to_run, start.recorded)

    def collect(row: dict[str, Any]) -> None:
        rows.append(row)
        if on_result is not None:
            on_result(row)

    run = run_planner(
        planner, config, out_dir, workers=n_workers, resume=resume, backend=backend,
        on_start=started, on_trial=collect, stop=stop,
    )  # fmt: skip
    folder = run.out_dir
    if folder is not None and folder.is_dir() and existing_shards(folder):
        table = open_dataset(folder).trials()
        table = table.filter(table["session"] == config.session_id)
        complete, successes = table.height, int(table["success"].sum())
    elif folder is not None:
        complete, successes = 0, 0
    else:
        complete, successes = len(rows), sum(bool(r["success"]) for r in rows)
    return SweepSummary(
        out_dir=None if out_dir is None else Path(out_dir),
        planned=planned,
        already_done=run.recorded,
        ran=run.ran,
        successes=successes,
        complete=complete,
        elapsed_s=run.elapsed_s,
        workers=run.workers,
        seed=config.seed,
        session_id=config.session_id,
        stopped_by=run.stopped_by,
    )


def default_out_dir(root: str | Path = "recordings") -> Path:
    """``recordings/sweep-<UTC timestamp>``: a rerun never collides."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    return Path(root) / f"sweep-{stamp}"
