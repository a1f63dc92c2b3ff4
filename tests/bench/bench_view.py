"""Viewing one trial of a 2925-trial recording reads only that trial's chunks.

    python tests/bench/bench_view.py [--keep DIR]

Writes (through the Recorder) the paper's sweep, 13 x 45 cells x 5 reps = 2925 synthetic trials
(frames, transforms, detections, forces, phases: see tests/synthetic_trials.py), and a 5-trial
baseline recording with the same trials. Then, for each, it times `piflog view --trial N`'s
library path (open the dataset, select, convert, write the .rrd) and counts the MCAP chunks the
trial's read fetched against all chunks in the file. Prints the ratios big / baseline.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("CI", "1")

from synthetic_trials import write_recording

from piflog.model import Grid
from piflog.recording.dataset import open_dataset
from piflog.recording.mcap.reader import ReadStats
from piflog.recording.recordfile import open_reader
from piflog.viz.replay import select_trials, write_view
from piflog.viz.trial_data import REPLAY_TOPICS

FRAMES, STEPS, FORCE_SAMPLES = 4, 30, 300


def chunks_read(path: Path, start_ns: int, end_ns: int) -> tuple[int, int, int]:
    """(chunks the trial's window + topic read fetches, their bytes, chunks in the file)."""
    stats = ReadStats()
    with open_reader(path) as rec:
        summary = rec.summary
        assert summary is not None
        for _ in rec.messages(
            REPLAY_TOPICS,
            start_ns=start_ns,
            end_ns=end_ns,
            log_time_order=True,
            stats=stats,
        ):
            pass
        return stats.chunks, stats.bytes, len(summary.chunk_indexes)


def view_one(path: Path, trial: int, out: Path) -> dict[str, float]:
    t0 = time.perf_counter()
    ds = open_dataset(path)
    t1 = time.perf_counter()
    selected = select_trials(ds, trial=trial)
    write_view(ds, selected, out)
    t2 = time.perf_counter()
    start, outcome = ds.trial_index(path, trial)
    assert outcome is not None
    fetched, fetched_bytes, total = chunks_read(path, start.start_ns, outcome.end_ns + 1)
    return {
        "open_s": t1 - t0,
        "convert_s": t2 - t1,
        "total_s": t2 - t0,
        "chunks_read": fetched,
        "bytes_read": fetched_bytes,
        "chunks_in_file": total,
        "file_mb": path.stat().st_size / 1e6,
        "rrd_kb": out.stat().st_size / 1e3,
    }


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--keep", type=Path, help="write the recordings here and keep them")
    args = parser.parse_args()
    folder = args.keep or Path(tempfile.mkdtemp(prefix="bench-view-"))
    folder.mkdir(parents=True, exist_ok=True)
    big = folder / "paper-2925.mcap"
    small = folder / "baseline-5.mcap"
    grid = Grid.paper()
    if not big.exists():
        t = time.perf_counter()
        write_recording(big, grid, reps=5, frames=FRAMES, steps=STEPS, force_samples=FORCE_SAMPLES)
        print(
            f"wrote {big.name}: 2925 trials, {big.stat().st_size / 1e6:.0f} MB "
            f"in {time.perf_counter() - t:.0f} s"
        )
    if not small.exists():
        write_recording(
            small,
            Grid.parse("x=-30,phi=-44"),
            reps=5,
            frames=FRAMES,
            steps=STEPS,
            force_samples=FORCE_SAMPLES,
        )
    trial = 1462  # in the middle of the file
    base = view_one(small, 3, folder / "baseline.view.rrd")
    result = view_one(big, trial, folder / "big.view.rrd")
    print(f"view one trial: {'':18}{'2925 trials':>14}{'5 trials':>12}{'ratio':>9}")
    for key in ("open_s", "convert_s", "total_s", "chunks_read", "bytes_read", "file_mb"):
        ratio = result[key] / base[key] if base[key] else float("nan")
        print(f"  {key:32}{result[key]:14.3f}{base[key]:12.3f}{ratio:9.2f}")
    print(
        f"  chunks in file: {result['chunks_in_file']:.0f} (big) vs {base['chunks_in_file']:.0f}; "
        f"the trial's read fetched {result['chunks_read']:.0f} "
        f"({100 * result['chunks_read'] / result['chunks_in_file']:.2f} % of the big file)"
    )
    if not args.keep:
        for f in folder.iterdir():
            f.unlink()
        folder.rmdir()


if __name__ == "__main__":
    main()
