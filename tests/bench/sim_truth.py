"""The default simulator's ground truth: per-cell success and force, measured and cached.

    python tests/bench/sim_truth.py                # measure (or show) the cached truth
    python tests/bench/sim_truth.py --refresh      # measure again

A cell of a 5-rep sweep has a standard error of ~0.2, a 40-rep cell ~0.04: too coarse to
score regrets of 0.03. So: >= 40 reps on every paper-grid cell (session seed 1001), then
>= 400 fresh reps (seed 2002) on the ~20 best cells; :func:`retest` adds any other point
(a method's pick) with 400 fresh reps (seed 3003) to the cache.

400 reps are not enough to name the best cell's value either: the best of 20 cells within a
few hundredths of each other, each +-0.012, is the luckiest of them (measured: the 400-rep
top four, 0.950 / 0.945 / 0.938 / 0.930, re-measured with 800 fresh reps gave 0.943 / 0.920 /
0.894 / 0.936). So the :data:`DEEP_CELLS` best 400-rep cells, and every pick a benchmark
scores, are deepened to :data:`DEEP_REPS` fresh reps (seed 4004 for the added ones, SE
~0.006), and the best cell is the best of those deep cells; its rate is still the highest of
a dozen, so it may stand ~0.005 above the truth, which counts against every method alike.

The cache (tests/bench/data/sim_truth.json) records the command, the git commit, the scene
and the seeds; it is refused when the default scene changed since.

The benchmarks (tests/bench/fidelity.py, tests/bench/bench_learn.py) read it through
:func:`load`, :func:`truth_at` and :func:`retest`.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from piflog.model import ActionParams, Grid
from piflog.scene import SceneConfig
from piflog.sim.pool import StopFlag
from piflog.sim.run_config import SweepConfig
from piflog.sim.sweep import plan_trials
from piflog.sim.worker import run_trials

CACHE = Path(__file__).parent / "data" / "sim_truth.json"
GRID_REPS = 40
REFINE_REPS = 400
REFINE_CELLS = 20
DEEP_REPS = 1600
DEEP_CELLS = 12
SEEDS = {"grid": 1001, "refine": 2002, "retest": 3003, "deepen": 4004}


@dataclass(frozen=True)
class CellTruth:
    x_mm: float
    phi_deg: float
    trials: int
    successes: int
    mean_force_n: float

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else float("nan")


def run_rows(
    points: Iterable[tuple[float, float]],
    reps: int,
    seed: int,
    scene: SceneConfig | None = None,
    workers: int = 2,
    **options: Any,
) -> list[dict[str, Any]]:
    """``reps`` fresh simulated trials at each (x, phi), physics only (nothing recorded): the
    trial-table rows. ``options``: SweepConfig fields such as ``servo`` and ``blind``."""
    pts = sorted(set(points))
    spec = "x=" + "|".join(repr(x) for x in sorted({p[0] for p in pts}))
    spec += ",phi=" + "|".join(repr(p) for p in sorted({p[1] for p in pts}))
    grid = Grid.parse(spec)
    wanted = set(pts)
    rows: list[dict[str, Any]] = []
    config = SweepConfig.new(
        grid, reps=reps, seed=seed, record=False, scene=scene or SceneConfig(), **options
    )
    # a grid spans every x-phi combination: run only the points asked for
    plan = [s for s in plan_trials(config) if (s.params.x_mm, s.params.phi_deg) in wanted]
    run_trials(config, plan, None, workers, 0, rows.append, StopFlag())
    return rows


def run_points(
    points: Iterable[tuple[float, float]],
    reps: int,
    seed: int,
    scene: SceneConfig | None = None,
    workers: int = 2,
) -> dict[tuple[float, float], CellTruth]:
    """``reps`` fresh simulated trials at each (x, phi): success and mean force per point."""
    rows = run_rows(points, reps, seed, scene, workers)
    out: dict[tuple[float, float], list[dict[str, Any]]] = {}
    for r in rows:
        out.setdefault((float(r["x_mm"]), float(r["phi_deg"])), []).append(r)
    return {
        key: CellTruth(
            key[0],
            key[1],
            len(rs),
            sum(bool(r["success"]) for r in rs),
            float(np.mean([r["max_contact_force_n"] for r in rs])),
        )
        for key, rs in out.items()
    }


def _git_commit() -> str:
    try:
        return subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _to_json(cells: dict[tuple[float, float], CellTruth]) -> list[dict[str, Any]]:
    return [
        {
            "x_mm": c.x_mm,
            "phi_deg": c.phi_deg,
            "trials": c.trials,
            "successes": c.successes,
            "mean_force_n": round(c.mean_force_n, 3),
        }
        for c in sorted(cells.values(), key=lambda c: (c.x_mm, c.phi_deg))
    ]


def _from_json(rows: list[dict[str, Any]]) -> dict[tuple[float, float], CellTruth]:
    return {(r["x_mm"], r["phi_deg"]): CellTruth(**r) for r in rows}


@dataclass
class Truth:
    grid: dict[tuple[float, float], CellTruth]  # 40 reps, every paper cell
    refined: dict[tuple[float, float], CellTruth]  # >= 400 fresh reps: the best cells, picks
    meta: dict[str, Any]

    def best(self) -> CellTruth:
        """The best cell by its deep (DEEP_REPS) success: the deep cells hold the 400-rep
        top DEEP_CELLS, which hold the 40-rep top 20."""
        deep = [c for c in self.refined.values() if c.trials >= DEEP_REPS]
        return max(deep, key=lambda c: (c.rate, -c.mean_force_n))

    def success_grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """x values, phi values, 40-rep success rate [x, phi], mean force [x, phi]."""
        xs = np.array(sorted({k[0] for k in self.grid}))
        ps = np.array(sorted({k[1] for k in self.grid}))
        rate = np.full((xs.size, ps.size), np.nan)
        force = np.full((xs.size, ps.size), np.nan)
        for (x, p), c in self.grid.items():
            i, j = int(np.searchsorted(xs, x)), int(np.searchsorted(ps, p))
            rate[i, j], force[i, j] = c.rate, c.mean_force_n
        return xs, ps, rate, force

    def save(self) -> None:
        CACHE.parent.mkdir(exist_ok=True)
        data = {**self.meta, "grid": _to_json(self.grid), "refined": _to_json(self.refined)}
        CACHE.write_text(json.dumps(data, indent=1) + "\n")


def measure(workers: int = 2) -> Truth:
    t0 = time.perf_counter()
    scene = SceneConfig()
    cells = [(c.x_mm, c.phi_deg) for c in Grid.paper().cells()]
    grid = run_points(cells, GRID_REPS, SEEDS["grid"], scene, workers)
    refined = run_points(_best_points(grid, REFINE_CELLS), REFINE_REPS, SEEDS["refine"])
    meta = {
        "command": "python tests/bench/sim_truth.py --refresh",
        "git_commit": _git_commit(),
        "made": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "seconds": round(time.perf_counter() - t0, 1),
        "scene": scene.to_dict(),
        "seeds": SEEDS,
        "grid_reps": GRID_REPS,
        "refine_reps": REFINE_REPS,
        "deep_reps": DEEP_REPS,
        "deep_cells": DEEP_CELLS,
    }
    truth = Truth(grid, refined, meta)
    deepen(truth, _best_points(truth.refined, DEEP_CELLS), workers)
    truth.meta["seconds"] = round(time.perf_counter() - t0, 1)
    truth.save()
    return truth


def _best_points(cells: dict[tuple[float, float], CellTruth], k: int) -> list[tuple[float, float]]:
    """The ``k`` best cells by success (ties: the lower force), as (x, phi)."""
    ranked = sorted(cells.values(), key=lambda c: (-c.rate, c.mean_force_n))
    return [(c.x_mm, c.phi_deg) for c in ranked[:k]]


def load(*, measure_if_missing: bool = True) -> Truth:
    if not CACHE.exists():
        if not measure_if_missing:
            raise SystemExit(f"{CACHE}: no cached truth; run python tests/bench/sim_truth.py")
        return measure()
    data = json.loads(CACHE.read_text())
    if SceneConfig.from_dict(data["scene"]) != SceneConfig():
        raise SystemExit(
            f"{CACHE}: measured on another scene than today's default "
            f"({'; '.join(SceneConfig.from_dict(data['scene']).differences(SceneConfig()))}); "
            "run python tests/bench/sim_truth.py --refresh"
        )
    meta = {k: v for k, v in data.items() if k not in ("grid", "refined")}
    return Truth(_from_json(data["grid"]), _from_json(data["refined"]), meta)


def retest(truth: Truth, points: Iterable[tuple[float, float]], workers: int = 2) -> None:
    """Measure each point (a method's pick) to DEEP_REPS fresh reps: 400 (seed 3003) where
    it has none yet, then the rest (seed 4004); saved in the cache."""
    todo = [(round(x, 3), round(p, 3)) for x, p in points]
    todo = [pt for pt in dict.fromkeys(todo) if pt not in truth.refined]
    if todo:
        truth.refined.update(run_points(todo, REFINE_REPS, SEEDS["retest"], workers=workers))
    deepen(truth, points, workers)


def deepen(truth: Truth, points: Iterable[tuple[float, float]], workers: int = 2) -> None:
    """Bring each refined point to DEEP_REPS fresh reps, the added ones from seed 4004 (a
    point is deepened once, so its reps never repeat a seed); saved in the cache."""
    keys = [(round(x, 3), round(p, 3)) for x, p in points]
    short = {k: DEEP_REPS - truth.refined[k].trials for k in dict.fromkeys(keys)}
    if any(n > 0 for n in short.values()):
        truth.meta.update(seeds=SEEDS, deep_reps=DEEP_REPS, deep_cells=DEEP_CELLS)
        truth.meta["deepened_at_commit"] = _git_commit()
    for need in sorted({n for n in short.values() if n > 0}):
        batch = [k for k, n in short.items() if n == need]
        for key, more in run_points(batch, need, SEEDS["deepen"], workers=workers).items():
            have = truth.refined[key]
            n = have.trials + more.trials
            force = (have.mean_force_n * have.trials + more.mean_force_n * more.trials) / n
            truth.refined[key] = CellTruth(
                key[0], key[1], n, have.successes + more.successes, force
            )
        truth.save()


def truth_at(truth: Truth, x_mm: float, phi_deg: float) -> CellTruth:
    """The deep truth at a point (:func:`retest` it first)."""
    return truth.refined[(round(x_mm, 3), round(phi_deg, 3))]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--refresh", action="store_true", help="measure again")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args(argv)
    truth = measure(args.workers) if args.refresh or not CACHE.exists() else load()
    deepen(truth, _best_points(truth.refined, DEEP_CELLS), args.workers)  # an older cache
    best = truth.best()
    print(f"cache {CACHE} ({truth.meta['made']}, commit {truth.meta['git_commit']}, "
          f"{truth.meta['seconds']} s)")  # fmt: skip
    print(f"best cell {ActionParams(best.x_mm, best.phi_deg)}: {best.successes}/{best.trials} "
          f"= {best.rate:.3f}, mean force {best.mean_force_n:.1f} N")  # fmt: skip
    print("the refined cells (>= 400 fresh reps), best first:")
    for c in sorted(truth.refined.values(), key=lambda c: -c.rate):
        g = truth.grid.get((c.x_mm, c.phi_deg))
        coarse = f"{g.rate:.3f} of 40" if g else "-"
        print(f"  x={c.x_mm:g} phi={c.phi_deg:g}: {c.rate:.3f} of {c.trials} ({coarse}), "
              f"{c.mean_force_n:.1f} N")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
