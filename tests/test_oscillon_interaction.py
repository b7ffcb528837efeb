"""The pair interaction law (fem_granular.oscillon.interaction) against its own derivation:
the closed form against the whole-profile projection, its asymptotic form against Bessel's
expansion, convergence in the radial space, and the peak offset against the 2D field."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import minimize

from fem_granular.oscillon import FIG2, FIXED_MASS, profile_function, solve
from fem_granular.oscillon.interaction import interaction_law, phase_sign


@pytest.fixture(scope="module")
def sol():
    return solve(FIG2, R=60.0, h=0.1)


@pytest.fixture(scope="module")
def law(sol):
    return interaction_law(sol)


def envelope(law, d):
    """The law's scale at d, A e^{Re p d}/sqrt(d): errors are measured against it, since
    the law itself passes through zero."""
    return law.amplitude * np.exp(law.p.real * d) / np.sqrt(d)


def test_closed_form_matches_the_whole_profile_projection(sol, law):
    # Two routes to the same projection: Graf's theorem on the fitted linear tail, valid
    # for r < d, against theta-quadrature of the partner's whole interpolated profile. They
    # differ by the partner's nonlinear core and by r > d, both shrinking with d.
    d = np.array([16.0, 20.0, 26.0, 32.0])
    err = np.array([abs(law.velocity(x, "opposite") - law.overlap_velocity(x, "opposite"))
                    for x in d]) / envelope(law, d)
    assert np.all(np.diff(err) < 0), err
    # measured 1.2e-2, 6.3e-3, 3.4e-4, 1.1e-4: 3 % at d = 20 leaves room for the mesh and
    # the tail fit
    assert err[1] < 0.03 and err[-1] < 1e-3, err


def test_asymptotic_form_is_the_bessel_expansion(law):
    # K_1(z) = sqrt(pi/2z) e^{-z} (1 + 3/(8z) + O(z^-2)): the cosine law must differ from
    # the Bessel form by the next term, |3/(8 kappa d)| of the envelope (10 % slack for
    # the O(z^-2) term), which checks A and phi for both phases.
    d = np.linspace(20.0, 80.0, 121)
    kappa = abs(law.p)
    for phase in ("like", "opposite"):
        gap = np.abs(law.velocity(d, phase) - law.asymptotic(d, phase)) / envelope(law, d)
        assert np.all(gap <= 1.1 * 3 / (8 * kappa * d)), phase


def test_rest_distances_alternate_at_the_tail_half_wavelength(law):
    opposite, like = law.rest_distances("opposite"), law.rest_distances("like")
    # the two phases share their zeros with the stability swapped (sigma = -1 vs +1)
    assert [d for d, _ in opposite] == pytest.approx([d for d, _ in like], abs=1e-8)
    assert all(a != b for (_, a), (_, b) in zip(opposite, like, strict=True))
    # far out, consecutive zeros are pi / Im p apart (the cosine's half period), up to the
    # slow phase drift of K_1, arg(1 + 3/(8 kappa d)) = O(1/d^2) per zero: 1 % at d > 30
    zeros = np.array([d for d, _ in opposite if d > 30])
    assert np.allclose(np.diff(zeros), np.pi / law.p.imag, rtol=0.01)
    bound = law.bound_distances("opposite")
    assert all(law.velocity(d - 0.1, "opposite") > 0 > law.velocity(d + 0.1, "opposite")
               for d in bound)


def test_law_converges_with_the_radial_space():
    K = {(R, h): interaction_law(solve(FIG2, R=R, h=h)).K
         for R, h in ((40.0, 0.1), (60.0, 0.1), (80.0, 0.1), (60.0, 0.05))}
    # P2 elements at h = 0.1 resolve the core (scale ~5): halving h changes K by < 1e-5
    assert abs(K[60.0, 0.05] - K[60.0, 0.1]) < 1e-5 * abs(K[60.0, 0.1])
    # the wall at R: the density part of the left null vector falls off only as 1/r, so K
    # approaches its limit as R^-2 (measured 1.2 % from R = 40 to 60, 0.5 % from 60 to 80)
    step40, step60 = abs(K[60.0, 0.1] - K[40.0, 0.1]), abs(K[80.0, 0.1] - K[60.0, 0.1])
    assert step60 < step40 and step60 < 0.01 * abs(K[60.0, 0.1])


@pytest.mark.parametrize("d", [16.0, 22.0])
def test_peak_offset_of_the_superposition(sol, law, d):
    # The first-order peak of |psi1(x + d/2) + sigma psi1(x - d/2)| against the maximum
    # found directly in the 2D field. The remainder is second order in the partner's tail
    # (|psi2| / |psi1(0)| is 0.10 at d = 16 and 0.02 at 22 at the core's edge): 10 % of
    # the offset, or 0.01 in d, whichever is larger (measured: 6.8 % like at d = 16, the
    # partner's peak pulled 1.38 inwards).
    f = profile_function(sol)
    for phase in ("like", "opposite"):
        sigma = phase_sign(phase)

        def minus_q(x, sigma=sigma):
            a = f(np.array([np.hypot(x[0] + d / 2, x[1])]))[0]
            b = f(np.array([np.hypot(x[0] - d / 2, x[1])]))[0]
            return -abs(a[0] + sigma * b[0]) ** 2

        x = minimize(minus_q, [-d / 2, 0.0], method="Nelder-Mead",
                     options={"xatol": 1e-7, "fatol": 1e-14}).x
        direct, first_order = -2 * x[0], law.peak_distance(d, phase, relaxed=False)
        assert abs(direct - first_order) < max(0.1 * abs(d - direct), 0.01), (phase, direct)


def test_bad_input_is_refused(sol):
    with pytest.raises(ValueError, match="like.*opposite"):
        phase_sign("same")
    with pytest.raises(ValueError, match="far-field"):
        interaction_law(solve(FIG2, R=40.0, h=0.2, mode=FIXED_MASS))
