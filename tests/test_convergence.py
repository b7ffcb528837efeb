"""Measured convergence orders: P1 in space (order 2 in L2) and SBDF1-SBDF4 in time (1-4).

All use a nonlinear run (a Gaussian bump of amplitude 1.5 with rho in equilibrium, the
Fig. 2 parameters, t = 5), so the cubic term, the coupling and the drift all take part.
"""

import numpy as np
import pytest
from conftest import make_case
from skfem import Basis, ElementTriP1

from fem_granular.controller import integrate
from fem_granular.operators import assemble, skfem_mesh
from fem_granular.schemes import IMEX_EULER, SCHEMES
from fem_granular.simulation import build
from fem_granular.state import State
from fem_granular.triangulation import refined

SQUARE = {"shape": "rectangle", "lx": 20.0, "ly": 20.0}
BUMP = {"psi": "gaussians", "bumps": [{"x": 1.0, "y": -0.5, "amplitude": 1.5, "width": 4.0}],
        "rho": "equilibrium"}


def final_state(case, mesh=None):
    sim = build(case, mesh=mesh)
    return integrate(sim.stepper, sim.state, sim.n_steps)[0]


def test_space_order_two_in_l2():
    """Errors against a 4-times refined reference on nested meshes (h = 2, 1, 0.5, 0.25;
    reference 0.125). A coarse P1 function is exactly a fine one, so interpolating it onto
    the fine nodes is exact and the L2 error is measured on the fine mesh. dt = 0.05 keeps
    the time error (< 1e-5) far below the smallest space error used (9e-3)."""
    case = make_case(SQUARE, 2.0, dt=0.05, t_end=5.0, initial=BUMP)
    meshes = [build(case).mesh]
    for _ in range(4):
        meshes.append(refined(meshes[-1]))
    ref_mesh, ref = meshes[-1], final_state(case, meshes[-1])
    m = assemble(ref_mesh.points, ref_mesh.triangles).m
    errors = []
    for mesh in meshes[:3]:
        st = final_state(case, mesh)
        P = Basis(skfem_mesh(mesh.points, mesh.triangles), ElementTriP1()).probes(ref_mesh.points.T)
        du, dv, dr = P @ st.u - ref.u, P @ st.v - ref.v, P @ st.rho - ref.rho
        errors.append((np.sqrt(m @ (du**2 + dv**2)), np.sqrt(m @ dr**2)))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    # Measured 2.07, 2.13 and 1.99, 1.95 (psi, rho). Against a reference only 2 levels
    # finer the last order is biased low by at most log2(1 - 1/16) - log2(1 - 1/4) = 0.32;
    # 1.8 excludes order 1 decisively and allows that bias.
    assert np.all(orders > 1.8), orders
    assert np.all(orders < 2.4), orders


def _time_error(scheme, dt, ref):
    st = final_state(make_case(SQUARE, 1.0, dt=dt, t_end=5.0, scheme=scheme, initial=BUMP))
    return max(np.abs(st.U - ref.U).max(), np.abs(st.rho - ref.rho).max())


@pytest.fixture(scope="module")
def time_reference():
    # SBDF2 at dt = 1/1280: its error (~1e-8) is 3e3 times below the smallest one measured.
    return final_state(make_case(SQUARE, 1.0, dt=1 / 1280, t_end=5.0, initial=BUMP))


@pytest.mark.parametrize("scheme,dts,order", [
    ("sbdf1", (0.05, 0.025, 0.0125), 1.0),
    ("sbdf2", (0.25, 0.125, 0.0625), 2.0),
])
def test_time_order(time_reference, scheme, dts, order):
    errors = np.array([_time_error(scheme, dt, time_reference) for dt in dts])
    measured = np.log2(errors[:-1] / errors[1:])
    # Measured 0.994, 0.997 (SBDF1) and 2.18, 2.12 (SBDF2, still approaching 2 from above
    # at these dt): a band of 0.1 around 1 and of (-0.2, +0.3) around 2.
    lo, hi = (0.9, 1.1) if order == 1 else (1.8, 2.3)
    assert np.all((measured > lo) & (measured < hi)), measured


@pytest.fixture(scope="module")
def settled():
    """The bump evolved to t = 5 (SBDF2, dt = 0.25): saturated (max |psi| 0.69), still
    moving, and smooth. From the raw seed the first steps are a stiff transient (the mesh
    modes at dt|lambda| ~ 1), which hides the asymptotic order of SBDF3/SBDF4 at these dt
    (measured 2.74-2.85 and 3.0-3.6 from the seed, with exact starting values too). Any
    accuracy of this state will do: every run below starts from it."""
    sim = build(make_case(SQUARE, 1.0, dt=0.25, t_end=5.0, initial=BUMP))
    s = integrate(sim.stepper, sim.state, sim.n_steps)[0]
    return State.initial(s.psi, s.rho)


def _from(start, scheme, dt):
    """Five time units from ``start``, its start-up included (a fresh history)."""
    sim = build(make_case(SQUARE, 1.0, dt=dt, t_end=5.0, scheme=scheme, initial=BUMP))
    return integrate(sim.stepper, start, sim.n_steps)[0]


@pytest.fixture(scope="module")
def settled_reference(settled):
    # SBDF4 at dt = 1/128: error ~3e-13 (from its measured constant), 4e3 times below the
    # smallest error compared (1.1e-9).
    return _from(settled, "sbdf4", 1 / 128)


def _errors(start, ref, scheme, dts):
    return np.array([max(np.abs(s.U - ref.U).max(), np.abs(s.rho - ref.rho).max())
                     for s in (_from(start, scheme, dt) for dt in dts)])


@pytest.mark.parametrize("scheme,order", [("sbdf3", 3.0), ("sbdf4", 4.0)])
def test_higher_time_order_on_a_nonlinear_run(settled, settled_reference, scheme, order):
    """dt = 0.25, 0.125, 0.0625 (errors 2.4e-6 ... 3.8e-8 for SBDF3, 2.7e-7 ... 1.1e-9 for
    SBDF4). Measured orders 2.987, 2.998 and 3.938, 3.945; over dt = 0.5 ... 1/32 they
    spread over 2.955-3.000 and 3.827-3.969 (approaching 4 from below as dt falls), so
    +-0.2 holds the whole measured range and still excludes the neighbouring orders."""
    errors = _errors(settled, settled_reference, scheme, (0.25, 0.125, 0.0625))
    measured = np.log2(errors[:-1] / errors[1:])
    assert np.all(np.abs(measured - order) < 0.2), measured


def test_the_start_up_keeps_the_order(settled, settled_reference, monkeypatch):
    """The same measurement with SBDF4 started by IMEX Euler (local error O(dt^2)) gives
    order 2 (measured 1.93, 1.96): the test above would see a start-up that loses order."""
    monkeypatch.setattr(SCHEMES["sbdf4"], "startup", IMEX_EULER)
    errors = _errors(settled, settled_reference, "sbdf4", (0.25, 0.125, 0.0625))
    measured = np.log2(errors[:-1] / errors[1:])
    assert np.all(np.abs(measured - 2.0) < 0.2), measured


def test_ars443_is_third_order_with_order_reduction(settled, settled_reference):
    """ARS(4,4,3) (order 3, stage order 1) on the same run: measured 2.60, 2.78 at these dt
    and 2.90 from dt = 1/16 to 1/32, the order reduction of a low stage order on the stiff
    modes. (2.5, 3.2) excludes order 2 and allows that approach to 3."""
    errors = _errors(settled, settled_reference, "ars443", (0.25, 0.125, 0.0625))
    measured = np.log2(errors[:-1] / errors[1:])
    assert np.all((measured > 2.5) & (measured < 3.2)), measured
