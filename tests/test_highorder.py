r"""The model on Lagrange elements of order 1-4 (curved on the disk): the time stepper with
the consistent mass and the quadrature loads.

- An exact Neumann eigenmode seeded at amplitude 1e-6 grows at :math:`\lambda_+(k)`: at
  order p the rate's error is that of :math:`k^2`, :math:`O(h^{2p})`, plus SBDF4's time
  error at dt = 0.1 (below 1e-9 here). Measured on h = 2 (R = 15): 2.9e-3, 2.7e-5,
  1.2e-7 and 3.6e-10 at orders 1-4. Each order must beat the one before it, and P3/P4
  must agree with the dispersion relation to 1e-6, where P1 is off by more than 1e-4.
- The drift in weak divergence form keeps :math:`\mathbf 1^T M \rho` to round-off: 300
  strongly drifting steps change it by less than 1e-12 relative (measured ~1e-15; the
  bound allows 300 steps of a few ulps of the largest entry).
"""

import numpy as np
import pytest
from conftest import make_case

from fem_granular.case import parse_case
from fem_granular.curved_meshing import curved_mesh
from fem_granular.initial import eigenmode_wavenumber, initial_psi
from fem_granular.operators import assemble, assemble_lagrange
from fem_granular.pde import TsimringAranson
from fem_granular.state import State
from fem_granular.stepper import IMEXStepper
from fem_granular.theory import growth_rate, neutral_gamma

DISK = {"shape": "disk", "radius": 15.0}
MODE = (2, 2)                       # J_2(k r) cos(2 theta), kR the 2nd zero of J_2'
H, DT, T1, T2 = 2.0, 0.1, 2.0, 12.0


def _operators(case, order: int):
    mesh = curved_mesh(case.container, case.mesh, order)
    if order == 1:
        return assemble(mesh.vertices, mesh.triangles)
    return assemble_lagrange(mesh, order)


def _pde(case, order: int):
    ops = _operators(case, order)
    return TsimringAranson(case.model, ops, shift=case.time.shift)


def _case(gamma: float, initial: dict, **time):
    return parse_case(make_case(DISK, H, dt=DT, t_end=T2, gamma=gamma, initial=initial,
                                **time))


def _growth_error(order: int) -> float:
    probe = _case(2.0, {"psi": "flat"})
    k = eigenmode_wavenumber(probe.container, MODE)
    gamma = float(neutral_gamma(k, probe.model)) + 0.03
    case = _case(gamma, {"psi": "eigenmode", "mode": list(MODE), "amplitude": 1e-6,
                         "rho": "uniform"}, scheme="sbdf4")
    pde = _pde(case, order)
    psi = initial_psi(case.initial, case.container, case.model, pde.ops.points)
    state = State.initial(psi, np.full(len(psi), case.model.mu))
    stepper = IMEXStepper(pde, "sbdf4", DT)
    norms = {}
    for n in range(round(T2 / DT)):
        if n in (round(T1 / DT),):
            norms[n] = np.sqrt(state.U @ (pde.mass_psi @ state.U))
        state = stepper.step(state)
    norms["end"] = np.sqrt(state.U @ (pde.mass_psi @ state.U))
    rate = np.log(norms["end"] / norms[round(T1 / DT)]) / (T2 - T1)
    return abs(rate - float(growth_rate(k, case.model)))


def test_eigenmode_growth_converges_with_the_order():
    errors = [_growth_error(p) for p in (1, 2, 3, 4)]
    assert 1e-4 < errors[0] < 1e-2, errors          # P1 at h = 2: the O(h^2) error shows
    assert all(b < a for a, b in zip(errors[:2], errors[1:3], strict=True)), errors
    assert max(errors[2:]) < 1e-6, errors


@pytest.mark.parametrize("order", [2, 3, 4])
def test_mass_is_conserved_to_round_off(order):
    case = _case(1.8, {"psi": "gaussians", "bumps": [
        {"x": 3.0, "y": -2.0, "amplitude": 1.5, "width": 3.0}]}, alpha=4.0)
    pde = _pde(case, order)
    psi = initial_psi(case.initial, case.container, case.model, pde.ops.points)
    x, y = pde.ops.points.T
    rho = case.model.mu * (1.0 + 0.5 * np.cos(0.3 * x) * np.sin(0.2 * y))
    state = State.initial(psi, rho)
    stepper = IMEXStepper(pde, "sbdf2", 0.25)
    m0 = pde.ops.integral(state.rho)
    for _ in range(300):
        state = stepper.step(state)
    assert np.isfinite(state.U).all()
    assert abs(pde.ops.integral(state.rho) - m0) < 1e-12 * m0
    # the drift did move the density (else the test proves nothing)
    assert np.abs(state.rho - rho).max() > 1e-2
