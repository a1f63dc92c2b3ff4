"""Read speed of a healthy recording: the trial table, the M3 pose reads of ``analyze`` and
one trial's messages (``view``), in CPU time (the machine is shared; wall time swings).

    python tests/bench/bench_read.py RECORDING.mcap [--rounds N]

Uses only the public reading API, so the same script times another checkout of the library
(``PYTHONPATH=OTHER_CHECKOUT python tests/bench/bench_read.py ...``): run both in turn and
compare. A 2925-trial recording is written by ``tests/bench/bench_analyze.py --keep DIR``
(``DIR/sweep.mcap``).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from piflog.analysis.displacement import read_series
from piflog.recording import open_dataset


def cpu_ms(fn) -> float:
    start = time.process_time()
    fn()
    return (time.process_time() - start) * 1000


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("recording", type=Path, help="a healthy recording (.mcap)")
    ap.add_argument("--rounds", type=int, default=5, help="best of N (5)")
    args = ap.parse_args()
    path, rounds = args.recording, args.rounds
    table = open_dataset(path).trials()
    trials = table["trial"].to_list()
    picked = trials[:: max(1, len(trials) // 50)]

    def messages() -> None:
        ds = open_dataset(path)
        for t in picked:
            for _ in ds.messages(path, t):
                pass

    runs: dict[str, list[float]] = {"table": [], "m3 poses": [], "50 trials' messages": []}
    for _ in range(rounds):
        runs["table"].append(cpu_ms(lambda: open_dataset(path).trials()))
        runs["m3 poses"].append(cpu_ms(lambda: read_series(open_dataset(path), table)))
        runs["50 trials' messages"].append(cpu_ms(messages))
    import piflog

    print(f"{piflog.__file__}: {len(trials)} trials, best of {rounds} (CPU ms)")
    for name, values in runs.items():
        print(f"  {name:<22} {min(values):8.1f}")


if __name__ == "__main__":
    main()
