r"""Finite-element operators of a triangle mesh (P1, Lagrange P2-P4), assembled once.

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

These are the P1 operators, used with the lumped mass and the nodal (group) treatment of
the nonlinear terms. Elements of order 2-4 (:func:`assemble_lagrange`,
:class:`LagrangeOperators`) keep the consistent mass and evaluate the drift at quadrature
points instead: with :math:`\Phi` (values), :math:`D_x, D_y` (derivatives) the maps from
the dofs to the quadrature points and :math:`w` the quadrature weights, the weak drift is

.. math:: d_i = \int_\Omega \rho\,\nabla q\cdot\nabla\phi_i
          = D_x^T(w\,\rho\,\partial_x q) + D_y^T(w\,\rho\,\partial_y q),

with :math:`\rho` and :math:`\nabla q` of the interpolated fields at the points.
:math:`\sum_i d_i = 0` again to round-off for any inputs, because
:math:`\sum_i \nabla\phi_i = 0` at every point, so the total mass
:math:`\mathbf 1^T M\rho` is conserved as with P1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import reverse_cuthill_mckee
from skfem import Basis, BilinearForm, ElementTriP1, MeshTri, asm
from skfem.helpers import dot, grad

from .lagrange import CurvedMesh, space, sub_triangles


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

    @property
    def order(self) -> int:
        """The element order: 1."""
        return 1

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


@dataclass(frozen=True)
class LagrangeOperators:
    r"""The operators of Lagrange elements of order 2-4 (module docstring).

    Attributes
    ----------
    points : ndarray, shape (N, 2)
        Where the dofs sit (on the curved elements): the nodes of the output.
    triangles : ndarray, shape (E p^2, 3)
        The output triangulation of the dofs (:func:`fem_granular.lagrange.sub_triangles`).
    order : int
        The element order p.
    M, K : csr_matrix
        Consistent mass and stiffness.
    m : ndarray
        :math:`m_i = \int\phi_i`, so that ``m @ f`` is the exact integral of the field.
    Phi, Dx, Dy : csr_matrix, shape (Q, N)
        Values and derivatives of the fields at the Q quadrature points (their transposes,
        :attr:`DxT`, :attr:`DyT`, are not stored).
    w : ndarray, shape (Q,)
        Quadrature weights (with the Jacobians).
    """

    points: np.ndarray
    triangles: np.ndarray
    order: int
    M: sp.csr_matrix
    m: np.ndarray
    K: sp.csr_matrix
    Phi: sp.csr_matrix
    Dx: sp.csr_matrix
    Dy: sp.csr_matrix
    w: np.ndarray

    @property
    def n_nodes(self) -> int:
        return self.points.shape[0]

    @property
    def DxT(self) -> sp.csr_matrix:
        """:math:`D_x^T` as a new CSR matrix (for products with other matrices, in set-up)."""
        return self.Dx.T.tocsr()

    @property
    def DyT(self) -> sp.csr_matrix:
        """:math:`D_y^T` as a new CSR matrix (for products with other matrices, in set-up)."""
        return self.Dy.T.tocsr()

    def drift(self, rho_q: np.ndarray, qx: np.ndarray, qy: np.ndarray) -> np.ndarray:
        r"""The weak drift :math:`d_i = (\rho\nabla q, \nabla\phi_i)` from
        :math:`\rho` and :math:`\nabla q` at the quadrature points.

        The transposes are CSC views of :math:`D_x, D_y` (no copy): their products add
        each point's terms to the dofs in increasing point order, the order of the rows of a
        stored CSR transpose, so the result is the same to the bit, and it was 10-25 %
        faster (7 against 9 ms at 10^5 P2 dofs)."""
        wr = self.w * rho_q
        return self.Dx.T @ (wr * qx) + self.Dy.T @ (wr * qy)

    def integral(self, f: np.ndarray) -> float:
        r""":math:`\int_\Omega f_h` of a field, exactly (``m @ f``)."""
        return float(self.m @ f)

    def l2_norm(self, f: np.ndarray) -> float:
        r""":math:`\|f_h\|_{L^2} = (f^T M f)^{1/2}`."""
        return float(np.sqrt(max(f @ (self.M @ f), 0.0)))


def _at_points(basis: Basis, which) -> sp.csr_matrix:
    """(Q, N) matrix of ``which(phi)`` of every basis function at every quadrature point,
    the points of element e numbered e * nq + k."""
    ne, nq = basis.nelems, basis.X.shape[1]
    rows = np.arange(ne * nq).reshape(ne, nq)
    data, ii, jj = [], [], []
    for i in range(basis.Nbfun):
        data.append(which(basis.basis[i][0]).ravel())
        ii.append(rows.ravel())
        jj.append(np.repeat(basis.element_dofs[i], nq))
    return sp.csr_matrix((np.concatenate(data), (np.concatenate(ii), np.concatenate(jj))),
                         shape=(ne * nq, basis.N))


def assemble_lagrange(mesh: CurvedMesh, order: int) -> LagrangeOperators:
    """Assemble the operators of the Lagrange element of ``order`` (2-4) on ``mesh`` once.

    The dofs are renumbered by reverse Cuthill-McKee of the stiffness graph, as P1 meshes
    are at load: in scikit-fem's numbering (vertices, then edges, then interiors) SuperLU's
    own ordering fills far more, and the two trial factorizations that choose the order
    took 34 s at 5e4 P2 dofs. ``points[k]`` is where dof ``k`` of this numbering sits.
    """
    basis = space(mesh, order)
    K = asm(stiffness_form, basis).tocsr()
    perm = reverse_cuthill_mckee(K, symmetric_mode=True)
    rank = np.empty_like(perm)
    rank[perm] = np.arange(len(perm))

    def renumbered(A: sp.spmatrix) -> sp.csr_matrix:
        return sp.csr_matrix(A)[perm][:, perm]

    M = renumbered(asm(mass_form, basis))
    Phi, Dx, Dy = (_at_points(basis, which)[:, perm]
                   for which in (np.asarray, lambda f: f.grad[0], lambda f: f.grad[1]))
    return LagrangeOperators(
        points=np.ascontiguousarray(basis.doflocs.T[perm]),
        triangles=rank[sub_triangles(basis)],
        order=order,
        M=M,
        m=np.asarray(M.sum(axis=1)).ravel(),
        K=renumbered(K),
        Phi=Phi, Dx=Dx, Dy=Dy,
        w=basis.dx.ravel(),
    )
