"""Benchmark `piflog fit`: does it recover a stand-in robot's scene from its labels?

::

    python tests/bench/bench_fit.py                          # crate position sigma 2.0 (base 3.5)
    python tests/bench/bench_fit.py --standin geometry.hole_clearance_mm=1.2 \
        --params geometry.hole_clearance_mm
    python tests/bench/bench_fit.py --params noise.crate_pos_sigma_mm   # fit the one key

The stand-in robot is the simulator with one scene key changed. Its trials are simulated at
the paper's ten sets (the ten `piflog plan` chose from the README's default sweep) and at six
held-out sets, 200 trials each (:data:`TRUTH_TRIALS`): repeat r's robot counts are trials
10r..10r+9 of each of the ten sets, and the 200 are the truth. Each repeat is fitted as
`piflog fit` fits (:func:`piflog.fit.run.run_batch`, :func:`piflog.fit.likelihood.fit`), on
one of ``--batches`` simulated batches (each a full default fit's batch, its own seed): a batch
is the simulator's side and does not depend on the robot's counts. The held-out predictions
reweight a batch at the held-out sets to each repeat's fitted values.

Printed: the recovery (fitted scene value within 30 % of the truth), the 95 % interval's
coverage, the held-out mean absolute error of the fitted and of the base scene against the
truth and their ratio, and, with an identical stand-in (the base scene itself), how often the
likelihood-ratio test rejects at 5 %. The seconds of one fit (its batch and the fit) are
measured on the first batch. Simulated outcomes are cached in ``--cache``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from piflog.fit.likelihood import NOISE_KEYS, Model, Observed, SimBatch, fit
from piflog.fit.run import FitSettings, run_batch
from piflog.model import ActionParams, Grid
from piflog.scene import SceneConfig
from piflog.sim.pool import StopFlag
from piflog.sim.run_config import SweepConfig, trial_spec
from piflog.sim.worker import run_trials

#: The ten sets `piflog plan` chose from the README's default sweep (2925 trials).
PLAN_SETS = [
    (-0.38, -44.0), (1.9, 44.0), (0.0, -2.0), (-5.0, 22.0), (5.0, -24.0),
    (10.0, -38.0), (-30.0, 2.0), (30.0, -24.0), (30.0, 22.0), (-30.0, -40.0),
]  # fmt: skip
#: Held-out sets: not in the plan, intermediate success in the deep map (sim_truth.json).
HELD_OUT = [(-10.0, -44.0), (-5.0, -36.0), (0.0, 20.0), (5.0, 36.0), (10.0, -44.0), (-5.0, 28.0)]
TRUTH_TRIALS = 200
ROBOT_TRIALS = 10


def _cache_key(*parts: object) -> str:
    return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:16]


def standin_trials(scene: SceneConfig, sets: list[tuple[float, float]], trials: int, seed: int,
                   workers: int, cache: Path) -> np.ndarray:  # fmt: skip
    """(sets, trials) outcomes of the stand-in robot: the scene's own noise, seeds as a sweep
    draws them."""
    path = cache / f"standin-{_cache_key(scene.to_dict(), sets, trials, seed)}.npy"
    if path.is_file():
        cached: np.ndarray = np.load(path)  # np.load is typed Any
        return cached
    config = SweepConfig.new(Grid.paper(), reps=trials, seed=seed, scene=scene, record=False)
    specs, index = [], 0
    for x, phi in sets:
        for rep in range(trials):
            specs.append(trial_spec(config, ActionParams(x, phi), rep, index))
            index += 1
    out: dict[tuple[float, float, int], bool] = {}

    def collect(row: dict[str, Any]) -> None:
        out[(row["x_mm"], row["phi_deg"], row["rep"])] = bool(row["success"])

    run_trials(config, specs, None, workers, 0, collect, StopFlag())
    result = np.array([[out[(x, phi, r)] for r in range(trials)] for x, phi in sets])
    np.save(path, result)
    return result


def batch_for(base: SceneConfig, sets: list[tuple[float, float]], settings: FitSettings,
              workers: int, cache: Path) -> tuple[SimBatch, float]:  # fmt: skip
    """A fit's simulated batch at ``sets`` (cached) and the seconds it took to simulate."""
    key = _cache_key(base.to_dict(), sets, settings.keys, settings.sim_trials, settings.seed,
                     sorted(settings.ranges.items()), settings.grid_points)  # fmt: skip
    path = cache / f"batch-{key}.npz"
    if path.is_file():
        data = np.load(path)
        axes = tuple(data[f"axis{i}"] for i in range(int(data["axes"])))
        batch = SimBatch(data["set_index"], data["noise"], data["proposal"], data["success"], axes)
        return batch, float(data["seconds"])
    where = _observed(sets, np.zeros(len(sets), int))
    start = time.perf_counter()
    ((_, batch),) = run_batch(base, where, settings, workers=workers)
    seconds = time.perf_counter() - start
    # Any values: a ** of str keys could be savez's allow_pickle to mypy; these are axis0, ...
    axis_arrays: dict[str, Any] = {f"axis{i}": a for i, a in enumerate(batch.axes)}
    np.savez(path, set_index=batch.set_index, noise=batch.noise, proposal=batch.proposal_sigmas,
             success=batch.success, axes=len(batch.axes), seconds=seconds,
             **axis_arrays)  # fmt: skip
    return batch, seconds


def _observed(sets: list[tuple[float, float]], successes: np.ndarray, n: int = 10) -> Observed:
    arr = np.array(sets, dtype=float)
    return Observed(arr[:, 0], arr[:, 1], np.full(len(sets), n), np.asarray(successes, int))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--standin", default="noise.crate_pos_sigma_mm=2.0", help="KEY=VALUE")
    ap.add_argument("--params", default=",".join(NOISE_KEYS), help="the keys fitted")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--batches", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/piflog-bench-fit"))
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    key, _, text = args.standin.partition("=")
    truth_value = float(text)
    base = SceneConfig()
    standin = base.with_values({key: truth_value})
    keys = tuple(k for k in args.params.split(",") if k)
    sets = PLAN_SETS + HELD_OUT
    n_fit = len(PLAN_SETS)
    if args.repeats * ROBOT_TRIALS > TRUTH_TRIALS:
        raise SystemExit(f"--repeats: at most {TRUTH_TRIALS // ROBOT_TRIALS}")

    truth = standin_trials(standin, sets, TRUTH_TRIALS, 777, args.workers, args.cache)
    null = standin_trials(base, PLAN_SETS, TRUTH_TRIALS, 778, args.workers, args.cache)
    true_rate = truth.mean(axis=1)
    batches = []
    for b in range(args.batches):
        batch, seconds = batch_for(base, PLAN_SETS, FitSettings(keys=keys, seed=b), args.workers,
                                   args.cache)  # fmt: skip
        batches.append((batch, seconds))
    held_batch, _ = batch_for(base, HELD_OUT, FitSettings(keys=keys, seed=99), args.workers,
                              args.cache)  # fmt: skip
    values = {k: float(base.value(k)) for k in (*NOISE_KEYS, *keys)}
    held_model = Model(held_batch, _observed(HELD_OUT, np.zeros(len(HELD_OUT))), keys, values)
    base_held, _ = held_model.predict(values)

    rows = []
    fit_seconds = []
    for r in range(args.repeats):
        batch = batches[r % len(batches)][0]
        robot = truth[:n_fit, r * ROBOT_TRIALS : (r + 1) * ROBOT_TRIALS].sum(axis=1)
        start = time.perf_counter()
        result = fit(Model(batch, _observed(PLAN_SETS, robot), keys, values))
        fit_seconds.append(time.perf_counter() - start)
        fitted = {k.key: k for k in result.keys}
        scene_values = {**values, **result.scene_values()}
        held, _ = held_model.predict(scene_values)
        k = fitted.get(key)
        null_robot = null[:, r * ROBOT_TRIALS : (r + 1) * ROBOT_TRIALS].sum(axis=1)
        null_fit = fit(Model(batch, _observed(PLAN_SETS, null_robot), keys, values))
        rows.append(
            {
                "repeat": r,
                "robot": robot.tolist(),
                "fitted": None if k is None else k.scene_value,
                "mle": None if k is None else k.fitted,
                "lower": None if k is None else k.lower,
                "upper": None if k is None else k.upper,
                "identified": None if k is None else k.identified,
                "p_value": result.p_value,
                "mae_fitted": float(np.abs(held - true_rate[n_fit:]).mean()),
                "mae_base": float(np.abs(base_held - true_rate[n_fit:]).mean()),
                "null_p_value": null_fit.p_value,
                "keys": {
                    f.key: [
                        round(f.scene_value, 3),
                        round(f.lower, 3),
                        round(f.upper, 3),
                        f.identified,
                    ]
                    for f in result.keys
                },
            }
        )
        print(json.dumps(rows[-1]))
    # the method's own noise: the first repeat's counts fitted on each batch (each its own
    # draws); its spread against the interval's width says how much the simulation adds
    robot0 = truth[:n_fit, :ROBOT_TRIALS].sum(axis=1)
    on_each = []
    for batch, _ in batches:
        result = fit(Model(batch, _observed(PLAN_SETS, robot0), keys, values))
        k = next((f for f in result.keys if f.key == key), None)
        if k is not None:
            on_each.append((k.fitted, k.upper - k.lower))
    # the labels' own limit (Cramer-Rao): the Fisher information of 10 trials a set about
    # the differing key at its true value, from the first batch's predictions
    probe = Model(batches[0][0], _observed(PLAN_SETS, np.zeros(n_fit)), keys, values)
    step = 0.05 * truth_value
    p_at, _ = probe.predict({**values, key: truth_value})
    slope = (
        probe.predict({**values, key: truth_value + step})[0]
        - probe.predict({**values, key: truth_value - step})[0]
    ) / (2 * step)
    information = ROBOT_TRIALS * float(np.sum(slope**2 / (p_at * (1 - p_at))))
    bound_se = 1 / np.sqrt(information) if information > 0 else float("inf")
    within = [
        row["fitted"] is not None and abs(row["fitted"] / truth_value - 1) <= 0.3 for row in rows
    ]
    covered = [
        row["lower"] is not None and row["lower"] <= truth_value <= row["upper"] for row in rows
    ]
    mae_fit = float(np.mean([row["mae_fitted"] for row in rows]))
    mae_base = float(np.mean([row["mae_base"] for row in rows]))
    figures = {
        "standin": args.standin,
        "params": list(keys),
        "repeats": args.repeats,
        "batches": args.batches,
        "recovered_within_30pct": float(np.mean(within)),
        "interval_covers_truth": float(np.mean(covered)),
        "identified": float(np.mean([bool(row["identified"]) for row in rows])),
        "held_out_mae_fitted": mae_fit,
        "held_out_mae_base": mae_base,
        "held_out_ratio": mae_base / mae_fit if mae_fit > 0 else float("inf"),
        "null_rejections_at_5pct": float(np.mean([row["null_p_value"] < 0.05 for row in rows])),
        "standin_rejections_at_5pct": float(np.mean([row["p_value"] < 0.05 for row in rows])),
        "batch_seconds": [round(s, 1) for _, s in batches],
        "cramer_rao_se": bound_se,
        "cramer_rao_within_30pct": float(2 * stats.norm.cdf(0.3 * truth_value / bound_se) - 1),
        "mle_across_batches": [round(v, 3) for v, _ in on_each],
        "interval_width_across_batches": [round(w, 3) for _, w in on_each],
        "fit_seconds_median": float(np.median(fit_seconds)),
        "truth_rates": [round(float(v), 3) for v in true_rate],
    }
    print(json.dumps(figures, indent=1))
    if args.json:
        args.json.write_text(json.dumps({"figures": figures, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
