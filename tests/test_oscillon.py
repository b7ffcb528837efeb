"""The radial oscillon solver, its spectra and its branch, against independent references."""

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.special import jnp_zeros
from skfem import Basis, ElementTriP1

import fem_granular as fg
from fem_granular import oscillon as osc
from fem_granular.controller import integrate
from fem_granular.operators import skfem_mesh
from fem_granular.oscillon.radial import residual_and_jacobian
from fem_granular.state import State
from fem_granular.theory import growth_rates, threshold

FIG2 = osc.FIG2


@pytest.fixture(scope="module")
def fig2():
    """The Fig. 2 oscillon, R = 60, h = 0.1, P2, far field at mu."""
    return osc.solve(FIG2, R=60, h=0.1)


def test_newton_converges_to_the_residual_asked_for(fig2):
    assert fig2.residual < 1e-10
    F, _ = residual_and_jacobian(fig2.space, FIG2, fig2.X, osc.FAR_FIELD, jac=False)
    assert np.linalg.norm(F) < 1e-10
    assert fig2.psi0 == pytest.approx(0.5414135, abs=1e-6)
    assert fig2.mass_deficit == pytest.approx(-24.11690, abs=1e-4)
    assert fig2.rho[0] == pytest.approx(FIG2.mu * np.exp(-FIG2.eta * fig2.psi0**2))


def test_fixed_mass_keeps_the_mean_and_tends_to_the_far_field_solution(fig2):
    """Mode (b) holds the mean density at mu; its rho0 - mu and its |psi(0)| offset fall
    with R (the deficit raises rho0 by about -m/(pi R^2))."""
    gaps = []
    for R in (60.0, 120.0):
        far = fig2 if R == 60 else osc.solve(FIG2, R=R, h=0.2)
        sol = osc.solve(FIG2, space=far.space, mode=osc.FIXED_MASS, guess=far.X, tau0=None)
        assert sol.residual < 1e-10
        assert sol.mean_density == pytest.approx(FIG2.mu, abs=1e-12)
        assert sol.rho0 - FIG2.mu == pytest.approx(-sol.mass_deficit / (np.pi * R**2), rel=1e-9)
        gaps.append(far.psi0 - sol.psi0)
    assert 0 < gaps[1] < gaps[0] / 3


def test_order_of_convergence_in_h():
    """|psi(0)| at h, h/2, h/4: P1 converges at order 2, P2 at order 4 (nodal
    superconvergence of 1D Galerkin, 2p); measured without a reference solution."""
    def order(values):
        a, b, c = values
        return np.log2(abs(a - b) / abs(b - c))

    p1 = [osc.solve(FIG2, R=40, h=h, order=1).psi0 for h in (0.2, 0.1, 0.05)]
    p2 = [osc.solve(FIG2, R=40, h=h, order=2).psi0 for h in (0.4, 0.2, 0.1)]
    assert 1.7 < order(p1) < 2.3
    assert 3.5 < order(p2) < 4.5
    assert abs(p2[-1] - p1[-1]) < 3e-5  # and both go to the same limit


def test_tail_exponent_matches_the_linearisation(fig2):
    """The fitted p agrees with p^2 = -k_c^2 + sqrt((gamma^2 - gamma_c^2)/(1 + b^2)).

    On [30, 60] the nonlinear terms are O(|psi|^2 (1 + eta rho0)) ~ 1e-5 of the linear ones
    and P2 at h = 0.1 resolves the wavelength 18.5 to ~1e-8, so 1e-4 relative is a
    tolerance the fit should meet with a wide margin; the plain r^(-1/2) exp(pr) form has an
    O(1/(8|p|r)) amplitude error that biases p by ~1e-3, which the Bessel fit removes.
    """
    tail = osc.tail_fit(fig2)
    th = threshold(FIG2)
    P = -th.k_c**2 + 1j * np.sqrt((th.gamma_c**2 - FIG2.gamma**2) / (1 + FIG2.b**2))
    # p^2 is P or its conjugate: the conjugate pair of roots gives the same real tail
    assert tail.p_predicted**2 == pytest.approx(np.conj(P), rel=1e-12)
    assert tail.p.real < 0 < tail.p.imag
    assert abs(tail.p - tail.p_predicted) < 1e-4 * abs(tail.p_predicted)
    assert abs(tail.p_asymptotic - tail.p_predicted) < 3e-3 * abs(tail.p_predicted)
    assert tail.misfit < 1e-5


def test_spectrum_of_the_flat_state():
    """psi = 0: the eigenvalues are lambda_pm(k) of the dispersion relation and the density's
    -beta k^2, at the Neumann wavenumbers J_0'(kR) = 0 (k = 0 only for psi)."""
    R = 30.0
    space = osc.radial_space(R, 0.25)
    flat = osc.OscillonSolution(FIG2, space, osc.FAR_FIELD, np.zeros(2 * space.n), 0.0)
    spec = osc.stability(flat, k=12, shifts=(0.0,))
    k = np.concatenate([[0.0], jnp_zeros(0, 40) / R])
    lp, lm = growth_rates(k, FIG2)
    exact = np.concatenate([lp, lm, -FIG2.beta * k[1:] ** 2])
    for lam in spec.eigenvalues:
        assert np.min(np.abs(exact - lam)) < 1e-6
    assert spec.largest.real == pytest.approx(np.max(exact.real), abs=1e-9)


def test_sparse_spectrum_matches_a_dense_solve():
    """Shift-invert with the zero mode removed gives the dense generalized eigenvalues of
    (J, M) minus the single exact zero (the mass-changing mode)."""
    sol = osc.solve(FIG2, R=30, h=0.5)
    spec = osc.stability(sol)
    J, M = osc.linearisation(sol)
    dense = sla.eigvals(J.toarray(), M.toarray())
    dense = dense[np.argsort(-dense.real)]
    assert abs(dense[0]) < 1e-10  # the mass mode
    assert np.allclose(spec.eigenvalues[:6], dense[1:7], atol=1e-10)
    assert np.sum(J[2 * sol.space.n:].toarray(), axis=0) == pytest.approx(0, abs=1e-12)


def test_profile_function_interpolates_and_extends_flat(fig2):
    f = osc.profile_function(fig2)
    psi, rho = f(fig2.r)
    assert np.allclose(psi, fig2.psi, atol=1e-14)
    assert np.allclose(rho, fig2.rho, atol=1e-14)
    psi, rho = f(np.array([[61.0, 100.0]]))
    assert psi.shape == (1, 2) and np.all(psi == 0) and np.all(rho == fig2.rho0)
    mid = 0.5 * (fig2.r[100] + fig2.r[101])
    assert abs(f(np.array([mid]))[0][0] - 0.5 * (fig2.psi[100] + fig2.psi[101])) < 1e-5


@pytest.fixture(scope="module")
def coarse_branch():
    """The Fig. 3 branch on a coarse space (R = 50, h = 0.2) between its first folds."""
    start = osc.solve(osc.fig3_params(1.8), R=50, h=0.2)
    return osc.continue_branch(start, ds_max=0.1, max_folds=0, eigen=False)


def test_branch_folds(coarse_branch):
    """Two folds bound the branch through gamma = 1.8; the converged values (R = 80,
    h = 0.05: 1.7972487, 1.8042624) are met to 1e-4 already here, and the slaved-density
    Jacobian, which is the Jacobian of the steady problem, is singular at each fold."""
    c1, c2 = coarse_branch.bounding_folds()
    assert c1.gamma == pytest.approx(1.7972487, abs=1e-4)
    assert c2.gamma == pytest.approx(1.8042624, abs=1e-4)
    assert c1.psi0 < c2.psi0 + 0.1 and c1.mass_deficit > c2.mass_deficit
    for fold in (c1, c2):
        assert abs(osc.slaved_stability(fold.solution)) < 1e-7


def test_fixed_mass_fold_is_where_the_full_spectrum_crosses_zero():
    """With fixed mass, the mass-conserving spectrum of the full dynamics loses stability
    exactly at the fold of the fixed-mass branch (both mean: a mass-conserving steady
    perturbation exists)."""
    space = osc.radial_space(40, 0.4)
    far = osc.solve(FIG2, space=space)
    start = osc.solve(osc.fig3_params(1.8), space=space, mode=osc.FIXED_MASS, guess=far.X,
                      tau0=None)
    branch = osc.continue_branch(start, ds_max=0.1, max_folds=0, gamma_range=(1.79, 1.8),
                                 eigen=True)
    c1, _ = branch.bounding_folds()
    assert c1 is not None and branch.crossings
    assert min(abs(g - c1.gamma) for g in branch.crossings) < 1e-8


def _disk_case(R, h, gamma, eta, t_end):
    return {"model": {"gamma": gamma, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": eta,
                      "mu": 0.527},
            "container": {"shape": "disk", "radius": R}, "mesh": {"h": h},
            "initial": {"psi": "flat"}, "time": {"dt": 0.5, "t_end": t_end},
            "output": {"folder": "unused", "save_every": t_end}}


def _seed_and_run(sol, case, n_runs=1):
    """Overwrite a 2D case's initial state with the radial solution; run; return
    (|psi(0)|, m, extent) before and after each run. |psi(0)| is the P1 interpolant at the
    centre, m = int rho_w (exp(-eta |psi|^2) - 1) dA with rho_w the density at the wall,
    extent the largest radius where |psi| > max|psi|/10."""
    sim = fg.build(case)
    xy = sim.ops.points
    r = np.hypot(xy[:, 0], xy[:, 1])
    centre = Basis(skfem_mesh(xy, sim.ops.triangles), ElementTriP1()).probes(np.zeros((2, 1)))
    wall = np.argmax(r)
    eta = case["model"]["eta"]

    def measure(st):
        q = st.u**2 + st.v**2
        return (float(np.sqrt((centre @ st.u) ** 2 + (centre @ st.v) ** 2)[0]),
                sim.ops.integral(st.rho[wall] * (np.exp(-eta * q) - 1)),
                float(np.max(r[q > 0.01 * q.max()])))

    psi, rho = osc.profile_function(sol)(r)
    state = State.initial(psi, rho)
    out = [measure(state)]
    for _ in range(n_runs):
        state, _ = integrate(sim.stepper, state, sim.n_steps)
        out.append(measure(state))
    return out


def test_radial_solution_is_a_fixed_point_of_the_2d_solver():
    """Seeded into a disk of the same radius (P1, h = 0.5), the radial oscillon stays put to
    t = 200: |psi(0)| and m move by less than 3e-3 and 5e-3 relative.

    What moves is the difference between the 2D P1 discrete steady state and the converged
    radial one, O(h^2): the 1D P1 solver at h = 0.4 is off by 2e-3 in |psi(0)| and 5e-4 in
    m, and the seed's P1 interpolant at the centre by ~h^2 |psi''(0)|/8 ~ 1e-3. Measured:
    9e-4 and 4e-4 at h = 0.5, 4e-4 and 7e-5 at h = 0.35; the slowest (density) modes
    relax on a time scale ~1/0.002, so by t = 200 only part of the way.
    """
    R = 25.0
    sol = osc.solve(FIG2, R=R, h=0.1)
    (p0, m0, _), (p1, m1, _) = _seed_and_run(sol, _disk_case(R, 0.5, 1.8, 2.78, 200.0))
    assert p0 == pytest.approx(sol.psi0, rel=3e-3)  # P1 interpolant: ~h^2 psi"(0)/8 off
    assert m0 == pytest.approx(sol.mass_deficit, rel=2e-3)
    assert abs(p1 - p0) < 3e-3 * p0
    assert abs(m1 - m0) < 5e-3 * abs(m0)


@pytest.mark.slow
def test_eigenvalue_sign_predicts_the_2d_outcome():
    """Below gamma_c1 the oscillon decays, between the folds it persists (lambda < 0), above
    gamma_c2 it spreads: 2D runs (disk R = 40, h = 0.5, to t = 1200) seeded with the radial
    solution of the same radius, at the folds or at gamma = 1.8, run at gamma_c1 - 0.005,
    1.8 and gamma_c2 + 0.005. (In a closed disk the spreading slows down: the growing
    deficit raises the far-field density and with it the threshold.)"""
    R = 40.0
    start = osc.solve(osc.fig3_params(1.8), R=R, h=0.2)
    branch = osc.continue_branch(start, ds_max=0.1, max_folds=0, eigen=False)
    c1, c2 = branch.bounding_folds()
    assert osc.stability(start).largest.real < 0
    runs = {}
    for name, seed, gamma in (("below", c1.solution, c1.gamma - 0.005),
                              ("inside", start, 1.8),
                              ("above", c2.solution, c2.gamma + 0.005)):
        runs[name] = _seed_and_run(seed, _disk_case(R, 0.5, gamma, 5 / gamma, 200.0),
                                   n_runs=6)
    assert runs["below"][-1][0] < 0.01 * runs["below"][0][0]  # decayed to psi = 0
    (p0, m0, x0), *_, (p6, m6, x6) = runs["inside"]
    assert abs(p6 - p0) < 0.01 and abs(m6 - m0) < 0.02 * abs(m0) and abs(x6 - x0) < 1
    (p0, m0, x0), *_, (p6, m6, x6) = runs["above"]
    deficits = [m for _, m, _ in runs["above"]]
    assert np.all(np.diff(deficits) < 0) and m6 < 1.25 * m0  # the deficit keeps growing
    assert x6 > x0 + 2  # and the structure widens


def test_cli_oscillon_end_to_end(tmp_path, capsys):
    """``fem-granular oscillon`` prints the numbers and writes Fig. 2; bad input exits 2,
    a drive with no oscillon exits 1, both with a one-line message."""
    from fem_granular.cli import main

    out = tmp_path / "fig2.png"
    assert main(["oscillon", "--R", "40", "--h", "0.2", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "|psi(0)| = 0.5414" in text and "stable" in text and out.stat().st_size > 10_000
    assert main(["oscillon", "--eta", "0"]) == 2
    assert "--eta must be a finite number > 0; given 0.0" in capsys.readouterr().err
    assert main(["oscillon", "--gamma", "1.75", "--R", "30", "--h", "0.5"]) == 1
    assert "no oscillon found" in capsys.readouterr().err
