"""Analysis at scale: ``info``, ``analyze``, ``compare`` and the trial-table read (what ``learn
--resume`` and every command begin with) on a 100,000-trial recording in piflog's real format,
wall time (the best of three; ``info``: of five) and peak RSS of each command in a process of
its own, and the table read and the analysis against today's path (the messages, as a file
without a trial summary is read) on the same file in the same run.

    python tests/bench/bench_scale.py                       # 100,000 trials, in a temp folder
    python tests/bench/bench_scale.py --trials 1000000      # the million-trial case
    python tests/bench/bench_scale.py --write DIR --trials N   # only write the recording
    python tests/bench/bench_scale.py --keep DIR            # reuse (or write and keep) DIR

The recording: the recorder's own writer fed synthetic trials (:mod:`synthetic_scale`: each
with its start, four phases, contact forces, 16 M3 poses and an outcome), in four shards as a
sweep's workers write them, two writer processes. Targets (2 cores): analyze <= 10 s and
1.5 GB, info <= 1 s and 0.3 GB at 100,000 trials; the table read >= 10x faster than today's
path; a million trials analysed within 60 s and 4 GB.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from synthetic_scale import write_sweep

TARGETS = {  # trials -> command -> (seconds, GB)
    100_000: {"info": (1.0, 0.3), "analyze": (10.0, 1.5)},
    1_000_000: {"analyze": (60.0, 4.0)},
}


def timed(argv: list[str]) -> tuple[float, float, str]:
    """(wall s, peak RSS GB, last output line) of a command run in a process of its own."""
    env = {**os.environ, "CI": "1", "RAY_USAGE_STATS_ENABLED": "0"}
    t0 = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
    assert proc.stdout is not None
    out = proc.stdout.read().decode(errors="replace")
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({proc.returncode}):\n{out[-3000:]}")
    lines = [line for line in out.splitlines() if line.strip()]
    return wall, usage.ru_maxrss / 1024**2, lines[-1] if lines else ""


_IN_PROCESS = """
import sys, time, resource
from piflog.recording import open_dataset
summaries = sys.argv[2] == "summaries"
t0 = time.perf_counter()
ds = open_dataset([sys.argv[1]], summaries=summaries)
table = ds.trials()
t1 = time.perf_counter()
what = sys.argv[3]
if what == "analyze":
    from piflog.analysis import run
    run.analyze(ds, table=table)
t2 = time.perf_counter()
print(f"{table.height} {t1 - t0:.3f} {t2 - t1:.3f}")
"""


def in_process(folder: Path, summaries: bool, what: str) -> tuple[float, float, float, float]:
    """(table s, analysis s, wall s, peak RSS GB) of the library's own read, one process."""
    mode = "summaries" if summaries else "messages"
    wall, rss, line = timed([sys.executable, "-c", _IN_PROCESS, str(folder), mode, what])
    _, table_s, analysis_s = line.split()
    return float(table_s), float(analysis_s), wall, rss


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--trials", type=int, default=100_000, help="trials to write (100000)")
    ap.add_argument("--write", type=Path, metavar="DIR", help="only write the recording to DIR")
    ap.add_argument("--keep", type=Path, metavar="DIR", help="reuse (or write and keep) DIR")
    args = ap.parse_args()
    trials, write_only, keep = args.trials, args.write, args.keep
    folder = Path(write_only or keep or tempfile.mkdtemp(prefix="bench-scale-"))
    if not any(folder.glob("*.mcap")):
        t = time.perf_counter()
        n = write_sweep(folder, trials, shards=4, workers=2)
        size = sum(p.stat().st_size for p in folder.glob("*.mcap")) / 1e6
        print(f"wrote {n} trials in 4 shards, {size:.0f} MB, in {time.perf_counter() - t:.0f} s")
    if write_only:
        print(f"{folder}: time the commands on it by hand, e.g. piflog analyze {folder}")
        return
    piflog = [sys.executable, "-m", "piflog.cli.main"]
    out = Path(tempfile.mkdtemp(prefix="bench-scale-out-"))
    rows: list[tuple[str, float, float]] = []
    try:
        for name, argv in (
            ("info", [*piflog, "info", str(folder)]),
            ("analyze", [*piflog, "analyze", str(folder), "-o", str(out / "analysis")]),
            (
                "compare",
                [
                    *piflog,
                    "compare",
                    str(folder / "shard-00[01].mcap"),
                    str(folder / "shard-00[23].mcap"),
                    "-o",
                    str(out / "compare"),
                ],
            ),
        ):
            # the best of 5 (info: its second is mostly the interpreter's start, which a noisy
            # machine stretches) or of 3 (the first run may also read the files from disk)
            runs = [timed(argv) for _ in range(5 if name == "info" else 3)]
            wall, rss = min(r[0] for r in runs), max(r[1] for r in runs)
            print(f"  {name}: {', '.join(f'{r[0]:.2f}' for r in runs)} s")
            rows.append((name, wall, rss))
        new = in_process(folder, True, "analyze")
        old_table = in_process(folder, False, "table")
        old = in_process(folder, False, "analyze") if trials <= 200_000 else None
    finally:
        shutil.rmtree(out, ignore_errors=True)
        if not keep:
            shutil.rmtree(folder, ignore_errors=True)

    targets = TARGETS.get(trials, {})
    print(f"{trials} trials, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}")
    for name, wall, rss in rows:
        goal = targets.get(name)
        met = "" if goal is None else (
            f"  target <= {goal[0]:g} s, {goal[1]:g} GB: "
            + ("met" if wall <= goal[0] and rss <= goal[1] else "NOT met")
        )  # fmt: skip
        print(f"  piflog {name:<8} {wall:6.2f} s  {rss:5.2f} GB{met}")
    print(
        f"  trial table: {new[0]:.3f} s from the summaries, {old_table[0]:.3f} s from the "
        f"messages: {old_table[0] / new[0]:.0f}x faster (target >= 10x)"
    )
    if old is not None:
        print(
            f"  library analysis after the table: {new[1]:.2f} s vs {old[1]:.2f} s today "
            f"({old[1] / new[1]:.1f}x); read + analysis {new[2]:.1f} s, {new[3]:.2f} GB vs "
            f"{old[2]:.1f} s, {old[3]:.2f} GB"
        )


if __name__ == "__main__":
    main()
