"""The IMEX stability analysis (fem_granular.imex_stability) against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from fem_granular import imex_stability as st
from fem_granular import oscillon as osc
from fem_granular.theory import growth_rates

ORDERS = (1, 2, 3, 4)


def test_sbdf1_scalar_is_the_closed_form():
    """SBDF1: zeta = (1 + dt lam_E) / (1 - dt lam_I) exactly; a 1x1 eigenvalue is one
    division, so only round-off (1e-13 relative) separates them."""
    rng = np.random.default_rng(1)
    lam_i = rng.normal(size=50) + 1j * rng.normal(size=50)
    lam_e = rng.normal(size=50) + 1j * rng.normal(size=50)
    dt = 0.7
    exact = np.abs((1 + dt * lam_e) / (1 - dt * lam_i))
    assert np.allclose(st.scalar_amplification(lam_i, lam_e, dt, 1), exact, rtol=1e-13)


@pytest.mark.parametrize("order", ORDERS)
def test_root_condition_at_zero(order):
    """lam = 0: the roots are those of the BDF polynomial, zeta = 1 once and the rest
    strictly inside the unit circle (zero stability; BDF2's other root is 1/3), so the
    amplification is 1 to round-off (1e-12) and any decay pulls it below 1."""
    assert st.scalar_amplification(0.0, 0.0, 1.0, order) == pytest.approx(1.0, abs=1e-12)
    alpha, _ = st.SBDF[order]
    roots = np.sort(np.abs(np.roots(alpha)))
    assert roots[-1] == pytest.approx(1.0, abs=1e-12)
    assert order == 1 or roots[-2] < 0.99
    if order == 2:
        assert roots[0] == pytest.approx(1 / 3, abs=1e-12)
    assert st.scalar_amplification(-0.01, 0.0, 1.0, order) < 1.0


@pytest.mark.parametrize("order", ORDERS)
def test_principal_root_has_the_order(order):
    """|zeta| - exp(dt Re(lam_I + lam_E)) = O(dt^(k+1)): halving dt divides the error by
    2^(k+1); 15 % slack covers the next term of the expansion at these dt."""
    lam_i, lam_e = -0.6 + 0.4j, 0.25 - 0.1j
    err = [abs(st.scalar_amplification(lam_i, lam_e, dt, order)
               - np.exp(dt * (lam_i + lam_e).real)) for dt in (0.02, 0.01)]
    assert err[0] / err[1] == pytest.approx(2.0 ** (order + 1), rel=0.15)


@pytest.mark.parametrize("order, bound", [(1, 2.0), (2, 4 / 3), (3, 20 / 21), (4, 32 / 45)])
def test_explicit_bound_on_the_real_axis(order, bound):
    """lam_I = 0, lam_E = -1: the scheme leaves its stability interval where zeta = -1,
    dt = -rho(-1)/sigma(-1) with rho, sigma the two SBDF polynomials (2, 4/3, 20/21,
    32/45). The bisection is asked for 1e-6 relative; 1e-5 allows for its last step."""
    found = st.largest_stable_dt(lambda dt: float(st.scalar_amplification(0.0, -1.0, dt, order)),
                                 dt_min=0.01, ratio=1.01, rtol=1e-6, tol=1e-12)
    assert found == pytest.approx(bound, rel=1e-5)


@pytest.mark.parametrize("order", ORDERS)
def test_matrix_companion_matches_scalars(order):
    """For diagonal M, J_I, J_E the companion matrix decouples, so its spectral radius is
    the largest scalar amplification (round-off only: 1e-12)."""
    rng = np.random.default_rng(order)
    m = rng.uniform(0.5, 2.0, 6)
    j_i, j_e = -rng.uniform(0, 3, 6), rng.normal(size=6)
    dt = 0.8
    scalar = st.scalar_amplification(j_i / m, j_e / m, dt, order).max()
    matrix = st.amplification(np.diag(m), np.diag(j_i), np.diag(j_e), dt, order)
    assert matrix == pytest.approx(scalar, abs=1e-12)


def test_flat_state_is_the_shifted_symbol():
    """SBDF1 on the flat state: max_k |1 + dt(s - mu)| / |1 - dt(lam_pm(k; 0) - s)|, the
    closed form of the split (round-off only); and at s = mu nothing is explicit, so
    SBDF1-4 never amplify (BDF is A(alpha)-stable with alpha above the symbols' angle)."""
    p, k, dt, s = osc.FIG2, np.linspace(0, 20, 401), 1.3, 1.0
    lam = np.concatenate(growth_rates(k, p, rho0=0.0)) - s
    exact = np.max(np.abs(1 + dt * (s - p.mu)) / np.abs(1 - dt * lam))
    assert st.flat_state_amplification(p, s, dt, 1, k) == pytest.approx(exact, rel=1e-13)
    for order in ORDERS:
        for dt in (0.5, 2.0, 8.0):
            assert st.flat_state_amplification(p, p.mu, dt, order, k) <= 1.0


@pytest.fixture(scope="module")
def terms():
    space = osc.radial_space(40.0, 2.0, order=1)
    return st.radial_terms(osc.solve(osc.FIG2, space=space))


def test_terms_sum_to_the_jacobian(terms):
    """linear + every term is oscillon.linearisation's J, and every split keeps
    J_I + J_E = J (both exact up to the round-off of a few additions, 1e-12)."""
    J = terms.linear + sum(terms.terms.values())
    assert set(terms.terms) == set(st.TERMS)
    for implicit in ((), ("cubic",), ("drift rho' grad q0", "rho' psi0")):
        J_i, J_e = st.split(terms, 0.7, implicit, eyre=0.5)
        assert np.abs(J_i + J_e - J).max() < 1e-12


def test_mass_mode_is_exactly_neutral(terms):
    """The density rows of J_I and J_E each sum to zero (mass conservation of the weak
    forms), so the companion matrix keeps total mass: amplification >= 1 at every dt,
    equal to 1 where the scheme is stable (1e-9: dense eigenvalue round-off)."""
    J_i, J_e = st.split(terms, 1.0)
    n = terms.K.shape[0]
    assert np.abs(J_i[2 * n:].sum(axis=0)).max() < 1e-12
    assert np.abs(J_e[2 * n:].sum(axis=0)).max() < 1e-12
    for dt in (0.5, 2.0):
        assert st.amplification(terms.M, J_i, J_e, dt, 2) == pytest.approx(1.0, abs=1e-9)


def test_explicit_cubic_limits_small_shifts(terms):
    """At s = 0.25 SBDF2 is stable only up to a finite dt (between 1.5 and 2.2 on this
    grid; 1.61 at h = 1): the explicit remainder -(q + rho - s) psi limits it. Making the
    cubic implicit moves the limit past 3, making the rest of it (rho_s psi') implicit too
    removes it up to dt = 8, while making the drift implicit leaves 2.2 unstable (the
    documented finding). Point checks
    at dt away from the limits (1.5, 2.2, 3, 8), so no tolerance is involved beyond
    amplification <= 1 + 1e-7 (dense eigenvalue round-off is 1e-13)."""
    def stable(dt, **kw):
        J_i, J_e = st.split(terms, 0.25, **kw)
        return st.amplification(terms.M, J_i, J_e, dt, 2) <= 1 + 1e-7

    assert stable(1.5) and not stable(2.2)
    assert stable(3.0, implicit=("cubic",))
    assert all(stable(dt, implicit=("cubic", "rho_s psi'")) for dt in (2.2, 3.0, 8.0))
    assert not stable(2.2, implicit=("drift rho' grad q0", "drift rho_s grad q'"))
