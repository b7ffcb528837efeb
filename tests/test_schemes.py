"""The scheme interface: coefficients against the order conditions, stability angles from
the boundary locus against the literature, the predictor of the error estimate, and the
case validation that the registry drives."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import make_case

from fem_granular.case import parse_case
from fem_granular.controller import Tracker, integrate
from fem_granular.errors import CaseError
from fem_granular.initial import eigenmode_shape
from fem_granular.schemes import ARS443, IMEX_EULER, SCHEMES, Coefficients, Scheme
from fem_granular.simulation import build
from fem_granular.theory import growth_rate

MULTISTEP = [name for name, s in SCHEMES.items() if s.tableau is None]


def _bdf_residual(c, times, p):
    """c0 y(t1) - sum a_j y(t_{-j}) - dt y'(t1) for y = t^p, with t1 = 1 and dt = 1."""
    t1, past = times[0], times[1:]
    return c.c0 * t1**p - sum(a * t**p for a, t in zip(c.a, past, strict=True)) - p * t1 ** (p - 1)


def _extrapolation_residual(c, times, p):
    """sum b_j y(t_{-j}) - y(t1): the explicit terms extrapolated to the new level."""
    t1, past = times[0], times[1:]
    return sum(b * t**p for b, t in zip(c.b, past, strict=True)) - t1**p


@pytest.mark.parametrize("name", MULTISTEP)
def test_fixed_step_coefficients_have_the_order_they_claim(name):
    """BDFk is exact for polynomials of degree <= k and the extrapolation of F for degree
    <= k - 1; both fail at the next degree (so the order is exactly k). Exact rationals
    in floating point: 1e-12."""
    s = SCHEMES[name]
    k = s.order
    times = [1.0 - j for j in range(k + 1)]      # t_{n+1} = 1, t_n = 0, t_{n-1} = -1, ...
    c = s.coefficients((1.0,) * (s.levels + 1))
    assert len(c.a) == len(c.b) == s.levels + 1 == k
    for p in range(k + 1):
        assert abs(_bdf_residual(c, times, p)) < 1e-12, p
    for p in range(k):
        assert abs(_extrapolation_residual(c, times, p)) < 1e-12, p
    assert abs(_bdf_residual(c, times, k + 1)) > 1e-3
    assert abs(_extrapolation_residual(c, times, k)) > 1e-3


def test_variable_step_sbdf2_has_order_two_at_any_ratio():
    s = SCHEMES["sbdf2"]
    for ratio in (0.5, 1.0, 2.0, 1.7):
        dt, prev = 1.0, 1.0 / ratio
        c = s.coefficients((dt, prev))
        times = [1.0, 0.0, -prev]
        for p in range(3):
            assert abs(_bdf_residual(c, times, p)) < 1e-12, (ratio, p)
        for p in range(2):
            assert abs(_extrapolation_residual(c, times, p)) < 1e-12, (ratio, p)


@pytest.mark.parametrize("name", ["sbdf3", "sbdf4"])
def test_fixed_step_schemes_refuse_unequal_steps(name):
    s = SCHEMES[name]
    with pytest.raises(ValueError, match="fixed-step"):
        s.coefficients((0.5,) + (0.25,) * s.levels)


@pytest.mark.parametrize("name", MULTISTEP)
def test_predictor_is_exact_for_polynomials_of_degree_k(name):
    """The Hermite predictor through k levels and the slope at t_n reproduces any
    polynomial of degree k at t_{n+1} (on unequal steps too), so the estimate it gives is
    O(dt^(k+1)), the order of the local error. 1e-10: the small solve's round-off."""
    s = SCHEMES[name]
    k = s.order
    steps = (0.5, 0.3, 0.7, 0.4)[:k]
    times = -np.concatenate([[0.0], np.cumsum(steps[1:])])    # t_n = 0, t_{n-1}, ...
    w, w_f = s.predictor(steps)
    rng = np.random.default_rng(1)
    poly = np.polynomial.Polynomial(rng.normal(size=k + 1))
    predicted = w @ poly(times) + w_f * steps[0] * poly.deriv()(0.0)
    assert abs(predicted - poly(steps[0])) < 1e-10


# Literature values of the A(alpha) angles of BDF1-4 (Hairer & Wanner, Solving ODEs II,
# Table V.2.1), to the 0.01 degree they are printed with; ARS(4,4,3)'s implicit part is
# L-stable (Ascher, Ruuth & Spiteri 1997), so A(90).
ANGLES = {"sbdf1": 90.0, "sbdf2": 90.0, "sbdf3": 86.03, "sbdf4": 73.35, "ars443": 90.0}


@pytest.mark.parametrize("name", SCHEMES)
def test_stability_angles_from_the_boundary_locus(name):
    """Computed to ~1e-6 degree (a fine grid, then a 1e4 times finer one); the printed
    values are rounded to 0.01, so they must agree to 0.005."""
    assert abs(SCHEMES[name].angle - ANGLES[name]) <= 0.005 + 1e-9


def test_a_scheme_unstable_at_its_angle_really_grows():
    """At an eigenvalue just beyond the computed angle, BDF4's root exceeds 1; just inside,
    all roots are below 1 for every size along the ray: the angle is the boundary."""
    c = SCHEMES["sbdf4"].fixed

    def largest_root(z):
        # c0 y^{n+1} - sum a_j y^{n-j} = z y^{n+1}
        return max(abs(np.roots([c.c0 - z, *(-a for a in c.a)])))

    alpha = math.radians(SCHEMES["sbdf4"].angle)
    radii = np.geomspace(1e-2, 1e3, 400)
    inside = [largest_root(-r * np.exp(1j * (alpha - 1e-3))) for r in radii]
    outside = [largest_root(-r * np.exp(1j * (alpha + 1e-3))) for r in radii]
    assert max(inside) < 1.0 < max(outside)


@pytest.mark.parametrize("rk", [IMEX_EULER, ARS443], ids=lambda rk: rk.name)
def test_one_step_methods_are_consistent_and_of_their_order(rk):
    """Row sums give the stage times c_i of both tableaus alike (the same c for F and L),
    the last stage reaches t_{n+1}; the implicit part's R(z) matches exp(z) to order p
    (R(z) - e^z ~ z^(p+1): the ratio over a halving of z is 2^(p+1) to 2 %) and vanishes
    at infinity (L-stable: |R(-1e8)| < 1e-7)."""
    c_exp = [sum(row) for row in rk.explicit]
    c_imp = [sum(row) + rk.gamma for row in rk.implicit]
    np.testing.assert_allclose(c_exp, c_imp, atol=1e-15)
    assert abs(c_exp[-1] - 1.0) < 1e-15
    z = np.array([-0.02, -0.01])
    err = np.abs(rk.amplification(z + 0j) - np.exp(z))
    assert abs(err[0] / err[1] / 2 ** (rk.order + 1) - 1) < 0.02
    assert abs(rk.amplification(np.array([-1e8 + 0j]))[0]) < 1e-7


def _time(scheme, **extra):
    return {"scheme": scheme, "dt": 0.5, "t_end": 1.0, **extra}


def test_scheme_names_come_from_the_registry():
    base = make_case({"shape": "disk", "radius": 5.0}, 1.0, dt=0.5, t_end=1.0,
                     initial={"psi": "flat"})
    for name in SCHEMES:
        assert parse_case({**base, "time": _time(name)}).time.scheme == name
    with pytest.raises(CaseError) as err:
        parse_case({**base, "time": _time("sbdf5")})
    assert all(f'"{name}"' in str(err.value) for name in SCHEMES)


@pytest.mark.parametrize("name", ["sbdf3", "sbdf4", "ars443"])
def test_adaptive_step_refuses_a_fixed_step_scheme(name):
    base = make_case({"shape": "disk", "radius": 5.0}, 1.0, dt=0.5, t_end=1.0,
                     initial={"psi": "flat"})
    with pytest.raises(CaseError, match=r"\[time\] tol: the adaptive step needs a "
                                        r'variable-step scheme \("sbdf1", "sbdf2"\)'):
        parse_case({**base, "time": _time(name, tol=1e-3)})


def test_dispersion_beyond_the_stability_angle_is_refused():
    """arctan 4 = 75.96 degrees: inside A(86.03) of SBDF3, beyond A(73.35) of SBDF4."""
    base = make_case({"shape": "disk", "radius": 5.0}, 1.0, dt=0.5, t_end=1.0,
                     initial={"psi": "flat"}, b=4.0)
    assert parse_case({**base, "time": _time("sbdf3")}).model.b == 4.0
    with pytest.raises(CaseError) as err:
        parse_case({**base, "time": _time("sbdf4")})
    message = str(err.value)
    assert '[time] scheme = "sbdf4"' in message and "[model] b = 4.0" in message
    assert "75.96" in message and "73.35" in message and '"sbdf3"' in message
    base["model"]["b"] = -4.0                            # the sign does not matter
    with pytest.raises(CaseError):
        parse_case({**base, "time": _time("sbdf4")})


@pytest.mark.parametrize("name,count", [("sbdf2", 1), ("sbdf3", 2), ("sbdf4", 2),
                                        ("ars443", 1)])
def test_factorizations_per_run_and_never_two_sets_held(name, count):
    """SBDF2's start-up reuses its factors; SBDF3/SBDF4 factorize the ARS(4,4,3) start-up
    matrix, free it, then factorize their own; ARS(4,4,3) has one matrix for all stages."""
    sim = build(make_case({"shape": "disk", "radius": 8.0}, 1.0, dt=0.25, t_end=2.5,
                          scheme=name, initial={"psi": "noise", "amplitude": 0.3, "seed": 4}))
    st, state, held = sim.stepper, sim.state, []
    for _ in range(sim.n_steps):
        state = st.step(state)
        held.append(len(st._lu))
    assert state.step == 10 and len(state.history) == st.scheme.levels
    assert st.factorizations == count and max(held) == 1


# ------------------------------------------------- a new scheme is one class + one entry


class ToySBDF2(Scheme):
    """Fixed-step SBDF2, declared by its coefficients alone, as a new scheme would be."""

    name, order, levels, variable_step, startup = "toy2", 2, 1, False, IMEX_EULER
    fixed = Coefficients(3 / 2, (2.0, -1 / 2), (2.0, -1.0))


def _mode_run(scheme: str, dt: float):
    """A (3, 2) cosine mode of a 20 x 15 box at amplitude 1e-6 (linear), to t = 12: the final
    state and its growth rate between t = 4 and 12 (by t = 4 the parasitic root of BDF2,
    1/3 a step, has decayed below 1e-5 even at dt = 0.4), with the theory at the mesh's k_h."""
    case = parse_case(make_case(
        {"shape": "rectangle", "lx": 20.0, "ly": 15.0}, 1.0, dt=dt, t_end=12.0, scheme=scheme,
        gamma=1.85, initial={"psi": "eigenmode", "mode": [3, 2], "amplitude": 1e-6,
                             "rho": "uniform"}))
    sim = build(case)
    norms = {}

    def record(s):
        norms[round(s.t, 9)] = np.sqrt(sim.ops.m @ (s.u**2 + s.v**2))

    integrate(sim.stepper, sim.state, sim.n_steps, [Tracker(round(4.0 / dt), record)])
    rate = np.log(norms[12.0] / norms[4.0]) / 8.0
    f = eigenmode_shape(case.container, (3, 2), sim.ops.points)
    k_h = np.sqrt(f @ (sim.ops.K @ f) / (sim.ops.m @ (f * f)))
    return sim.state, rate, float(growth_rate(k_h, case.model))


def test_a_scheme_registered_as_one_class_is_checked_stepped_and_converges(monkeypatch):
    monkeypatch.setitem(SCHEMES, ToySBDF2.name, ToySBDF2())
    base = make_case({"shape": "disk", "radius": 5.0}, 1.0, dt=0.5, t_end=1.0,
                     initial={"psi": "flat"})
    assert parse_case({**base, "time": _time("toy2")}).time.scheme == "toy2"
    with pytest.raises(CaseError, match="variable-step scheme"):   # from variable_step
        parse_case({**base, "time": _time("toy2", tol=1e-3)})
    assert SCHEMES["toy2"].angle == 90.0                            # BDF2: A-stable
    # The stepper reads only the declared coefficients: SBDF2's, so SBDF2's states, bit
    # for bit; and the growth rate of an exact mode converges at order 2 in dt. The order
    # comes from successive differences (Richardson), because the rate also holds an
    # O(h^2) part that dt does not change (the interpolated cosine is not exactly a
    # discrete eigenvector: measured +6e-5 at h = 1), which the theory at k_h leaves in.
    toy, _, _ = _mode_run("toy2", 0.4)
    ref, _, _ = _mode_run("sbdf2", 0.4)
    assert np.array_equal(toy.U, ref.U) and np.array_equal(toy.rho, ref.rho)
    rates = [_mode_run("toy2", dt)[1] for dt in (0.4, 0.2, 0.1)]
    order = np.log2((rates[0] - rates[1]) / (rates[1] - rates[2]))
    assert 1.8 < order < 2.2, (rates, order)                    # measured 2.05
    theory = _mode_run("toy2", 0.1)[2]
    assert abs(rates[2] - theory) < 1e-4                        # the floor above, 3e-5 here
