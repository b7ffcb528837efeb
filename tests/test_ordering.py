"""The nested-dissection order: a permutation, with less LU fill than SuperLU's own order."""

import numpy as np
import pytest
import scipy.sparse as sp
from conftest import make_case

from fem_granular.ordering import fill_reducing_order, nested_dissection
from fem_granular.simulation import build
from fem_granular.stepper import factorize


@pytest.fixture(scope="module")
def disk():
    case = make_case({"shape": "disk", "radius": 30.0}, 0.45, dt=0.5, t_end=1.0,
                     initial={"psi": "flat"})
    return build(case)


def test_it_is_a_permutation_of_every_node(disk):
    ops = disk.ops
    perm = nested_dissection(ops.points, ops.K)
    assert np.array_equal(np.sort(perm), np.arange(ops.n_nodes))


@pytest.mark.parametrize("n", [1, 5, 64, 65, 300])
def test_small_and_degenerate_point_sets(n):
    # points on one line, all on the same x: the split goes by rank, never empty
    pts = np.column_stack([np.zeros(n), np.arange(n, dtype=float)])
    chain = sp.diags([np.ones(n - 1), np.ones(n - 1)], [-1, 1], shape=(n, n))
    perm = nested_dissection(pts, chain, leaf=4)
    assert np.array_equal(np.sort(perm), np.arange(n))


def test_it_fills_less_than_superlu_and_solves_the_same(disk):
    """Measured on this 12k-node disk: about 8 % fewer entries in the psi factors; the test
    asks only for fewer. The solutions agree to round-off (1e-13 relative allows ~500 eps)."""
    st, pde = disk.stepper, disk.pde
    A = sp.diags(1.5 * pde.mass_psi.m) - st.dt * st.pde.linear_psi()
    ours = factorize(A, st._perm2)
    theirs = factorize(A)
    assert ours.nnz < theirs.nnz
    b = np.random.default_rng(0).standard_normal(A.shape[0])
    x, y = ours.solve(b), theirs.solve(b)
    assert np.abs(x - y).max() < 1e-13 * np.abs(y).max()
    assert np.abs(A @ x - b).max() < 1e-13 * np.abs(b).max()


def _grid(n: int):
    """Points and 5-point Laplacian of an n x n grid (the structured benchmark's pattern)."""
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    lap = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n))
    K = sp.kron(sp.eye(n), lap) + sp.kron(lap, sp.eye(n))
    return np.column_stack([x.ravel(), y.ravel()]), sp.csr_matrix(K)


@pytest.mark.parametrize("where", ["disk", "grid"])
def test_the_chosen_order_is_the_one_that_fills_less(where, disk):
    """Nested dissection wins on the unstructured disk, SuperLU's order on a small grid
    (measured: 0.66 M against 1.14 M entries at 129^2); either way the choice is the better."""
    if where == "disk":
        points, K, m = disk.ops.points, disk.ops.K, disk.ops.m
    else:
        points, K = _grid(65)
        m = np.ones(len(points))
    trial = sp.diags(m) + K
    chosen = fill_reducing_order(points, trial, factorize)
    nd = factorize(trial, nested_dissection(points, K)).nnz
    mmd = factorize(trial).nnz
    assert (chosen is not None) == (nd < mmd)
    assert (chosen is not None) == (where == "disk")
