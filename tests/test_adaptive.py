"""The adaptive step: fewer steps than any fixed dt of the same accuracy on a run with a
fast transient and a slow approach to an oscillon; exact landing on saved times."""

from types import SimpleNamespace

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import make_case
from scipy.sparse.linalg import splu

from fem_granular.case import parse_case
from fem_granular.controller import (
    GROW_AFTER,
    Ladder,
    TimeTracker,
    _Course,
    grow_below,
    integrate,
    integrate_adaptive,
    level_change,
)
from fem_granular.schemes import SCHEMES
from fem_granular.simulation import build, ladder
from fem_granular.state import StepControl
from fem_granular.theory import max_growth_rate

T, EVERY = 200.0, 20.0
SEED = {"psi": "gaussians", "rho": "equilibrium",
        "bumps": [{"x": 0.0, "y": 0.0, "amplitude": 1.5, "width": 4.0}]}


def frames(dt, tol=None):
    """Fields at t = 20, 40, ..., 200, the steps taken (accepted + rejected) and the
    factorizations made."""
    case = make_case({"shape": "disk", "radius": 15.0}, 1.0, dt=dt, t_end=T, initial=SEED)
    case["output"]["save_every"] = EVERY
    if tol is not None:
        case["time"].update(tol=tol, dt_min=dt / 64, dt_max=16 * dt)
    sim = build(case)
    snaps, times = [], []

    def keep(s):
        snaps.append(np.concatenate([s.U, s.rho]))
        times.append(s.t)

    tracker = TimeTracker(EVERY, keep, last_step=0)
    if tol is None:
        state, _ = integrate(sim.stepper, sim.state, sim.n_steps, [tracker])
        steps = state.step
    else:
        state, _ = integrate_adaptive(sim.stepper, sim.state, T, sim.ladder, tol, [tracker],
                                      align=EVERY)
        steps = state.control.accepted + state.control.rejected
    return np.array(snaps), np.array(times), steps, sim.stepper.factorizations


@pytest.fixture(scope="module")
def reference():
    # SBDF2 at dt = 1/32: error below 1e-6 over the run (measured), 30x under those compared
    return frames(1 / 32)[0]


def test_adaptive_takes_fewer_steps_at_matched_accuracy(reference):
    """Accuracy is the largest error over the saved frames (t = 20 ... 200): the transient
    and the slow approach both count. The adaptive run (tol 1e-5) measured 2.8e-5 in 629
    steps (2 of them the discarded probe at dt = 0.25) with 10 factorizations (20 before
    the probe and the refined omega != 1 steps); the fixed steps 0.5, 0.25, 0.125
    measured 1.5e-4, 3.0e-5, 9.0e-6 in 400, 800,
    1600 steps. At the final time alone the fixed steps do better (see docs/numerics.md)."""
    snaps, times, steps, _ = frames(0.25, tol=1e-5)
    assert np.allclose(times, EVERY * np.arange(1, 11), rtol=0, atol=1e-12)   # exact landings
    error = np.abs(snaps - reference).max()
    fixed = {dt: frames(dt) for dt in (0.5, 0.25, 0.125)}
    matched = [f[2] for f in fixed.values() if np.abs(f[0] - reference).max() <= error]
    assert matched, "no fixed dt reached the adaptive run's accuracy: refine the list"
    assert steps < min(matched), (steps, min(matched), error)


def test_error_falls_with_tolerance(reference):
    errors = [np.abs(frames(0.25, tol)[0] - reference).max() for tol in (1e-3, 1e-4, 1e-5)]
    assert errors[0] > errors[1] > errors[2]


def test_ladder_respects_the_implicit_growth_bound():
    """gamma = 3 grows at 2.4 - shift: dt_max = 4 would be far beyond dt * rate = 0.5."""
    case = parse_case({**make_case({"shape": "disk", "radius": 5.0}, 1.0, dt=0.25, t_end=1.0,
                                   initial={"psi": "flat"}, gamma=3.0),
                       "time": {"dt": 0.25, "t_end": 1.0, "tol": 1e-3, "dt_max": 4.0}})
    lad = ladder(case)
    rate = max_growth_rate(case.model, rho0=0.0) - case.time.shift
    limit = SCHEMES["sbdf2"].max_implicit_growth
    assert lad.dt(lad.k_max) * rate <= limit < lad.dt(lad.k_max + 1) * rate


def test_sbdf1_adapts_to_its_tolerance():
    """SBDF1 has an error estimate of its own (the explicit Euler predictor, O(dt^2) like
    its local error): a ten times smaller tol takes more steps and gives a smaller error
    (measured 55 and 145 steps, errors 9.0e-3 and 2.6e-3 against SBDF2 at dt = 1/64).
    Before the scheme interface an adaptive SBDF1 run had no estimate, accepted every step
    and doubled to dt_max whatever tol was (42 steps and error 2.1e-2 for both: this test
    failed)."""
    def run(tol, scheme="sbdf1", dt=0.25):
        case = make_case({"shape": "disk", "radius": 10.0}, 1.0, dt=dt, t_end=20.0,
                         initial=SEED, scheme=scheme)
        if tol is not None:
            case["time"].update(tol=tol, dt_min=0.25 / 64, dt_max=4.0)
        sim = build(case)
        if tol is None:
            return integrate(sim.stepper, sim.state, sim.n_steps)[0], sim.n_steps
        state, _ = integrate_adaptive(sim.stepper, sim.state, 20.0, sim.ladder, tol)
        return state, state.control.accepted + state.control.rejected

    ref = run(None, "sbdf2", 1 / 64)[0]
    results = [run(tol) for tol in (1e-2, 1e-3)]
    errors = [np.abs(s.U - ref.U).max() for s, _ in results]
    steps = [n for _, n in results]
    assert steps[1] > steps[0], steps
    assert errors[1] < errors[0], errors


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_level_change_lands_the_estimate_at_half_tol(order):
    """The estimate scales as dt^(order+1): after level_change(err) levels it is
    err * 2^(j (order+1)), which must be at most 1/2 (of tol), and one level more must
    exceed it (the largest such j): checked on errors over 12 decades, both signs of j."""
    p = order + 1
    for err in np.geomspace(1e-9, 1e3, 997):
        j = level_change(err, order)
        assert err * 2.0 ** (j * p) <= 0.5 < err * 2.0 ** ((j + 1) * p), (err, j)
        assert (j >= 1) == (err < grow_below(order))
    assert level_change(np.inf, order) == -1


def test_step_ratio_two_is_solved_with_the_own_factors_to_round_off():
    """A step at twice the previous one (omega = 2, c0 = 5/3) is solved by refinement
    with the factors of 3/2 m - dt L (_solvers): it must agree with a direct LU of its own
    matrix to round-off. Tolerance 1e-12 relative: the refinement stops when the residual
    stops falling (about 1e-16 relative), times the matrix's condition number (about
    1 + dt |lambda_max| / c0 < 100 here)."""
    case = make_case({"shape": "disk", "radius": 6.0}, 1.0, dt=0.25, t_end=1.0, initial=SEED)
    st = build(case).stepper
    A = sp.diags(5 / 3 * st.pde.mass_psi.m) - 0.5 * st.pde.linear_psi()
    b = np.random.default_rng(3).standard_normal(A.shape[0])
    solve_psi, _ = st._solvers(5 / 3, 0.5)
    x = solve_psi(b)
    exact = splu(sp.csc_matrix(A)).solve(b)
    assert np.abs(x - exact).max() <= 1e-12 * np.abs(exact).max()
    assert st.factored == [(1.5, 0.5)]      # the own c0 only


def test_growth_is_decided_at_every_step_unless_a_step_was_just_rejected():
    """The rule of _Course.accepted: an estimate 64x below tol (room for two levels of
    SBDF2: 64 * 8^-2 = 1) moves the aim up one level at each of two consecutive steps;
    after a rejection (since_change = 0) it waits GROW_AFTER accepted steps; an estimate
    just above grow_below never grows; a step shortened to fit keeps its aim."""
    lad = Ladder(0.25, -6, 4)
    course = _Course(SimpleNamespace(scheme=SCHEMES["sbdf2"]), lad, 100, 100, 1.0)
    small, large = 1 / 64, 1.01 * grow_below(2)
    c = course.accepted(StepControl(level=0, since_change=GROW_AFTER), 0, small)
    assert c.level == 1
    assert course.accepted(c, 1, small).level == 2
    c = StepControl(level=0, since_change=0)
    for n in range(1, GROW_AFTER + 1):
        c = course.accepted(c, 0, small)
        assert c.level == (1 if n == GROW_AFTER else 0)
    assert course.accepted(StepControl(level=0, since_change=9), 0, large).level == 0
    assert course.accepted(StepControl(level=3, since_change=9), 1, large).level == 3


def test_probe_and_levels_cost_one_factorization_each():
    """Mesh-scale noise below threshold (gamma = 1.2) with tol = 1e-6: the probe at the
    base dt 0.25 measures an estimate far above tol and restarts once, six levels lower
    at dt_min (the 2 discarded steps are the only rejections: the estimate's dt^3 scaling
    predicted the level in one go), instead of starting at dt_min blindly; then the
    climb as the noise decays. Every factorization is of the scheme's own c0 = 3/2 (steps with
    omega = 2 or 1/2 are refined): one per dt stepped, plus the probe's."""
    case = make_case({"shape": "disk", "radius": 6.0}, 1.0, dt=0.25, t_end=40.0,
                     initial={"psi": "noise", "amplitude": 0.01, "seed": 0}, gamma=1.2)
    case["time"].update(tol=1e-6, dt_min=0.25 / 64, dt_max=4.0)
    sim = build(case)
    dts = []
    state, _ = integrate_adaptive(sim.stepper, sim.state, 40.0, sim.ladder, 1e-6,
                                  [lambda s, final=False: final or dts.append(s.history[0].dt)])
    assert dts[0] == 0.25 / 64 and max(dts) >= 2.0      # 9 levels climbed
    assert state.control.rejected == 2
    assert {c for c, _ in sim.stepper.factored} == {1.5}
    assert {h for _, h in sim.stepper.factored} == set(dts)
