"""The learner against the paper's sweep and Optuna, part 2: on the simulator itself.

    python tests/bench/bench_learn_sim.py                 # 10 seeds, every method (~20 min)
    python tests/bench/bench_learn_sim.py --seeds 3 --methods learn
    python tests/bench/bench_learn_sim.py --seeds 80 --methods direct --outcomes /tmp/o.pkl

Ground truth: tests/bench/sim_truth.py's cache (40 reps on every paper cell, 400 fresh reps on
the ~20 best cells, 1600 on the 12 best of those); every method's pick is re-measured to 1600
fresh trials (added to the cache) and scored against the best 1600-rep cell, so regrets of
0.03 are resolved (a 1600-rep rate has a standard error of ~0.006; why not 400:
sim_truth.py).

Per seed (session seed 100 + k), each method runs on the default simulator as a user would:

- ``paper``: ``piflog record sim`` of the paper grid x 5 reps (2925 trials, recorded, 2
  workers; its wall time is printed, target <= 120 s), then ``piflog analyze``'s best set (a
  point of the fine grid, re-tested where it lies);
- ``learn``: ``piflog learn`` at its defaults (731 trials, recorded, 2 workers): its pick and
  the bound it claims;
- ``direct``: ``learn``'s learner at the same defaults, every seed at once, its trials run by
  the sweep's workers without recording. A trial's outcome is a function of (session seed,
  cell, rep) alone, so these are the trials ``piflog learn`` runs and the picks are the same
  (checked: seeds 100-109 give the recorded runs' ten picks; under the tie rule before
  ``tie_evidence``, 100-119 gave the recorded runs' figures); ``--outcomes FILE`` keeps every
  simulated outcome, so a second run of a variant (``--learn-config``, or ``--variant NAME``
  for the measured variants of tests/bench/learn_variants.py) simulates only the trials the
  first did not. For failure rates over many seeds: ~4 min per 20 seeds uncached.
- ``optuna``: Optuna's TPE sampler (what a user would reach for) over the paper grid's cells,
  each of its 146 trials 5 simulated repetitions of one set scored by their success rate
  (730 trials, one worker in this process): ``study.best_params``.

The certificate of the paper's and Optuna's picks is computed afterwards from the pick's own
raw counts (the nearest tested cell's for the paper's point), exactly as the learner computes
its own: Robbins' mixture confidence sequence at level (1 - 0.95) / 585. Printed per method:
trials used, the 1600-rep truth at the pick (median, worst), regret against the best cell
(median, worst), certificate coverage (share of seeds with truth >= the claimed bound) and the
median claimed bound.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from baselines import BASELINES
from learn_variants import VARIANTS
from sim_truth import REFINE_REPS, SEEDS, Truth, load, retest, run_points, truth_at

from piflog.analysis.maps import clopper_pearson
from piflog.analysis.run import analyze
from piflog.learn.bounds import certified_bounds
from piflog.learn.config import LearnConfig
from piflog.learn.learner import Learner
from piflog.learn.rounds import Round, TrialObservation
from piflog.learn.run import LearnSession, run_learning
from piflog.model import ActionParams, Grid
from piflog.recording import open_dataset
from piflog.sim.pool import StopFlag
from piflog.sim.run_config import SweepConfig, trial_spec
from piflog.sim.sweep import run_sweep
from piflog.sim.worker import SweepWorker, run_trials

CONFIDENCE = 0.95
CELLS = len(Grid.paper())


def certificate(successes: int, trials: int) -> float:
    low, _ = certified_bounds(np.array([successes]), np.array([trials]), CONFIDENCE, CELLS)
    return float(low[0])


def paper(seed: int, tmp: Path, workers: int) -> dict[str, Any]:
    folder = tmp / f"sweep-{seed}"
    config = SweepConfig.new(Grid.paper(), reps=5, seed=seed)
    t0 = time.perf_counter()
    run_sweep(config, folder, workers=workers)
    sweep_s = time.perf_counter() - t0
    result = analyze(open_dataset(folder), displacement=False)
    best = result.best
    assert best is not None
    cell = best.cell
    return {
        "pick": (round(best.x_mm, 3), round(best.phi_deg, 3)),
        "trials": result.table.height,
        "lower": certificate(int(cell["successes"]), int(cell["trials"])),
        "sweep_s": sweep_s,
    }


LEARN_OVERRIDES: dict[str, Any] = {}  # --learn-config: LearnConfig fields to try


def learn_config() -> LearnConfig:
    """The learner's defaults with the ``--learn-config`` overrides."""
    return LearnConfig.from_dict({**LearnConfig().to_dict(), **LEARN_OVERRIDES})


def picked(result: dict[str, Any]) -> dict[str, Any]:
    """A method's row from a learn.json result."""
    best = result["best"]
    return {
        "pick": (best["x_mm"], best["phi_deg"]),
        "trials": result["trials_used"],
        "lower": best["lower_bound"],
        "stop": result["stopped"],
        "refuted": len(result.get("refuted") or []),
    }


def learn(seed: int, tmp: Path, workers: int) -> dict[str, Any]:
    session = LearnSession.new(Grid.paper(), seed=seed, config=learn_config())
    return picked(run_learning(session, tmp / f"learn-{seed}", workers=workers).result)


Outcomes = dict[tuple[int, float, float, int], tuple[bool, float]]


def run_unrecorded(keys: list[tuple[int, float, float, int]], workers: int) -> Outcomes:
    """(session seed, x, phi, rep) -> (success, highest contact force) of each trial, run by
    the sweep's workers with nothing recorded (``run_trials`` takes any list of trials)."""
    configs = {
        seed: SweepConfig.new(Grid.paper(), reps=1, seed=seed, record=False)
        for seed in dict.fromkeys(k[0] for k in keys)
    }
    specs = [
        trial_spec(configs[seed], ActionParams(x, phi), rep, i)
        for i, (seed, x, phi, rep) in enumerate(keys)
    ]
    # a row names its trial's noise seed, not the session's: map back by (noise seed, cell, rep)
    key_of = {
        (sp.seed, sp.params.x_mm, sp.params.phi_deg, sp.rep): k
        for sp, k in zip(specs, keys, strict=True)
    }
    got: Outcomes = {}

    def collect(row: dict[str, Any]) -> None:
        key = key_of[(row["seed"], row["x_mm"], row["phi_deg"], row["rep"])]
        got[key] = (bool(row["success"]), float(row["max_contact_force_n"]))

    run_trials(next(iter(configs.values())), specs, None, workers, 0, collect, StopFlag())
    return got


def learn_direct(
    seeds: list[int], workers: int, outcomes: Path | None, cls: type[Learner] = Learner
) -> list[dict[str, Any]]:
    """``learn``'s learner on every seed at once, each step's new trials of all seeds run as
    one batch by ``workers`` unrecording sweep workers (module docstring, ``direct``)."""
    import pickle

    cache: Outcomes = {}
    if outcomes is not None and outcomes.exists():
        cache = pickle.loads(outcomes.read_bytes())
    learners = {seed: cls(Grid.paper(), seed=seed, config=learn_config()) for seed in seeds}
    configs = {
        seed: SweepConfig.new(Grid.paper(), reps=1, seed=seed, record=False) for seed in seeds
    }
    spent: dict[int, Counter[tuple[float, float]]] = {seed: Counter() for seed in seeds}
    decisions: list[float] = []  # seconds per round's decision (propose() of a new round)

    def decide(learner: Learner) -> Round:
        made = len(learner.records)
        t0 = time.perf_counter()
        plan = learner.propose()
        if len(learner.records) > made:  # a new decision, not a stopped learner's final round
            decisions.append(time.perf_counter() - t0)
        return plan

    while plans := {s: p for s, lr in learners.items() if (p := decide(lr)).requests}:
        keys = [
            (s, r.params.x_mm, r.params.phi_deg, r.rep)
            for s, p in plans.items()
            for r in p.requests
        ]
        for s, p in plans.items():
            if p.number > 0:  # after the initial design: where the acquisition rule went
                spent[s].update((r.params.x_mm, r.params.phi_deg) for r in p.requests)
        new = [k for k in dict.fromkeys(keys) if k not in cache]
        if new:
            cache.update(run_unrecorded(new, workers))
        for s, plan in plans.items():
            learners[s].update(
                TrialObservation(
                    r.params,
                    r.rep,
                    *cache[(s, r.params.x_mm, r.params.phi_deg, r.rep)],
                    trial_spec(configs[s], r.params, r.rep, 0).perturbation,
                )
                for r in plan.requests
            )
    if outcomes is not None:
        outcomes.write_bytes(pickle.dumps(cache))
    ms = np.array(decisions) * 1000
    print(
        f"  direct: one round's decision {np.median(ms):.1f} ms median, "
        f"{np.percentile(ms, 99):.1f} ms 99th percentile, {ms.max():.1f} ms most, "
        f"{int((ms > 50).sum())} over 50 ms ({ms.size} rounds; target <= 50 ms)"
    )
    return [
        {
            "seed": seed,
            **picked(lr.result()),
            "spent": [(*cell, n) for cell, n in spent[seed].items()],
        }
        for seed, lr in learners.items()
    ]


def optuna_tpe(seed: int, tmp: Path, workers: int) -> dict[str, Any]:
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    grid = Grid.paper()
    config = SweepConfig.new(grid, reps=5, seed=seed, record=False)
    worker = SweepWorker(config, None)
    done: dict[ActionParams, list[bool]] = {}
    trials = 0

    def objective(trial: optuna.Trial) -> float:
        nonlocal trials
        cell = ActionParams(
            grid.x_mm[trial.suggest_int("x", 0, len(grid.x_mm) - 1)],
            grid.phi_deg[trial.suggest_int("phi", 0, len(grid.phi_deg) - 1)],
        )
        have = done.setdefault(cell, [])
        specs = [trial_spec(config, cell, len(have) + k, 0) for k in range(1, 6)]
        rows = worker.run_batch(specs)
        trials += len(rows)
        outcomes = [bool(r["success"]) for r in rows]
        have += outcomes
        return sum(outcomes) / len(outcomes)

    try:
        study = optuna.create_study(
            direction="maximize", sampler=optuna.samplers.TPESampler(seed=seed)
        )
        study.optimize(objective, n_trials=LearnConfig().budget // 5)
    finally:
        worker.close()
    best = study.best_params
    pick = ActionParams(grid.x_mm[best["x"]], grid.phi_deg[best["phi"]])
    outcomes = done[pick]
    return {
        "pick": (pick.x_mm, pick.phi_deg),
        "trials": trials,
        "lower": certificate(sum(outcomes), len(outcomes)),
    }


METHODS = {"paper": paper, "learn": learn, "optuna": optuna_tpe}  # and "direct"


def shallow_retest(truth: Truth, points: list[tuple[float, float]], workers: int) -> None:
    """Each pick not yet re-tested: 400 fresh trials (sim_truth's retest seed), saved."""
    todo = [(round(x, 3), round(p, 3)) for x, p in points]
    todo = [pt for pt in dict.fromkeys(todo) if pt not in truth.refined]
    if todo:
        truth.refined.update(run_points(todo, REFINE_REPS, SEEDS["retest"], workers=workers))
        truth.save()


def miss_rate_text(misses: int, seeds: int, block: int = 10) -> str:
    """The share of seeds above 0.05 with its exact 95 % interval, and what it means for the
    worst case over a block of ``block`` seeds (the benchmark's ``--seeds 10``): a worst case
    within 0.05 on every seed of a block is a draw, not a property, unless misses are rare."""
    lo, up = (float(v) for v in clopper_pearson(np.array(misses), np.array(seeds)))
    rate = misses / seeds

    def pct(p: float, digits: int = 0) -> str:
        return f"{100 * p:.{digits}f} %"

    return (
        f"{misses} of {seeds} seeds above 0.05 ({pct(rate, 1)}, 95 % CI {pct(lo, 1)}-"
        f"{pct(up, 1)}, Clopper-Pearson); a block of {block} seeds has none with probability "
        f"{pct((1 - rate) ** block)} ({pct((1 - up) ** block)}-{pct((1 - lo) ** block)})"
    )


#: The bands' edges, in success below the best cell: within 0.05, 0.05-0.15, further (cells
#: below 0.5 are a band of their own).
SPENT_BANDS = (0.05, 0.15)


def spent_text(truth: Truth, rows: list[dict[str, Any]]) -> str:
    """Where ``direct``'s trials after the initial design went, per seed on average: to cells
    within 0.05 of the best, 0.05-0.15 below it, further below but at least 0.5, and below 0.5
    (each cell's best-measured truth: 1600 or 400 reps where measured, else 40)."""
    best = truth.best().rate

    def band(x: float, phi: float) -> int:
        key = (round(x, 3), round(phi, 3))
        rate = (truth.refined.get(key) or truth.grid[key]).rate
        below = best - rate
        return sum(below >= b for b in SPENT_BANDS) + (rate < 0.5)

    totals = np.zeros(len(SPENT_BANDS) + 2)
    for r in rows:
        for x, phi, n in r["spent"]:
            totals[band(x, phi)] += n
    names = ("within 0.05", "0.05-0.15 below", "further, >= 0.5", "< 0.5")
    return ", ".join(f"{v / len(rows):.0f} {name}" for v, name in zip(totals, names, strict=True))


def report(truth: Truth, rows: list[dict[str, Any]]) -> None:
    best = truth.best()
    print(
        f"\nthe best cell: x={best.x_mm:g}, phi={best.phi_deg:g}, {best.rate:.3f} "
        f"({best.successes}/{best.trials}); every pick re-tested to {best.trials} fresh trials"
    )
    print(
        f"  {'method':8s} {'seeds':>5s} {'trials':>7s} {'truth med':>9s} {'truth min':>9s} "
        f"{'regret med':>10s} {'regret max':>10s} {'> 0.05':>6s} {'coverage':>8s} "
        f"{'bound med':>9s} {'gap med':>7s} {'first 10 max':>12s} {'on target':>9s}"
    )
    misses: dict[str, tuple[int, int]] = {}
    for name in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == name]
        first_ten = sorted(mine, key=lambda r: r["seed"])[:10]
        t = np.array([r["truth"] for r in mine])
        regret = best.rate - t
        misses[name] = (int((regret > 0.05).sum()), regret.size)
        print(
            f"  {name:8s} {len(mine):5d} {np.mean([r['trials'] for r in mine]):7.0f} "
            f"{np.median(t):9.3f} {t.min():9.3f} {np.median(regret):10.3f} {regret.max():10.3f} "
            f"{misses[name][0]:6d} "
            f"{np.mean([r['truth'] >= r['lower'] for r in mine]):8.0%} "
            f"{np.median([r['lower'] for r in mine]):9.3f} "
            f"{np.median([r['truth'] - r['lower'] for r in mine]):7.3f} "
            f"{max(best.rate - r['truth'] for r in first_ten):12.3f} "
            f"{np.mean([r.get('stop') == 'target' for r in mine]):9.0%}"
        )
    for name, (count, seeds) in misses.items():
        print(f"  {name}: {miss_rate_text(count, seeds)}")
    direct = [r for r in rows if "spent" in r]
    if direct:
        missed = [r for r in direct if best.rate - r["truth"] > 0.05]
        print(f"  direct, trials after the initial design, per seed: {spent_text(truth, direct)}")
        if missed:
            print(f"    in the {len(missed)} seeds above 0.05: {spent_text(truth, missed)}")
    sweeps = [r["sweep_s"] for r in rows if "sweep_s" in r]
    if sweeps:
        print(
            f"  the paper sweep (2925 trials, recorded, 2 workers): median {np.median(sweeps):.0f} "
            f"s, fastest {min(sweeps):.0f} s   (target <= 120 s)"
        )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=100, help="session seeds from this one on")
    ap.add_argument(
        "--methods",
        default=",".join(METHODS),
        help="of paper,learn,optuna,direct and the baselines uniform,halving (run as direct)",
    )
    ap.add_argument("--outcomes", type=Path, help="direct: the cache of simulated outcomes")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--shallow",
        action="store_true",
        help="re-test picks to 400 fresh trials only, not 1600 (baselines, whose poor picks "
        "are far below the best: a 400-trial rate's standard error of ~0.013 is enough there)",
    )
    ap.add_argument("--json", type=Path, help="also write the rows here")
    ap.add_argument(
        "--learn-config",
        default="{}",
        help="LearnConfig fields for learn, as JSON, e.g. '{\"tie_margin\": 0.01}'",
    )
    ap.add_argument(
        "--variant",
        choices=sorted(VARIANTS),
        help="direct: a measured variant of the learner (tests/bench/learn_variants.py)",
    )
    args = ap.parse_args(argv)
    LEARN_OVERRIDES.update(json.loads(args.learn_config))
    truth = load()
    t0 = time.perf_counter()
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs", flush=True)
    rows: list[dict[str, Any]] = []
    methods = args.methods.split(",")
    seeds = [args.first_seed + k for k in range(args.seeds)]

    def scored(name: str, seed: int, got: dict[str, Any]) -> None:
        cell = truth_at(truth, *got["pick"])
        rows.append({"method": name, "seed": seed, "truth": cell.rate, **got})
        print(
            f"[{time.perf_counter() - t0:6.0f} s] seed {seed} {name}: pick {got['pick']}, "
            f"truth {cell.rate:.3f}, bound {got['lower']:.3f}, {got['trials']} trials",
            flush=True,
        )

    for name in [m for m in methods if m == "direct" or m in BASELINES]:
        methods.remove(name)
        if name == "direct":
            cls = VARIANTS[args.variant] if args.variant else Learner
        else:
            cls = BASELINES[name]
        direct = learn_direct(seeds, args.workers, args.outcomes, cls)
        test = shallow_retest if args.shallow else retest
        test(truth, [got["pick"] for got in direct], workers=args.workers)
        for got in direct:
            scored(name, got.pop("seed"), got)
    with tempfile.TemporaryDirectory(prefix="piflog-bench-learn-") as tmp:
        for seed in seeds:
            for name in methods:
                got = METHODS[name](seed, Path(tmp), args.workers)
                retest(truth, [got["pick"]], workers=args.workers)
                scored(name, seed, got)
    report(truth, rows)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1, default=str) + "\n")
    print(f"\n{time.perf_counter() - t0:.0f} s in all")
    return 0


if __name__ == "__main__":
    sys.exit(main())
