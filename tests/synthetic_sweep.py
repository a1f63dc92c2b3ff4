"""Recordings with known outcomes for the analysis tests and benchmarks, made through the
Recorder API (real MCAP files): a simulated sweep whose success map has two separated regions
(the better one between cells, as the paper's [3.5 mm, 5 deg]), and a labelled real session.

The crate marker M3 moves by a known amount in each trial: a contact spike of SPIKE_MM / SPIKE_DEG
for a failed trial, SMALL_MM / SMALL_DEG for a successful one, at 60 % of the trial."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from piflog.model import ActionParams, Grid, OutcomeLabel, Pose, TrialOutcome
from piflog.recording import Recorder, SessionInfo
from piflog.recording import channels as ch

BEST = (3.5, 5.0)
SECOND = (-10.0, -30.0)
SPIKE_MM, SPIKE_DEG = 3.5, 2.8
SMALL_MM, SMALL_DEG = 0.3, 0.2
MARKER_P0 = np.array([0.45, 0.12, 0.78])  # metres, in the parent frame
TRIAL_NS = 2_000_000_000


def success_probability(x: np.ndarray | float, phi: np.ndarray | float) -> np.ndarray:
    x, phi = np.asarray(x, float), np.asarray(phi, float)
    a = 0.98 * np.exp(-(((x - BEST[0]) / 12) ** 2 + ((phi - BEST[1]) / 18) ** 2))
    b = 0.75 * np.exp(-(((x - SECOND[0]) / 10) ** 2 + ((phi - SECOND[1]) / 14) ** 2))
    p: np.ndarray = np.maximum(a, b)  # numpy's stubs type this Any
    return p


def marker_poses(
    n: int, spike_mm: float, spike_deg: float, noise_mm: float, rng: np.random.Generator
) -> list[Pose]:
    """n poses of M3: still, then a smooth bump peaking at 60 % of the poses (on a sample when
    n - 1 is a multiple of 5), then still."""
    s = np.linspace(0, 1, n)
    bump = np.exp(-(((s - 0.6) / 0.06) ** 2))
    poses = []
    for b in bump:
        delta_m = (spike_mm * b + rng.normal(0, noise_mm)) / 1000
        p = MARKER_P0 * (1 + delta_m / np.linalg.norm(MARKER_P0))
        half = np.radians(spike_deg * b) / 2
        poses.append(Pose(tuple(p), (0.0, 0.0, float(np.sin(half)), float(np.cos(half)))))
    return poses


def write_sim_sweep(
    path: Path,
    grid: Grid,
    *,
    reps: int = 5,
    seed: int = 7,
    poses_per_trial: int = 21,
    other_frames: bool = False,
    start_ns: int = 1_700_000_000_000_000_000,
    scene: dict[str, Any] | None = None,
    extra: dict[str, Any] | None = None,
    rate: float = 1.0,
) -> int:
    """A simulated sweep: per cell, round(reps * p) successes; force falls where success is
    likely. Ground-truth M3 poses on /world/tf, with ``other_frames`` also the simulator's
    other bodies in each message (crate, hole, bottle, gripper, M1, M2), as piflog.sim logs
    them. ``scene`` and ``extra``: the session record's (a scene as ``SceneConfig.to_dict()``
    records it; ``extra.format`` as a learn run's); ``rate`` scales every cell's success
    probability (a second run that succeeds less). Returns the number of trials."""
    others = (
        {
            name: Pose((0.1 * i, 0.2, 0.7), (0.0, 0.0, 0.0, 1.0))
            for i, name in enumerate(
                ("crate", "hole", "bottle", "gripper", "marker_m1", "marker_m2")
            )
        }
        if other_frames
        else {}
    )
    rng = np.random.default_rng(seed)
    count = 0
    info = SessionInfo(
        source="sim", seed=seed, grid=grid, reps=reps, scene=scene, extra=extra or {}
    )
    with Recorder(path, info) as rec:
        for cell in grid.cells():
            p = rate * float(success_probability(cell.x_mm, cell.phi_deg))
            wins = round(reps * p)
            for rep in range(1, reps + 1):
                t0 = start_ns + count * TRIAL_NS
                ok = rep <= wins
                with rec.trial(cell, rep=rep, seed=count, time_ns=t0) as trial:
                    if poses_per_trial:
                        spike = (SMALL_MM, SMALL_DEG) if ok else (SPIKE_MM, SPIKE_DEG)
                        poses = marker_poses(poses_per_trial, *spike, 0.0, rng)
                        for k, pose in enumerate(poses):
                            t = t0 + 1000 + k * (TRIAL_NS // 2 // poses_per_trial)
                            trial.log_transforms(
                                {**others, "marker_m3": pose}, parent="world", time_ns=t
                            )
                    force = 180.0 * (1 - p) + rep
                    trial.set_outcome(
                        TrialOutcome(
                            success=ok,
                            d=None,
                            max_hole_force_n=force,
                            max_crate_force_n=force / 2,
                            max_contact_force_n=force,
                        ),
                        end_ns=t0 + TRIAL_NS - 1,
                    )
                count += 1
    return count


def write_real_session(
    path: Path,
    sets: list[tuple[float, float, int]],
    *,
    reps: int = 10,
    blind: bool = False,
    labelled: bool = True,
    poses_per_trial: int = 41,
    seed: int = 3,
    start_ns: int = 1_800_000_000_000_000_000,
    wrench: bool = False,
) -> int:
    """A real session: ``reps`` trials per (x_mm, phi_deg, d) set, labelled d (or not), with
    noisy M3 detections on /markers/poses (0.2 mm tracking noise). With ``wrench``, each trial
    also records a 500 Hz measured wrench as ``record real --wrench`` does: a press of
    :func:`measured_force` N (the simulator's force landscape, with noise) in its middle."""
    rng = np.random.default_rng(seed)
    count = 0
    with Recorder(path, SessionInfo(source="real", blind=blind)) as rec:
        for x, phi, d in sets:
            for rep in range(1, reps + 1):
                t0 = start_ns + count * TRIAL_NS
                with rec.trial(ActionParams(x, phi), rep=rep, time_ns=t0) as trial:
                    spike = (SMALL_MM, SMALL_DEG) if d >= 4 else (SPIKE_MM, SPIKE_DEG)
                    for k, pose in enumerate(marker_poses(poses_per_trial, *spike, 0.2, rng)):
                        t = t0 + 1000 + k * (TRIAL_NS // 2 // poses_per_trial)
                        trial.log_transforms(
                            {"marker_m3": pose},
                            parent="camera",
                            channel=ch.MARKER_POSES,
                            time_ns=t,
                        )
                    label = OutcomeLabel(d) if labelled else None
                    peak = None
                    if wrench:
                        from piflog.sessions.wrench.record import WrenchSeries, record_wrench

                        n = 500  # 1 s at 500 Hz, a 0.2 s press in the middle
                        f = np.full(n, 0.3)
                        f[200:300] = measured_force(x, phi, rng)
                        t_ns = t0 + 1000 + np.arange(n) * 2_000_000
                        series = WrenchSeries(
                            t_ns, np.stack([0 * f, 0 * f, f], 1), np.zeros((n, 3))
                        )
                        peak = record_wrench(trial, series, frame_id="base", rate_hz=500).peak_n
                    trial.set_outcome(
                        TrialOutcome(
                            success=None if label is None else label.is_success,
                            d=label,
                            max_contact_force_n=peak,
                        ),
                        end_ns=t0 + TRIAL_NS - 1,
                    )
                count += 1
    return count


def measured_force(x: float, phi: float, rng: np.random.Generator) -> float:
    """A real trial's peak force (N): the simulated sweep's landscape (180 (1 - p)) scaled by
    0.9, plus 3 N of noise."""
    return float(max(0.0, 162.0 * (1 - success_probability(x, phi)) + rng.normal(0, 3)))


#: The paper's ten verification sets (section 4.2), with plausible labels.
PAPER_REAL_SETS: list[tuple[float, float, int]] = [
    (3.5, 5.0, 5),
    (-10.0, -30.0, 4),
    (-2.5, -15.0, 4),
    (5.0, 25.0, 3),
    (10.0, -30.0, 1),
    (-5.0, -35.0, 1),
    (20.0, 30.0, 0),
    (-25.0, 10.0, 1),
    (15.0, -10.0, 2),
    (-20.0, -40.0, 1),
]
