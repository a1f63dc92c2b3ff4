"""piflog.analysis.kde against Botev's reference (PyPI kde-diffusion 1.0.5, a port of the Matlab
code checked against Matlab's outputs) and against a Gaussian mixture whose density is known."""

from __future__ import annotations

import numpy as np
import pytest
from kde_diffusion import kde1d as ref_kde1d
from kde_diffusion import kde2d as ref_kde2d
from scipy.optimize import minimize
from scipy.stats import multivariate_normal

from piflog.analysis.kde import kde1d, kde2d
from piflog.errors import InputError

# A two-component mixture: weights, means, diagonal standard deviations.
MIX_W = np.array([0.6, 0.4])
MIX_MU = np.array([[0.0, 0.0], [3.0, 4.0]])
MIX_SD = np.array([[1.0, 1.5], [0.6, 0.8]])


def mixture_sample(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    comp = rng.choice(2, size=n, p=MIX_W)
    # numpy's stubs type this Any
    sample: np.ndarray = MIX_MU[comp] + rng.normal(size=(n, 2)) * MIX_SD[comp]
    return sample


def mixture_pdf(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    xy = np.stack(np.meshgrid(x, y, indexing="ij"), axis=-1)
    return np.asarray(  # sum() of scipy's (Any) densities: Any | 0 to mypy
        sum(
            w * multivariate_normal(mu, np.diag(sd**2)).pdf(xy)
            for w, mu, sd in zip(MIX_W, MIX_MU, MIX_SD, strict=True)
        )
    )


def mise(h: np.ndarray, n: int) -> float:
    """Exact MISE of a Gaussian KDE with H = diag(h^2) for a normal mixture (Wand & Jones 1993)."""
    hh = np.diag(np.asarray(h) ** 2)

    def omega(a: float) -> np.ndarray:
        out = np.empty((2, 2))
        for i in range(2):
            for j in range(2):
                cov = a * hh + np.diag(MIX_SD[i] ** 2) + np.diag(MIX_SD[j] ** 2)
                out[i, j] = multivariate_normal(np.zeros(2), cov).pdf(MIX_MU[i] - MIX_MU[j])
        return out

    var = 1 / (4 * np.pi * n * h[0] * h[1])
    return float(var + MIX_W @ ((1 - 1 / n) * omega(2) - 2 * omega(1) + omega(0)) @ MIX_W)


def lattice_sample() -> np.ndarray:
    """The paper's sweep: 13 x 45 cells, 5 samples on each."""
    x, phi = np.meshgrid(np.arange(-30, 31, 5.0), np.arange(-44, 45, 2.0), indexing="ij")
    return np.repeat(np.c_[x.ravel(), phi.ravel()], 5, axis=0)


@pytest.mark.parametrize(
    "points",
    [mixture_sample(300, 1), mixture_sample(2925, 2), lattice_sample()],
    ids=["mixture-300", "mixture-2925", "paper-lattice"],
)
def test_kde2d_reproduces_the_reference(points: np.ndarray) -> None:
    ref_density, ref_grid, ref_bandwidth = ref_kde2d(points[:, 0], points[:, 1], 256)
    est = kde2d(points)
    assert est.converged and not est.warnings
    np.testing.assert_allclose(est.bandwidth, ref_bandwidth, rtol=1e-9, atol=0)
    assert np.abs(est.density - ref_density).max() <= 1e-9 * ref_density.max()
    # the reference labels bins by their left edges; piflog by centres
    np.testing.assert_allclose(est.x - (est.x[1] - est.x[0]) / 2, ref_grid[0], atol=1e-12)
    np.testing.assert_allclose(est.y - (est.y[1] - est.y[0]) / 2, ref_grid[1], atol=1e-12)


def test_kde2d_takes_the_largest_of_three_roots_on_the_paper_lattice() -> None:
    est = kde2d(lattice_sample())
    assert est.roots == 3
    # the smooth estimate: kernels wider than a cell step (5 mm, 2 deg), no spikes on cells
    assert est.bandwidth[0] > 2.5 and est.bandwidth[1] > 4.0


def test_kde2d_explicit_limits_match_the_reference() -> None:
    points = mixture_sample(1000, 3)
    limits = ((-4.0, 6.0), (-5.0, 8.0))
    ref_density, _, ref_bandwidth = ref_kde2d(points[:, 0], points[:, 1], 128, limits)
    est = kde2d(points, grid_size=128, limits=limits)
    np.testing.assert_allclose(est.bandwidth, ref_bandwidth, rtol=1e-9)
    assert np.abs(est.density - ref_density).max() <= 1e-9 * ref_density.max()


def test_kde1d_reproduces_the_reference() -> None:
    values = mixture_sample(2000, 4)[:, 1]
    ref_density, _, ref_bandwidth = ref_kde1d(values, 1024)
    est = kde1d(values)
    assert est.converged
    assert est.bandwidth == pytest.approx(ref_bandwidth, rel=1e-9)
    assert np.abs(est.density - ref_density).max() <= 1e-9 * ref_density.max()
    assert est.integral() == pytest.approx(1.0, abs=1e-9)


def test_kde2d_on_a_known_mixture_has_small_error_and_near_optimal_bandwidth() -> None:
    n = 2000
    est = kde2d(mixture_sample(n, 5))
    truth = mixture_pdf(est.x, est.y)
    ise = float(((est.density - truth) ** 2).sum() * est.cell_area)
    optimum = minimize(lambda h: mise(h, n), x0=[0.3, 0.3], bounds=[(0.01, 3), (0.01, 3)])
    h_opt, mise_opt = optimum.x, optimum.fun
    # within 25 % of the MISE-optimal diagonal bandwidth, per axis
    np.testing.assert_allclose(est.bandwidth, h_opt, rtol=0.25)
    # the error of this one sample is of the order of the best achievable mean error
    assert ise < 2.0 * mise_opt
    assert ise < 0.05 * float((truth**2).sum() * est.cell_area)


def test_integer_weights_equal_replication() -> None:
    points = mixture_sample(400, 6)
    weights = np.random.default_rng(7).integers(0, 4, size=len(points))
    weighted = kde2d(points, weights)
    replicated = kde2d(np.repeat(points, weights, axis=0))
    assert weighted.sample_size == replicated.sample_size == weights.sum()
    assert weighted.limits == replicated.limits  # from the points with positive weight
    assert weighted.bandwidth == pytest.approx(replicated.bandwidth, rel=1e-12)
    np.testing.assert_allclose(weighted.density, replicated.density, rtol=0, atol=1e-12)
    one_d = kde1d(points[:, 0], weights)
    one_d_rep = kde1d(np.repeat(points[:, 0], weights))
    assert one_d.bandwidth == pytest.approx(one_d_rep.bandwidth, rel=1e-12)


def test_sample_size_override_sets_only_the_n_of_the_bandwidth_choice() -> None:
    points = mixture_sample(500, 8)
    default = kde2d(points)
    larger = kde2d(points, sample_size=1500)
    assert larger.sample_size == 1500
    assert larger.bandwidth[0] < default.bandwidth[0]  # more data claimed: less smoothing
    assert larger.integral() == pytest.approx(1.0, abs=1e-9)
    assert kde2d(points, sample_size=500).bandwidth == default.bandwidth


@pytest.mark.parametrize("limits", [None, ((-10.0, 10.0), (-10.0, 12.0))])
def test_density_integrates_to_one_over_the_box(limits) -> None:
    est = kde2d(mixture_sample(800, 9), limits=limits)
    assert est.integral() == pytest.approx(1.0, abs=1e-9)
    assert np.isfinite(est.density).all() and (est.density >= 0).all()


def test_no_root_falls_back_with_a_warning() -> None:
    # two points: the plug-in functional has no root on (0, 0.1]
    est = kde2d(np.array([[0.0, 0.0], [1.0, 1.0]]))
    assert not est.converged
    assert est.warnings and "Scott" in est.warnings[0]
    assert np.isfinite(est.density).all() and (est.density >= 0).all()
    assert est.integral() == pytest.approx(1.0, abs=1e-9)


def test_bad_input_is_refused() -> None:
    with pytest.raises(InputError, match="sum to zero"):
        kde2d(np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]), np.zeros(3))
    with pytest.raises(InputError, match="non-negative"):
        kde2d(np.ones((2, 2)), np.array([1.0, -1.0]))
    with pytest.raises(InputError, match="same coordinate"):
        kde2d(np.array([[1.0, 0.0], [1.0, 2.0]]))
