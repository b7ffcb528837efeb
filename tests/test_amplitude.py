"""Eq. (A): the derived fixed points, stability and boundaries against independent checks.

The checks do not reuse the closed forms they test: fixed points against a root finder
from many starts, stability against direct integration of the A, B equations, boundaries
against bisection of the eigenvalue-based classification, the algebra against sympy.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, fsolve

from fem_granular import amplitude as am

MU = 0.527


def _eta(s):
    return s / MU


def _kinds_at(A, B, eps, mu, eta, tol=1e-3, kappa=am.PRINTED):
    """Which fixed point (A, B) sits on, up to the symmetries, or None."""
    a, b = sorted((abs(A), abs(B)), reverse=True)
    for fp in am.fixed_points(eps, mu, eta, kappa):
        if np.hypot(a - fp.A, b - fp.B) < tol * max(1.0, fp.A):
            return fp.kind
    return None


def _attractor(y0, eps, mu, eta, bound, kappa=am.PRINTED):
    """Integrate Eq. (A) from ``y0`` until it settles or leaves the ball of radius ``bound``."""

    def escape(t, y):
        return bound - np.hypot(*y)

    escape.terminal = True
    sol = solve_ivp(lambda t, y: am.rhs(y[0], y[1], eps, mu, eta, kappa), (0, 4e4), y0,
                    method="LSODA", rtol=1e-10, atol=1e-13, events=escape)
    if sol.status == 1:
        return "blow-up"
    A, B = sol.y[:, -1]
    speed = np.hypot(*am.rhs(A, B, eps, mu, eta, kappa))
    assert speed < 1e-9, f"not settled at t = 4e4 from {y0}: |dy/dt| = {speed:.2g}"
    kind = _kinds_at(A, B, eps, mu, eta, kappa=kappa)
    assert kind is not None, f"settled at ({A:.6f}, {B:.6f}), which is no predicted fixed point"
    return kind


# (mu eta, eps) samples, one or more in every region of the diagram, away from its lines
SAMPLES = [
    (0.5, 0.02, "rolls"),
    (1.2, 0.01, "squares"),
    (1.465, 0.02, "squares"),
    (1.465, 0.031, "rectangles"),
    (1.465, 0.05, "rolls"),
    (2.0, -0.001, "hysteretic squares"),
    (2.6, -0.01, "hysteretic squares"),
    (2.6, -0.001, "hysteretic rectangles"),
    (2.6, 0.02, "rolls"),
    (3.5, -0.03, "hysteretic squares"),
    (3.5, -0.005, "flat only"),
    (1.465, -0.01, "flat only"),
    (3.5, 0.01, "no stable state"),
]
# with the density's quintic coefficient kappa = 1/2: the same and the bistable band
DENSITY_SAMPLES = [
    (0.5, 0.02, "rolls"),
    (1.2, 0.05, "squares"),
    (1.465, 0.05, "squares"),
    (1.465, 0.145, "bistable"),
    (1.465, 0.2, "rolls"),
    (2.6, -0.01, "hysteretic squares"),
    (2.6, 0.1, "bistable"),
    (1.465, -0.01, "flat only"),
    (3.5, 0.14, "no stable state"),
]
KAPPA_SAMPLES = ([(am.PRINTED, *x) for x in SAMPLES]
                 + [(am.DENSITY, *x) for x in DENSITY_SAMPLES])


@pytest.mark.parametrize(("kappa", "s", "eps", "label"), KAPPA_SAMPLES)
def test_attractors_of_the_ode_are_the_predicted_stable_states(kappa, s, eps, label):
    """Every start ends on a predicted stable state (or runs away where Eq. (A) allows it),
    and every predicted stable state is reached: from random starts and from small kicks
    off each fixed point (stable ones must come back, unstable ones must leave)."""
    eta = _eta(s)
    fps = am.fixed_points(eps, MU, eta, kappa)
    predicted = {fp.kind for fp in fps if fp.stable}
    assert am.region(predicted) == label
    scale = max([fp.A for fp in fps] + [0.3])
    rng = np.random.default_rng(1)
    starts = list(rng.uniform(0.0, 1.5 * scale, size=(24, 2)))
    for fp in fps:
        for kick in rng.normal(scale=1e-3 * scale, size=(4, 2)):
            starts.append(np.abs([fp.A, fp.B] + kick))
    reached = {_attractor(y0, eps, MU, eta, bound=20 * scale, kappa=kappa) for y0 in starts}
    # Eq. (A) is unbounded only along the rolls direction when a = (mu eta - 3)/4 > 0
    allowed = predicted | ({"blow-up"} if s > 3 else set())
    assert reached <= allowed, f"reached {reached}, predicted {predicted}"
    assert predicted <= reached, f"never reached {predicted - reached}"


@pytest.mark.parametrize("kappa", [am.PRINTED, am.DENSITY])
@pytest.mark.parametrize(("s", "eps"), [(0.7, 0.01), (1.465, 0.03), (1.465, 0.145),
                                        (2.6, -0.005), (3.5, -0.02), (5.0, -0.05)])
def test_the_closed_forms_list_every_fixed_point(s, eps, kappa):
    """A root finder started all over the quadrant finds no fixed point the list lacks, and
    the Jacobian eigenvalues match a finite-difference Jacobian."""
    eta = _eta(s)
    fps = am.fixed_points(eps, MU, eta, kappa)

    def f(A, B):
        return np.array(am.rhs(A, B, eps, MU, eta, kappa))

    for fp in fps:
        assert np.hypot(*f(fp.A, fp.B)) < 1e-13
        d = 1e-6
        fd = np.column_stack([(f(fp.A + d * e[0], fp.B + d * e[1])
                               - f(fp.A - d * e[0], fp.B - d * e[1])) / (2 * d)
                              for e in np.eye(2)])
        assert np.allclose(np.sort_complex(np.linalg.eigvals(fd)),
                           np.sort_complex(fp.eigenvalues), atol=1e-8)
    scale = 2 * max(fp.A for fp in fps) + 0.2
    for a0 in np.linspace(0.01, scale, 25):
        for b0 in np.linspace(0.0, a0, 12):
            root, info, ok, _ = fsolve(lambda y: f(*y), [a0, b0], full_output=True, xtol=1e-13)
            if ok == 1 and np.hypot(*f(*root)) < 1e-12:
                assert _kinds_at(*root, eps, MU, eta, tol=1e-6, kappa=kappa) is not None, root


def test_eps_to_zero_limits_stated_by_the_paper():
    """Squares stable for mu eta > 1 and rolls for mu eta < 1 (supercritical, s < 9/5);
    squares hysteretic exactly for mu eta > 9/5; rolls subcritical exactly for mu eta > 3."""
    eps = 1e-7
    for s in (0.3, 0.6, 0.9, 0.99):
        assert am.stable_kinds(eps, MU, _eta(s)) == {"rolls"}
    for s in (1.01, 1.3, 1.6, 1.79):
        assert am.stable_kinds(eps, MU, _eta(s)) == {"squares"}

    def squares_below_zero(s):
        return any(fp.kind == "squares" for fp in am.fixed_points(-1e-9, MU, _eta(s)))

    assert not squares_below_zero(1.79) and squares_below_zero(1.81)
    assert brentq(lambda s: (5 * s - 9), 1, 3) == pytest.approx(9 / 5)

    def subcritical_rolls(s):
        return any(fp.kind == "rolls" for fp in am.fixed_points(-1e-6, MU, _eta(s)))

    assert not subcritical_rolls(2.99) and subcritical_rolls(3.01)


@pytest.mark.parametrize("kappa", [am.PRINTED, am.DENSITY])
@pytest.mark.parametrize("s", [1.2, 1.465, 2.0, 2.3, 2.6, 4.0])
def test_boundaries_are_where_the_eigenvalues_change_sign(s, kappa):
    """Bisection on the eigenvalue classification finds eps*, eps_R and eps_sn."""
    eta = _eta(s)

    def has(kind, eps):
        return kind in am.stable_kinds(eps, MU, eta, kappa)

    def edge(kind, lo, hi):
        a, b = has(kind, lo), has(kind, hi)
        assert a != b
        for _ in range(60):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if has(kind, mid) == a else (lo, mid)
        return (lo + hi) / 2

    e_star = am.squares_stability_limit(MU, eta, kappa)
    assert edge("squares", e_star - 1e-3, e_star + 1e-3) == pytest.approx(e_star, abs=1e-12)
    if s < 3:
        e_r = am.rolls_stability_limit(MU, eta, kappa)
        assert edge("rolls", e_r - 1e-3, e_r + 1e-3) == pytest.approx(e_r, abs=1e-12)
    if s > 9 / 5:
        e_sn = am.squares_saddle_node(MU, eta, kappa)
        assert edge("squares", e_sn - 1e-4, e_sn + 1e-6) == pytest.approx(e_sn, abs=1e-12)


def test_rolls_and_squares_are_bistable_only_below_kappa_one():
    """eps* - eps_R = 9(s - 1)^2(1 - kappa)/(64 kappa^2 d): as printed (kappa = 2) the
    bistable region is empty, with the density's kappa = 1/2 it is a band above eps_R."""
    s = np.linspace(1.0001, 2.99, 500)
    for kappa in (am.PRINTED, am.DENSITY):
        gap = (am.squares_stability_limit(MU, _eta(s), kappa)
               - am.rolls_stability_limit(MU, _eta(s), kappa))
        d = s * _eta(s) / 2
        assert np.allclose(gap, 9 * (s - 1) ** 2 * (1 - kappa) / (64 * kappa**2 * d))
    assert "bistable" not in {am.REGIONS[i] for i in np.unique(am.phase_diagram(n=60).labels)}
    wide = am.phase_diagram(n=60, eps_range=(-0.05, 0.2), kappa=am.DENSITY)
    assert "bistable" in {am.REGIONS[i] for i in np.unique(wide.labels)}


def test_the_paper_printed_conditions_do_not_follow():
    """As eps -> 0 the printed squares condition reads 0 < -27; its saddle-node has 48 for 96;
    its rolls condition is always true below mu eta = 3.35."""
    s = 1.465
    eta = _eta(s)
    assert not am.paper_squares_stable(1e-9, MU, eta)
    assert "squares" in am.stable_kinds(1e-4, MU, eta)
    assert am.paper_squares_saddle_node(MU, eta) == pytest.approx(
        2 * am.squares_saddle_node(MU, eta))
    # the printed rolls condition holds for every eps when mu eta < 3.35, even where Eq. (A)
    # has unstable rolls (0 < eps < eps_R) or none at all (eps < 0)
    assert all(am.paper_rolls_stable(e, MU, eta) for e in (-0.01, 0.01, 0.03))
    assert "rolls" not in am.stable_kinds(0.01, MU, eta)


def test_the_algebra_symbolically():
    """The eigenvalues and boundaries of the module docstring for any kappa, and their
    kappa = 2 forms, with sympy (if installed)."""
    sympy = pytest.importorskip("sympy")
    A, B, e, s, eta = sympy.symbols("A B epsilon s eta", real=True)
    k = sympy.symbols("kappa", positive=True)
    a, c, d = (s - 3) / 4, (2 * s - 3) / 2, s * eta / 2
    X, Y = A**2, B**2
    fa = A * (e + a * X + c * Y - d * (X * Y + k * Y**2))
    fb = B * (e + a * Y + c * X - d * (X * Y + k * X**2))
    J = sympy.Matrix([fa, fb]).jacobian([A, B])
    x = sympy.symbols("x", positive=True)
    # squares: A = B = sqrt(x); eigenvalues p + q and p - q
    Js = J.subs({A: sympy.sqrt(x), B: sympy.sqrt(x)})
    assert sympy.simplify(Js[0, 0] - Js[1, 1]) == 0 and sympy.simplify(Js[0, 1] - Js[1, 0]) == 0
    lam_anti = sympy.expand(Js[0, 0] - Js[0, 1])
    on_branch = {e: -(5 * s - 9) / 4 * x + (1 + k) * d * x**2}  # g(x, x) = 0
    assert sympy.simplify(lam_anti.subs(on_branch)
                          - 2 * x * (3 * (1 - s) / 4 + 2 * k * d * x)) == 0
    x_star = sympy.solve(sympy.Eq(3 * (1 - s) / 4 + 2 * k * d * x, 0), x)[0]
    e_star = on_branch[e].subs(x, x_star)
    general = 3 * (s - 1) * (3 * (1 + k) * (s - 1) - 2 * k * (5 * s - 9)) / (64 * k**2 * d)
    assert sympy.simplify(e_star - general) == 0
    assert sympy.simplify(general.subs(k, 2) - 3 * (s - 1) * (27 - 11 * s) / (256 * d)) == 0
    # saddle-node of squares: double root of g(x, x) = 0; 96 mu eps eta^2 + (5s-9)^2 = 0 at 2
    g = e + (5 * s - 9) / 4 * x - (1 + k) * d * x**2
    e_sn = sympy.solve(sympy.discriminant(g, x), e)[0]
    assert sympy.simplify(e_sn + (5 * s - 9) ** 2 / (64 * (1 + k) * d)) == 0
    mu = sympy.symbols("mu", positive=True)
    assert sympy.simplify((e_sn.subs(k, 2) * 96 * mu * eta**2).subs(eta, s / mu)
                          + (5 * s - 9) ** 2) == 0
    # rolls: B = 0, A^2 = -eps/a; transverse eigenvalue and eps_R
    Jr = J.subs(B, 0).subs(A, sympy.sqrt(-e / a))
    lam2 = sympy.simplify(Jr[1, 1])
    e_r = sympy.solve(sympy.Eq(lam2 / e, 0), e)[0]
    assert sympy.simplify(e_r - 3 * (3 - s) * (s - 1) / (16 * k * d)) == 0
    # rectangles: X + Y = S, X^2 - S X - Q/((kappa - 1) d) = 0
    S = (c - a) / (k * d)
    gx = (e + a * x + c * (S - x) - d * (x * (S - x) + k * (S - x) ** 2))
    Q = e + c * S - k * d * S**2
    assert sympy.simplify(gx + (k - 1) * d * (x**2 - S * x - Q / ((k - 1) * d))) == 0
