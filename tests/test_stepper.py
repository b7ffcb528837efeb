"""The start-up steps: SBDF2 reuses its own factors (one factorization per run); the
ARS(4,4,3) start-up of SBDF3/SBDF4 is the tableau it claims."""

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import make_case

from fem_granular.errors import InputError
from fem_granular.schemes import ARS443
from fem_granular.simulation import build
from fem_granular.stepper import THREADS_ENV, factorize, solver_threads


def test_startup_step_equals_a_direct_sbdf1_solve_with_one_factorization():
    """Iterative refinement with the SBDF2 factors converges to round-off: measured 1.3e-15
    against a direct LU of the SBDF1 matrix; 1e-13 allows for other meshes and BLAS."""
    sim = build(make_case({"shape": "disk", "radius": 12.0}, 0.6, dt=0.5, t_end=1.0,
                          initial={"psi": "gaussians", "bumps": [
                              {"x": 0.0, "y": 0.0, "amplitude": 1.5, "width": 4.0}]}))
    st, pde, s0 = sim.stepper, sim.pde, sim.state
    new = st.step(s0)
    F_psi, F_rho = pde.explicit(s0.U, s0.rho)
    m2 = pde.mass_psi.m
    U = factorize(sp.diags(m2) - 0.5 * pde.linear_psi()).solve(m2 * s0.U + 0.5 * F_psi)
    rho = factorize(sp.diags(pde.ops.m) - 0.5 * pde.linear_rho()).solve(
        pde.ops.m * s0.rho + 0.5 * F_rho)
    assert np.abs(new.U - U).max() < 1e-13
    assert np.abs(new.rho - rho).max() < 1e-13
    assert st.factorizations == 1
    st.step(new)                      # the SBDF2 steps use the same factors
    assert st.factorizations == 1


@pytest.mark.parametrize("threads", ["1", "2"])
def test_the_second_solver_thread_changes_no_bit(monkeypatch, threads):
    """The rho solve on a helper thread is the same arithmetic: the fields agree exactly."""
    case = make_case({"shape": "disk", "radius": 10.0}, 0.8, dt=0.5, t_end=1.0,
                     initial={"psi": "noise", "amplitude": 0.3, "seed": 2})

    def ten_steps():
        sim = build(case)
        s = sim.state
        for _ in range(10):
            s = sim.stepper.step(s)
        return sim.stepper, s

    monkeypatch.setenv(THREADS_ENV, "1")
    _, serial = ten_steps()
    monkeypatch.setenv(THREADS_ENV, threads)
    stepper, other = ten_steps()
    assert (stepper._pool is None) == (threads == "1")
    np.testing.assert_array_equal(other.U, serial.U)
    np.testing.assert_array_equal(other.rho, serial.rho)


def test_a_bad_thread_setting_is_an_input_error(monkeypatch):
    monkeypatch.setenv(THREADS_ENV, "4")
    with pytest.raises(InputError, match="FEM_GRANULAR_THREADS must be 1 or 2"):
        solver_threads()


@pytest.mark.parametrize("scheme", ["sbdf3", "sbdf4"])
def test_ars443_start_up_step_equals_the_tableau_written_out(scheme):
    """The stepper's ARS(4,4,3) start-up step agrees with the tableau written out here
    stage by stage (explicit sums, one LU of 2m - dt L): measured 7.1e-15 (psi) and
    2.3e-15 (rho), the round-off of the different summation order; 1e-13 allows for other
    meshes and BLAS. It makes one factorization, of that start-up matrix."""
    sim = build(make_case({"shape": "disk", "radius": 12.0}, 0.6, dt=0.5, t_end=1.0,
                          scheme=scheme, initial={"psi": "gaussians", "bumps": [
                              {"x": 0.0, "y": 0.0, "amplitude": 1.5, "width": 4.0}]}))
    st, pde, s0, h = sim.stepper, sim.pde, sim.state, 0.5
    new = st.step(s0)
    assert st.factorizations == 1
    rk = ARS443
    L = (pde.linear_psi(), pde.linear_rho())
    m = (pde.mass_psi.m, pde.ops.m)
    lu = [factorize(sp.diags(mi / rk.gamma) - h * Li) for mi, Li in zip(m, L, strict=True)]
    Y, F, LY = [(s0.U, s0.rho)], [pde.explicit(s0.U, s0.rho)], []
    for row_f, row_l in zip(rk.explicit, rk.implicit, strict=True):
        stage = []
        for f in range(2):
            rhs = m[f] * Y[0][f] + h * sum(a * F[j][f] for j, a in enumerate(row_f))
            rhs = rhs + h * sum(a * LY[j - 1][f] for j, a in enumerate(row_l) if j)
            stage.append(lu[f].solve(rhs / rk.gamma))
        Y.append(tuple(stage))
        F.append(pde.explicit(*stage))
        LY.append((L[0] @ stage[0], L[1] @ stage[1]))
    assert np.abs(new.U - Y[-1][0]).max() < 1e-13
    assert np.abs(new.rho - Y[-1][1]).max() < 1e-13
