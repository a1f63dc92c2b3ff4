"""How alike are two sets' outcomes under the same perturbation? (A measurement for the learner.)

    python tests/bench/shared_noise.py                  # 500 perturbations, four sets
    python tests/bench/shared_noise.py --reps 200 --sets "0,-38;0,30"

Every perturbation (crate and bottle pose noise, drawn as the sweep draws a trial's) is run at
each set, and the outcomes' correlation between sets is printed. Where it is high, comparing
two sets on common perturbations (common random numbers) could tell them apart with fewer
trials than independent noise (the variance of a difference falls by 2 rho sd_a sd_b), given a
posterior that models the pairing: with the learner's, which takes outcomes as independent,
shared perturbations made it worse (docs/parts/learn.md, "On the simulator itself").
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing as mp
import sys

import numpy as np

from piflog.model import ActionParams, Grid
from piflog.sim.run_config import SweepConfig, trial_spec
from piflog.sim.worker import SweepWorker

GRID = Grid.paper()
SETS = "0,-38;0,30;-5,-44;0,-24"  # plateau, second ridge, the best cell, the plateau's far end


def outcomes(sets: list[ActionParams], reps: list[int], seed: int) -> list[bool]:
    """Successes of every set under the perturbations of ``reps`` (rep-major)."""
    worker = SweepWorker(SweepConfig.new(GRID, reps=1, seed=0, record=False), None)
    config = SweepConfig.new(GRID, reps=1, seed=seed, record=False)
    try:
        specs = []
        for rep in reps:
            base = trial_spec(config, sets[0], rep, 0)
            specs += [dataclasses.replace(base, params=p) for p in sets]
        return [bool(row["success"]) for row in worker.run_batch(specs)]
    finally:
        worker.close()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--reps", type=int, default=500, help="perturbations")
    ap.add_argument("--sets", default=SETS, help="x,phi;x,phi;...")
    ap.add_argument("--seed", type=int, default=777)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    sets = [ActionParams(*map(float, s.split(","))) for s in args.sets.split(";")]
    chunks = [list(range(1 + k, args.reps + 1, args.workers)) for k in range(args.workers)]
    with mp.get_context("fork").Pool(args.workers) as pool:
        parts = pool.starmap(outcomes, [(sets, chunk, args.seed) for chunk in chunks])
    table = np.array([v for part in parts for v in part], dtype=float).reshape(-1, len(sets))
    rho = np.corrcoef(table.T)
    names = [f"({p.x_mm:g}, {p.phi_deg:g})" for p in sets]
    print(f"{table.shape[0]} perturbations, session seed {args.seed}")
    print(f"{'set':>12s} {'success':>8s}  correlation with " + " ".join(f"{n:>11s}" for n in names))
    for name, rate, row in zip(names, table.mean(axis=0), rho, strict=True):
        print(f"{name:>12s} {rate:8.3f}  {'':16s}" + " ".join(f"{v:11.2f}" for v in row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
