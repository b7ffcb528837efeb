r"""``rho = "equilibrium"`` at orders 2-4: the discrete zero-flux density, and where the mesh
is too coarse for one.

- On the disk of radius 40 at h = 2, seeded with the radial oscillon of Fig. 2, the P3 and
  P4 initial density is a fixed point of the stepper: one SBDF2 step (dt = 0.5) changes it
  by ~1e-11 (round-off of the LU solves), where the interpolated Boltzmann values
  :math:`\rho_0 e^{-\eta|\psi_i|^2}` moved by 1.6e-5 (P3) and 2.2e-6 (P4) (measured
  before the change); the bound 1e-9 separates the two by three orders. Both runs take
  their first steps with the density positive, and the mass is that of the nodal values.
- On the benchmark square (side 40, 16 x 16 squares of P3 elements, h = 2.5) the Gaussian
  seed A = 1.5, w = 4 dips the density to 1e-3, and the discrete zero-flux state there has
  negative nodal values (min -2.6e-3, measured): no initial density is both positive and
  steady, so the positive nodal values are kept, and the stepper's guard stops the run on
  its first step. The test pins that limit (``docs/numerics.md``).
"""

import os
import sys
from pathlib import Path
from unittest import mock

import numpy as np
import pytest

import fem_granular as fg
from fem_granular.case import load_case, with_overrides
from fem_granular.controller import BlowUp, integrate
from fem_granular.initial import discrete_equilibrium
from fem_granular.model import boltzmann_density
from fem_granular.state import State

ROOT = Path(__file__).resolve().parents[1]


def _nodal(sim) -> np.ndarray:
    """The interpolated Boltzmann density of the initial psi, of the initial state's mass."""
    g = boltzmann_density(np.abs(sim.state.psi) ** 2, sim.pde.params.eta)
    return g * (sim.ops.integral(sim.state.rho) / sim.ops.integral(g))


@pytest.mark.parametrize("order", [3, 4])
def test_the_initial_density_is_the_discrete_equilibrium_on_a_coarse_disk(order):
    case = with_overrides(load_case(ROOT / "cases/oscillon_disk.toml"),
                          mesh={"h": 2.0, "order": order}, time={"t_end": 2.0},
                          output={"save_every": 0.5})
    sim = fg.build(case)
    rho0 = sim.state.rho
    assert abs(sim.ops.integral(rho0) / (0.527 * sim.ops.m.sum()) - 1.0) < 1e-12
    one, _ = integrate(sim.stepper, State.initial(sim.state.psi, rho0), 1)
    assert np.abs(one.rho - rho0).max() < 1e-9
    nodal = _nodal(sim)
    moved, _ = integrate(sim.stepper, State.initial(sim.state.psi, nodal), 1)
    assert np.abs(moved.rho - nodal).max() > 1e-6        # what the old initial state did
    state, status = integrate(sim.stepper, sim.state, 4)
    assert status == "completed" and state.rho.min() > 0.2


def _benchmark():
    """benchmarks/vs_pypde.py, imported with the thread variables it sets kept out of the
    rest of the suite."""
    with mock.patch.dict(os.environ), mock.patch.object(sys, "path",
                                                         [str(ROOT / "benchmarks"), *sys.path]):
        import vs_pypde
    return vs_pypde


def test_too_coarse_a_mesh_has_no_positive_discrete_equilibrium():
    vs_pypde = _benchmark()
    n = 16
    case = vs_pypde.our_case("oscillon", n, 0.5, 5.0, 1.0, None, "sbdf2", 3)
    sim = fg.build(case, mesh=vs_pypde.structured_mesh(n))
    q = np.abs(sim.state.psi) ** 2
    discrete = discrete_equilibrium(q, sim.pde.params, sim.ops, sim.ops.integral(sim.state.rho))
    assert discrete.min() < -1e-3
    np.testing.assert_allclose(sim.state.rho, _nodal(sim), rtol=1e-13)
    assert sim.state.rho.min() > 0
    with pytest.raises(BlowUp, match="rho fell"):
        integrate(sim.stepper, sim.state, 1)


def test_the_discrete_equilibrium_is_factorized_in_a_fill_reducing_order():
    """The zero-flux system has the (symmetric) pattern of K, so minimum degree on
    :math:`A^T + A` fills far less than SuperLU's default COLAMD, whose factor was a large
    part of the peak memory of building a disk at orders 2-4 (772 -> 652 MiB at 1e5 P2
    dofs). On this P2 disk (6,019 dofs) the factor
    holds 0.65x COLAMD's entries (measured; the bound 0.8 fails on the old default, ratio
    1), and the density agrees with COLAMD's to round-off."""
    from scipy.sparse.linalg import splu

    factors = []

    def spy(A, **options):
        lu = splu(A, **options)
        factors.append((A, lu))
        return lu

    case = with_overrides(load_case(ROOT / "cases/oscillon_disk.toml"),
                          container={"radius": 20.0}, mesh={"h": 1.0, "order": 2})
    with mock.patch("fem_granular.initial.splu", spy):
        sim = fg.build(case)
    (A, lu), = factors
    colamd = splu(A, permc_spec="COLAMD")
    assert lu.nnz < 0.8 * colamd.nnz, (lu.nnz, colamd.nnz)
    b = np.zeros(A.shape[0])
    b[np.argmin(np.abs(sim.state.psi))] = 1.0
    np.testing.assert_allclose(lu.solve(b), colamd.solve(b), rtol=1e-9, atol=1e-12)
