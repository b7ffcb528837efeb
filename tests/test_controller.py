"""The controller (fem_granular.controller): the guard, the trackers, the fixed-step loop
with its stops, and the ladder's arithmetic. The adaptive loop has tests of its own
(test_adaptive.py), and the loop as a whole is exercised by every run test."""

from __future__ import annotations

import dataclasses
import signal

import numpy as np
import pytest
from conftest import make_case

from fem_granular.controller import BlowUp, Ladder, TimeTracker, Tracker, integrate
from fem_granular.pde import PSI_MAX, RHO_NEGATIVE_TOL, TsimringAranson
from fem_granular.simulation import build
from fem_granular.state import State


@pytest.fixture(scope="module")
def sim():
    """A small disk, a Gaussian above threshold: 20 steps of dt = 0.25."""
    return build(make_case({"shape": "disk", "radius": 5.0}, 0.8, dt=0.25, t_end=5.0,
                           gamma=1.85, initial={"psi": "gaussians", "bumps": [
                               {"x": 0.0, "y": 0.0, "amplitude": 1.0, "width": 3.0}]}))


def test_guard_names_each_kind_of_failure(sim):
    """The PDE's guard, which the stepper applies (mu = 0.5 < 1: the density's bound is
    relative to max(mu, 1))."""
    check = TsimringAranson(dataclasses.replace(sim.case.model, mu=0.5), sim.ops).check
    U, rho = sim.state.U.copy(), sim.state.rho.copy()
    assert check(U, rho) is None
    U[3] = np.nan
    assert "no longer finite" in check(U, rho)
    U[3] = 2 * PSI_MAX
    assert f"beyond the bound {PSI_MAX:g}" in check(U, rho)
    U = sim.state.U
    rho[0] = -10 * RHO_NEGATIVE_TOL              # relative to max(mu, 1)
    assert "rho fell to" in check(U, rho)
    rho[0] = -0.5 * RHO_NEGATIVE_TOL             # round-off below zero is accepted
    assert check(U, rho) is None


def test_trackers_see_their_times_and_the_last_state_once(sim):
    seen_time, seen_steps, finals = [], [], []
    every = TimeTracker(1.0, lambda s: seen_time.append(s.t), last_step=0)
    third = Tracker(3, lambda s: seen_steps.append(s.step), last_step=0)

    def final_only(state: State, final: bool = False) -> None:
        if final:
            finals.append(state.step)

    state, status = integrate(sim.stepper, sim.state, 10, [every, third, final_only])
    assert status == "completed" and state.step == 10 and state.t == 2.5
    assert seen_time == [1.0, 2.0, 2.5]          # on the grid, then the last state
    assert seen_steps == [3, 6, 9, 10]
    assert finals == [10]


def test_a_signal_stops_at_the_next_step_boundary(sim):
    """SIGINT is caught when asked: the loop ends after the step in which it arrived,
    with the trackers' final call, and reports "interrupted"."""
    def press(state: State, final: bool = False) -> None:
        if state.step == 4 and not final:
            signal.raise_signal(signal.SIGINT)

    finals = []
    state, status = integrate(sim.stepper, sim.state, 20,
                              [press, lambda s, final=False: final and finals.append(s.step)],
                              catch_signals=True)
    assert (status, state.step, finals) == ("interrupted", 4, [4])
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored


def test_a_blow_up_keeps_the_last_good_state(sim):
    """A step too large for the drift: BlowUp carries the state before the failed step,
    and the trackers' final call sees that state."""
    big = build(make_case({"shape": "disk", "radius": 5.0}, 0.8, dt=8.0, t_end=80.0,
                          gamma=1.85, initial={"psi": "gaussians", "bumps": [
                              {"x": 0.0, "y": 0.0, "amplitude": 1.5, "width": 2.0}]}))
    finals = []
    with pytest.raises(BlowUp) as err:
        integrate(big.stepper, big.state, 10,
                  [lambda s, final=False: final and finals.append(s.step)])
    good = err.value.state
    assert big.stepper.check(good) is None
    assert finals == [good.step] and "Try a smaller [time] dt" in str(err.value)


def test_ladder_steps_are_powers_of_two_on_a_grid_of_ticks():
    ladder = Ladder(0.25, -3, 4)
    assert ladder.tick == 0.25 / 8
    assert [ladder.dt(k) for k in (-3, 0, 4)] == [0.25 / 8, 0.25, 4.0]
    assert all(ladder.level(ladder.dt(k)) == k for k in range(-3, 5))
    assert ladder.ticks(0) == 8 and ladder.ticks(4) == 128
    # every step is a whole number of ticks: a sum of steps lands on the grid exactly
    t = sum(ladder.dt(k) for k in (-3, -1, 0, 2, -2)) / ladder.tick
    assert t == round(t)
