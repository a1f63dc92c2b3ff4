"""The learner against the paper's sweep and Optuna, part 1: synthetic landscapes.

Per landscape and method, over many seeds: trials used, the true success of the pick, its
regret against the best cell, and certificate coverage (the share of seeds where the truth is
at or above the claimed lower bound), plus the learner's decision time per round.

    python tests/bench/bench_learn.py [--seeds 100] [--landscapes sim-like,two peaks]
                                      [--methods paper,learn,learn-lucb,learn-elimination,optuna]
                                      [--truth tests/bench/data/sim_truth.json]
                                      [--grid paper|SPEC]

Methods, all on the paper grid (13 x 45 cells; ``--grid x=-30:30:5,phi=-44:44:4`` is the
tests' grid) and driven by the same trial runner:

- ``paper``: every cell x 5 repetitions (2925 trials), then ``piflog analyze``'s pick (the
  combined map's best set, its nearest tested cell);
- ``learn``: :class:`piflog.learn.Learner` at its defaults (731 trials, a quarter of the
  paper's sweep; on another grid a quarter of its 5-repetition sweep; top-two Thompson
  sampling); ``learn-lucb`` and ``learn-elimination`` are the other acquisition rules, and
  ``learn-NAME`` (not run unless named) the measured variants of tests/bench/learn_variants.py;
- ``optuna``: Optuna's TPE sampler (seeded) over the cell indices, each of its trials 5
  repetitions of one set scored by their success rate, 146 trials (730 runs): the pick is
  ``study.best_params``.

The certificate is computed afterwards the same way for every method, from the pick's own raw
counts: Robbins' mixture confidence sequence at level (1 - 0.95) / 585 (valid for any method's
adaptive choices and selection). For ``learn`` it is the bound the learner itself claims.

``--truth FILE`` adds one more landscape shaped like the simulator: the per-cell rates of a
cached simulator truth (tests/bench/sim_truth.py's JSON: >= 400-repetition rates where measured,
else 40-repetition ones) as the true success, with trials still drawn by the synthetic runner.

Part 2 (the simulator's ground truth) plugs in through :func:`evaluate`: give it a
:class:`~piflog.learn.landscape.Landscape` measured on the simulator (true success and mean
force per cell) and a ``runner_for(seed)`` that runs trial requests on the simulator.
"""

from __future__ import annotations

import argparse
import gc
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import cast

import numpy as np
import polars as pl

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from piflog.analysis.maps import SearchBox, SimMaps, sim_maps
from piflog.analysis.peaks import Peak, find_peaks
from piflog.learn import LearnConfig, Learner, TrialObservation, TrialRequest
from piflog.learn.bounds import certified_bounds
from piflog.learn.landscape import SYNTHETIC, Landscape, Runner, bernoulli_runner, synthetic
from piflog.model import ActionParams, Grid

sys.path.insert(0, str(Path(__file__).parent))
from baselines import BASELINES
from learn_variants import VARIANTS

CONFIDENCE = 0.95
SWEEP_REPS = 5
OPTUNA_REPS = 5


@dataclass
class Picked:
    """What a method ends with: its pick, the raw counts of every trial it ran, and, for the
    learner, its own claimed bound and decision times."""

    pick: ActionParams
    observations: list[TrialObservation]
    claimed_lower: float | None = None
    stop: str | None = None
    decision_s: list[tuple[float, float]] = field(default_factory=list)  # (wall, CPU)


Method = Callable[[Landscape, Runner, int], Picked]


def counts_at(observations: Sequence[TrialObservation], pick: ActionParams) -> tuple[int, int]:
    mine = [o for o in observations if o.params == pick]
    return len(mine), sum(o.success for o in mine)


def paper_analysis(
    landscape: Landscape, run: Runner
) -> tuple[list[TrialObservation], SimMaps, list[Peak]]:
    """The paper's sweep (every cell x SWEEP_REPS) run by ``run``, and the analysis' own maps
    and peaks of its trials."""
    grid = landscape.grid
    requests = [
        TrialRequest(cell, rep, 0, "sweep")
        for cell in grid.cells()
        for rep in range(1, SWEEP_REPS + 1)
    ]
    observations = run(requests)
    table = pl.DataFrame(
        {
            "x_mm": [o.params.x_mm for o in observations],
            "phi_deg": [o.params.phi_deg for o in observations],
            "success": [o.success for o in observations],
            "max_contact_force_n": [o.contact_force_n for o in observations],
        }
    )
    maps = sim_maps(table, SearchBox.from_values(grid.x_mm, grid.phi_deg))
    return list(observations), maps, find_peaks(maps.product, maps.x, maps.y, maps.cells)


def paper_sweep(landscape: Landscape, run: Runner, seed: int) -> Picked:
    observations, _, (best, *_) = paper_analysis(landscape, run)
    return Picked(ActionParams(best.cell["x_mm"], best.cell["phi_deg"]), observations)


def learner(acquisition: str, cls: type[Learner] = Learner) -> Method:
    def method(landscape: Landscape, run: Runner, seed: int) -> Picked:
        # the benchmark's own results pile up on the heap: keep the collector off them, or
        # its full passes land in the decision times (a `piflog learn` process holds little)
        gc.collect()
        gc.freeze()
        budget = len(landscape.grid) * SWEEP_REPS // 4  # the paper grid: 731, the default
        config = LearnConfig(budget=budget, acquisition=acquisition)
        lr = cls(landscape.grid, seed=seed, config=config)
        observations: list[TrialObservation] = []
        times = []
        while True:
            t, c = time.perf_counter(), time.process_time()
            plan = lr.propose()
            times.append((time.perf_counter() - t, time.process_time() - c))
            if not plan.requests:
                break
            results = run(plan.requests)
            observations += results
            lr.update(results)
        best = lr.result()["best"]
        return Picked(
            ActionParams(best["x_mm"], best["phi_deg"]),
            observations,
            best["lower_bound"],
            lr.stopped,
            times,
        )

    return method


def optuna_tpe(landscape: Landscape, run: Runner, seed: int) -> Picked:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    grid = landscape.grid
    done: dict[ActionParams, int] = {}
    observations: list[TrialObservation] = []

    def objective(trial: optuna.Trial) -> float:
        a = trial.suggest_int("x", 0, len(grid.x_mm) - 1)
        b = trial.suggest_int("phi", 0, len(grid.phi_deg) - 1)
        cell = ActionParams(grid.x_mm[a], grid.phi_deg[b])
        first = done.get(cell, 0)
        results = run([TrialRequest(cell, first + k, 0, "optuna") for k in range(1, 6)])
        done[cell] = first + OPTUNA_REPS
        observations.extend(results)
        return sum(o.success for o in results) / OPTUNA_REPS

    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.TPESampler(seed=seed))
    study.optimize(objective, n_trials=LearnConfig().budget // OPTUNA_REPS)
    best = study.best_params
    return Picked(ActionParams(grid.x_mm[best["x"]], grid.phi_deg[best["phi"]]), observations)


METHODS: dict[str, Method] = {
    "paper": paper_sweep,
    "learn": learner("ttts"),
    "learn-lucb": learner("lucb"),
    "learn-elimination": learner("elimination"),
    "optuna": optuna_tpe,
}
#: Measured and not taken (learn_variants.py), and the baselines of best-arm identification
#: (baselines.py: the learner with only its allocation changed): run only when named in
#: ``--methods``.
VARIANT_METHODS: dict[str, Method] = {
    f"learn-{name}": learner("ttts", cls) for name, cls in {**VARIANTS, **BASELINES}.items()
}


def evaluate(
    landscape: Landscape,
    runner_for: Callable[[int], Runner],
    seeds: Sequence[int],
    methods: dict[str, Method],
) -> list[dict[str, object]]:
    """One row per (method, seed): trials, truth at the pick, regret, the certificate from
    the pick's raw counts (or the learner's own claim) and whether it covers the truth."""
    rows = []
    cells = len(landscape.grid)
    for name, method in methods.items():
        for seed in seeds:
            got = method(landscape, runner_for(seed), seed)
            n, s = counts_at(got.observations, got.pick)
            lower = got.claimed_lower
            if lower is None:
                lower = float(
                    certified_bounds(np.array([s]), np.array([n]), CONFIDENCE, cells)[0][0]
                )
            truth = landscape.truth(got.pick)
            rows.append(
                {
                    "method": name,
                    "seed": seed,
                    "trials": len(got.observations),
                    "truth": truth,
                    "regret": landscape.regret(got.pick),
                    "lower": lower,
                    "covered": truth >= lower,
                    "pick_trials": n,
                    "stop": got.stop,
                    "decision_s": got.decision_s,
                }
            )
    return rows


def report(landscape: Landscape, rows: list[dict[str, object]]) -> None:
    print(f"\n{landscape.name}: best cell {landscape.best:.3f}, {len(landscape.grid)} cells")
    print(
        f"  {'method':28s} {'seeds':>5s} {'trials':>7s} {'truth med':>9s} {'regret med':>10s} "
        f"{'p95':>6s} {'max':>6s} {'coverage':>8s} {'bound med':>9s} {'pick n':>6s}"
    )
    for name in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == name]
        regret = np.array([r["regret"] for r in mine], dtype=float)
        print(
            f"  {name:28s} {len(mine):5d} {np.mean([r['trials'] for r in mine]):7.0f} "
            f"{np.median([r['truth'] for r in mine]):9.3f} {np.median(regret):10.3f} "
            f"{np.quantile(regret, 0.95):6.3f} {regret.max():6.3f} "
            f"{np.mean([r['covered'] for r in mine]):8.0%} "
            f"{np.median([r['lower'] for r in mine]):9.3f} "
            f"{np.median([r['pick_trials'] for r in mine]):6.0f}"
        )


def cached_truth(path: Path) -> Landscape:
    """A landscape from a cached simulator truth: >= 400-rep rates where measured, else 40-rep."""
    import json

    data = json.loads(path.read_text())
    rows = {(r["x_mm"], r["phi_deg"]): r for r in data["grid"]}
    rows.update(
        {(r["x_mm"], r["phi_deg"]): r for r in data["refined"] if (r["x_mm"], r["phi_deg"]) in rows}
    )
    grid = Grid.paper()
    success = np.zeros(grid.shape)
    force = np.zeros(grid.shape)
    for a, x in enumerate(grid.x_mm):
        for b, phi in enumerate(grid.phi_deg):
            r = rows[(x, phi)]
            success[a, b] = r["successes"] / r["trials"]
            force[a, b] = r["mean_force_n"]
    return Landscape(grid, success, force, f"simulator-shaped ({path.name})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=100)
    parser.add_argument("--landscapes", default=",".join(SYNTHETIC))
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--truth", type=Path, help="a cached simulator truth (JSON)")
    parser.add_argument("--grid", default="paper", help="paper, or a grid spec (x=A:B:S,phi=...)")
    args = parser.parse_args()
    every = {**METHODS, **VARIANT_METHODS}
    methods = {m: every[m] for m in args.methods.split(",")}
    grid = Grid.paper() if args.grid == "paper" else Grid.parse(args.grid)
    start = time.perf_counter()
    print(
        f"{args.seeds} seeds per landscape and method; load average {os.getloadavg()[0]:.2f} "
        f"on {os.cpu_count()} CPUs"
    )
    decision: list[tuple[float, float]] = []
    landscapes = [synthetic(name, grid) for name in args.landscapes.split(",") if name]
    if args.truth is not None:
        landscapes.append(cached_truth(args.truth))
    for landscape in landscapes:
        rows = evaluate(
            landscape,
            partial(bernoulli_runner, landscape),
            range(args.seeds),
            methods,
        )
        report(landscape, rows)
        for r in rows:
            if r["method"] == "learn":
                decision += cast("list[tuple[float, float]]", r["decision_s"])  # rows hold objects
    if decision:
        ms = np.array(decision) * 1e3
        for k, what in ((0, "wall"), (1, "CPU")):
            print(
                f"learn: one round's decision (propose), {what} time over {len(ms)} rounds: "
                f"median {statistics.median(ms[:, k]):.1f} ms, 99th percentile "
                f"{np.quantile(ms[:, k], 0.99):.1f} ms, max {ms[:, k].max():.1f} ms"
                "   (target <= 50 ms)"
            )
    print(f"total {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
