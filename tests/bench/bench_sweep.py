"""Benchmark of `piflog record sim`: the paper sweep's wall time, recording overhead, scaling.

    python tests/bench/bench_sweep.py            # full paper sweep (2925 trials)
    python tests/bench/bench_sweep.py --grid coarse --reps 5   # a quicker look

Prints, for the same trials (same seed):
- wall time with recording, 2 workers (target <= 120 s for the paper sweep);
- the ratio to the same trials with recording disabled (physics only; target <= 1.15);
- 2 workers vs 1 (target >= 1.7x), both recording.
and the machine's load average before and after (other work on the cores skews every figure).
The runs are interleaved (rec, no-rec, rec, no-rec) and the faster of each pair kept, which
tempers load spikes from other processes.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from piflog.model import Grid
from piflog.sim.sweep import SweepConfig, run_sweep


def timed(config: SweepConfig, out: Path | None, workers: int) -> float:
    t0 = time.perf_counter()
    summary = run_sweep(config, out, workers=workers)
    elapsed = time.perf_counter() - t0
    assert summary.ran == summary.planned, summary
    return elapsed


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--grid", default="paper")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--pairs", type=int, default=1, help="interleaved rec/no-rec pairs (best kept)")
    ap.add_argument("--skip-one-worker", action="store_true")
    args = ap.parse_args()
    grid = Grid.parse(args.grid)
    config = SweepConfig.new(grid, reps=args.reps, seed=args.seed)
    trials = len(grid) * args.reps
    tmp = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    print(f"trials {trials} ({args.grid} x {args.reps} reps), load before {os.getloadavg()}")
    rec_times, bare_times = [], []
    try:
        for i in range(args.pairs):
            rec_times.append(timed(config, tmp / f"rec{i}", 2))
            size = sum(f.stat().st_size for f in (tmp / f"rec{i}").iterdir())
            print(
                f"  recording, 2 workers: {rec_times[-1]:.1f} s "
                f"({trials / rec_times[-1]:.1f} trials/s, {size / 1e6:.1f} MB)"
            )
            bare_times.append(timed(replace(config, record=False), None, 2))
            print(f"  no recording, 2 workers: {bare_times[-1]:.1f} s")
        rec, bare = min(rec_times), min(bare_times)
        print(f"wall time, recording, 2 workers: {rec:.1f} s (target <= 120 s for 2925 trials)")
        print(f"recording overhead: {rec / bare:.3f}x (target <= 1.15)")
        if not args.skip_one_worker:
            one = timed(config, tmp / "one", 1)
            print(f"  recording, 1 worker: {one:.1f} s")
            print(f"2 workers vs 1: {one / rec:.2f}x (target >= 1.7)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"load after {os.getloadavg()} (2 cores shared with other work)")


if __name__ == "__main__":
    main()
