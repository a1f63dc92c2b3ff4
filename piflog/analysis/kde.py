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
  refined by a few vectorised interpolation rounds (:func:`_refine_root`): the smoothest
  estimate the data support, and what the reference returns on such a lattice (a solver
  stopping at the first sign change can return a tiny root that puts a spike on every grid
  cell). Roots closer together than one scan step can be missed; only the largest matters.
- **Speed**: the functional is evaluated for many times at once, one matrix product per level
  of its recursion, the cosine series cut where its terms fall under exp(-60) (:data:`CUTOFF`);
  with the vectorised root refinement this is ~2x the reference's speed (tests/bench).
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

from piflog.errors import InputError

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
#: Split points of SCAN_TIMES into blocks evaluated together (below 1e-4, then half decades
#: to 1e-2, then above): each block cuts the cosine series at its own smallest time.
SCAN_BLOCKS = [12, 20, 28, 44]
T_MAX = 0.1

#: How a bandwidth was chosen (``KDE2D.rule``).
FIXED_POINT = "fixed point"
NORMAL_REFERENCE = "normal reference (Scott)"
GIVEN = "given"


@dataclass(frozen=True)
class KDE2D:
    """A 2D density on a G x G grid: ``density[i, j]`` is the value at ``(x[i], y[j])``
    (bin centres). ``bandwidth`` holds the kernel standard deviations along x and y, in data
    units. ``t_star`` is the diffusion time of the fixed point (unit box). ``rule`` says how
    the bandwidth was chosen: :data:`FIXED_POINT`, :data:`NORMAL_REFERENCE` (no usable root)
    or :data:`GIVEN` (the caller's ``bandwidth``)."""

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
    rule: str = "fixed point"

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
        raise InputError(f"grid_size {n}: expected at least 2")
    return int(2 ** math.ceil(math.log2(n)))


def _weights(n_points: int, weights: np.ndarray | None) -> np.ndarray:
    if weights is None:
        return np.ones(n_points)
    w = np.asarray(weights, dtype=float).reshape(-1)
    if w.shape[0] != n_points:
        raise InputError(f"weights: {w.shape[0]} values for {n_points} points")
    if not np.isfinite(w).all() or (w < 0).any():
        raise InputError("weights: expected finite non-negative values")
    return w


def _default_limits(values: np.ndarray, pad: float) -> tuple[float, float]:
    lo, hi = float(values.min()), float(values.max())
    delta = hi - lo
    if delta <= 0:
        raise InputError(f"kde: every point has the same coordinate {lo:g}; give explicit limits")
    return lo - delta * pad, hi + delta * pad


def _check_limits(lo: float, hi: float, axis: str) -> tuple[float, float]:
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi) and hi > lo):
        raise InputError(f"limits of {axis}: expected finite min < max, got ({lo}, {hi})")
    return lo, hi


def _largest_root(
    h: np.ndarray, f_vec: Callable[[np.ndarray], np.ndarray]
) -> tuple[float | None, int]:
    """The largest root of the function scanned at SCAN_TIMES (values ``h``), refined by
    :func:`_refine_root`, and the number of roots seen. ``f_vec`` evaluates the function at an
    array of times.

    Between scan points the function may dip through zero and back (two close roots); every
    local minimum of |h| above the largest bracket is searched for such a dip."""
    times = SCAN_TIMES
    finite = np.isfinite(h)
    brackets: list[tuple[float, float]] = []
    values: list[tuple[float, float]] = []  # the function at each bracket's ends
    for i in range(len(h) - 1):
        if finite[i] and finite[i + 1] and h[i] * h[i + 1] <= 0 and h[i + 1] != 0:
            brackets.append((times[i], times[i + 1]))
            values.append((h[i], h[i + 1]))
    if finite[-1] and h[-1] == 0:
        brackets.append((times[-1], times[-1]))
        values.append((0.0, 0.0))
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
            lambda t, s=sign: s * float(f_vec(np.array([t]))[0]),
            bounds=(times[i - 1], times[i + 1]),
            method="bounded",
            options={"xatol": times[i] * 1e-4},
        )
        if res.fun < 0:  # the dip crosses zero: two roots around res.x
            brackets.append((float(res.x), float(times[i + 1])))
            values.append((sign * float(res.fun), h[i + 1]))
            count += 2
            break
    if not brackets:
        return None, 0
    top = max(range(len(brackets)), key=lambda k: brackets[k][1])
    (lo, hi), (f_lo, f_hi) = brackets[top], values[top]
    if lo == hi:
        return float(lo), count
    return _refine_root(f_vec, lo, hi, float(f_lo), float(f_hi)), count


def _inverse_interpolation(xs: np.ndarray, fs: np.ndarray) -> float:
    """x at f = 0 of the polynomial x(f) through the points (Lagrange form)."""
    total = 0.0
    for i in range(len(xs)):
        term = float(xs[i])
        for j in range(len(xs)):
            if j != i:
                term *= float(fs[j]) / float(fs[j] - fs[i])
        total += term
    return total


def _refine_root(
    f_vec: Callable[[np.ndarray], np.ndarray],
    lo: float,
    hi: float,
    f_lo: float | None = None,
    f_hi: float | None = None,
) -> float:
    """The root of a smooth function with a sign change on [lo, hi], to ~1e-14 relative.

    A few vectorised evaluations instead of Brent's many scalar ones (the cost of one call is
    mostly its overhead): five Chebyshev points inside the bracket, then rounds of three points
    around the inverse-interpolation estimate, spread by four times its estimated error (the
    cubic against the quadratic estimate), until the narrowest bracket is under 1e-11 of the
    root; false position on it is then exact to ~1e-20. Brent's method finishes the job if the
    rounds do not get there."""
    xs = np.array([lo, hi])
    fs = f_vec(xs) if f_lo is None or f_hi is None else np.array([f_lo, f_hi])
    pts = lo + (hi - lo) * (1 - np.cos(np.pi * np.arange(1, 6) / 6)) / 2
    for _ in range(6):
        xs = np.concatenate([xs, pts])
        fs = np.concatenate([fs, f_vec(pts)])
        order = np.argsort(xs)
        xs, fs = xs[order], fs[order]
        if not np.isfinite(fs).all():
            break
        zero = np.nonzero(fs == 0)[0]
        if zero.size:
            return float(xs[zero[0]])
        change = np.nonzero(np.sign(fs[:-1]) != np.sign(fs[1:]))[0]
        if not change.size:
            break
        k = int(change[np.argmin(xs[change + 1] - xs[change])])
        a, b, fa, fb = xs[k], xs[k + 1], fs[k], fs[k + 1]
        if b - a <= 1e-11 * b:
            return float((a * fb - b * fa) / (fb - fa))
        near = slice(max(k - 1, 0), min(k + 3, len(xs)))
        nx, nf = xs[near], fs[near]
        if len(nx) >= 3 and np.all(np.diff(nf) * (fb - fa) > 0):  # monotone: x(f) exists
            est = _inverse_interpolation(nx, nf)
            # one point fewer (the one farthest from the bracket): the error estimate
            drop = 0 if abs(nx[0] - a) > abs(nx[-1] - b) else len(nx) - 1
            keep = np.arange(len(nx)) != drop
            spread = 4 * abs(est - _inverse_interpolation(nx[keep], nf[keep]))
        else:
            est = float((a * fb - b * fa) / (fb - fa))
            spread = (b - a) / 8
        if not a < est < b:
            est, spread = (a + b) / 2, (b - a) / 4
        spread = max(spread, 1e-12 * b)
        pts = np.clip(est + spread * np.array([-1.0, 0.0, 1.0]), a, b)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return float(
            brentq(lambda t: float(f_vec(np.array([t]))[0]), lo, hi, xtol=1e-18, rtol=1e-15)
        )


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


#: Terms of the cosine series with exp(-pi^2 k^2 tau) < exp(-CUTOFF) are left out of the
#: fixed point's quadratic forms: even with the k^10 factor of the highest derivative they stay
#: under 1e-18 of the sum (the peak of k^10 exp(-pi^2 k^2 tau) is at pi^2 k^2 tau = 5).
CUTOFF = 60.0


class _Functional2D:
    """Botev's 2D fixed-point functional for one binned sample, vectorised over times.

    psi(i, j, tau) = (-1)^s pi^(2s) sum_kl a2[k, l] w_k k^2j w_l l^2i, s = i + j, with
    w = [1, .5, .5, ...] exp(-pi^2 k^2 tau): level s = 5 at the time t itself, each lower level
    s = 4, 3, 2 at its own times from the level above (the reference's recursion). A level is
    one matrix product for every time and pair at once, cut at the largest k that matters."""

    def __init__(self, a2: np.ndarray, n_samples: float) -> None:
        n = a2.shape[0]
        self.a2 = np.ascontiguousarray(a2)
        self.N = n_samples
        self.k2 = np.arange(n, dtype=float) ** 2
        half = np.full(n, 0.5)
        half[0] = 1.0
        self.hk = np.stack([half * self.k2**p for p in range(6)])  # (6, n): w's factor * k^2p
        # per level s: the pairs (i, s - i), i = 0..s, and the constant of their times
        self.levels = []
        for s in (4, 3, 2):
            i_idx = np.arange(s + 1)
            const = np.array(
                [
                    (1 + 1 / 2 ** (s + 1))
                    / 3
                    * float(np.prod(np.arange(1, 2 * i, 2)))
                    * float(np.prod(np.arange(1, 2 * (s - i), 2)))
                    / np.pi
                    for i in i_idx
                ]
            )
            self.levels.append((s, i_idx, s - i_idx, const))

    def _k_max(self, tau_min: float) -> int:
        n: int = self.a2.shape[0]
        if not tau_min > 0:
            return n
        return min(n, math.ceil(math.sqrt(CUTOFF / (np.pi**2 * tau_min))))

    def _level(self, s: int, i_idx: np.ndarray, j_idx: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """psi(i, s - i, tau[:, m]) for the pairs of one level -> (T, M)."""
        finite = tau[np.isfinite(tau)]
        k = self._k_max(float(finite.min()) if finite.size else 0.0)
        e = np.exp(-(np.pi**2) * self.k2[:k] * tau[..., None])  # (T, M, k)
        wy = e * self.hk[j_idx, :k]  # along the first axis of a2
        wx = e * self.hk[i_idx, :k]
        t_count, m = tau.shape
        wya = (wy.reshape(t_count * m, k) @ self.a2[:k, :k]).reshape(t_count, m, k)
        return np.asarray((-1.0) ** s * np.pi ** (2.0 * s) * np.einsum("tmk,tmk->tm", wya, wx))

    def psi2(self, t: np.ndarray) -> np.ndarray:
        """(psi(0, 2), psi(1, 1), psi(2, 0)) at times t (shape (T,)) -> (T, 3)."""
        i5 = np.arange(6)
        values = self._level(5, i5, 5 - i5, np.repeat(t[:, None], 6, 1))
        for s, i_idx, j_idx, const in self.levels:
            total = np.abs(values[:, 1:] + values[:, :-1])  # psi(i + 1, j) + psi(i, j + 1)
            tau = (const / (self.N * total)) ** (1 / (2 + s))
            values = self._level(s, i_idx, j_idx, tau)
        return values

    def fixed_point(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """t - evolve(t) of the reference (``evolve`` returns (t - time) / time), and the
        level-2 psi at t (for the bandwidths at the root)."""
        p = self.psi2(t)
        total = p[:, 0] + p[:, 2] + 2 * p[:, 1]
        time = (2 * np.pi * self.N * total) ** (-1 / 3)
        return np.asarray(t - (t - time) / time), p


def kde2d(
    points: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    grid_size: int = 256,
    limits: Limits2D | None = None,
    sample_size: float | None = None,
    bandwidth: tuple[float, float] | None = None,
    exact: bool = False,
) -> KDE2D:
    """Diffusion KDE of (N, 2) ``points`` on a ``grid_size`` x ``grid_size`` grid (rounded up to
    a power of two). See the module docstring for weights, roots, fallback and clipping.
    ``bandwidth`` (kernel stds in data units) skips the bandwidth choice: the same kernel for
    several weightings of one sample, e.g. the two sides of a kernel regression. ``exact``:
    the cosine transform of the points themselves instead of their histogram
    (:func:`_exact_transform`)."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] == 0:
        raise InputError(f"points: expected an (N, 2) array with N >= 1, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise InputError("points: expected finite coordinates")
    w = _weights(pts.shape[0], weights)
    if w.sum() <= 0:
        raise InputError("weights: sum to zero; no density to estimate")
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
        raise InputError(f"sample_size {sample_size}: expected > 0")

    binned = _histogram2d(pts, w, n, lim_x, lim_y)
    if binned.sum() <= 0:
        raise InputError("points: no weighted point inside the limits")
    if exact:
        transformed = _exact_transform(pts, w, n, lim_x, lim_y)
    else:
        transformed = dctn(binned / binned.sum())
    transformed[0, :] /= 2
    transformed[:, 0] /= 2

    notes: list[str] = []
    t_star: float | None = None
    roots = 0
    if bandwidth is not None:
        hx, hy = (float(v) for v in bandwidth)
        if not (math.isfinite(hx) and math.isfinite(hy) and hx > 0 and hy > 0):
            raise InputError(f"bandwidth {bandwidth}: expected two finite values > 0")
        t_x, t_y, rule = (hx / dx) ** 2, (hy / dy) ** 2, GIVEN
    else:
        t_star, roots, found = _diffusion_times(transformed, n_eff)
        rule = FIXED_POINT
        if found is None:
            scott_x, scott_y = _scott_times(binned, n_eff, dims=2)
            found = (scott_x, scott_y)
            rule = NORMAL_REFERENCE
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
        rule=rule,
    )


def _diffusion_times(
    transformed: np.ndarray, n_eff: float
) -> tuple[float | None, int, tuple[float, float] | None]:
    """The fixed point's root t*, the number of roots seen, and the diffusion times per axis
    (unit box) at t* (None when there is no root or the curvature terms are not positive)."""
    functional = _Functional2D(transformed**2, n_eff)
    with np.errstate(all="ignore"), one_blas_thread():
        # in blocks of like magnitude: the larger times then cut more of the cosine series
        h = np.concatenate(
            [functional.fixed_point(b)[0] for b in np.split(SCAN_TIMES, SCAN_BLOCKS)]
        )
        t_star, roots = _largest_root(h, lambda t: functional.fixed_point(t)[0])
        if t_star is None:
            return None, roots, None
        p02, p11, p20 = (float(v) for v in functional.psi2(np.array([t_star]))[0])
    p02, p20 = (v if v > 0 else float("nan") for v in (p02, p20))  # no complex powers
    denom = 4 * np.pi * n_eff * (p11 + np.sqrt(p02 * p20))
    tx1 = (p02**0.75 / (denom * p20**0.75)) ** (1 / 3)
    tx2 = (p20**0.75 / (denom * p02**0.75)) ** (1 / 3)
    if math.isfinite(tx1) and math.isfinite(tx2) and tx1 > 0 and tx2 > 0:
        return t_star, roots, (tx2, tx1)
    return t_star, roots, None


#: Above this many distinct (x, y) value pairs the exact transform weighs each point on its own
#: (one product of N columns) instead of a table of the distinct values.
EXACT_TABLE_MAX = 1 << 16


def _exact_transform(
    pts: np.ndarray, w: np.ndarray, n: int, lim_x: tuple[float, float], lim_y: tuple[float, float]
) -> np.ndarray:
    """The 2D DCT-II of the weighted points at their own positions, normalised as the binned
    histogram's: ``4 sum_i w_i cos(pi k u_i) cos(pi l v_i) / sum_i w_i`` with (u, v) the points
    as fractions of the box (points outside it dropped).

    The histogram moves every point to its bin's centre, up to half a bin: on a lattice of
    tested cells that shifts cells by different amounts, and a smoothed lattice then varies by
    ~2 % where it should be flat (the paper grid on 256 bins). Without binning the only
    variation left is the kernel's own lattice ripple. Points on few distinct values per axis,
    as every sweep's are, make it cheap: one product through the table of distinct values."""
    inside = (
        (pts[:, 0] >= lim_x[0])
        & (pts[:, 0] <= lim_x[1])
        & (pts[:, 1] >= lim_y[0])
        & (pts[:, 1] <= lim_y[1])
    )
    p, wi = pts[inside], w[inside]
    k = np.arange(n, dtype=float)
    ux, ix = np.unique(p[:, 0], return_inverse=True)
    uy, iy = np.unique(p[:, 1], return_inverse=True)
    cx = np.cos(np.pi * np.outer(k, (ux - lim_x[0]) / (lim_x[1] - lim_x[0])))  # (n, nx)
    cy = np.cos(np.pi * np.outer(k, (uy - lim_y[0]) / (lim_y[1] - lim_y[0])))  # (n, ny)
    if ux.size * uy.size <= EXACT_TABLE_MAX:
        table = np.bincount(ix * uy.size + iy, weights=wi, minlength=ux.size * uy.size)
        out = cx @ table.reshape(ux.size, uy.size) @ cy.T
    else:
        out = (cx[:, ix] * wi) @ cy[:, iy].T
    return np.asarray(4 * out / wi.sum())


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
        raise InputError("values: expected at least one finite value")
    w = _weights(v.size, weights)
    if w.sum() <= 0:
        raise InputError("weights: sum to zero; no density to estimate")
    n = _grid_size(grid_size)
    lim = _default_limits(v[w > 0], 0.1) if limits is None else _check_limits(*limits, "x")
    span = lim[1] - lim[0]
    n_eff = float(w.sum()) if sample_size is None else float(sample_size)
    if n_eff <= 0:
        raise InputError(f"sample_size {sample_size}: expected > 0")
    idx = _bin_index(v, n, lim)
    keep = (idx >= 0) & (idx < n)
    binned = np.bincount(idx[keep], weights=w[keep], minlength=n).astype(float)
    if binned.sum() <= 0:
        raise InputError("values: no weighted value inside the limits")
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
        t_star, roots = _largest_root(h, fixed_point)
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
