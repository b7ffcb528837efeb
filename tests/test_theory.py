"""The linear-theory module against independent computations (not against itself)."""

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from fem_granular.case import ModelParams
from fem_granular.theory import (
    growth_rates,
    max_growth_rate,
    neutral_gamma,
    supercriticality,
    threshold,
    unstable_phase,
)

FIG2 = ModelParams(gamma=1.8, omega=1.0, b=2.0, alpha=1.0, beta=1 / 2.78, mu=0.527)
UNIFORM = ModelParams(gamma=1.5, omega=0.3, b=1.0, alpha=1.0, beta=1.0, mu=0.8)  # omega b < 1 + mu


def jacobian(k, p, rho0):
    a, c = 1 + rho0 + k**2, p.omega - p.b * k**2
    return np.array([[p.gamma - a, -c], [c, -p.gamma - a]])


@pytest.mark.parametrize("p", [FIG2, UNIFORM], ids=["finite-k", "uniform"])
def test_growth_rates_are_eigenvalues_of_the_linearisation(p):
    for k in (0.0, 0.1, 0.31, 0.7, 2.0):
        lam = np.sort_complex(np.array(growth_rates(k, p)))
        eig = np.sort_complex(np.linalg.eigvals(jacobian(k, p, p.mu)).astype(complex))
        assert np.allclose(lam, eig, atol=1e-12)


@pytest.mark.parametrize("p", [FIG2, UNIFORM], ids=["finite-k", "uniform"])
def test_threshold_minimises_the_neutral_curve(p):
    """gamma_c = min_k gamma_0(k) found by a 1D minimiser over k >= 0; both branches."""
    res = minimize_scalar(lambda k: float(neutral_gamma(abs(k), p)), bounds=(0, 3),
                          method="bounded", options={"xatol": 1e-10})
    th = threshold(p)
    assert th.gamma_c == pytest.approx(res.fun, abs=1e-9)
    assert th.k_c == pytest.approx(abs(res.x), abs=1e-4)


def test_fig2_numbers_and_the_corrected_uniform_threshold():
    th = threshold(FIG2)
    assert (th.branch, round(th.k_c, 4), round(th.gamma_c, 3)) == ("finite-k", 0.3076, 1.813)
    # the paper prints 1 + rho + omega^2; the square of (1 + rho) is right
    assert threshold(UNIFORM).gamma_c == pytest.approx(np.sqrt((1 + 0.8) ** 2 + 0.3**2))


def test_unstable_phase_gives_the_growing_eigenvector():
    k = 0.4
    phi = unstable_phase(k, FIG2)
    e = np.array([np.cos(phi), np.sin(phi)])
    lam = growth_rates(k, FIG2)[0].real
    assert np.allclose(jacobian(k, FIG2, FIG2.mu) @ e, lam * e, atol=1e-12)


def test_max_growth_rate_and_epsilon():
    k = np.linspace(0, 3, 300001)
    assert max_growth_rate(FIG2) == pytest.approx(growth_rates(k, FIG2)[0].real.max(), abs=1e-9)
    th = threshold(FIG2)
    assert supercriticality(FIG2) == pytest.approx(
        th.gamma_c * (1.8 - th.gamma_c) / (1 + 0.527 + th.k_c**2))
