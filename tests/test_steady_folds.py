"""Two-parameter continuation of the oscillon's folds (fem_granular.oscillon.folds): the
extended system's Jacobian against finite differences, the traced folds against
one-parameter fold location and the slaved spectrum, gamma_c2 rising with the mean density,
and (slow) 2D spot checks of the traced lower fold with the continuation on the mesh."""

from dataclasses import replace

import numpy as np
import pytest

import fem_granular as fg
from fem_granular import oscillon as osc
from fem_granular.case import load_case, with_overrides
from fem_granular.oscillon import folds as fo

MUS = (0.527, 0.532, 0.537)


@pytest.fixture(scope="module")
def folds():
    """gamma_c1 and gamma_c2 of the Fig. 3 branch at R = 50, h = 0.4 (far field; the folds
    within 1e-8 of h = 0.2's)."""
    start = osc.solve(osc.fig3_params(1.8), R=50.0, h=0.4)
    return osc.continue_branch(start, max_folds=0, eigen=False).bounding_folds()


@pytest.fixture(scope="module")
def curves(folds):
    return [fo.fold_curve(f, fo.fig3_mu, MUS) for f in folds]


def test_extended_jacobian_matches_finite_differences():
    """The extended system's matrix (the Hessian block H_phi and (J phi)_gamma are central
    differences of the exact Jacobian) against forward differences of its residual (step
    1e-7) at a random state, fixed-mass mode (rho0 an unknown): relative error < 1e-5 (the
    forward difference's own error is ~1e-7 here)."""
    rng = np.random.default_rng(1)
    space = osc.radial_space(10.0, 1.0)
    n = 2 * space.n + 1
    sol = osc.OscillonSolution(osc.FIG2, space, osc.FIXED_MASS,
                               np.append(0.3 * rng.standard_normal(n - 1), 0.53), 0.0)
    system = fo._FoldSystem(fo.fixed_eta_mu(), 0.53, sol, 1e-10)
    Z = np.concatenate([sol.X, rng.standard_normal(n), [1.8]])
    ell = rng.standard_normal(n)
    A = system.matrix(Z, ell).toarray()
    G0 = system.residual(Z, ell)
    step = 1e-7
    fd = np.column_stack([(system.residual(Z + step * e, ell) - G0) / step
                          for e in np.eye(Z.size)])
    assert np.abs(A - fd).max() < 1e-5 * np.abs(A).max()


def _one_parameter_fold(curve, inside: float, family=fo.fig3_mu) -> None:
    """At the curve's last value (mu = 0.537, or an eta) the one-parameter continuation in
    gamma, started ``inside`` the traced fold on the oscillon there, turns where the curve
    puts the fold (1e-8: both solve F = 0 with a singular J to ~1e-10; measured 1e-11 to
    1e-14)."""
    q = curve.points[-1]
    start = osc.solve(family(q.gamma + inside, q.value), space=q.solution.space,
                      guess=q.solution.X, tau0=None)
    lo, hi = sorted((q.gamma - 0.2 * inside, q.gamma + 1.4 * inside))
    branch = osc.continue_branch(start, lambda g: family(g, q.value), ds=0.05, ds_max=1.0,
                                 max_folds=0, eigen=False, gamma_range=(lo, hi))
    nearest = min(branch.folds, key=lambda f: abs(f.gamma - q.gamma))
    assert nearest.gamma == pytest.approx(q.gamma, abs=1e-8)


def test_the_traced_folds_are_folds(curves):
    """Every traced point solves the extended system (residual < 1e-10) at the values
    asked for, and the slaved Jacobian's eigenvalue, which vanishes exactly at a far-field
    fold, is below 1e-7 there (measured 2e-13); gamma_c1 at mu = 0.537 is where the
    one-parameter continuation turns (gamma_c2's check is slow: the widening state needs
    many steps)."""
    for curve in curves:
        assert curve.stopped == "reached" and [p.value for p in curve.points] == list(MUS)
        for p in curve.points:
            assert p.residual < 1e-10
            assert abs(osc.slaved_stability(p.solution).real) < 1e-7
    _one_parameter_fold(curves[0], 5e-4)


@pytest.mark.slow
def test_gamma_c2_is_the_one_parameter_fold(curves):
    """As above for gamma_c2 at mu = 0.537 (started 5e-4 below it)."""
    _one_parameter_fold(curves[1], -5e-4)


def test_gamma_c2_increases_with_the_mean_density(curves):
    """The paper's statement: d gamma_c2 / d mu > 0 at mu = 0.527, 0.532, 0.537 (measured
    0.747-0.751 at R = 50, h = 0.4; 0.73-0.75 converged, docs/steady_folds.md), and so does
    gamma_c1 (0.708-0.712), both slower than the threshold (d gamma_c / d mu = b/sqrt(1 +
    b^2) = 0.894): the window moves up with mu and stays below gamma_c."""
    c1, c2 = (curve.slopes() for curve in curves)
    assert np.all(c2 > 0.6) and np.all(c2 < 0.894)
    assert np.all(c1 > 0.6) and np.all(c1 < 0.894)
    for a, b in zip(curves[0].points, curves[1].points, strict=True):
        assert a.gamma < b.gamma < a.gamma_c


def _fig2_folds(R: float, h: float):
    """gamma_c1 and gamma_c2 of Fig. 2's oscillon (eta = 2.78, mu = 0.527, far field)."""
    start = osc.solve(osc.FIG2, R=R, h=h)
    return osc.continue_branch(start, lambda g: replace(osc.FIG2, gamma=g), max_folds=0,
                               eigen=False, gamma_range=(1.7, 1.9)).bounding_folds()


def test_the_folds_in_eta_at_fixed_mu(folds):
    """gamma_c1 and gamma_c2 over eta at mu = 0.527 (R = 50, h = 0.4), from the Fig. 3
    folds (whose eta = 5/gamma is a point of the fixed-mu family): both fall as eta rises
    (d gamma_c1 / d eta = -0.032, d gamma_c2 / d eta = -0.024 here; -0.031 and -0.024 at
    R = 80, h = 0.1, docs/steady_folds.md), every point solves the extended system, and
    0.2 above the start the one-parameter continuation in gamma turns at the traced
    gamma_c1."""
    eta1, eta2 = (5.0 / f.gamma for f in folds)
    up = fo.fold_curve(folds[0], fo.fixed_mu(), eta1 + np.array([0.0, 0.1, 0.2]), name="eta")
    down = fo.fold_curve(folds[1], fo.fixed_mu(), eta2 - np.array([0.0, 0.05, 0.1]),
                         name="eta")
    for curve in (up, down):
        assert curve.stopped == "reached" and len(curve.points) == 3
        assert all(p.residual < 1e-10 for p in curve.points)
        assert all(p.mu_eta == pytest.approx(0.527 * p.value) for p in curve.points)
    assert np.all((-0.04 < up.slopes()) & (up.slopes() < -0.025))
    assert np.all((-0.03 < down.slopes()) & (down.slopes() < -0.015))
    _one_parameter_fold(up, 5e-4, fo.fixed_mu())


@pytest.mark.slow
def test_the_window_closes_at_the_threshold_as_mu_eta_falls():
    """At the documented resolution (R = 80, h = 0.1) the traced curves in eta are those of
    docs/steady_folds.md's table (1e-7: the same computation; steps of 0.05 in eta, as
    there: in steps of 0.25 the traced gamma_c2 is lost near eta = 2.27), and at
    eta = 2.03 (mu eta = 1.07) gamma_c1 and gamma_c2 are within 2e-4 of the flat state's
    gamma_c = 1.81300 and 1e-4 of each other (measured 1.2e-4, 5.8e-5 below it and 6.2e-5
    apart): the window closes at the threshold."""
    c1, c2 = _fig2_folds(80.0, 0.1)
    etas = np.arange(2.78, 2.0299, -0.05)
    lo, hi = (fo.fold_curve(f, fo.fixed_mu(), etas, name="eta") for f in (c1, c2))
    assert lo.stopped == hi.stopped == "reached"
    assert [p.gamma for p in lo.points[::5]] == pytest.approx(
        [1.79731211, 1.80467200, 1.81033647, 1.81288434], abs=1e-7)
    assert [p.gamma for p in hi.points[::5]] == pytest.approx(
        [1.80405418, 1.80858708, 1.81120652, 1.81294640], abs=1e-7)
    a, b = lo.points[-1], hi.points[-1]
    assert 0.0 < a.gamma_c - a.gamma < 2e-4 and 0.0 < b.gamma - a.gamma < 1e-4


def test_bad_input(folds):
    """A family that is not the fold's model, or values not monotone: ValueError."""
    with pytest.raises(ValueError, match="not the fold's model"):
        fo.fold_curve(folds[0], fo.fixed_eta_mu(), MUS)
    with pytest.raises(ValueError, match="monotone"):
        fo.fold_curve(folds[0], fo.fig3_mu, (0.527, 0.532, 0.53))


def test_exported():
    assert osc.fold_curve is fo.fold_curve and "fold_curve" in osc.__all__
    assert osc.fixed_mu is fo.fixed_mu and "fixed_mu" in osc.__all__


@pytest.mark.slow
def test_2d_folds_at_two_points_of_the_traced_curve():
    """The fixed-mass radial lower fold of the R = 40 disk at eta = 2.78 (the 2D disk's own
    problem: a 2D run holds its mass), traced to mu = 0.517 and 0.537, against the 2D
    continuation in gamma (branch.py, P1, from the case's initial state) on the h = 3 and 2
    meshes. On that disk at mu = 0.527 the 2D fold lies below the radial one by C h^2,
    C = 2.67e-4 to 3.09e-4 for h = 1 to 3 (docs/steady.md section 5); here C must lie in
    [2.4e-4, 3.6e-4] at both mu and both h (measured 2.52e-4 to 3.46e-4) and the error must
    fall from h = 3 to 2 by 1.9 to 3.0 (measured 2.46, 2.48; 2.25 for exact h^2)."""
    start = osc.solve(osc.FIG2, R=40.0, h=0.1, mode=osc.FIXED_MASS)
    c1, c2 = osc.continue_branch(start, lambda g: replace(osc.FIG2, gamma=g), max_folds=0,
                                 eigen=False, gamma_range=(1.7, 1.9)).bounding_folds()
    assert c2 is None          # no upper fold with fixed mass (docs/oscillons.md section 3)
    radial = {q.value: q.gamma for mus in ((0.527, 0.522, 0.517), (0.527, 0.532, 0.537))
              for q in fo.fold_curve(c1, fo.fixed_eta_mu(), mus).points}
    for mu in (0.517, 0.537):
        errors = []
        for h in (3.0, 2.0):
            case = with_overrides(load_case("cases/oscillon_disk_p1.toml"), mesh={"h": h},
                                  model={"mu": mu, "gamma": radial[mu] + 0.003})
            b = fg.continue_branch(case, "gamma", radial[mu] - 0.01, ds=0.1, eigs=0)
            assert b.stopped == "turned back" and len(b.folds) == 1
            errors.append(radial[mu] - b.folds[0].parameter)
            assert 2.4e-4 < errors[-1] / h**2 < 3.6e-4
        assert 1.9 < errors[0] / errors[1] < 3.0
