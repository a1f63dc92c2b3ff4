"""kde2d at N = 2925 on a 256 x 256 grid against scipy.stats.gaussian_kde evaluated on the same
grid (the baseline), measured in one run. Targets: <= 20 ms, >= 10x faster.

    python tests/bench/bench_kde.py
"""

from __future__ import annotations

import os
import statistics
import time

import numpy as np
from scipy.stats import gaussian_kde

from piflog.analysis.kde import kde2d


def timed(fn, repeat: int) -> float:
    """Median wall time of ``fn()`` in seconds."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def cpu_timed(fn, repeat: int) -> float:
    """Median CPU time of this process for ``fn()`` (what it costs, whatever else runs)."""
    times = []
    for _ in range(repeat):
        t = time.process_time()
        fn()
        times.append(time.process_time() - t)
    return statistics.median(times)


def main() -> None:
    rng = np.random.default_rng(0)
    n = 2925
    mixture = np.r_[
        rng.normal([3.5, 5.0], [6.0, 9.0], (n // 2, 2)),
        rng.normal([-10.0, -30.0], [5.0, 7.0], (n - n // 2, 2)),
    ]
    x, phi = np.meshgrid(np.arange(-30, 31, 5.0), np.arange(-44, 45, 2.0), indexing="ij")
    lattice = np.repeat(np.c_[x.ravel(), phi.ravel()], 5, axis=0)
    weights = (rng.random(n) < 0.4).astype(float)  # a success map's 1/0 weights

    cases = {
        "mixture, unweighted": (mixture, None),
        "paper lattice (13x45x5), unweighted": (lattice, None),
        "paper lattice, weights 1/0": (lattice, weights),
    }
    print(f"kde2d, N = {n}, grid 256 x 256 (median of 30 runs)")
    for name, (pts, w) in cases.items():
        kde2d(pts, w)  # warm-up
        t = timed(lambda pts=pts, w=w: kde2d(pts, w), 30)
        est = kde2d(pts, w)
        print(f"  {name:40s} {t * 1e3:7.2f} ms  (roots {est.roots}, converged {est.converged})")

    est = kde2d(mixture)
    gx, gy = np.meshgrid(est.x, est.y, indexing="ij")
    grid = np.vstack([gx.ravel(), gy.ravel()])

    def scipy_on_grid() -> np.ndarray:
        return gaussian_kde(mixture.T)(grid).reshape(gx.shape)

    t_ours = timed(lambda: kde2d(mixture), 30)
    t_scipy = timed(scipy_on_grid, 3)
    c_ours = cpu_timed(lambda: kde2d(mixture), 30)
    c_scipy = cpu_timed(scipy_on_grid, 3)
    print(f"load average: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print("                                        wall        CPU")
    print(f"scipy.stats.gaussian_kde on the grid: {t_scipy * 1e3:8.1f} ms {c_scipy * 1e3:8.1f} ms")
    print(f"kde2d:                                {t_ours * 1e3:8.2f} ms {c_ours * 1e3:8.2f} ms")
    print(
        f"ratio (scipy / kde2d): wall {t_scipy / t_ours:.0f}x, CPU {c_scipy / c_ours:.0f}x"
        "   (targets: kde2d <= 20 ms, >= 10x)"
    )


if __name__ == "__main__":
    main()
