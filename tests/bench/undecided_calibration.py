"""How often ``analyze`` calls its two best peaks undecided, and whether it does when its pick
is wrong: the paper's 5-rep sweep as Bernoulli draws from a landscape's per-cell rates, run
through the analysis' own maps and peaks.

    python tests/bench/undecided_calibration.py              # the simulator's rates, 60 sweeps
    python tests/bench/undecided_calibration.py --landscape "two peaks" --sweeps 60
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from bench_learn import cached_truth, paper_analysis

from piflog.analysis.peaks import undecided
from piflog.learn.landscape import bernoulli_runner, synthetic
from piflog.model import ActionParams

TRUTH = Path(__file__).parent / "data" / "sim_truth.json"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--landscape", default="simulator", help="simulator, or a synthetic one")
    ap.add_argument("--sweeps", type=int, default=60)
    args = ap.parse_args(argv)
    land = cached_truth(TRUTH) if args.landscape == "simulator" else synthetic(args.landscape)
    regret, fired = [], []
    for seed in range(args.sweeps):
        _, maps, peaks = paper_analysis(land, bernoulli_runner(land, seed))
        tie = undecided(peaks, maps)
        regret.append(land.regret(ActionParams(peaks[0].cell["x_mm"], peaks[0].cell["phi_deg"])))
        fired.append(tie is not None)
    missed, said = np.array(regret) > 0.05, np.array(fired)
    print(
        f"{land.name}: {args.sweeps} sweeps; picks more than 0.05 below the best cell: "
        f"{missed.sum()}; undecided: {said.sum()}, among them {(said & missed).sum()} of the "
        f"{missed.sum()} misses"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
