"""Exact properties of the discrete scheme: mass, the psi -> -psi symmetry, and the
density's zero-flux state."""

import dataclasses

import numpy as np
import pytest
from conftest import make_case

from fem_granular.controller import Tracker, integrate
from fem_granular.simulation import build
from fem_granular.state import State

STRONG_DRIFT = {"alpha": 4.0, "eta": 8.0}   # eta * max|psi|^2 = 18: rho varies by e^-18
BUMPS = {"psi": "gaussians", "rho": "uniform", "bumps": [
    {"x": -3.0, "y": 1.0, "amplitude": 1.5, "width": 2.0},
    {"x": 3.0, "y": -1.0, "amplitude": -1.5, "width": 2.0, "phase": 0.7},
    {"x": 0.5, "y": 4.0, "amplitude": 1.2, "width": 1.5},
]}
CONTAINERS = {
    "disk": {"shape": "disk", "radius": 10.0},
    "rectangle": {"shape": "rectangle", "lx": 20.0, "ly": 14.0},
    "annulus": {"shape": "annulus", "r_inner": 2.5, "r_outer": 10.0},
}


@pytest.mark.parametrize("name", sorted(CONTAINERS))
def test_mass_conserved_to_round_off(name):
    """1000 SBDF2 steps with strong drift out of steep bumps, rho starting far from
    equilibrium. Every step changes sum(m rho) only by the round-off of two triangular
    solves, a few ulp of the mass each (~1e-16 relative); 1000 of them stay below ~1e-13
    even if they add up. 1e-12 is the bound the issue asks for."""
    case = make_case(CONTAINERS[name], 0.7, dt=0.05, t_end=50.0, initial=BUMPS, **STRONG_DRIFT)
    sim = build(case)
    masses = []
    final, status = integrate(sim.stepper, sim.state, sim.n_steps,
                              [Tracker(10, lambda s: masses.append(sim.ops.integral(s.rho)))])
    assert status == "completed" and final.step == 1000
    drift = np.abs(np.array(masses) - sim.mass0) / sim.mass0
    assert drift.max() < 1e-12, drift.max()
    # the drift did move mass: otherwise the test would prove nothing
    assert np.ptp(final.rho) > 0.3


def test_psi_to_minus_psi_symmetry_is_exact():
    """Every operation of a step is odd in psi or even through |psi|^2, and IEEE negation
    is exact, so the run from -psi0 is the negative of the run from psi0 to the last bit."""
    case = make_case(CONTAINERS["disk"], 1.0, dt=0.25, t_end=25.0, gamma=1.9, initial=BUMPS)
    sim = build(case)
    flipped = State.initial(-sim.state.psi, sim.state.rho)
    a, _ = integrate(sim.stepper, sim.state, sim.n_steps)
    b, _ = integrate(sim.stepper, flipped, sim.n_steps)
    assert np.abs(a.U).max() > 0.1          # a nonlinear state, not a decayed one
    assert np.array_equal(a.U, -b.U)
    assert np.array_equal(a.rho, b.rho)


def _relax_density(h: float):
    """Evolve rho alone (psi frozen to a bump) to its steady state; return the max error
    against rho0 exp(-eta |psi|^2) relative to mu, and the mass drift."""
    case = make_case(CONTAINERS["disk"], h, dt=0.5, t_end=1.0, initial={
        "psi": "gaussians", "rho": "uniform",
        "bumps": [{"x": 1.0, "y": 0.0, "amplitude": 1.0, "width": 3.0}]}, alpha=2.0, eta=2.0)
    sim = build(case)
    st, U0, stepper = sim.state, sim.state.U, sim.stepper
    # SBDF1 keeps no history, so overwriting psi after each step freezes it exactly
    stepper = type(stepper)(sim.pde, "sbdf1", 0.5)
    for _ in range(2000):       # t = 1000: the slowest density mode decays as e^-34
        st = dataclasses.replace(stepper.step(st), U=U0)
    q = st.u**2 + st.v**2
    target = np.exp(-2.0 * q)
    target *= sim.ops.integral(st.rho) / sim.ops.integral(target)
    return np.abs(st.rho - target).max() / 0.527, abs(sim.ops.integral(st.rho) / sim.mass0 - 1)


def test_frozen_psi_density_relaxes_to_boltzmann_profile():
    """The zero-flux state is rho0 exp(-eta|psi|^2); the discrete one differs by O(h^2)."""
    (e1, m1), (e2, m2) = _relax_density(1.0), _relax_density(0.5)
    # measured 1.9e-2 of mu at h = 1 and 4.8e-3 at h = 0.5 (ratio 4.04)
    assert e1 < 3e-2
    assert np.log2(e1 / e2) > 1.6     # second order: the ratio tends to 4
    assert max(m1, m2) < 1e-12
