r"""The residual of the semi-discrete Tsimring-Aranson model and its exact sparse Jacobian.

A steady state of :class:`~fem_granular.pde.TsimringAranson` solves

.. math::

    R_\psi = L_\psi U + F_\psi(U, \rho) = 0, \qquad R_\rho = L_\rho\rho + F_\rho(U, \rho) = 0.

:math:`L_\psi` carries the implicit shift :math:`-s` on the mass and :math:`F_\psi` the
:math:`+s\psi` that cancels it, so the sum does not depend on *s*
(``tests/test_steady.py`` checks it). The Jacobian of the explicit terms is assembled from
the derivatives of their pointwise integrands, per real component (u, v, ρ), and then
interleaved like the unknowns, :math:`U = (u_0, v_0, u_1, v_1, \dots)`:

* P1 (lumped mass, nodal terms): :math:`F_u = -m(q + \rho - s)u` node by node, so
  :math:`\partial F_u/\partial u = -m(q + \rho - s + 2u^2)`,
  :math:`\partial F_u/\partial v = -2muv`, :math:`\partial F_u/\partial\rho = -mu`, and
  likewise for *v*; the drift :math:`d = G^T(W\,Gq)` with :math:`W = |T|\,A\rho` (on both
  gradient components) is bilinear in :math:`\rho` and *q*:
  :math:`\partial d/\partial q = G^T\mathrm{diag}(W)G` (times :math:`\partial q/\partial u
  = 2u`, :math:`\partial q/\partial v = 2v`) and :math:`\partial d/\partial\rho =
  G^T\mathrm{diag}(Gq)\,(|T|A;\ |T|A)`.
* order 2-4: the same nodal products with :math:`M\,\mathrm{diag}(c)` in place of
  :math:`\mathrm{diag}(mc)`, and the drift :math:`d = D_x^T(w\,\Phi\rho\,D_xq) +
  D_y^T(w\,\Phi\rho\,D_yq)` at the quadrature points:
  :math:`\partial d/\partial q = \sum_a D_a^T\mathrm{diag}(w\Phi\rho)D_a` and
  :math:`\partial d/\partial\rho = \sum_a D_a^T\mathrm{diag}(wD_aq)\Phi`, a = x, y.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .operators import LagrangeOperators
from .pde import TsimringAranson

#: The 2x2 position of each component pair (row, column) in an interleaved ψ block.
_UNIT = {(i, j): sp.csr_matrix(([1.0], ([i], [j])), shape=(2, 2))
         for i in range(2) for j in range(2)}


def residual(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray]:
    r"""The steady residual :math:`(R_\psi, R_\rho)`, weak (already times the mass)."""
    F_psi, F_rho = pde.explicit(U, rho)
    return pde.linear_psi() @ U + F_psi, pde.linear_rho() @ rho + F_rho


def jacobian(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray) -> sp.csr_matrix:
    r"""The exact Jacobian of :func:`residual` in the unknowns :math:`(U, \rho)`, 3N x 3N.

    Its ρ rows sum to zero for any state (mass conservation), so it is singular: the
    bordered system of :mod:`fem_granular.steady` closes it with the mass.
    """
    blocks = (_lagrange_blocks if isinstance(pde.ops, LagrangeOperators) else _p1_blocks)(
        pde, U[0::2], U[1::2], rho)
    (uu, uv, ur), (vu, vv, vr), (ru, rv, rr) = blocks
    psi_psi = sum(sp.kron(b, _UNIT[ij]) for ij, b in
                  (((0, 0), uu), ((0, 1), uv), ((1, 0), vu), ((1, 1), vv)))
    psi_rho = sp.kron(ur, np.array([[1.0], [0.0]])) + sp.kron(vr, np.array([[0.0], [1.0]]))
    rho_psi = sp.kron(ru, np.array([[1.0, 0.0]])) + sp.kron(rv, np.array([[0.0, 1.0]]))
    return sp.bmat([[pde.linear_psi() + psi_psi, psi_rho],
                    [rho_psi, pde.linear_rho() + rr]]).tocsr()


def _psi_blocks(weighted, u, v, r, shift: float) -> tuple[tuple, tuple]:
    """The (u, v) rows of the cubic and ρψ terms, from ``weighted(c)``, the matrix of
    :math:`\\int c\\,\\phi_j\\phi_i` of pointwise values ``c`` of the fields ``u, v, r``."""
    g = u * u + v * v + r - shift
    cross = weighted(-2.0 * u * v)
    return ((weighted(-(g + 2.0 * u * u)), cross, weighted(-u)),
            (cross, weighted(-(g + 2.0 * v * v)), weighted(-v)))


def _p1_blocks(pde: TsimringAranson, u, v, rho) -> tuple[tuple, tuple, tuple]:
    """P1: nodal products on the lumped mass, the drift of the element operators."""
    ops, alpha = pde.ops, pde.params.alpha
    rows = _psi_blocks(lambda c: sp.diags(ops.m * c), u, v, rho, pde.shift)
    q = u * u + v * v
    w = ops.area * (ops.A @ rho)
    d_dq = ops.GT @ sp.diags(np.concatenate([w, w])) @ ops.G
    at = sp.diags(ops.area) @ ops.A
    d_drho = ops.GT @ sp.diags(ops.G @ q) @ sp.vstack([at, at])
    drift = (-alpha * (d_dq @ sp.diags(2.0 * u)), -alpha * (d_dq @ sp.diags(2.0 * v)),
             -alpha * d_drho)
    return (*rows, drift)


def _lagrange_blocks(pde: TsimringAranson, u, v, rho) -> tuple[tuple, tuple, tuple]:
    """Order 2-4 (``pde._lagrange_terms``): nodal products on the consistent mass, the
    drift at the quadrature points with the interpolated q."""
    ops, alpha = pde.ops, pde.params.alpha
    rows = _psi_blocks(lambda c: (ops.M @ sp.diags(c)).tocsr(), u, v, rho, pde.shift)
    q = u * u + v * v

    def weighted(c: np.ndarray, left: sp.spmatrix, right: sp.spmatrix) -> sp.csr_matrix:
        return (left @ sp.diags(ops.w * c) @ right).tocsr()

    rq = ops.Phi @ rho
    d_dq = weighted(rq, ops.DxT, ops.Dx) + weighted(rq, ops.DyT, ops.Dy)
    d_drho = weighted(ops.Dx @ q, ops.DxT, ops.Phi) + weighted(ops.Dy @ q, ops.DyT, ops.Phi)
    drift = (-alpha * (d_dq @ sp.diags(2.0 * u)), -alpha * (d_dq @ sp.diags(2.0 * v)),
             -alpha * d_drho)
    return (*rows, drift)
