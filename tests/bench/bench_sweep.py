"""Benchmark of `piflog record sim`: the paper sweep's wall time, recording overhead, scaling.

    python tests/bench/bench_sweep.py            # full paper sweep (2925 trials)
    python tests/bench/bench_sweep.py --grid coarse --reps 5   # a quicker look

Prints, for the same trials (same seed):
- wall time with recording, 2 workers (target <= 120 s for the paper sweep);
- the ratio to the same trials with recording disabled (physics only; target <= 1.15): from
  the full runs (fastest of each kind, wall and worker CPU; and the median pair), and batch by
  batch (each batch of trials run recorded and not, back to back in the same worker, as the
  sweep runs them: physics, then recording), which drift and other load skew least;
- 2 workers vs 1 (target >= 1.7x), both recording.
and the machine's load average before and after (other work on the cores skews every figure).
The full runs are interleaved in ABBA order (rec, no-rec, no-rec, rec, rec, ...: four pairs
by default, `--pairs`; 0 skips them) and the fastest of each kind kept, which tempers load
spikes and the VM's drift: single pairs of full runs were seen to scatter from 1.05x to 1.24x,
and in plain rec, no-rec order a machine speeding up over the runs counted against recording.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import shutil
import tempfile
import time
from dataclasses import replace
from multiprocessing import util as mp_util
from pathlib import Path
from statistics import median
from typing import Any

from piflog.model import Grid
from piflog.recording.recordfile import open_reader
from piflog.sim.run_config import SweepConfig
from piflog.sim.sweep import plan_trials, run_sweep
from piflog.sim.trial import TrialSpec
from piflog.sim.worker import SweepWorker, batch_size


def children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(config: SweepConfig, out: Path | None, workers: int) -> tuple[float, float]:
    """Wall time and the CPU time of the worker processes (robust to other load)."""
    t0, c0 = time.perf_counter(), children_cpu_s()
    summary = run_sweep(config, out, workers=workers)
    elapsed = time.perf_counter() - t0
    assert summary.ran == summary.planned, summary
    return elapsed, children_cpu_s() - c0


_pair: tuple[SweepWorker, SweepWorker] | None = None


def _init_pair(config: SweepConfig, folder: str, counter: Any) -> None:
    global _pair
    with counter.get_lock():
        k = counter.value
        counter.value += 1
    rec = SweepWorker(config, Path(folder))
    rec.open_shard(k, config.base_ns)
    bare = SweepWorker(replace(config, record=False), None)
    _pair = (rec, bare)
    mp_util.Finalize(rec, rec.close, exitpriority=10)


def _run_pair(batch: list[TrialSpec]) -> tuple[float, float]:
    """The same batch of trials recorded and not, back to back (order alternating), as a sweep
    worker runs them (physics, then recording): load that drifts over minutes hits both alike."""
    assert _pair is not None
    rec, bare = _pair
    times = {}
    order = (rec, bare) if batch[0].index % 2 else (bare, rec)
    for worker in order:
        t0 = time.perf_counter()
        worker.run_batch(batch)
        times[worker is rec] = time.perf_counter() - t0
    return times[True], times[False]


def interleaved_overhead(config: SweepConfig, folder: Path, workers: int) -> float:
    """Sum of per-batch times recorded / not recorded, both in the same 2-worker pool."""
    ctx = mp.get_context("fork")
    counter = ctx.Value("i", 0)
    folder.mkdir()
    todo = plan_trials(config)
    size = batch_size(config, len(todo), workers)  # as the runner's tasks
    work = [todo[i : i + size] for i in range(0, len(todo), size)]
    with ctx.Pool(workers, _init_pair, (config, str(folder), counter)) as pool:
        pairs = pool.map(_run_pair, work, chunksize=1)
        pool.close()
        pool.join()
    return sum(a for a, _ in pairs) / sum(b for _, b in pairs)


def compression(folder: Path) -> str:
    """The zstd chunks' compression in a recorded sweep (bulk: > 4 KB, table: smaller)."""
    sizes = {"bulk": [0, 0], "table": [0, 0]}
    for shard in sorted(folder.glob("shard-*.mcap")):
        with open_reader(shard) as rec:
            summary = rec.summary
        assert summary is not None, shard
        for ci in summary.chunk_indexes:
            if ci.compression == "zstd":
                kind = sizes["bulk" if ci.uncompressed_size > 4096 else "table"]
                kind[0] += ci.uncompressed_size
                kind[1] += ci.compressed_size
    return ", ".join(f"{k} chunks {raw / max(1, n):.2f}x" for k, (raw, n) in sizes.items())


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--grid", default="paper")
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--seed", type=int, default=2024)
    ap.add_argument("--pairs", type=int, default=4, help="rec/no-rec pairs, ABBA (best kept)")
    ap.add_argument("--skip-one-worker", action="store_true")
    args = ap.parse_args()
    grid = Grid.parse(args.grid)
    config = SweepConfig.new(grid, reps=args.reps, seed=args.seed)
    trials = len(grid) * args.reps
    tmp = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    print(f"trials {trials} ({args.grid} x {args.reps} reps), load before {os.getloadavg()}")
    rec_runs: list[tuple[float, float]] = []
    bare_runs: list[tuple[float, float]] = []
    try:
        for i in range(args.pairs):
            # ABBA order (rec first in even pairs, last in odd ones): a machine whose speed
            # drifts during the runs then favours neither kind
            for record in (True, False) if i % 2 == 0 else (False, True):
                if record:
                    rec_runs.append(timed(config, tmp / f"rec{i}", 2))
                    size = sum(f.stat().st_size for f in (tmp / f"rec{i}").iterdir())
                    wall, cpu = rec_runs[-1]
                    print(
                        f"  recording, 2 workers: {wall:.1f} s wall, {cpu:.1f} s worker CPU "
                        f"({trials / wall:.1f} trials/s, {size / 1e6:.1f} MB)"
                    )
                    if i == 0:
                        print(f"  zstd: {compression(tmp / 'rec0')}")
                else:
                    bare_runs.append(timed(replace(config, record=False), None, 2))
                    print(
                        f"  no recording, 2 workers: {bare_runs[-1][0]:.1f} s wall, "
                        f"{bare_runs[-1][1]:.1f} s CPU"
                    )
            print(f"  pair {i + 1}: {rec_runs[-1][0] / bare_runs[-1][0]:.3f}x wall")
        if rec_runs:
            rec, bare = min(w for w, _ in rec_runs), min(w for w, _ in bare_runs)
            rec_cpu, bare_cpu = min(c for _, c in rec_runs), min(c for _, c in bare_runs)
            pair_ratios = [r[0] / b[0] for r, b in zip(rec_runs, bare_runs, strict=True)]
            print(f"wall time, recording, 2 workers: {rec:.1f} s (target <= 120 s for 2925 trials)")
            print(
                f"recording overhead, fastest runs: {rec / bare:.3f}x wall, "
                f"{rec_cpu / bare_cpu:.3f}x worker CPU; median pair {median(pair_ratios):.3f}x "
                "wall (target <= 1.15)"
            )
        ratio = interleaved_overhead(config, tmp / "pairs", 2)
        print(f"recording overhead, batch by batch in the same pool: {ratio:.3f}x (target <= 1.15)")
        if rec_runs and not args.skip_one_worker:
            one, _ = timed(config, tmp / "one", 1)
            print(f"  recording, 1 worker: {one:.1f} s")
            print(f"2 workers vs 1: {one / rec:.2f}x (target >= 1.7)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"load after {os.getloadavg()} (2 cores shared with other work)")


if __name__ == "__main__":
    main()
