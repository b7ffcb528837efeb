"""Azimuthal modes cos(m theta) of the radial oscillon's linearisation, against theory,
the axisymmetric solver, the translation symmetry and convergence."""

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import trapezoid
from scipy.special import jnp_zeros

from fem_granular import oscillon as osc
from fem_granular.cli import parse_modes
from fem_granular.errors import InputError
from fem_granular.oscillon import modes as om
from fem_granular.oscillon.stability import eigs_near
from fem_granular.theory import growth_rates

FIG2 = osc.FIG2


def _flat_disk_spectrum(p, m, R, n_zeros=60):
    """lambda_pm(k) and -beta k^2 at the Neumann wavenumbers J_m'(kR) = 0 (m >= 1: no k = 0)."""
    k = jnp_zeros(m, n_zeros) / R
    lp, lm = growth_rates(k, p)
    return np.concatenate([lp, lm, -p.beta * k**2])


def test_flat_state_spectrum_for_every_m():
    """psi = 0: for each m the eigenvalues are those of the dispersion relation and of the
    density's diffusion at J_m'(kR) = 0. This checks the -m^2/r^2 terms of every block and
    the regularity condition psi'(0) = rho'(0) = 0 for m != 0 (a wrong condition shifts the
    wavenumbers to those of another Bessel problem). Tolerance 2e-6: the measured error at
    h = 0.25 (P2) grows with m from 1.4e-7 (m = 1) to 7e-7 (m = 6), the resolution of the
    centrifugal term near r = 0."""
    R = 30.0
    space = osc.radial_space(R, 0.25)
    flat = osc.OscillonSolution(FIG2, space, osc.FAR_FIELD, np.zeros(2 * space.n), 0.0)
    for m in range(1, 7):
        spec = om.mode_spectrum(flat, m, k=12, shifts=(0.0,))
        exact = _flat_disk_spectrum(FIG2, m, R)
        assert len(spec.eigenvalues) >= 12
        for lam in spec.eigenvalues:
            assert np.min(np.abs(exact - lam)) < 2e-6, (m, lam)
        assert spec.largest.real == pytest.approx(np.max(exact.real), abs=1e-8)


def test_m0_is_the_axisymmetric_problem():
    """m = 0: the operator is oscillon.linearisation on every dof, and its dense spectrum is
    oscillon.stability's eigenvalues plus the single exact zero of the mass-changing mode
    (1e-10: both are exact solves of the same small matrix pencil, round-off only)."""
    sol = osc.solve(FIG2, R=30, h=0.5)
    J, M, dofs = om.mode_linearisation(sol, 0)
    J0, M0 = osc.linearisation(sol)
    assert dofs.size == 3 * sol.space.n
    assert abs(J - J0).max() == 0 and abs(M - M0).max() == 0
    dense = sla.eigvals(J.toarray(), M.toarray())
    dense = dense[np.argsort(-dense.real)]
    axi = osc.stability(sol).eigenvalues
    assert abs(dense[0]) < 1e-10
    assert np.allclose(dense[1:7], axi[:6], atol=1e-10)
    assert np.allclose(om.mode_spectrum(sol, 0).eigenvalues, axi, atol=1e-12)


def test_m_modes_sparse_spectrum_matches_a_dense_solve():
    """Shift-invert at 0 and 0.3 finds the eigenvalues of largest real part: the dense
    spectrum's six largest, for m = 2, 3, 6 on a coarse Fig. 2 oscillon (1e-10, round-off),
    so no unstable eigenvalue with a large imaginary part is missed there."""
    sol = osc.solve(FIG2, R=30, h=0.5)
    for m in (2, 3, 6):
        J, M, _ = om.mode_linearisation(sol, m)
        dense = sla.eigvals(J.toarray(), M.toarray())
        dense = dense[np.argsort(-dense.real)]
        assert np.allclose(om.mode_spectrum(sol, m).eigenvalues[:6], dense[:6], atol=1e-10)


def _translation_eigenvalue(R, h, order=2):
    lam, cos = om.translation_eigenpair(osc.solve(FIG2, R=R, h=h, order=order))
    # the eigenvector is the translation: measured 1 - 5e-4 in cosine at R = 30, 1 - 3e-5 at
    # R = 40 (the wall mixes in the nearest density mode)
    assert cos > 0.999
    return abs(lam)


def test_m1_translation_mode_is_neutral_to_discretisation_accuracy():
    """m = 1 holds the translation (u0', v0', rho_s') cos(theta) with lambda -> 0.

    Two errors keep it off zero, both measured here. (i) h: with P1 at R = 60 (where the wall
    contributes 1e-9) |lambda| = 6.5e-5, 1.7e-5, 4.2e-6 at h = 0.8, 0.4, 0.2: order 2 (1.96,
    1.99), asserted in (1.8, 2.2). (ii) the wall at R, which breaks translation invariance
    through the tail psi ~ e^{Re p r}: with P2 at h = 0.2, |lambda| = 1.25e-5, 7.4e-7,
    3.5e-8 at R = 30, 40, 50, falling by 17.0 and 21.2 per 10 in R against
    e^{2 |Re p| 10} = 17.5 (|Re p| = 0.1429, the tail's decay); asserted within a factor 2.
    So the tolerance for "neutral" is 1e-7 for P2, h <= 0.2, R >= 50 (measured 3.5e-8,
    1e-9 at R = 60)."""
    p1 = [_translation_eigenvalue(60, h, order=1) for h in (0.8, 0.4, 0.2)]
    orders = np.log2(np.array(p1[:-1]) / np.array(p1[1:]))
    assert np.all((1.8 < orders) & (orders < 2.2)), orders
    p2 = [_translation_eigenvalue(R, 0.2) for R in (30, 40, 50)]
    expected = np.exp(2 * abs(osc.predicted_tail_exponent(FIG2).real) * 10)
    ratios = np.array(p2[:-1]) / np.array(p2[1:])
    assert np.all((expected / 2 < ratios) & (ratios < 2 * expected)), ratios
    assert p2[-1] < 1e-7


def test_translation_eigenvector_and_its_removal():
    """The neutral eigenvector is the translation to 1 - 1e-5 in cosine at R = 60, h = 0.4
    (measured 1 - 3.2e-7; the rest is the wall mixing in the nearest density mode), and
    mode_spectrum(m = 1) leaves exactly that eigenvalue out: what remains lies below the
    slowest m = 1 density mode of the flat disk, -beta (1.841/R)^2, near which the first
    of them sits (the density modes couple to the core only weakly for m = 1)."""
    R = 60.0
    sol = osc.solve(FIG2, R=R, h=0.4)
    lam_t, cos = om.translation_eigenpair(sol)
    assert cos > 1 - 1e-5 and abs(lam_t) < 1e-7
    full = eigs_near(*(A.tocsc() for A in om.mode_linearisation(sol, 1)[:2]),
                          (0.0, 0.3), 8)
    kept = om.mode_spectrum(sol, 1).eigenvalues
    assert len(kept) == len(full) - 1 and np.min(np.abs(kept - lam_t)) > 1e-5
    slowest = -FIG2.beta * (jnp_zeros(1, 1)[0] / R) ** 2
    assert kept[0].real < 0 and kept[0].real == pytest.approx(slowest, rel=0.1)


def test_large_m_spectrum_approaches_the_flat_disk():
    """The centrifugal barrier m^2/r^2 keeps high-m perturbations out of the core, so the
    spectrum near zero tends to the flat state's (dispersion relation and density diffusion
    at J_m'(kR) = 0). The largest distance of the eight eigenvalues nearest 0 from that
    spectrum, measured at R = 30, h = 0.5: 1.2e-2 (m = 2), 4.9e-3 (m = 4), 1.1e-3 (m = 16),
    8e-5 (m = 30); asserted to fall and to be below 1e-3 at m = 30. Not a bound on the
    largest eigenvalue for each m: at R = 30 it lies 2e-5 to 2e-4 above the flat disk's."""
    R = 30.0
    sol = osc.solve(FIG2, R=R, h=0.5)
    dist = []
    for m in (2, 4, 16, 30):
        exact = _flat_disk_spectrum(FIG2, m, R)
        spec = om.mode_spectrum(sol, m, k=8, shifts=(0.0,))
        dist.append(max(np.min(np.abs(exact - lam)) for lam in spec.eigenvalues))
    assert np.all(np.diff(dist) < 0), dist
    assert dist[-1] < 1e-3


def test_m2_instability_of_the_wide_oscillon_is_a_core_mode():
    """On the Fig. 3 branch between the folds, at gamma = 1.8035 (axisymmetrically stable),
    m = 2 has a positive eigenvalue: +6.36e-4, the same to 1e-6 at (R, h) = (60, 0.2),
    (80, 0.2), (100, 0.4), while the disk's density modes move with R as R^-2. So it is a
    mode of the oscillon, not of the container (measured spread 2e-9; 1e-6 allows for the
    h = 0.4 discretisation, ~1e-8 from the translation test). At gamma = 1.8 no m <= 6 is
    unstable."""
    base = osc.solve(osc.fig3_params(1.8), R=60, h=0.2)
    assert max(om.mode_spectrum(base, m).largest.real for m in (0, 2, 3, 4, 5, 6)) < 0
    assert om.mode_spectrum(base, 1).largest.real < 0
    wide = osc.solve(osc.fig3_params(1.8035), space=base.space, guess=base.X, tau0=None)
    assert osc.stability(wide).largest.real < 0
    guess = osc.profile_function(wide)
    lam = []
    for R, h in ((60, 0.2), (80, 0.2), (100, 0.4)):
        sol = osc.solve(osc.fig3_params(1.8035), R=R, h=h, guess=lambda r: guess(r)[0],
                        tau0=None)
        lam.append(om.mode_spectrum(sol, 2).largest)
    assert all(abs(x.imag) < 1e-12 for x in lam)
    assert np.ptp(np.real(lam)) < 1e-6 and min(np.real(lam)) > 5e-4


def test_left_eigenvector_is_blind_to_the_other_modes():
    """mode_profile(adjoint=True) is the left eigenvector: its r-weighted product with the
    right eigenvector of another eigenvalue vanishes (biorthogonality of J_m x = lambda M x),
    which is what makes it a modal amplitude in the 2D check. Products by the trapezoid rule
    on 40 001 points (error ~1e-8 of the P2 profiles' norm); asserted below 1e-5 of the
    product with its own right eigenvector. Profiles vanish at r = 0 (m != 0) and beyond R."""
    sol = osc.solve(FIG2, R=30, h=0.5)
    lam = om.mode_spectrum(sol, 2).eigenvalues[:2].real
    r = np.linspace(0, 30, 40001)

    def product(left, right):
        (ypsi, yrho), (dpsi, drho) = left(r), right(r)
        return trapezoid(r * (ypsi.real * dpsi.real + ypsi.imag * dpsi.imag + yrho * drho), r)

    (_, right0), (_, right1) = (om.mode_profile(sol, 2, x) for x in lam)
    _, left0 = om.mode_profile(sol, 2, lam[0], adjoint=True)
    assert abs(product(left0, right1)) < 1e-5 * abs(product(left0, right0))
    psi, rho = right0(np.array([0.0, 31.0]))
    assert np.all(psi == 0) and np.all(rho == 0)


@pytest.mark.parametrize(("text", "modes"), [("0-6", (0, 1, 2, 3, 4, 5, 6)), ("2", (2,)),
                                             ("0,2,3", (0, 2, 3)), (" 3-4, 1 ", (1, 3, 4))])
def test_parse_modes(text, modes):
    assert parse_modes(text) == modes


@pytest.mark.parametrize("text", ["", "a", "3-1", "-1", "1,,2", "0-6-7", "2.5", "0-51"])
def test_parse_modes_rejects_bad_values(text):
    with pytest.raises(InputError, match="--modes"):
        parse_modes(text)


def test_cli_modes_rejects_bad_values_before_computing(capsys):
    """A bad --modes exits 2 with the message, before any continuation is started."""
    from fem_granular.cli import main

    assert main(["oscillon-branch", "--modes", "0-x"]) == 2
    assert "--modes '0-x'" in capsys.readouterr().err
    assert main(["oscillon-branch", "--modes", "2", "--convergence"]) == 2


def _fixed_mass(params, R, guess):
    """The radial oscillon of a closed disk of radius R (mean density mu, as in a 2D run) at
    ``params``, by Newton from ``guess`` (a solution at nearby parameters), h = 0.1."""
    profile = osc.profile_function(guess)
    return osc.solve(params, R=R, h=0.1, mode=osc.FIXED_MASS, guess=lambda r: profile(r)[0],
                     tau0=None)


def _modal_rate_in_2d(base, m, t_end, h=0.5, eps=0.004):
    """Seed a 2D disk of the base's radius (P1, h, dt = 0.5) with the radial steady state
    ``base`` plus eps times its leading cos(m theta) eigenvector, run to t_end, and return
    (the eigenvalue, the rate fitted to the modal amplitude over t >= 50, the largest
    sin(m theta) amplitude relative to the initial cos one). The amplitude is the
    projection on the left eigenvector (mode_profile(adjoint=True)), which is blind to
    every other mode, so the fitted rate is the mode's own even where its neighbours in the
    spectrum are close."""
    import fem_granular as fg
    from fem_granular.controller import integrate
    from fem_granular.state import State

    p = base.params
    lam = om.mode_spectrum(base, m).largest.real
    _, right = om.mode_profile(base, m, lam)
    _, left = om.mode_profile(base, m, lam, adjoint=True)
    case = {"model": {"gamma": p.gamma, "omega": p.omega, "b": p.b, "alpha": p.alpha,
                      "eta": p.eta, "mu": p.mu},
            "container": {"shape": "disk", "radius": base.R}, "mesh": {"h": h},
            "initial": {"psi": "flat"}, "time": {"dt": 0.5, "t_end": t_end},
            "output": {"folder": "unused", "save_every": t_end}}
    sim = fg.build(case)
    x, y = sim.ops.points.T
    r, theta = np.hypot(x, y), np.arctan2(y, x)
    psi0, rho0 = osc.profile_function(base)(r)
    (dpsi, drho), (ypsi, yrho) = right(r), left(r)

    def amplitude(state, angle):
        return float(sim.ops.m @ ((state.u * ypsi.real + state.v * ypsi.imag
                                   + (state.rho - rho0) * yrho) * angle))

    cos, sin = np.cos(m * theta), np.sin(m * theta)
    state = State.initial(psi0 + eps * dpsi * cos, rho0 + eps * drho * cos)
    base_amp = amplitude(State.initial(psi0, rho0), cos)
    rows = [(0.0, amplitude(state, cos) - base_amp, amplitude(state, sin))]

    def track(st, final=False):
        if st.step % 20 == 0:
            rows.append((st.t, amplitude(st, cos) - base_amp, amplitude(st, sin)))

    integrate(sim.stepper, state, sim.n_steps, trackers=[track])
    t, a, s = np.array(rows).T
    late = t >= 50
    rate = np.polyfit(t[late], np.log(np.abs(a[late])), 1)[0]
    return lam, rate, np.max(np.abs(s)) / abs(a[0])


@pytest.mark.slow
@pytest.mark.parametrize("m", [2, 3])
def test_2d_run_decays_at_the_eigenvalue(m):
    """The Fig. 2 oscillon in a disk of radius 40 (fixed mass, as a 2D run has), with an
    e^{i m theta} perturbation along the leading eigenvector of order m: the 2D solver's
    modal amplitude decays at the eigenvalue. Measured (t = 200, fit over t >= 50): m = 3
    -3.9611e-3 against -3.9622e-3 (3e-4 relative), m = 2 -2.0887e-3 against -2.0890e-3
    (2e-4). Asserted within 1%. The amplitude must be small: at eps = 0.02 the rates came
    out 1.7% (m = 2) and 9% (m = 3) off, for m = 3 the same with dt = 0.25 or h = 0.35:
    with rates of a few 1e-3 the cubic terms, O(eps^2), are not negligible against lambda.
    The sin(m theta) amplitude stays below 1e-3 of the seeded cos part (measured 2e-4: the
    unstructured mesh is isotropic only on average). 40-80 s each on the loaded machine
    (400 steps of a 23 573-node disk)."""
    base = _fixed_mass(FIG2, 40.0, osc.solve(FIG2, R=40.0, h=0.1))
    lam, rate, leak = _modal_rate_in_2d(base, m, 200.0)
    assert lam < 0
    assert rate == pytest.approx(lam, rel=0.01)
    assert leak < 1e-3


@pytest.mark.slow
def test_2d_run_grows_at_the_unstable_m2_eigenvalue():
    """An axisymmetrically stable oscillon that m = 2 destabilises, followed in 2D: the
    fixed-mass oscillon of a disk of radius 40 on the Fig. 3 family at gamma = 1.812
    (|psi(0)| = 0.532, mass deficit -58, largest m = 0 eigenvalue -5.3e-4; with fixed mass
    the branch is shifted to larger gamma, section 3), whose m = 2 eigenvalue is +6.27e-4.
    Measured over t = 400: +6.22e-4 (0.7% below; the local rate falls slightly as the
    amplitude grows), sin(2 theta) leak 1e-6; asserted within 2% and 1e-3. 85 s on the
    loaded machine (a short continuation to reach gamma = 1.812, and 800 steps)."""
    gamma = 1.812
    start = osc.solve(osc.fig3_params(1.8), R=40.0, h=0.2, mode=osc.FIXED_MASS)
    branch = osc.continue_branch(start, ds_max=0.1, max_folds=0, gamma_range=(1.79, 1.8125),
                                 eigen=False, max_steps=80)
    near = min(branch.points, key=lambda q: abs(q.gamma - gamma)).solution
    base = _fixed_mass(osc.fig3_params(gamma), 40.0, near)
    assert osc.stability(base).largest.real < 0
    lam, rate, leak = _modal_rate_in_2d(base, 2, 400.0)
    assert lam > 0
    assert rate == pytest.approx(lam, rel=0.02)
    assert leak < 1e-3


@pytest.mark.slow
def test_cli_modes_end_to_end(tmp_path, capsys):
    """``fem-granular oscillon-branch --modes 1-2`` on a coarse space (R = 40, h = 0.4):
    the m = 2 onset within 1e-5 of the one at R = 60, h = 0.1 (1.8029148; measured
    1.8029184 here, the branch's own R and h error: gamma_c2 differs by 6e-5 between these
    radii, the onset far less since it is a mode of the core), m = 1 stable throughout, the
    figure and the table written. About 1 min of CPU (the continuation dominates)."""
    import csv

    from fem_granular.cli import main

    png, table = tmp_path / "modes.png", tmp_path / "modes.csv"
    assert main(["oscillon-branch", "--modes", "1-2", "--R", "40", "--h", "0.4", "-o", str(png),
                 "--table", str(table)]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if x.startswith("m = 2:"))
    assert float(line.rsplit("gamma > ", 1)[1]) == pytest.approx(1.8029148, abs=1e-5)
    assert "m = 1:" in out and "stable throughout" in out.split("m = 1:")[1].splitlines()[0]
    rows = list(csv.DictReader(table.open()))
    assert {"gamma", "stable_segment", "lambda_m1", "lambda_m2"} <= set(rows[0])
    assert 10_000 < png.stat().st_size < 150_000
