"""`piflog learn` as a library call: the incremental learner driving the simulator's workers.

::

    session = LearnSession.new(Grid.paper(), seed=1)
    summary = run_learning(session, "recordings/learn-1", workers=2)
    summary.result                       # what DIR/learn.json holds

The learner (:mod:`piflog.learn.learner`) decides each round from (seed, round) and the
outcomes of the earlier rounds; :class:`LearnPlanner` puts it over the run engine
(:func:`piflog.sim.runner.run_planner`: a batch per round), which runs the trials on the
simulator's workers (or Ray actors) and records everything in the ordinary format:

- ``DIR/shard-NNN.mcap``: the trials, a shard per worker (and more per resume), as a sweep
  records them: trial k of the run (rounds in order, each round's requests in order) has the
  clock slot ``base + k * 10 s`` and the seed ``trial_seed(seed, cell, rep)``; the session
  record marks a learning session (``extra.format = piflog.learn/1``, the settings under
  ``extra.learn``).
- ``DIR/rounds-NNN.mcap``: the runner's file of the same session, one message per round on
  ``/piflog/learn/round`` (schema ``LearnRound``), each on disk before its trials run.
- ``DIR/learn.json``: :meth:`~piflog.learn.learner.Learner.result` once the learner stopped,
  with the scene and piflog's version.

``piflog analyze DIR`` and ``piflog view DIR`` read the folder as any other: the rounds file
holds no trial. The same seed gives the same trial table whatever the worker count. A resume
(after a kill -9 or a Ctrl-C) asks the learner again from round 0 and answers every recorded
trial from the folder (the runner's replay), runs the interrupted round's missing trials and
goes on: the decisions an uninterrupted run would have made.

Layer: above sim and analysis (it drives the simulator; its learner is built on analysis).
"""

from __future__ import annotations

import json
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import piflog
from piflog.errors import InputError
from piflog.files import replacing
from piflog.learn.config import LearnConfig
from piflog.learn.learner import Learner
from piflog.learn.rounds import Round, TrialObservation
from piflog.model import ActionParams, Grid
from piflog.recording import channels as ch
from piflog.recording import open_dataset
from piflog.recording.messages import LearnRoundRecord, SessionRecord, plain_json
from piflog.scene import SceneConfig
from piflog.sim.pool import StopFlag
from piflog.sim.run_config import Row, SweepConfig, clock_origin, trial_perturbation
from piflog.sim.runner import Batch, RunStart, Trial, run_planner
from piflog.sim.shards import ROUNDS_PATTERN

#: A learning session's shards (``piflog learn``): the same trials, chosen round by round.
LEARN_FORMAT = "piflog.learn/1"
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
            session_format=LEARN_FORMAT,
            session_extra={"learn": {"config": self.config.to_dict()}},
            notes="piflog learn",
        )

    @classmethod
    def from_session(cls, record: SessionRecord) -> LearnSession:
        """The session a learning run's record describes (for a resume)."""
        extra = record.extra
        if extra.get("format") != LEARN_FORMAT or record.grid is None or record.seed is None:
            raise InputError("recording is not a piflog learning session")
        return cls(
            grid=record.grid,
            seed=record.seed,
            config=LearnConfig.from_dict(extra["learn"]["config"]),
            scene=SceneConfig.from_dict(record.scene, where="the recorded scene"),
            session_id=record.session_id,
            base_ns=int(extra["base_ns"]),
        )


@dataclass(frozen=True)
class LearnSummary:
    """What a run did. Its trials on disk (:attr:`kept`) are the recorded ones and the ones
    run now; ``result["trials_used"]`` counts only the complete rounds', so after an
    interruption mid-round :attr:`in_round` more are kept (a resume tells them again)."""

    out_dir: Path
    result: dict[str, Any]  # learn.json's content (``stopped`` None: interrupted)
    ran: int  # trials run now
    already_done: int  # trials recorded before (a resume), complete rounds' or not
    elapsed_s: float
    workers: int
    stopped_by: Any = None  # the signal that interrupted the run, if one did
    sets_tried: int = 0  # distinct parameter sets with at least one trial

    @property
    def finished(self) -> bool:
        return self.result.get("stopped") is not None

    @property
    def kept(self) -> int:
        """Trials of this session on disk: recorded before and run now."""
        return self.already_done + self.ran

    @property
    def in_round(self) -> int:
        """Trials kept of the round in progress (0 once it is complete)."""
        return self.kept - int(self.result["trials_used"])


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


def _observation(row: Row, config: SweepConfig) -> TrialObservation:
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


def round_record(record: dict[str, Any]) -> LearnRoundRecord:
    """The learner's decision (:meth:`Learner.propose`'s plain record) as the record logged;
    through its JSON, so that numpy values read as the JSON numbers they are written as."""
    return LearnRoundRecord.decode(json.dumps(plain_json(record), allow_nan=False))


class LearnPlanner:
    """The learner as a planner (:class:`piflog.sim.runner.Planner`): a batch per round, its
    decision record on ``/piflog/learn/round``, then the final, empty round, then None.
    ``on_round(round, learner)`` once a round's trials are all in, from :attr:`live` on (a
    resume's replayed rounds are not announced again)."""

    record_channel = ch.LEARN_ROUND

    def __init__(
        self,
        learner: Learner,
        config: SweepConfig,
        on_round: Callable[[Round, Learner], None] | None = None,
    ) -> None:
        self.learner = learner
        self.config = config
        self.on_round = on_round
        self.live = False
        self._final_asked = False
        self.sets: set[tuple[float, float]] = set()  # the sets with a trial told

    def ask(self) -> Batch | None:
        if self._final_asked:
            return None
        plan = self.learner.propose()
        self._final_asked = not plan.requests
        trials = tuple(Trial(r.params, r.rep) for r in plan.requests)
        return Batch(trials, record=round_record(plan.record))

    def tell(self, rows: Sequence[Row]) -> None:
        self.sets.update((float(row["x_mm"]), float(row["phi_deg"])) for row in rows)
        plan = self.learner.pending
        self.learner.update([_observation(row, self.config) for row in rows])
        if plan is None or self.learner.pending is not None:
            return  # the round goes on
        if self.live and self.on_round is not None:
            self.on_round(plan, self.learner)


def run_learning(
    session: LearnSession,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    resume: bool = False,
    backend: str = "local",
    on_start: Callable[[Learner, RunStart], None] | None = None,
    on_trial: Callable[[dict[str, Any]], None] | None = None,
    on_round: Callable[[Round, Learner], None] | None = None,
    stop: StopFlag | None = None,
) -> LearnSummary:
    """Run (or resume) a learning session into ``out_dir``. ``on_start(learner, start)`` once
    before the first trial: a resumed learner holds the recorded trials of complete rounds,
    ``start.recorded`` counts every recorded trial (those of the round in progress too) and
    ``start.to_run`` that round's trials still to run; ``on_trial(row)``
    after each trial; ``on_round(round, learner)`` once a round's trials are all in (and for
    the final, empty round). SIGINT and SIGTERM stop cleanly (shards and the rounds file
    closed; ``stopped_by`` names the signal); a caller that handles the signals passes its own
    ``stop``."""
    folder = Path(out_dir)
    learner = Learner(session.grid, seed=session.seed, config=session.config)
    config = session.sweep_config()
    planner = LearnPlanner(learner, config, on_round)

    def started(start: RunStart) -> None:
        planner.live = True
        if on_start is not None:
            on_start(learner, start)

    run = run_planner(
        planner, config, folder, workers=workers, resume=resume, backend=backend,
        on_start=started, on_trial=on_trial, stop=stop,
    )  # fmt: skip
    if learner.done and on_round is not None:
        on_round(learner.propose(), learner)  # the final, empty round
    result = _with_session(learner.result(), session)
    if learner.done:
        _write_result(folder / RESULT_FILE, result)
    return LearnSummary(
        out_dir=folder,
        result=result,
        ran=run.ran,
        already_done=run.recorded,
        elapsed_s=run.elapsed_s,
        workers=run.workers,
        stopped_by=run.stopped_by,
        sets_tried=len(planner.sets),
    )


def _with_session(result: dict[str, Any], session: LearnSession) -> dict[str, Any]:
    """learn.json: the learner's result with what it ran on (the scene, piflog's version)."""
    return {**result, "scene": session.scene.to_dict(), "piflog_version": piflog.__version__}


def _write_result(path: Path, result: dict[str, Any]) -> None:
    """learn.json, written whole (a temporary file put in place)."""
    text = json.dumps(result, indent=2, allow_nan=False) + "\n"
    if path.exists() and path.read_text("utf-8") == text:
        return  # a resume of a finished run: the same result
    with replacing(path) as tmp:
        tmp.write_text(text, "utf-8")


def read_rounds(out_dir: str | Path) -> list[dict[str, Any]]:
    """Every round record of a learning folder, by round number (the latest copy of each)."""
    folder = Path(out_dir)
    dataset = open_dataset(folder)
    rounds: dict[int, dict[str, Any]] = {}
    for f in dataset.files:
        if ROUNDS_PATTERN.match(f.name):
            for msg in dataset.messages(f, 0, [ch.LEARN_ROUND.topic]):
                if isinstance(msg.data, LearnRoundRecord):
                    rounds[msg.data.round] = msg.data.to_json()
    return [rounds[k] for k in sorted(rounds)]
