"""What decides a simulated run's trials: :class:`SweepConfig` (stored in every shard's
session record), and each trial's spec from it: its noise seed, its perturbation and its slot
on the virtual clock.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from piflog.errors import InputError
from piflog.model import ActionParams, Grid, Perturbation, trial_seed
from piflog.recording import SessionInfo
from piflog.scene import SceneConfig
from piflog.sim.trial import TRIAL_SLOT_NS, TrialSpec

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
