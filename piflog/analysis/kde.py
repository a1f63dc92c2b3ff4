"""Kernel density estimation via diffusion (Botev, Grotowski & Kroese 2010, Ann. Statist. 38(5)).

A port of Botev's Matlab ``kde2d`` / ``kde`` (the older File Exchange versions, which the paper
used), made faster (vectorised ``scipy.fft`` transforms, the fixed-point functional evaluated
for many diffusion times at once) and extended with weights:

- binning on a 2^k grid inside ``limits`` (default: the data range padded by a quarter on each
  side in 2D, by a tenth in 1D, as in the reference), a DCT, the fixed-point plug-in diffusion
  time, a diagonal Gaussian kernel applied in the cosine domain. The cosine basis makes the
  box edges reflecting boundaries: no mass leaves the box.
- **Weights**: each point adds its (non-negative) weight to its bin; the sample size N in the
  fixed point is the sum of the weights unless ``sample_size`` is given, and the default limits
  come from the points with positive weight. So integer weights give exactly what replicating
  the points gives. The histogram is normalised by the total weight inside the box, so the
  density integrates to 1 over the box whatever ``sample_size`` says (which only sets how
  much data the bandwidth choice believes it has, e.g. an effective sample size). Points
  outside explicit limits are dropped, as in the reference. This is how a sample
  ``s = [x; phi; d]`` of the paper counts "by its d".
- **Roots**: the fixed-point equation ``t = xi*gamma(t)`` may have several roots on (0, 0.1]
  (points repeated on a lattice, the paper's sweep, typically give three) or none. The
  function is scanned on :data:`SCAN_TIMES` for every sign change and the LARGEST root is
  refined with Brent's method: the smoothest estimate the data support, and what the reference
  returns on such a lattice (a solver stopping at the first sign change can return a tiny root
  that puts a spike on every grid cell). Roots closer together than one scan step can be
  missed; only the largest matters.
- **Fallback** when there is no root: the normal-reference (Scott) rule per axis,
  ``h = sigma * N^(-1/(d+4))`` from the weighted spread of the binned data (at least one bin
  width). The result then has ``converged = False`` and a line in ``warnings``; nothing is
  printed.
- **Never NaN, never negative**: the truncated cosine series rings slightly where the density
  drops fast (most when the bandwidth nears a bin width); values below zero (normally of the
  order of 1e-16 of the maximum) are clipped to 0 and ``clipped`` reports the most negative one
  relative to the maximum; the clipped density is rescaled to the mass it had, so it still
  integrates to 1. Empty input or zero total weight raise ``ValueError``.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np
from scipy.fft import dct, dctn, idct, idctn
from scipy.optimize import brentq, minimize_scalar

_BLAS: Any = None


def one_blas_thread() -> AbstractContextManager[object]:
    """BLAS on one thread for the fixed point's small matrix products: multi-threaded
    OpenBLAS on them was 13x slower on a loaded 2-core machine and no faster on an idle one."""
    global _BLAS
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:  # pragma: no cover - a declared dependency
        return contextlib.nullcontext()
    if _BLAS is None:
        _BLAS = ThreadpoolController()
    return cast(AbstractContextManager[object], _BLAS.limit(limits=1, user_api="blas"))


Limits1D = tuple[float, float]
Limits2D = tuple[tuple[float, float], tuple[float, float]]

#: Diffusion times scanned for sign changes of the fixed-point function (unit box; the
#: bandwidth is sqrt(t) of the box). Coarse below 1e-4 (a bandwidth under 1 % of the box:
#: spiky estimates, wanted only when nothing larger exists), ratio 1.155 above; local dips of
#: |f| between scan points are searched as well, so close root pairs are not missed.
SCAN_TIMES = np.concatenate([np.geomspace(1e-9, 1e-4, 13)[:-1], np.geomspace(1e-4, 0.1, 49)])
SCAN_BLOCKS = [12, 28]  # split points of SCAN_TIMES: below 1e-4, 1e-4..1e-3, above
T_MAX = 0.1


@dataclass(frozen=True)
class KDE2D:
    """A 2D density on a G x G grid: ``density[i, j]`` is the value at ``(x[i], y[j])``
    (bin centres). ``bandwidth`` holds the kernel standard deviations along x and y, in data
    units. ``t_star`` is the diffusion time of the fixed point (unit box)."""

    density: np.ndarray
    x: np.ndarray
    y: np.ndarray
    bandwidth: tuple[float, float]
    limits: Limits2D
    sample_size: float
    t_star: float
    converged: bool
    roots: int
    clipped: float = 0.0
    warnings: tuple[str, ...] = field(default=())

    @property
    def cell_area(self) -> float:
        (x0, x1), (y0, y1) = self.limits
        return (x1 - x0) * (y1 - y0) / self.density.size

    def integral(self) -> float:
        """The density's integral over the box (1 up to rounding)."""
        return float(self.density.sum() * self.cell_area)

    def at(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        """Bilinear interpolation of the density at points (clamped to the bin-centre span)."""
        return bilinear(self.density, self.x, self.y, x, y)


@dataclass(frozen=True)
class KDE1D:
    """A 1D density on G bin centres ``x``; ``bandwidth`` is the kernel std in data units."""

    density: np.ndarray
    x: np.ndarray
    bandwidth: float
    limits: Limits1D
    sample_size: float
    t_star: float
    converged: bool
    roots: int
    clipped: float = 0.0
    warnings: tuple[str, ...] = field(default=())

    def integral(self) -> float:
        lo, hi = self.limits
        return float(self.density.sum() * (hi - lo) / self.density.size)


def bilinear(
    values: np.ndarray, xs: np.ndarray, ys: np.ndarray, x: np.ndarray | float, y: np.ndarray | float
) -> np.ndarray:
    """Bilinear interpolation of ``values[i, j]`` given at ``(xs[i], ys[j])`` (uniform axes)."""
    px = np.clip((np.asarray(x, float) - xs[0]) / (xs[1] - xs[0]), 0, len(xs) - 1)
    py = np.clip((np.asarray(y, float) - ys[0]) / (ys[1] - ys[0]), 0, len(ys) - 1)
    i0 = np.minimum(np.floor(px).astype(int), len(xs) - 2)
    j0 = np.minimum(np.floor(py).astype(int), len(ys) - 2)
    fx, fy = px - i0, py - j0
    v = values
    out = (
        v[i0, j0] * (1 - fx) * (1 - fy)
        + v[i0 + 1, j0] * fx * (1 - fy)
        + v[i0, j0 + 1] * (1 - fx) * fy
        + v[i0 + 1, j0 + 1] * fx * fy
    )
    return np.asarray(out)


def _grid_size(n: int) -> int:
    if n < 2:
        raise ValueError(f"grid_size {n}: expected at least 2")
    return int(2 ** math.ceil(math.log2(n)))


def _weights(n_points: int, weights: np.ndarray | None) -> np.ndarray:
    if weights is None:
        return np.ones(n_points)
    w = np.asarray(weights, dtype=float).reshape(-1)
    if w.shape[0] != n_points:
        raise ValueError(f"weights: {w.shape[0]} values for {n_points} points")
    if not np.isfinite(w).all() or (w < 0).any():
        raise ValueError("weights: expected finite non-negative values")
    return w


def _default_limits(values: np.ndarray, pad: float) -> tuple[float, float]:
    lo, hi = float(values.min()), float(values.max())
    delta = hi - lo
    if delta <= 0:
        raise ValueError(f"kde: every point has the same coordinate {lo:g}; give explicit limits")
    return lo - delta * pad, hi + delta * pad


def _check_limits(lo: float, hi: float, axis: str) -> tuple[float, float]:
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise ValueError(f"limits of {axis}: expected finite min < max, got ({lo}, {hi})")
    return lo, hi


def _largest_root(h: np.ndarray, f_scalar: Callable[[float], float]) -> tuple[float | None, int]:
    """The largest root of the function scanned at SCAN_TIMES (values ``h``), refined with
    Brent's method, and the number of roots seen.

    Between scan points the function may dip through zero and back (two close roots); every
    local minimum of |h| above the largest bracket is searched for such a dip."""
    times = SCAN_TIMES
    finite = np.isfinite(h)
    brackets: list[tuple[float, float]] = []
    for i in range(len(h) - 1):
        if finite[i] and finite[i + 1] and h[i] * h[i + 1] <= 0 and h[i + 1] != 0:
            brackets.append((times[i], times[i + 1]))
    if finite[-1] and h[-1] == 0:
        brackets.append((times[-1], times[-1]))
    count = len(brackets)
    low = brackets[-1][1] if brackets else 0.0
    for i in range(len(h) - 2, 0, -1):  # from the top: the first dip found is the largest
        if times[i] <= low or not finite[i - 1 : i + 2].all():
            continue
        a, b, c = np.abs(h[i - 1 : i + 2])
        same = np.sign(h[i - 1]) == np.sign(h[i]) == np.sign(h[i + 1])
        if not (same and b < a and b < c):
            continue
        sign = float(np.sign(h[i]))
        res = minimize_scalar(
            lambda t, s=sign: s * f_scalar(t),
            bounds=(times[i - 1], times[i + 1]),
            method="bounded",
            options={"xatol": times[i] * 1e-4},
        )
        if res.fun < 0:  # the dip crosses zero: two roots around res.x
            brackets.append((float(res.x), float(times[i + 1])))
            count += 2
            break
    if not brackets:
        return None, 0
    lo, hi = max(brackets, key=lambda br: br[1])
    if lo == hi:
        return float(lo), count
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(brentq(f_scalar, lo, hi, xtol=1e-18, rtol=1e-15)), count


def _finish(raw: np.ndarray) -> tuple[np.ndarray, float]:
    """Clip the DCT ringing below zero and restore the total mass; return the density and the
    most negative value clipped, as a share of the maximum."""
    if not np.isfinite(raw).all():
        raise ArithmeticError("kde: non-finite density (please report the input)")
    peak = float(raw.max())
    low = float(raw.min())
    if low >= 0:
        return raw, 0.0
    total = float(raw.sum())
    out = np.maximum(raw, 0.0)
    out *= total / float(out.sum())
    return out, (-low / peak if peak > 0 else 1.0)


# --------------------------------------------------------------------------- 2D


class _Functional2D:
    """Botev's 2D fixed-point functional for one binned sample, vectorised over times."""

    def __init__(self, a2: np.ndarray, n_samples: float) -> None:
        n = a2.shape[0]
        self.a2 = a2
        self.N = n_samples
        k2 = np.arange(n, dtype=float) ** 2
        self.k2 = k2
        self.half = np.full(n, 0.5)
        self.half[0] = 1.0
        self.k2pow = np.stack([k2**p for p in range(6)])  # (6, n)

    def _w(self, t: np.ndarray, k_max: int) -> np.ndarray:
        """w(t) = [1, .5, .5, ...] * exp(-pi^2 k^2 t) for k < k_max, times of any shape."""
        return self.half[:k_max] * np.exp(-(np.pi**2) * self.k2[:k_max] * t[..., None])

    def _psi_at(self, pairs: list[tuple[int, int]], tau: np.ndarray) -> np.ndarray:
        """psi(i, j, tau) for each pair (its own times tau[:, m]) -> (T, M)."""
        # exp(-pi^2 k^2 tau) < e^-120 beyond k_max: those terms cannot reach 1e-25 of the sum
        # even with the k^10 factor, so the quadratic form is cut there (a smaller matmul)
        tau_min = float(np.nanmin(tau)) if np.isfinite(tau).any() else 0.0
        n = self.a2.shape[0]
        k_max = n if tau_min <= 0 else min(n, math.ceil(math.sqrt(120 / (np.pi**2 * tau_min))))
        w = self._w(tau, k_max)  # (T, M, k_max)
        i_idx = np.array([p[0] for p in pairs])
        j_idx = np.array([p[1] for p in pairs])
        wy = w * self.k2pow[j_idx, :k_max]  # first axis of a2
        wx = w * self.k2pow[i_idx, :k_max]
        t_count, m = tau.shape
        a2 = self.a2[:k_max, :k_max]
        wya = (wy.reshape(t_count * m, -1) @ a2).reshape(t_count, m, -1)
        quad = np.einsum("tmn,tmn->tm", wya, wx)
        s = i_idx + j_idx
        return (-1.0) ** s * np.pi ** (2.0 * s) * quad

    def psis(self, t: np.ndarray) -> dict[tuple[int, int], np.ndarray]:
        """The recursive psi of every node with i + j = 2..5 at times t (shape (T,))."""
        values: dict[tuple[int, int], np.ndarray] = {}
        level5 = [(i, 5 - i) for i in range(6)]
        values.update(zip(level5, self._psi_at(level5, np.repeat(t[:, None], 6, 1)).T, strict=True))
        for s in (4, 3, 2):
            pairs = [(i, s - i) for i in range(s + 1)]
            taus = []
            for i, j in pairs:
                total = np.abs(values[(i + 1, j)] + values[(i, j + 1)])
                c = (1 + 1 / 2 ** (i + j + 1)) / 3
                pi_i = float(np.prod(np.arange(1, 2 * i, 2)))
                pi_j = float(np.prod(np.arange(1, 2 * j, 2)))
                taus.append((c * pi_i * pi_j / (np.pi * self.N * total)) ** (1 / (2 + i + j)))
            tau = np.stack(taus, axis=1)  # (T, s + 1)
            values.update(zip(pairs, self._psi_at(pairs, tau).T, strict=True))
        return values

    def fixed_point(self, t: np.ndarray) -> np.ndarray:
        """t - evolve(t) of the reference (``evolve`` returns (t - time) / time)."""
        p = self.psis(t)
        total = p[(0, 2)] + p[(2, 0)] + 2 * p[(1, 1)]
        time = (2 * np.pi * self.N * total) ** (-1 / 3)
        return np.asarray(t - (t - time) / time)

    def scalar(self, t: float) -> float:
        return float(self.fixed_point(np.array([t]))[0])


def kde2d(
    points: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    grid_size: int = 256,
    limits: Limits2D | None = None,
    sample_size: float | None = None,
) -> KDE2D:
    """Diffusion KDE of (N, 2) ``points`` on a ``grid_size`` x ``grid_size`` grid (rounded up to
    a power of two). See the module docstring for weights, roots, fallback and clipping."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] == 0:
        raise ValueError(f"points: expected an (N, 2) array with N >= 1, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("points: expected finite coordinates")
    w = _weights(pts.shape[0], weights)
    if w.sum() <= 0:
        raise ValueError("weights: sum to zero; no density to estimate")
    n = _grid_size(grid_size)
    positive = pts[w > 0]
    if limits is None:
        lim_x = _default_limits(positive[:, 0], 0.25)
        lim_y = _default_limits(positive[:, 1], 0.25)
    else:
        lim_x = _check_limits(*limits[0], "x")
        lim_y = _check_limits(*limits[1], "y")
    dx, dy = lim_x[1] - lim_x[0], lim_y[1] - lim_y[0]
    n_eff = float(w.sum()) if sample_size is None else float(sample_size)
    if n_eff <= 0:
        raise ValueError(f"sample_size {sample_size}: expected > 0")

    binned = _histogram2d(pts, w, n, lim_x, lim_y)
    if binned.sum() <= 0:
        raise ValueError("points: no weighted point inside the limits")
    transformed = dctn(binned / binned.sum())
    transformed[0, :] /= 2
    transformed[:, 0] /= 2
    functional = _Functional2D(transformed**2, n_eff)

    with np.errstate(all="ignore"), one_blas_thread():
        # in blocks of like magnitude: the larger times then cut more of the cosine series
        h = np.concatenate([functional.fixed_point(b) for b in np.split(SCAN_TIMES, SCAN_BLOCKS)])
        t_star, roots = _largest_root(h, functional.scalar)
        found: tuple[float, ...] | None = None
        if t_star is not None:
            p = functional.psis(np.array([t_star]))
            p02, p20, p11 = (float(p[k][0]) for k in ((0, 2), (2, 0), (1, 1)))
            p02, p20 = (v if v > 0 else float("nan") for v in (p02, p20))  # no complex powers
            denom = 4 * np.pi * n_eff * (p11 + np.sqrt(p02 * p20))
            tx1 = (p02**0.75 / (denom * p20**0.75)) ** (1 / 3)
            tx2 = (p20**0.75 / (denom * p02**0.75)) ** (1 / 3)
            if math.isfinite(tx1) and math.isfinite(tx2) and tx1 > 0 and tx2 > 0:
                found = (tx2, tx1)
    notes: list[str] = []
    if found is None:
        found = _scott_times(binned, n_eff, dims=2)
        reason = "no root" if t_star is None else "a root with a non-positive curvature term"
        notes.append(
            f"kde2d: fixed-point equation has {reason} on (0, {T_MAX}] (N = {n_eff:g}); "
            f"used the normal-reference (Scott) bandwidth instead"
        )
    t_x, t_y = found
    k2 = np.arange(n, dtype=float) ** 2
    smoothed = transformed * np.outer(
        np.exp(-(np.pi**2) * k2 * t_x / 2), np.exp(-(np.pi**2) * k2 * t_y / 2)
    )
    smoothed[0, :] *= 2
    smoothed[:, 0] *= 2
    density, clipped = _finish(idctn(smoothed) * (n / dx) * (n / dy))
    xs = lim_x[0] + (np.arange(n) + 0.5) * dx / n
    ys = lim_y[0] + (np.arange(n) + 0.5) * dy / n
    return KDE2D(
        density=density,
        x=xs,
        y=ys,
        bandwidth=(math.sqrt(t_x) * dx, math.sqrt(t_y) * dy),
        limits=(lim_x, lim_y),
        sample_size=n_eff,
        t_star=float("nan") if t_star is None else t_star,
        converged=not notes,
        roots=roots,
        clipped=clipped,
        warnings=tuple(notes),
    )


def _histogram2d(
    pts: np.ndarray, w: np.ndarray, n: int, lim_x: tuple[float, float], lim_y: tuple[float, float]
) -> np.ndarray:
    """Weighted counts in n x n bins (points outside the box are dropped; one on the upper
    edge goes into the last bin, as in the reference)."""
    ix = _bin_index(pts[:, 0], n, lim_x)
    iy = _bin_index(pts[:, 1], n, lim_y)
    keep = (ix >= 0) & (ix < n) & (iy >= 0) & (iy < n)
    flat = np.bincount(ix[keep] * n + iy[keep], weights=w[keep], minlength=n * n)
    return flat.reshape(n, n).astype(float)


def _bin_index(v: np.ndarray, n: int, lim: tuple[float, float]) -> np.ndarray:
    """Bin of each value, numpy.histogramdd's rule (same edges, so the same bins): -1 below the
    box, n above it, the upper edge itself in bin n - 1."""
    edges = np.linspace(lim[0], lim[1], n + 1)
    idx = np.searchsorted(edges, v, side="right") - 1
    idx[v == edges[-1]] = n - 1
    return idx


def _scott_times(binned: np.ndarray, n_eff: float, *, dims: int) -> tuple[float, ...]:
    """Normal-reference diffusion times (unit box) per axis from the binned sample."""
    n = binned.shape[0]
    centres = (np.arange(n) + 0.5) / n
    total = binned.sum()
    times = []
    for axis in range(dims):
        other = tuple(a for a in range(dims) if a != axis)
        marginal = binned.sum(axis=other) if other else binned
        mean = float((marginal * centres).sum() / total)
        sigma = math.sqrt(float((marginal * (centres - mean) ** 2).sum() / total))
        h = max(sigma * n_eff ** (-1 / (dims + 4)), 1 / n)
        times.append(h * h)
    return tuple(times)


# --------------------------------------------------------------------------- 1D


def kde1d(
    values: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    grid_size: int = 1024,
    limits: Limits1D | None = None,
    sample_size: float | None = None,
) -> KDE1D:
    """Diffusion KDE of 1D ``values``; the reference is Botev's Matlab ``kde`` (default limits:
    the range padded by a tenth on each side). Weights, roots, fallback as :func:`kde2d`."""
    v = np.asarray(values, dtype=float).reshape(-1)
    if v.size == 0 or not np.isfinite(v).all():
        raise ValueError("values: expected at least one finite value")
    w = _weights(v.size, weights)
    if w.sum() <= 0:
        raise ValueError("weights: sum to zero; no density to estimate")
    n = _grid_size(grid_size)
    lim = _default_limits(v[w > 0], 0.1) if limits is None else _check_limits(*limits, "x")
    span = lim[1] - lim[0]
    n_eff = float(w.sum()) if sample_size is None else float(sample_size)
    if n_eff <= 0:
        raise ValueError(f"sample_size {sample_size}: expected > 0")
    idx = _bin_index(v, n, lim)
    keep = (idx >= 0) & (idx < n)
    binned = np.bincount(idx[keep], weights=w[keep], minlength=n).astype(float)
    if binned.sum() <= 0:
        raise ValueError("values: no weighted value inside the limits")
    transformed = dct(binned / binned.sum())
    transformed[0] /= 2
    k = np.arange(n, dtype=float)
    k2 = k**2
    a2 = (transformed / 2) ** 2

    def fixed_point(t: np.ndarray) -> np.ndarray:
        ell = 7
        f = 2 * np.pi ** (2 * ell) * (np.exp(-(np.pi**2) * np.outer(t, k2)) @ (k2**ell * a2))
        for s in range(ell - 1, 1, -1):
            kk = float(np.prod(np.arange(1, 2 * s, 2))) / math.sqrt(2 * math.pi)
            c = (1 + 0.5 ** (s + 0.5)) / 3
            time = (2 * c * kk / n_eff / f) ** (2 / (3 + 2 * s))
            f = 2 * np.pi ** (2 * s) * (np.exp(-(np.pi**2) * time[:, None] * k2) @ (k2**s * a2))
        return np.asarray(t - (2 * n_eff * math.sqrt(math.pi) * f) ** (-2 / 5))

    with np.errstate(all="ignore"):
        h = fixed_point(SCAN_TIMES)
        t_star, roots = _largest_root(h, lambda t: float(fixed_point(np.array([t]))[0]))
    notes: list[str] = []
    if t_star is None:
        (t_use,) = _scott_times(binned, n_eff, dims=1)
        notes.append(
            f"kde1d: fixed-point equation has no root on (0, {T_MAX}] (N = {n_eff:g}); used "
            f"the normal-reference (Scott) bandwidth instead"
        )
    else:
        t_use = t_star
    smoothed = transformed * np.exp(-(np.pi**2) * t_use / 2 * k2)
    smoothed[0] *= 2
    density, clipped = _finish(idct(smoothed) * n / span)
    return KDE1D(
        density=density,
        x=lim[0] + (np.arange(n) + 0.5) * span / n,
        bandwidth=math.sqrt(t_use) * span,
        limits=lim,
        sample_size=n_eff,
        t_star=float("nan") if t_star is None else t_star,
        converged=not notes,
        roots=roots,
        clipped=clipped,
        warnings=tuple(notes),
    )
