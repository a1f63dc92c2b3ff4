"""`piflog fit` as a library call: fit the simulator's scene to labelled trials.

::

    observed = observed_counts(open_dataset(["recordings/robot"]).trials())
    result = fit_scene(observed, SceneConfig(), FitSettings(), workers=2)
    result.scene                     # the fitted SceneConfig (write it with result.to_yaml())

The batch (:func:`simulate_batch`) runs, at every observed set, trials whose noise values are
drawn from the proposal mixture of :mod:`piflog.fit.likelihood`, on the simulator's workers
without recording (the physics of ``piflog record sim``, nothing written). Keys that are not
noise sigmas are run at every point of a grid over their search range with the same draws;
``--pivot both`` runs the whole batch once per crate pivot, again with the same draws.

Layer: above sim and analysis (it drives the simulator; its statistics are numbers only).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from itertools import product
from typing import Any

import numpy as np
import polars as pl

from piflog.errors import InputError
from piflog.fit.likelihood import (
    NOISE_KEYS,
    FitResult,
    Model,
    Observed,
    SimBatch,
    draw_noise,
    fit,
    proposal_sigmas,
)
from piflog.model import AXES, ActionParams, BodyPerturbation, Grid, Perturbation
from piflog.scene import CratePivot, SceneConfig
from piflog.sim.pool import StopFlag
from piflog.sim.run_config import Row, SweepConfig
from piflog.sim.trial import TrialSpec
from piflog.sim.worker import run_trials

#: Simulated trials a fit runs by default, over all sets, grid points and pivots: ~2.5 minutes
#: on 2 cores (docs/parts/robot.md).
SIM_TRIALS = 6000
#: Grid points per key that is not a noise sigma (its values are simulated, not reweighted).
GRID_POINTS = 5
#: A key that is not a noise sigma is searched over this share of its base value each way.
GRID_SPAN = 0.5
#: Fewer simulated trials per set and grid point than this give predictions too noisy to fit.
MIN_TRIALS_PER_SET = 40
#: Sets closer than this (mm, deg) are one set.
SET_DECIMALS = 2

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class FitSettings:
    """What to fit: the keys (default the four noise sigmas), an explicit search range per
    key that is not a sigma (default base +- 50 %), the crate pivot (None: the base scene's;
    "both": each, compared by likelihood), the simulation's size and seed."""

    keys: tuple[str, ...] = NOISE_KEYS
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict)
    pivot: CratePivot | str | None = None
    sim_trials: int = SIM_TRIALS
    grid_points: int = GRID_POINTS
    seed: int = 0


@dataclass(frozen=True)
class PivotFit:
    pivot: str
    result: FitResult
    batch: SimBatch


@dataclass(frozen=True)
class SceneFit:
    """The fit: per pivot tried its :class:`FitResult`; the chosen pivot (the likelier); the
    base and fitted scenes; what it was fitted to."""

    base: SceneConfig
    scene: SceneConfig
    pivot: str
    fits: tuple[PivotFit, ...]
    observed: Observed
    settings: FitSettings

    @property
    def result(self) -> FitResult:
        return next(f.result for f in self.fits if f.pivot == self.pivot)


# --------------------------------------------------------------------------- the labels


def observed_counts(table: pl.DataFrame, what: str = "the recordings") -> Observed:
    """The labelled trials of a trial table (:meth:`piflog.recording.Dataset.trials`) counted
    per set: a real trial by its latest label (d >= 2 a success; unlabelled ones left out), a
    simulated one by the simulator's verdict. One kind at a time: a fit is to one robot."""
    labelled = table.filter(pl.col("success").is_not_null())
    if labelled.is_empty():
        raise InputError(
            f"{what}: no labelled trial to fit to (label real trials with `piflog label`, "
            f"or record them with `piflog record real`)"
        )
    kinds = set(labelled["source"].to_list())
    if "sim" in kinds and len(kinds) > 1:
        raise InputError(
            f"{what}: simulated and real trials together; fit to one kind (give the real "
            f"sessions, or a simulated stand-in, not both)"
        )
    counts = (
        labelled.with_columns(
            pl.col("x_mm").round(SET_DECIMALS), pl.col("phi_deg").round(SET_DECIMALS)
        )
        .group_by("x_mm", "phi_deg")
        .agg(trials=pl.len(), successes=pl.col("success").cast(pl.Int64).sum())
        .sort("x_mm", "phi_deg")
    )
    return Observed(
        x_mm=counts["x_mm"].to_numpy().astype(float),
        phi_deg=counts["phi_deg"].to_numpy().astype(float),
        trials=counts["trials"].to_numpy().astype(int),
        successes=counts["successes"].to_numpy().astype(int),
    )


# --------------------------------------------------------------------------- the keys


def check_keys(base: SceneConfig, settings: FitSettings) -> dict[str, np.ndarray]:
    """Validate the keys against the base scene; the grid of values of every key that is not
    a noise sigma (``GRID_POINTS`` values over its range, each a valid scene)."""
    if not settings.keys:
        raise InputError(
            "--params: no key given; expected scene keys like noise.crate_pos_sigma_mm"
        )
    numeric = set(base.numeric_keys())
    axes: dict[str, np.ndarray] = {}
    for key in settings.keys:
        value = base.value(key)  # unknown: named with the nearest
        if key not in numeric:
            raise InputError(f"--params {key}: {value!r} is not a number; a fit varies numbers")
        if isinstance(value, int):
            raise InputError(
                f"--params {key}: an integer setting ({value}), not a quantity a fit can vary"
            )
        if key in NOISE_KEYS:
            if value <= 0:
                raise InputError(
                    f"--params {key}: 0 in the base scene; a sigma is fitted as a multiple "
                    f"of its base value, so give the base scene a value > 0"
                )
            continue
        lo, hi = settings.ranges.get(key, (value * (1 - GRID_SPAN), value * (1 + GRID_SPAN)))
        if not lo < hi:
            raise InputError(f"--params {key}={lo:g}:{hi:g}: expected LOW < HIGH")
        values = np.linspace(lo, hi, settings.grid_points)
        for v in (lo, hi):  # the ends must be valid scenes
            base.with_values({key: float(v)}, where=f"--params {key}={v:g}")
        axes[key] = values
    for key in settings.ranges:
        if key not in settings.keys or key in NOISE_KEYS:
            raise InputError(
                f"--params {key}: a search range is for a fitted key that is not a noise "
                f"sigma (sigmas search 0.2-2x their base)"
            )
    return axes


def pivots(base: SceneConfig, settings: FitSettings) -> list[CratePivot]:
    if settings.pivot is None:
        return [base.noise.crate_pivot]
    if settings.pivot == "both":
        return ["hole", "crate"]
    if settings.pivot not in ("hole", "crate"):
        raise InputError(f"--pivot {settings.pivot}: expected both, hole or crate")
    return [settings.pivot]  # type: ignore[list-item]


# --------------------------------------------------------------------------- the batch


def batch_plan(
    observed: Observed, settings: FitSettings, axes: dict[str, np.ndarray], pivot_count: int
) -> int:
    """Simulated trials per set (the same at each grid point and pivot)."""
    points = math.prod(len(a) for a in axes.values()) * pivot_count
    per_set = settings.sim_trials // (observed.sets * points)
    if per_set < MIN_TRIALS_PER_SET:
        raise InputError(
            f"--sim-trials {settings.sim_trials}: {per_set} per set and grid point for "
            f"{observed.sets} sets x {points} grid points; give at least "
            f"{MIN_TRIALS_PER_SET * observed.sets * points}"
        )
    return per_set


def _draw_specs(
    observed: Observed, sigmas: np.ndarray, per_set: int, seed: int
) -> tuple[list[TrialSpec], np.ndarray, np.ndarray]:
    """The batch's trials: per set ``per_set`` perturbations (axes uniform, values from the
    proposal), the same for every grid point and pivot; with their set index and values."""
    rng = np.random.default_rng([seed, 0xF17])
    total = observed.sets * per_set
    values = draw_noise(rng, sigmas, total)
    axes = rng.integers(3, size=(total, 4))
    set_index = np.repeat(np.arange(observed.sets), per_set)
    specs = []
    for i in range(total):
        j = int(set_index[i])
        a, v = axes[i], values[i]
        perturbation = Perturbation(
            crate=BodyPerturbation(AXES[a[0]], float(v[0]), AXES[a[1]], float(v[1])),
            bottle=BodyPerturbation(AXES[a[2]], float(v[2]), AXES[a[3]], float(v[3])),
        )
        params = ActionParams(float(observed.x_mm[j]), float(observed.phi_deg[j]))
        specs.append(TrialSpec(params, i, seed, i, perturbation))
    return specs, set_index, values


def run_batch(
    base: SceneConfig,
    observed: Observed,
    settings: FitSettings,
    *,
    workers: int,
    stop: StopFlag | None = None,
    progress: Progress | None = None,
) -> list[tuple[CratePivot, SimBatch]]:
    """The simulated batch per pivot (module docstring)."""
    axes = check_keys(base, settings)
    tried = pivots(base, settings)
    per_set = batch_plan(observed, settings, axes, len(tried))
    fitted = [k in settings.keys for k in NOISE_KEYS]
    base_sigmas = [float(base.value(k)) for k in NOISE_KEYS]
    sigmas = proposal_sigmas(base_sigmas, fitted)
    specs, set_index, values = _draw_specs(observed, sigmas, per_set, settings.seed)
    grid = list(product(*axes.values())) or [()]
    total, done = len(specs) * len(grid) * len(tried), 0
    stop = stop if stop is not None else StopFlag()
    out = []
    for pivot in tried:
        success = np.zeros((len(grid), len(specs)), dtype=bool)
        for g, point in enumerate(grid):
            scene = base.with_values(
                {"noise.crate_pivot": pivot, **dict(zip(axes, map(float, point), strict=True))},
                where="fit",
            )
            config = SweepConfig.new(Grid.paper(), reps=1, seed=settings.seed, scene=scene,
                                     record=False)  # fmt: skip
            outcome: dict[int, bool] = {}

            def collect(row: Row, outcome: dict[int, bool] = outcome) -> None:
                nonlocal done
                outcome[int(row["rep"])] = bool(row["success"])
                done += 1
                if progress is not None:
                    progress(done, total)

            run_trials(config, specs, None, workers, 0, collect, stop)
            if stop.is_set():
                raise KeyboardInterrupt
            success[g] = [outcome[i] for i in range(len(specs))]
        batch = SimBatch(set_index, values, sigmas, success, tuple(axes.values()))
        out.append((pivot, batch))
    return out


def fit_scene(
    observed: Observed,
    base: SceneConfig,
    settings: FitSettings,
    *,
    workers: int,
    stop: StopFlag | None = None,
    progress: Progress | None = None,
) -> SceneFit:
    """Simulate the batch, fit per pivot, keep the likelier pivot's scene."""
    batches = run_batch(base, observed, settings, workers=workers, stop=stop, progress=progress)
    values = {k: float(base.value(k)) for k in (*NOISE_KEYS, *settings.keys)}
    fits = tuple(
        PivotFit(pivot, fit(Model(batch, observed, settings.keys, values)), batch)
        for pivot, batch in batches
    )
    best = max(fits, key=lambda f: f.result.loglik_max)
    scene = base.with_values(
        {"noise.crate_pivot": best.pivot, **best.result.scene_values()}, where="fit"
    )
    return SceneFit(base, scene, best.pivot, fits, observed, settings)


def summary(fitted: SceneFit, sources: Sequence[str]) -> dict[str, Any]:
    """The fit as one JSON document (``piflog fit --json``)."""
    result = fitted.result
    return {
        "params": {
            k.key: {
                "start": k.start,
                "fitted": k.fitted,
                "lower": k.lower,
                "upper": k.upper,
                "identified": k.identified,
                "changed": k.changed,
                "range": [k.low_edge, k.high_edge],
            }
            for k in result.keys
        },
        "pivot": fitted.pivot,
        "pivots": {f.pivot: f.result.loglik_max for f in fitted.fits},  # the likelier is kept
        "trials": int(fitted.observed.trials.sum()),
        "sets": fitted.observed.sets,
        "loglik_base": result.loglik_base,
        "loglik_fitted": result.loglik_fitted,
        "loglik_max": result.loglik_max,
        "p_value": result.p_value,
        "sim_trials": int(sum(f.batch.success.size for f in fitted.fits)),
        "sources": list(sources),
        "sets_table": [s.__dict__ for s in result.sets],
    }
