"""The SBDF1 start of SBDF2 reuses the SBDF2 factors: one factorization per run."""

import numpy as np
import scipy.sparse as sp
from conftest import make_case

from fem_granular.simulation import build
from fem_granular.stepper import factorize


def test_startup_step_equals_a_direct_sbdf1_solve_with_one_factorization():
    """Iterative refinement with the SBDF2 factors converges to round-off: measured 1.3e-15
    against a direct LU of the SBDF1 matrix; 1e-13 allows for other meshes and BLAS."""
    sim = build(make_case({"shape": "disk", "radius": 12.0}, 0.6, dt=0.5, t_end=1.0,
                          initial={"psi": "gaussians", "bumps": [
                              {"x": 0.0, "y": 0.0, "amplitude": 1.5, "width": 4.0}]}))
    st, pde, s0 = sim.stepper, sim.pde, sim.state
    new = st.step(s0)
    F_psi, F_rho = pde.explicit(s0.U, s0.rho)
    U = factorize(sp.diags(pde.m2) - 0.5 * pde.linear_psi()).solve(pde.m2 * s0.U + 0.5 * F_psi)
    rho = factorize(sp.diags(pde.ops.m) - 0.5 * pde.linear_rho()).solve(
        pde.ops.m * s0.rho + 0.5 * F_rho)
    assert np.abs(new.U - U).max() < 1e-13
    assert np.abs(new.rho - rho).max() < 1e-13
    assert st.factorizations == 1
    st.step(new)                      # the SBDF2 steps use the same factors
    assert st.factorizations == 1
