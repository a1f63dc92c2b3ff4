"""Large simulated sweeps in piflog's real format, fast: the recorder's own writer fed synthetic
trials, no simulator. Each trial has what a simulated one has, smaller: its start (the sweep's
seed and perturbation), the four phases, one batch of contact forces per phase, the ground-truth
poses of the crate marker M3 (and the crate) on /world/tf, and its outcome.

    write_sweep(folder, trials=100_000, shards=4)

The outcome follows :func:`synthetic_sweep.success_probability`; the marker moves more in a
failed trial than in a successful one, as in :mod:`synthetic_sweep`.
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from synthetic_sweep import MARKER_P0, SMALL_MM, SPIKE_MM, success_probability

from piflog.model import ActionParams, Grid, OutcomeLabel, TrialOutcome
from piflog.recording import Recorder
from piflog.sim.run_config import SweepConfig, trial_spec

PHASES = ("approach", "tilt", "insert", "release")
SLOT_NS = 2_000_000_000
FORCE_SAMPLES = 12  # per phase
POSE_SAMPLES = 16  # per trial, on /world/tf


def sweep_config(trials: int, seed: int = 11) -> SweepConfig:
    """A paper-grid sweep with enough reps for ``trials`` trials (the last rep cut short)."""
    grid = Grid.paper()
    reps = max(1, math.ceil(trials / len(grid)))
    return SweepConfig.new(grid, reps=reps, seed=seed, base_ns=1_700_000_000_000_000_000)


def _trial_plan(config: SweepConfig, trials: int) -> list[tuple[ActionParams, int]]:
    """The sweep's trials in order: rep-major, so that a cut keeps every cell covered."""
    cells = config.grid.cells()
    return [(cells[i % len(cells)], i // len(cells) + 1) for i in range(trials)]


def _write_shard(folder: str, shard: int, trials: int, first: int, total: int) -> int:
    config = sweep_config(total)
    plan = _trial_plan(config, total)[first : first + trials]
    rng = np.random.default_rng([config.seed, shard])
    path = Path(folder) / f"shard-{shard:03d}.mcap"
    s = np.linspace(0.0, 1.0, POSE_SAMPLES)
    bump = np.exp(-(((s - 0.6) / 0.08) ** 2))
    with Recorder(path, config.session_info(shard)) as rec:
        for k, (params, rep) in enumerate(plan):
            index = first + k
            spec = trial_spec(config, params, rep, index)
            t0 = config.base_ns + index * SLOT_NS
            p = float(success_probability(params.x_mm, params.phi_deg))
            ok = bool(rng.random() < p)
            with rec.trial(
                params, rep=rep, seed=spec.seed, key=spec.key, perturbation=spec.perturbation,
                time_ns=t0,
            ) as trial:  # fmt: skip
                peak = 180.0 * (1 - p) + rng.normal(0, 3)
                for i, phase in enumerate(PHASES):
                    start, end = t0 + i * SLOT_NS // 8, t0 + (i + 1) * SLOT_NS // 8
                    trial.log_phase(phase, index=i, start_ns=start, end_ns=end)
                    t = np.linspace(start + 1, end, FORCE_SAMPLES).astype(np.int64)
                    hole = np.abs(rng.normal(peak * (i == 2), 1.0, FORCE_SAMPLES))
                    trial.log_contact_forces(
                        t, hole_n=hole, crate_n=hole / 2, hole_filtered_n=hole,
                        crate_filtered_n=hole / 2, contact_n=hole, contact_filtered_n=hole,
                        filter="moving_average_10ms",
                    )  # fmt: skip
                spike_mm = SMALL_MM if ok else SPIKE_MM
                move = (spike_mm * bump + rng.normal(0, 0.02, POSE_SAMPLES)) / 1000
                m3 = MARKER_P0 * (1 + move / np.linalg.norm(MARKER_P0))[:, None]
                half = np.radians(2.0 * bump * (not ok)) / 2
                quat = np.stack([0 * half, 0 * half, np.sin(half), np.cos(half)], axis=1)
                crate = m3 - MARKER_P0 + np.array([0.5, 0.0, 0.7])
                t = (
                    t0
                    + 1000
                    + np.arange(POSE_SAMPLES, dtype=np.int64) * (SLOT_NS // 2 // POSE_SAMPLES)
                )
                trial.log_transform_series(
                    t, {"crate": (crate, quat), "marker_m3": (m3, quat)}, parent="world"
                )
                trial.set_outcome(
                    TrialOutcome(
                        success=ok,
                        d=OutcomeLabel.SUCCESS_NO_FORCE if ok else OutcomeLabel.FAILURE,
                        max_hole_force_n=max(0.0, peak),
                        max_crate_force_n=max(0.0, peak / 2),
                        max_contact_force_n=max(0.0, peak),
                        crate_disp_mm=spike_mm,
                        crate_rot_deg=2.0 * (not ok),
                        reason="inserted" if ok else "stuck",
                    ),
                    end_ns=t0 + SLOT_NS - 1,
                )
    return trials


def write_sweep(folder: Path, trials: int, *, shards: int = 4, workers: int = 2) -> int:
    """Write ``trials`` trials into ``shards`` files of ``folder`` (which must not hold any),
    in ``workers`` processes. Returns the number of trials."""
    folder.mkdir(parents=True, exist_ok=True)
    shards = max(1, min(shards, trials))
    sizes = [trials // shards + (i < trials % shards) for i in range(shards)]
    firsts = np.cumsum([0, *sizes[:-1]]).tolist()
    if workers <= 1:
        return sum(
            _write_shard(str(folder), i, n, f, trials)
            for i, (n, f) in enumerate(zip(sizes, firsts, strict=True))
        )
    with ProcessPoolExecutor(workers) as pool:
        jobs = [
            pool.submit(_write_shard, str(folder), i, n, f, trials)
            for i, (n, f) in enumerate(zip(sizes, firsts, strict=True))
        ]
        return sum(j.result() for j in jobs)
