r"""The mass matrix of a semi-discrete system, lumped (diagonal) or consistent (sparse).

The stepper solves :math:`(c_0 M - \Delta t L)\,y = M \sum_j a_j y^{n-j} + \dots`, which asks
of :math:`M` four things: its product with a vector, the matrix :math:`cM` to factorize
with :math:`L`, the product :math:`(cM)x` of a matrix-free pencil, and a solve
:math:`M^{-1}x` (the slope :math:`f = M^{-1}(Ly + F)` of the adaptive error estimate). P1
elements use the lumped mass (a vector: each of the four is a pointwise operation, exactly
the arithmetic the stepper always did); elements of order 2 and above use the consistent
mass matrix (row-sum lumping gives P2 vertices zero mass), factorized once, when a solve is
first asked for.

The ψ unknowns are interleaved node pairs :math:`(u_0, v_0, u_1, v_1, \dots)`, whose mass
is :math:`M \otimes I_2`. :class:`PairMass` applies it as :math:`M` on the (N, 2) array of
the pairs instead of storing the 2N×2N matrix: the same products, summed in the same order
(the stored ``kron(M, I2)`` also held an explicit zero beside every entry: 4x the entries
of M), nothing stored beyond M, and its solves share the factor of the nodes' mass.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

__all__ = ["ConsistentMass", "LumpedMass", "Mass", "PairMass"]


class LumpedMass:
    """A diagonal mass :math:`\\mathrm{diag}(m)`."""

    diagonal = True

    def __init__(self, m: np.ndarray) -> None:
        self.m = np.asarray(m, dtype=float)

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        return (self.m * x.T).T           # a vector, or each column of an (N, k) array

    def scaled(self, c: complex) -> sp.spmatrix:
        """The sparse matrix :math:`cM`."""
        return sp.diags(c * self.m)

    def scaled_times(self, c: float, x: np.ndarray) -> np.ndarray:
        """:math:`(cM)x`."""
        return (c * self.m) * x

    def solve(self, x: np.ndarray) -> np.ndarray:
        """:math:`M^{-1}x`."""
        return x / self.m


class ConsistentMass:
    """A sparse symmetric positive definite mass matrix."""

    diagonal = False

    def __init__(self, M: sp.spmatrix) -> None:
        self.M = sp.csr_matrix(M)
        self._lu = None

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        return self.M @ x

    def scaled(self, c: complex) -> sp.spmatrix:
        """The sparse matrix :math:`cM`."""
        return c * self.M

    def scaled_times(self, c: float, x: np.ndarray) -> np.ndarray:
        """:math:`(cM)x`."""
        return c * (self.M @ x)

    def solve(self, x: np.ndarray) -> np.ndarray:
        """:math:`M^{-1}x` (the factors are made on the first call and kept)."""
        if self._lu is None:
            self._lu = splu(sp.csc_matrix(self.M))
        return self._lu.solve(x)


class PairMass:
    r"""The consistent mass :math:`M \otimes I_2` of interleaved node pairs, applied as the
    nodes' mass :math:`M` on their (N, 2) array (module docstring); nothing 2N×2N is
    stored."""

    diagonal = False

    def __init__(self, nodes: ConsistentMass) -> None:
        self.nodes = nodes

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        return (self.nodes @ _pairs(x)).ravel()

    def scaled(self, c: complex) -> sp.spmatrix:
        r"""The sparse 2N×2N matrix :math:`cM \otimes I_2` (made on each call)."""
        return sp.kron(self.nodes.scaled(c), sp.identity(2), format="csr")

    def scaled_times(self, c: float, x: np.ndarray) -> np.ndarray:
        r""":math:`(cM \otimes I_2)x`."""
        return c * (self @ x)

    def solve(self, x: np.ndarray) -> np.ndarray:
        r""":math:`(M \otimes I_2)^{-1}x`, by the nodes' factor on both columns."""
        return self.nodes.solve(_pairs(x)).ravel()


def _pairs(x: np.ndarray) -> np.ndarray:
    """The (N, 2) array of the node pairs of an interleaved 2N vector."""
    return np.reshape(x, (-1, 2))


Mass = LumpedMass | ConsistentMass | PairMass
