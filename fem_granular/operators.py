r"""Finite-element operators on a P1 triangle mesh, assembled once with scikit-fem.

Everything the time loop needs is a sparse matrix or a vector built here:

* ``M`` the consistent mass matrix :math:`M_{ij} = (\phi_j, \phi_i)`, and ``m`` the lumped
  (row-sum) mass, :math:`m_i = \sum_j M_{ij}`, which for P1 is a third of the area of the
  triangles around node *i*;
* ``K`` the stiffness matrix :math:`K_{ij} = (\nabla\phi_j, \nabla\phi_i)`;
* the element operators for the drift term: ``G`` (2E x N) maps nodal values to the
  constant gradient on each triangle (x components of all triangles, then y), ``A`` maps
  nodal values to the triangle mean, and ``area`` holds the triangle areas. With them the
  weak drift

  .. math:: d_i(\rho, q) = \int_\Omega \rho\, \nabla q \cdot \nabla\phi_i
            = \sum_T |T|\, \bar\rho_T\, \nabla q_T \cdot \nabla\phi_i|_T

  is ``G.T @ (w * (G @ q))`` with ``w = area * (A @ rho)`` on both components: exact for P1
  :math:`\rho` and
  :math:`q`, and :math:`\sum_i d_i = 0` for any inputs because :math:`\sum_i \phi_i = 1`,
  which is what conserves mass to round-off.

Only P1 is offered: the lumped mass and the nodal (group) treatment of the nonlinear
terms both rely on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from skfem import Basis, BilinearForm, ElementTriP1, MeshTri, asm
from skfem.helpers import dot, grad


@BilinearForm
def mass_form(u, v, _):
    r""":math:`(u, v)`."""
    return u * v


@BilinearForm
def stiffness_form(u, v, _):
    r""":math:`(\nabla u, \nabla v)`."""
    return dot(grad(u), grad(v))


@dataclass(frozen=True)
class Operators:
    """The assembled P1 operators of one mesh (module docstring for the meaning of each)."""

    points: np.ndarray
    triangles: np.ndarray
    M: sp.csr_matrix
    m: np.ndarray
    K: sp.csr_matrix
    G: sp.csr_matrix
    GT: sp.csr_matrix
    A: sp.csr_matrix
    area: np.ndarray

    @property
    def n_nodes(self) -> int:
        return self.points.shape[0]

    def drift(self, rho: np.ndarray, q: np.ndarray) -> np.ndarray:
        r"""Weak drift vector :math:`d_i = (\rho\nabla q, \nabla\phi_i)` (exact for P1 data)."""
        w = self.area * (self.A @ rho)
        return self.GT @ (np.concatenate([w, w]) * (self.G @ q))

    def integral(self, f: np.ndarray) -> float:
        r""":math:`\int_\Omega f` of a nodal field with the lumped mass, :math:`\sum_i m_i f_i`."""
        return float(self.m @ f)

    def l2_norm(self, f: np.ndarray) -> float:
        r"""Lumped :math:`L^2` norm :math:`(\sum_i m_i f_i^2)^{1/2}`."""
        return float(np.sqrt(self.m @ (f * f)))


def skfem_mesh(points: np.ndarray, triangles: np.ndarray) -> MeshTri:
    """A scikit-fem :class:`MeshTri` from (N, 2) points and (E, 3) counterclockwise triangles."""
    return MeshTri(np.ascontiguousarray(points.T, dtype=float),
                   np.ascontiguousarray(triangles.T, dtype=np.int64))


def assemble(points: np.ndarray, triangles: np.ndarray) -> Operators:
    """Assemble all operators of a P1 mesh once.

    Parameters
    ----------
    points
        (N, 2) node coordinates, ideally already renumbered for a small bandwidth.
    triangles
        (E, 3) node indices, counterclockwise.
    """
    basis = Basis(skfem_mesh(points, triangles), ElementTriP1(), intorder=2)
    M = asm(mass_form, basis).tocsr()
    K = asm(stiffness_form, basis).tocsr()
    n, ne = points.shape[0], triangles.shape[0]
    # P1 gradients are constant on a triangle: read them at the first quadrature point.
    rows = np.repeat(np.arange(ne), 3)
    cols = basis.element_dofs.T.ravel()
    gx = np.stack([basis.basis[i][0].grad[0][:, 0] for i in range(3)], axis=1).ravel()
    gy = np.stack([basis.basis[i][0].grad[1][:, 0] for i in range(3)], axis=1).ravel()
    G = sp.csr_matrix(
        (np.concatenate([gx, gy]), (np.concatenate([rows, rows + ne]), np.tile(cols, 2))),
        shape=(2 * ne, n),
    )
    A = sp.csr_matrix((np.full(3 * ne, 1.0 / 3.0), (rows, cols)), shape=(ne, n))
    return Operators(
        points=points,
        triangles=triangles,
        M=M,
        m=np.asarray(M.sum(axis=1)).ravel(),
        K=K,
        G=G,
        GT=G.T.tocsr(),
        A=A,
        area=basis.dx.sum(axis=1),
    )
