"""Rolls and squares as steady states on the mesh against Eq. (A) (``fem_granular.patterns``,
``docs/steady_patterns.md``).

Default suite: the k = 0 band edge of the flat state, the symmetric mesh, and a one-cell
rolls Newton near onset against Eq. (A)'s amplitude. Slow: a stability edge of rolls and
the squares that hold above Eq. (A)'s band.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from fem_granular import patterns as pt
from fem_granular import steady
from fem_granular.amplitude import DENSITY, rolls_stability_limit
from fem_granular.theory import growth_rate

ETA_SQUARES, ETA_ROLLS = 2.78, 1.5      # mu eta = 1.465 and 0.79 at mu = 0.527


def test_uniform_mode_grows_above_its_band_edge_for_both_mu_eta():
    """lambda_+(0) = -(1 + mu) + sqrt(gamma^2 - omega^2) vanishes at eps_0 = 0.01375 at the
    Fig. 2 parameters, whatever eta: the flat state's unstable band reaches k = 0 there."""
    edges = [pt.uniform_onset(pt.params(eta, 0.0)) for eta in (ETA_SQUARES, ETA_ROLLS)]
    assert edges[0] == pytest.approx(edges[1], rel=1e-14)
    assert edges[0] == pytest.approx(0.0137502, abs=1e-6)
    for eta in (ETA_SQUARES, ETA_ROLLS):
        assert abs(growth_rate(0.0, pt.params(eta, edges[0]))) < 1e-12
        assert growth_rate(0.0, pt.params(eta, edges[0] - 1e-3)) < 0 < growth_rate(
            0.0, pt.params(eta, edges[0] + 1e-3))


def test_params_inverts_supercriticality():
    for eps in (-0.01, 0.02, 0.25):
        assert pt.epsilon(pt.params(ETA_SQUARES, eps)) == pytest.approx(eps, abs=1e-13)


def test_symmetric_mesh_has_the_rectangle_reflections():
    mesh = pt.symmetric_mesh(10.0, 10.0, 0.7)
    key = {tuple(np.round(q, 9)) for q in mesh.points}
    for image in (np.c_[10.0 - mesh.points[:, 0], mesh.points[:, 1]],
                  np.c_[mesh.points[:, 1], mesh.points[:, 0]]):
        assert {tuple(np.round(q, 9)) for q in image} == key


@pytest.mark.parametrize("eta", [ETA_SQUARES, ETA_ROLLS])
def test_one_cell_rolls_near_onset_have_the_eq_a_amplitude(eta):
    """Newton from the rolls seed in a half-wavelength cell (P1, h = 0.7). Eq. (A) is the
    leading order of an expansion in A ~ eps^(1/2): the next term of A is O(eps^(3/2)), so
    the amplitude must agree to C eps^(3/2). Measured C = A - A_eq over eps^(3/2): 0.307,
    0.289, 0.269 at eps = 0.002, 0.004, 0.008 (mu eta = 1.465; it tends to a constant, as
    it must) and -0.003 to -0.008 at mu eta = 0.79; the mesh's part is below 1e-6 (h = 0.35
    changes A by 2e-5 at eps = 0.02). Bound: |C| < 0.5 at eps = 0.004, and C at 0.002 and
    0.008 within 20 % of each other at mu eta = 1.465 (the eps^(3/2) scaling)."""
    def C(eps: float) -> float:
        p = pt.params(eta, eps)
        sim = pt.build_pattern("rolls", p, (1, 1), 0.7)
        U, _, res, _ = steady.newton(sim.pde, sim.state.U, sim.state.rho, pin=False)
        assert res < 1e-10
        A, B = pt.amplitudes(sim.pde, U)
        assert abs(B) < 1e-12
        return (A - pt.eq_a_amplitude("rolls", p)) / eps**1.5

    assert abs(C(0.004)) < 0.5
    if eta == ETA_SQUARES:
        c1, c2 = C(0.002), C(0.008)
        assert 0.2 < c2 < c1 < 1.2 * c2


@pytest.mark.slow
def test_rolls_stability_edge_at_mu_eta_1465_is_kappa_half_eps_R():
    """Rolls at mu eta = 1.465 in the half-wavelength cell (which sees the cross-rolls, the
    uniform mode and the diagonal (k_c, k_c) mode) turn stable at eps = 0.13177 (h = 0.5)
    and 0.13153 (h = 0.35) on the full branch, edges refined to |Re lambda| < 1e-6
    (docs/steady_patterns.md): e(h) = 0.1313 + 0.0019 h^2. Eq. (A) with kappa = 1/2 puts it
    at eps_R = 0.13145, with kappa = 2 at 0.0329. Bound at h = 0.7: within 3e-4 of that fit
    (0.1322; the fit's error, from two meshes, is of that size) and within 1.5e-3 of
    kappa = 1/2's eps_R."""
    b = pt.continue_pattern("rolls", ETA_SQUARES, 0.11, 0.15, cells=(1, 1), h=0.7, eigs=4,
                            ds=0.05)
    assert b.leading[0] > 0 > b.leading[-1]
    (i,) = [j for j in range(len(b.eps) - 1) if b.leading[j] > 0 > b.leading[j + 1]]
    pde = pt.build_pattern("rolls", pt.params(ETA_SQUARES, 0.11), (1, 1), 0.7).pde
    gamma, lam, (lo, hi), converged = pt.refine_edge(pde, b.branch.points[i],
                                                     b.branch.points[i + 1])
    assert converged and abs(lam) < 1e-6 and lo <= gamma <= hi
    edge = pt.epsilon(dataclasses.replace(pde.params, gamma=gamma))
    eps_R = float(rolls_stability_limit(0.527, ETA_SQUARES, DENSITY))
    assert eps_R == pytest.approx(0.13145, abs=1e-5)
    assert edge == pytest.approx(0.1313 + 0.0019 * 0.7**2, abs=3e-4)
    assert edge == pytest.approx(eps_R, abs=1.5e-3)


@pytest.mark.slow
@pytest.mark.parametrize("eps", [0.18, 0.20, 0.25])
def test_squares_hold_above_the_kappa_half_band(eps):
    """Squares at mu eta = 1.465 are stable in the cell at eps = 0.18, 0.20, 0.25, where
    Eq. (A) with kappa = 1/2 has them unstable to A - B (eps* = 0.161): the runs that held
    seeded squares for t = 2000 there saw a stable state, not a slow transient. Measured at
    h = 0.5: leading -0.0017, -0.0013, -0.0003 (an even mode, mostly uniform; the squares'
    edge is at eps = 0.26), the odd A - B mode at -0.0058, -0.0052, -0.0041. Bounds: the
    leading real part negative, the odd one below -0.003."""
    p = pt.params(ETA_SQUARES, eps)
    sim = pt.build_pattern("squares", p, (1, 1), 0.7)
    U, rho, _, _ = steady.newton(sim.pde, sim.state.U, sim.state.rho, pin=False)
    lam, V = steady.eigenvalues(sim.pde, U, rho, 4, vectors=True)
    A, B = pt.amplitudes(sim.pde, U)
    assert A == pytest.approx(B, rel=1e-9)
    assert lam[0].real < 0
    parity = [pt.swap_parity(sim.pde, V[:, j]) for j in range(4)]
    assert parity[0] > 0.99
    assert max(lam[j].real for j in range(4) if parity[j] < -0.99) < -3e-3

def test_eigenvectors_solve_the_restricted_problem_and_name_their_modes():
    """``steady.eigenvalues(..., vectors=True)``: the same eigenvalues, and each column v
    solves J v = lam M v up to the mass border (the restriction to zero mass), to 1e-8
    relative. On rolls at mu eta = 1.465, eps = 0.02 (cell, h = 0.7) the leading mode is
    the cross-roll cos(k_c y') (0, 1), then the diagonal (1, 1), then the uniform mode
    (0, 0): Eq. (A)'s cross-roll instability, and two it does not have."""
    from fem_granular.jacobian import jacobian

    p = pt.params(ETA_SQUARES, 0.02)
    sim = pt.build_pattern("rolls", p, (1, 1), 0.7)
    U, rho, _, _ = steady.newton(sim.pde, sim.state.U, sim.state.rho, pin=False)
    lam, V = steady.eigenvalues(sim.pde, U, rho, 3, vectors=True)
    assert np.allclose(lam, steady.eigenvalues(sim.pde, U, rho, 3), rtol=1e-8, atol=1e-12)
    system = steady.System(sim.pde, 1.0)
    J = jacobian(sim.pde, U, rho)
    for j in range(3):
        v = V[:, j]
        r = J @ v - lam[j] * (system.M @ v)
        r = r - system.border * (system.border @ r) / (system.border @ system.border)
        assert np.linalg.norm(r) < 1e-8 * np.linalg.norm(J @ v)
        assert abs(system.border @ v) < 1e-10 * np.linalg.norm(v)
    assert [pt.mode_content(sim.pde, V[:, j], (1, 1), 1)[0][:2] for j in range(3)] == [
        (0.0, 1.0), (1.0, 1.0), (0.0, 0.0)]
    assert lam.real.min() > 0
