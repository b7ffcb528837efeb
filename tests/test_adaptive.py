"""The adaptive step: fewer steps than any fixed dt of the same accuracy on a run with a
fast transient and a slow approach to an oscillon; exact landing on saved times."""

import numpy as np
import pytest
from conftest import make_case

from fem_granular.case import parse_case
from fem_granular.controller import TimeTracker, integrate, integrate_adaptive
from fem_granular.simulation import MAX_IMPLICIT_GROWTH, build, ladder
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
        state, _ = integrate(sim.stepper, sim.state, sim.n_steps, [tracker], mu=0.527)
        steps = state.step
    else:
        state, _ = integrate_adaptive(sim.stepper, sim.state, T, sim.ladder, tol, [tracker],
                                      mu=0.527, align=EVERY)
        steps = state.control.accepted + state.control.rejected
    return np.array(snaps), np.array(times), steps, sim.stepper.factorizations


@pytest.fixture(scope="module")
def reference():
    # SBDF2 at dt = 1/32: error below 1e-6 over the run (measured), 30x under those compared
    return frames(1 / 32)[0]


def test_adaptive_takes_fewer_steps_at_matched_accuracy(reference):
    """Accuracy is the largest error over the saved frames (t = 20 ... 200): the transient
    and the slow approach both count. The adaptive run (tol 1e-5) measured 2.8e-5 in 627
    steps; the fixed steps 0.5, 0.25, 0.125 measured 1.5e-4, 3.0e-5, 9.0e-6 in 400, 800,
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
    assert lad.dt(lad.k_max) * rate <= MAX_IMPLICIT_GROWTH < lad.dt(lad.k_max + 1) * rate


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
            return integrate(sim.stepper, sim.state, sim.n_steps, mu=0.527)[0], sim.n_steps
        state, _ = integrate_adaptive(sim.stepper, sim.state, 20.0, sim.ladder, tol, mu=0.527)
        return state, state.control.accepted + state.control.rejected

    ref = run(None, "sbdf2", 1 / 64)[0]
    results = [run(tol) for tol in (1e-2, 1e-3)]
    errors = [np.abs(s.U - ref.U).max() for s, _ in results]
    steps = [n for _, n in results]
    assert steps[1] > steps[0], steps
    assert errors[1] < errors[0], errors
