"""The simulator against the paper's findings, measured under both crate-noise pivots.

    python tests/bench/fidelity.py             # every row, both pivots (~15 min on 2 cores)
    python tests/bench/fidelity.py --quick     # fewer trials per row: a look, not the figures
    python tests/bench/fidelity.py --map docs/img/fidelity-success-map.png   # the map only

Prints a markdown table (docs/parts/fidelity.md shows it): one row per finding of the paper,
each measured with ``noise.crate_pivot: hole`` (the default: the paper's "hole frame") and
``crate`` (the crate origin, piflog's earlier behaviour), and the scene targets of issue 10.

How each row is measured:

- tolerance: a straight insertion (x = 0, phi = 0) with one crate error at a time, bisected
  to 0.02 mm / 0.02 deg: lateral (x, y) and rotation (x = roll, y = pitch, z = yaw), both signs;
- regions: the paper sweep (13 x 45 cells x 5 reps, seed 1) recorded and analysed as
  ``piflog analyze`` does; a region is a 4-connected group of >= 3 cells with success >= 0.6;
- best set / second peak: the analysis's best set and its second peak, each re-tested with
  400 fresh trials (95 % Wilson interval);
- blind mode: servoing before each action (render, detect M1/M2, PBVS) with the crate update
  from M2, and blind (without it), at the best set and the second peak, --servo-trials each;
- displacement: the crate's ground-truth displacement peak per trial (|p| change, mm, and
  rotation, deg) at the best set and at a bad set, the sweep's cell of the highest mean contact
  force (the paper's bad set [10 mm, -30 deg] is not one here), median (p90);
- targets: the best set >= 0.90; a scene with hole_clearance_mm 4.0 succeeds >= 0.15 more often
  than the default at x = 5, phi = 0 and 4 (60 trials each); guide depth 120 mm vs the deck.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

sys.path.insert(0, str(Path(__file__).parent))
from sim_truth import load, run_rows

from piflog.analysis.run import Analysis, analyze
from piflog.model import ActionParams, BodyPerturbation, Grid, Perturbation
from piflog.recording import open_dataset
from piflog.scene import CratePivot, NoiseModel, SceneConfig, SceneGeometry
from piflog.sim.run_config import SweepConfig
from piflog.sim.sweep import run_sweep
from piflog.sim.trial import TrialSpec, run_trial
from piflog.sim.world import Scene

PIVOTS: tuple[CratePivot, ...] = ("hole", "crate")


def scene_for(pivot: CratePivot, **geometry: Any) -> SceneConfig:
    return SceneConfig(
        geometry=replace(SceneGeometry(), **geometry), noise=NoiseModel(crate_pivot=pivot)
    )


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def rate_text(rows: list[dict[str, Any]]) -> str:
    k, n = sum(bool(r["success"]) for r in rows), len(rows)
    lo, hi = wilson(k, n)
    return f"{k / n:.2f} ({k}/{n}, CI {lo:.2f}-{hi:.2f})"


# --------------------------------------------------------------------------- rows


def tolerance(pivot: CratePivot) -> str:
    def ok(scene: Scene, crate: BodyPerturbation) -> bool:
        spec = TrialSpec(ActionParams(0.0, 0.0), 1, 0, 0, Perturbation(crate=crate))
        return bool(run_trial(scene, spec, start_ns=0, ground_truth=False).outcome.success)

    def first_jam(scene: Scene, make: Any, hi: float) -> float:
        lo = 0.0
        if ok(scene, make(hi)):
            return math.inf
        while hi - lo > 0.02:
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if ok(scene, make(mid)) else (lo, mid)
        return hi

    with Scene(scene_for(pivot)) as scene:
        lateral = [
            first_jam(scene, lambda v, a=a, s=s: BodyPerturbation(pos_axis=a, pos_mm=s * v), 8.0)
            for a in "xy"
            for s in (1, -1)
        ]
        turns = {
            a: [
                first_jam(
                    scene, lambda v, a=a, s=s: BodyPerturbation(rot_axis=a, rot_deg=s * v), 20.0
                )
                for s in (1, -1)
            ]
            for a in "xyz"
        }

    def span(values: list[float], unit: str) -> str:
        finite = [v for v in values if math.isfinite(v)]
        if not finite:
            return f"none up to 20{unit}"
        lo, hi = min(finite), max(finite)
        text = f"{lo:.2f}{unit}" if hi - lo < 0.05 else f"{lo:.2f}-{hi:.2f}{unit}"
        return text + (" (one way: none up to 20)" if len(finite) < len(values) else "")

    return (
        f"lateral {span(lateral, ' mm')}; pitch/roll {span(turns['y'] + turns['x'], '°')}; "
        f"yaw {span(turns['z'], '°')}"
    )


def paper_sweep(pivot: CratePivot, folder: Path, workers: int, reps: int) -> Analysis:
    config = SweepConfig.new(Grid.paper(), reps=reps, seed=1, scene=scene_for(pivot))
    run_sweep(config, folder, workers=workers)
    return analyze(open_dataset(folder), displacement=False)


def regions(result: Analysis) -> tuple[str, int]:
    assert result.sim is not None
    cells = result.sim.cells
    good = np.nan_to_num(cells.success_rate, nan=0.0) >= 0.6
    labels, count = ndimage.label(good)
    found = []
    for k in range(1, count + 1):
        a, b = np.nonzero(labels == k)
        if a.size < 3:
            continue
        w = cells.success_rate[a, b]
        x = float((cells.box.x_cells[a] * w).sum() / w.sum())
        p = float((cells.box.phi_cells[b] * w).sum() / w.sum())
        found.append((a.size, x, p, float(w.mean())))
    found.sort(reverse=True)
    text = "; ".join(f"{n} cells around [{x:.0f}, {p:.0f}] (mean {m:.2f})" for n, x, p, m in found)
    return (f"{len(found)}: {text}" if found else "none"), len(found)


def retest(point: tuple[float, float], pivot: CratePivot, reps: int, workers: int, **options: Any):
    return run_rows([point], reps, 3003, scene_for(pivot), workers, **options)


def displacement(rows: list[dict[str, Any]]) -> str:
    mm = np.array([r["outcome"]["crate_disp_mm"] for r in rows])
    deg = np.array([r["outcome"]["crate_rot_deg"] for r in rows])
    return (
        f"{np.median(mm):.2f} mm (p90 {np.percentile(mm, 90):.2f}), "
        f"{np.median(deg):.2f}° (p90 {np.percentile(deg, 90):.2f})"
    )


def success_map_png(path: Path) -> None:
    """The default scene's success rate per cell (40 reps each, tests/bench/sim_truth.py) with
    the paper's two sets and the simulator's best cell marked."""
    import cv2

    from piflog.outputs.figures import Mark, render_map

    truth = load(measure_if_missing=False)
    xs, ps, rate, _ = truth.success_grid()
    best = truth.best()
    step_x, step_p = float(np.diff(xs).min()), float(np.diff(ps).min())
    limits = ((xs[0] - step_x / 2, xs[-1] + step_x / 2), (ps[0] - step_p / 2, ps[-1] + step_p / 2))
    marks = [
        Mark(3.5, 5.0, "paper best [3.5, 5]", (255, 255, 255)),
        Mark(-10.0, -30.0, "paper 2nd [-10, -30]", (255, 255, 255)),
        Mark(best.x_mm, best.phi_deg, f"sim best {best.rate:.2f}", (40, 40, 255)),
    ]
    image = render_map(
        rate, limits, title="default scene: success rate per cell (40 trials each)", unit="rate",
        marks=marks,
    )  # fmt: skip
    if not cv2.imwrite(str(path), image):
        raise SystemExit(f"{path}: writing the PNG failed")
    print(f"wrote {path}")


# --------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer trials per row")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--servo-trials", type=int, default=40)
    ap.add_argument("--map", type=Path, help="only write the success map PNG here")
    args = ap.parse_args(argv)
    if args.map is not None:
        success_map_png(args.map)
        return 0
    retest_reps = 100 if args.quick else 400
    servo_reps = 10 if args.quick else args.servo_trials
    t0 = time.perf_counter()
    rows: dict[str, dict[str, str]] = {}

    def put(row: str, pivot: str, text: str) -> None:
        rows.setdefault(row, {})[pivot] = text
        print(f"[{time.perf_counter() - t0:6.0f} s] {pivot}: {row}: {text}", flush=True)

    best_rates: dict[str, float] = {}
    with tempfile.TemporaryDirectory(prefix="piflog-fidelity-") as tmp:
        for pivot in PIVOTS:
            put("tolerance", pivot, tolerance(pivot))
            result = paper_sweep(pivot, Path(tmp) / pivot, args.workers, 2 if args.quick else 5)
            put("regions", pivot, regions(result)[0])
            best = (result.peaks[0].x_mm, result.peaks[0].phi_deg)
            best_rows = retest(best, pivot, retest_reps, args.workers)
            best_rates[pivot] = float(np.mean([r["success"] for r in best_rows]))
            put("best", pivot, f"[{best[0]:.1f}, {best[1]:.1f}]: {rate_text(best_rows)}")
            if len(result.peaks) > 1:
                second = (result.peaks[1].x_mm, result.peaks[1].phi_deg)
                second_rows = retest(second, pivot, retest_reps, args.workers)
                put(
                    "second", pivot, f"[{second[0]:.1f}, {second[1]:.1f}]: {rate_text(second_rows)}"
                )
            else:
                second = None
                put("second", pivot, "no second peak")
            blind_text = []
            for name, point in (("best", best), ("second", second)):
                if point is None:
                    continue
                servo = retest(point, pivot, servo_reps, args.workers, servo=True)
                blind = retest(point, pivot, servo_reps, args.workers, servo=True, blind=True)
                s = np.mean([r["success"] for r in servo])
                b = np.mean([r["success"] for r in blind])
                blind_text.append(f"{name} {s:.0%} → {b:.0%}")
            put("blind", pivot, ", ".join(blind_text) + f" (servo → blind, {servo_reps} each)")
            assert result.sim is not None
            force = np.nan_to_num(result.sim.cells.mean_force_n, nan=-1.0)
            a, b = np.unravel_index(int(force.argmax()), force.shape)
            bad = (float(result.box.x_cells[a]), float(result.box.phi_cells[b]))
            bad_rows = retest(bad, pivot, retest_reps // 4, args.workers)
            put(
                "displacement",
                pivot,
                f"best {displacement(best_rows)}; highest-force cell [{bad[0]:g}, {bad[1]:g}] "
                f"{displacement(bad_rows)}",
            )
    # the scene targets (default pivot)
    wide = [
        (phi, run_rows([(5.0, phi)], 60, 4004, scene_for("hole", hole_clearance_mm=4.0)))
        for phi in (0.0, 4.0)
    ]
    narrow = [(phi, run_rows([(5.0, phi)], 60, 4004, scene_for("hole"))) for phi in (0.0, 4.0)]
    gains = [
        float(np.mean([r["success"] for r in w]) - np.mean([r["success"] for r in n]))
        for (_, w), (_, n) in zip(wide, narrow, strict=True)
    ]
    guide_rows = {}
    grid = [(x, p) for x in range(-30, 31, 5) for p in range(-44, 45, 8)]
    for depth in (30.0, 120.0):
        scene = scene_for("hole", guide_depth_mm=depth)
        guide_rows[depth] = run_rows(grid, 2, 11, scene, args.workers)
    by_key = {d: {r["key"]: r["success"] for r in rs} for d, rs in guide_rows.items()}
    differ = sum(by_key[30.0][k] != by_key[120.0][k] for k in by_key[30.0])

    labels = {
        "tolerance": "straight-insertion tolerance (paper: jams beyond 2.5 mm on X/Y, 0.8° "
        "pitch/yaw)",
        "regions": "two successful regions, failure between (paper: around [3.5, 5] and "
        "[-10, -30])",
        "best": "a best set that succeeds nearly always (paper: [3.5 mm, 5°], 10/10 at the robot)",
        "second": "the second peak (paper: [-10 mm, -30°], 70 % at the robot)",
        "blind": "blind mode: the best set holds, the second peak collapses (paper: 100 % / "
        "70 % → 100 % / 10 %)",
        "displacement": "crate displacement, good vs bad set (paper: sub-mm / sub-degree vs "
        "> 3 mm, 2.5°)",
    }
    print()
    print("| finding (paper) | hole pivot (default) | crate pivot |")
    print("|---|---|---|")
    for key, label in labels.items():
        print(f"| {label} | {rows[key].get('hole', '–')} | {rows[key].get('crate', '–')} |")
    print()
    print(f"- target, best set >= 0.90 in fresh trials: {best_rates['hole']:.3f} (hole pivot)")
    print(
        "- target, hole_clearance_mm 4.0 vs the default at x = 5 (60 trials each): "
        + ", ".join(
            f"phi = {phi:g}: {np.mean([r['success'] for r in w]):.2f} vs "
            f"{np.mean([r['success'] for r in n]):.2f} (+{g:.2f})"
            for (phi, w), (_, n), g in zip(wide, narrow, gains, strict=True)
        )
    )
    print(
        f"- guide depth: dividers to 120 mm vs the 30 mm deck changed {differ} of "
        f"{len(by_key[30.0])} verdicts (x step 5, phi step 8, 2 reps)"
    )
    print(f"\n{time.perf_counter() - t0:.0f} s in all ({'quick' if args.quick else 'full'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
