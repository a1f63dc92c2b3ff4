"""`piflog analyze` on a 2925-trial recording of the paper's grid (13 x 45 cells x 5 reps) plus
a labelled real session (10 sets x 10 trials), made here with the Recorder: synthetic outcomes
with a known optimum, 51 ground-truth poses per trial on /world/tf, each message with the 7
bodies piflog.sim logs at 30 Hz. Target: <= 2 s after start-up (imports done), reading,
computing and writing everything. Prints wall and CPU time (the machine may be shared).

    python tests/bench/bench_analyze.py [--keep DIR] [--lean]

``--lean``: 21 poses per trial with the marker alone in each message (the lower bound of the
pose volume).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import scipy.stats  # noqa: F401 - start-up imports, as `piflog analyze` does them
from synthetic_sweep import PAPER_REAL_SETS, write_real_session, write_sim_sweep

import piflog.outputs.analysis as outputs
from piflog.analysis import run
from piflog.model import Grid
from piflog.recording.dataset import open_dataset


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--keep", type=Path, metavar="DIR", help="reuse (or write and keep) DIR")
    ap.add_argument("--lean", action="store_true", help="21 poses a trial, the marker alone")
    args = ap.parse_args()
    keep = args.keep
    folder = keep or Path(tempfile.mkdtemp(prefix="bench-analyze-"))
    folder.mkdir(parents=True, exist_ok=True)
    sim = folder / "sweep.mcap"
    if not sim.exists():
        t = time.perf_counter()
        lean = args.lean
        n = write_sim_sweep(
            sim, Grid.paper(), reps=5, poses_per_trial=21 if lean else 51, other_frames=not lean
        )
        write_real_session(folder / "real.mcap", PAPER_REAL_SETS, reps=10)
        print(f"wrote {n} sim trials + 100 real in {time.perf_counter() - t:.1f} s ({folder})")

    for label, paths in (("sim only", [sim]), ("sim + real", [folder])):
        out = folder / f"out-{label.replace(' ', '')}"
        t0 = time.perf_counter()
        c0 = time.process_time()
        dataset = open_dataset(paths)
        table = dataset.trials()
        t1 = time.perf_counter()
        result = run.analyze(dataset, table=table)
        t2 = time.perf_counter()
        outputs.write_outputs(result, out)
        t3 = time.perf_counter()
        cpu = time.process_time() - c0
        print(
            f"{label}: {table.height} trials, {len(result.series)} M3 series: "
            f"total {t3 - t0:.2f} s (CPU {cpu:.2f} s) = open + table {t1 - t0:.2f} s, "
            f"analysis (incl. marker reads) {t2 - t1:.2f} s, outputs {t3 - t2:.2f} s"
        )
        best = result.best
        if best is not None:
            print(f"  best [{best.x_mm:.2f} mm, {best.phi_deg:.2f} deg] value {best.value:.3f}")
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs; target <= 2 s")
    if keep is None:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
