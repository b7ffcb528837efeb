r"""What the stepper holds at orders 2-4, and that holding less changed no arithmetic.

- The ψ mass :math:`M \otimes I_2` applied to the (N, 2) array of the node pairs
  (:class:`~fem_granular.mass.PairMass`) gives the stored ``kron(M, I2)``'s products to
  the bit (the same sums in the same order) and its matrix to the bit; its solve agrees
  to round-off (another factor: 1e-12 relative allows its condition number, ~1e2 here).
- :math:`L_\psi` matrix-free (:meth:`~fem_granular.pde.TsimringAranson.linear_psi_times`)
  agrees with the assembled one to round-off (the sums run in another order: 1e-14 of the
  largest term).
- A step assembles nothing 2N×2N: neither the SBDF2 start-up (which formed a 2N×2N matrix
  for its refinement) nor an adaptive step at another ratio, nor the error estimate; and
  the stepper, the PDE and the operators hold no 2N×2N matrix nor a stored transpose.
- The drift through CSC views of :math:`D_x, D_y` equals the stored CSR transposes' to
  the bit.
- Orders 2-4 take SuperLU's own order without a trial (nested dissection filled 1.2-2.4x
  more there, docs/performance.md).
"""

import numpy as np
import pytest
import scipy.sparse as sp

import fem_granular as fg
from fem_granular.ordering import fill_reducing_order


def _case(order: int, **time) -> dict:
    return {"model": {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78,
                      "mu": 0.527},
            "container": {"shape": "rectangle", "lx": 12.0, "ly": 10.0},
            "mesh": {"h": 2.0, "order": order},
            "initial": {"psi": "noise", "amplitude": 0.3, "seed": 3},
            "time": {"scheme": "sbdf2", "dt": 0.25, "t_end": 2.0, **time},
            "output": {"folder": "unused", "save_every": 1.0}}


@pytest.fixture(scope="module")
def p2():
    return fg.build(_case(2))


def test_pair_mass_is_kron_m_i2_to_the_bit(p2):
    pde = p2.pde
    M2 = sp.csr_matrix(sp.kron(pde.ops.M, sp.identity(2)))     # what was stored before
    U = p2.state.U
    assert np.array_equal(pde.mass_psi @ U, M2 @ U)
    assert np.array_equal(pde.mass_psi.scaled_times(1.5, U), 1.5 * (M2 @ U))
    assert (pde.mass_psi.scaled(1.5) != 1.5 * M2).nnz == 0
    x = pde.mass_psi.solve(U)
    assert np.abs(M2 @ x - U).max() <= 1e-12 * np.abs(U).max()


@pytest.mark.parametrize("order", [1, 2])
def test_linear_psi_matrix_free_is_the_assembled_one(order, p2):
    pde = p2.pde if order == 2 else fg.build(_case(1)).pde
    U = np.random.default_rng(1).standard_normal(2 * pde.n_nodes)
    L = pde.linear_psi()
    scale = abs(L).max() * np.abs(U).max()
    assert np.abs(pde.linear_psi_times(U) - L @ U).max() <= 1e-14 * scale


def test_steps_assemble_nothing_2n(monkeypatch):
    sim = fg.build(_case(2, tol=1e-3))
    pde, stepper = sim.pde, sim.stepper

    def refuse(*_):
        raise AssertionError("a step assembled a 2N x 2N matrix")

    monkeypatch.setattr(pde.mass_psi, "scaled", refuse)
    monkeypatch.setattr(pde, "linear_psi", refuse)
    state = stepper.step(sim.state)                       # SBDF2's start-up (refinement)
    state = stepper.step(state)                            # an SBDF2 step
    new = stepper.step(state, 0.5)                         # ratio 2: the refined pencil
    assert stepper.error_estimate(state, new, 0.5) is not None     # the rate, M^-1 L U
    assert stepper.factorizations == 2                     # dt 0.25 and 0.5, nothing else
    n2 = 2 * pde.n_nodes
    held = [*vars(stepper).values(), *vars(pde).values(), *vars(pde.mass_psi).values(),
            *(getattr(pde.ops, f) for f in pde.ops.__dataclass_fields__)]
    assert not [x for x in held if sp.issparse(x) and n2 in x.shape]
    assert not [x for x in held if sp.issparse(x) and x.shape[0] == pde.n_nodes
                and x.shape[1] == pde.ops.w.size]         # no stored D^T


def test_drift_views_are_the_stored_transposes_to_the_bit(p2):
    ops = p2.ops
    rng = np.random.default_rng(2)
    rho_q, qx, qy = (rng.standard_normal(ops.w.size) for _ in range(3))
    wr = ops.w * rho_q
    stored = ops.Dx.T.tocsr() @ (wr * qx) + ops.Dy.T.tocsr() @ (wr * qy)
    assert np.array_equal(ops.drift(rho_q, qx, qy), stored)


def test_higher_orders_take_superlu_order_without_a_trial(p2):
    def no_trial(*_):
        raise AssertionError("a trial factorization")

    ops = p2.ops
    assert fill_reducing_order(ops.points, ops.M + ops.K, no_trial, ops.order) is None
    assert p2.stepper.solver["ordering"] == "MMD_AT_PLUS_A"
