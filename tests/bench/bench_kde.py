"""kde2d at N = 2925 on a 256 x 256 grid, side by side with the reference it reproduces
(kde-diffusion 1.0.5, Botev's method as scipy brentq + one psi recursion per call) and with
scipy.stats.gaussian_kde evaluated on the same grid, all measured in one run.

Targets: kde2d >= 1.5x faster than kde-diffusion on the same points; <= 20 ms.

    python tests/bench/bench_kde.py [--repeat 40]

The two estimators run interleaved (ABAB...), so that the load of a shared machine falls on
both alike; the medians of wall and CPU time and their ratio are printed per case.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from functools import partial

import numpy as np
from kde_diffusion import kde2d as reference_kde2d
from scipy.stats import gaussian_kde

from piflog.analysis.kde import kde2d


def reference(pts: np.ndarray) -> object:
    """The reference implementation on the same points (its columns taken inside the timing)."""
    return reference_kde2d(pts[:, 0], pts[:, 1], 256)


def interleaved(
    fns: dict[str, Callable[[], object]], repeat: int
) -> dict[str, tuple[float, float]]:
    """Median (wall, CPU) seconds of each function, run in turn ``repeat`` times."""
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for fn in fns.values():
        fn()  # warm-up
    for _ in range(repeat):
        for name, fn in fns.items():
            t, c = time.perf_counter(), time.process_time()
            fn()
            wall[name].append(time.perf_counter() - t)
            cpu[name].append(time.process_time() - c)
    return {k: (statistics.median(wall[k]), statistics.median(cpu[k])) for k in fns}


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--repeat", type=int, default=40, help="runs of each estimator (40)")
    repeat = ap.parse_args().repeat
    rng = np.random.default_rng(0)
    n = 2925
    mixture = np.r_[
        rng.normal([3.5, 5.0], [6.0, 9.0], (n // 2, 2)),
        rng.normal([-10.0, -30.0], [5.0, 7.0], (n - n // 2, 2)),
    ]
    x, phi = np.meshgrid(np.arange(-30, 31, 5.0), np.arange(-44, 45, 2.0), indexing="ij")
    lattice = np.repeat(np.c_[x.ravel(), phi.ravel()], 5, axis=0)
    weights = (rng.random(n) < 0.4).astype(float)  # a success map's 1/0 weights

    print(f"N = {n}, grid 256 x 256, median of {repeat} interleaved runs")
    print(f"load average: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    print(f"{'case':38s} {'kde2d wall / CPU':>18s} {'reference wall / CPU':>22s} {'ratio':>12s}")
    ratios = []
    for name, pts in (("mixture", mixture), ("paper lattice (13 x 45 x 5)", lattice)):
        got = interleaved(
            {
                "ours": partial(kde2d, pts),
                "ref": partial(reference, pts),
            },
            repeat,
        )
        (ow, oc), (rw, rc) = got["ours"], got["ref"]
        ratios.append(rw / ow)
        print(
            f"{name:38s} {ow * 1e3:7.2f} / {oc * 1e3:5.2f} ms {rw * 1e3:9.2f} / {rc * 1e3:5.2f} ms"
            f"   {rw / ow:4.2f}x / {rc / oc:4.2f}x"
        )
    (ww, wc) = interleaved({"w": lambda: kde2d(lattice, weights)}, repeat)["w"]
    print(f"{'paper lattice, weights 1/0 (kde2d only)':38s} {ww * 1e3:7.2f} / {wc * 1e3:5.2f} ms")
    print(f"ratio reference / kde2d (wall): {min(ratios):.2f}x at worst   (target >= 1.5x)")

    est = kde2d(mixture)
    gx, gy = np.meshgrid(est.x, est.y, indexing="ij")
    grid = np.vstack([gx.ravel(), gy.ravel()])
    got = interleaved(
        {
            "ours": lambda: kde2d(mixture),
            "scipy": lambda: gaussian_kde(mixture.T)(grid).reshape(gx.shape),
        },
        3,
    )
    print(
        f"scipy.stats.gaussian_kde on the grid: {got['scipy'][0] * 1e3:.0f} ms, "
        f"{got['scipy'][0] / got['ours'][0]:.0f}x kde2d's time"
    )


if __name__ == "__main__":
    main()
