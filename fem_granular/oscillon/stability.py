r"""Axisymmetric stability of a radial oscillon: the full linearisation and its spectrum.

Stability
---------

Perturbations :math:`(u', v', \rho')` of the full dynamics (the density *not* slaved):

.. math::

    \partial_t \rho' = \alpha\nabla\cdot(\rho'\nabla q_0 + \rho_s\nabla q') + \beta\Delta\rho',
    \qquad q' = 2(u_0u' + v_0v'),

with the linearised :math:`\psi` equations, give :math:`Jx = \lambda Mx` with the r-weighted
mass matrix :math:`M`. The density rows of *J* sum to zero (the weak form with
:math:`\phi = 1`), so :math:`\ell^T J = 0` for :math:`\ell` = total mass: *J* is singular,
with a zero mode that changes the total mass (the tangent of the family of steady states
of different mass). Every eigenvector with :math:`\lambda \ne 0` conserves mass. The zero
mode is removed exactly by a Lagrange multiplier enforcing :math:`\ell^T M x = 0`, which
leaves the other eigenvalues unchanged and makes shift-invert at :math:`\sigma = 0`
possible. In the axisymmetric class :math:`\psi \to -\psi` gives no neutral mode (it is a
discrete symmetry) and translations are not axisymmetric, so no further zero modes.

Besides the oscillon's own eigenvalues, a disk of radius *R* has the far field's discrete
spectrum: :math:`\lambda_\pm(k)` of the flat state and the density's :math:`-\beta k^2` at
:math:`J_0'(kR) = 0`, the latter within :math:`\beta(3.83/R)^2` of zero. Those density modes
couple to the core, so on a stable oscillon the largest eigenvalue is a slow mass
redistribution whose rate tends to zero as :math:`R \to \infty` (``docs/oscillons.md``);
its sign is what decides stability.

Non-axisymmetric perturbations: :mod:`fem_granular.oscillon.modes`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..model import boltzmann_density
from .radial import (
    FAR_FIELD,
    OscillonSolution,
    linear_blocks,
    metric,
    quadrature_fields,
    residual_and_jacobian,
)


def linearisation(sol: OscillonSolution) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    r"""The full linearisation :math:`(J, M)` about ``sol`` for :math:`x = (u', v', \rho')`.

    Rows and columns are blocks of scikit-fem dofs, :math:`u', v', \rho'`. The base density
    :math:`\rho_s = \rho_0 e^{-\eta q_0}` is evaluated exactly at the quadrature points, so
    its flux :math:`\alpha\rho_s q_0' + \beta\rho_s'` vanishes there and the base state is an
    exact steady state of the discretised full dynamics.
    """
    space, p = sol.space, sol.params
    fu, fv = quadrature_fields(space, sol.X)
    u, v, du, dv = np.asarray(fu), np.asarray(fv), fu.grad[0], fv.grad[0]
    q = u**2 + v**2
    rho = boltzmann_density(q, p.eta, sol.rho0)
    W = space.weighted_mass
    Wpsi = sp.bmat([[W(q + rho + 2 * u**2), W(2 * u * v)], [W(2 * u * v), W(q + rho + 2 * v**2)]])
    Jpsi = linear_blocks(space, p) - Wpsi
    # psi rows, rho' column: -rho' psi0
    Jpr = sp.vstack([-W(u), -W(v)])
    # rho rows: -(alpha rho' q0_r + alpha rho_s q'_r + beta rho'_r, phi_r), q' = 2(u0 u' + v0 v')
    dq = 2 * (u * du + v * dv)

    def coupling(f: np.ndarray, df: np.ndarray) -> sp.csr_matrix:
        # -(2 alpha rho_s (f' u' + f u'_r), phi_r)
        return -(space.value_times_test_slope(2 * p.alpha * rho * df)
                 + space.weighted_stiffness(2 * p.alpha * rho * f))

    Jrr = -(space.value_times_test_slope(p.alpha * dq) + p.beta * space.K)
    J = sp.bmat([[Jpsi, Jpr], [sp.hstack([coupling(u, du), coupling(v, dv)]), Jrr]]).tocsr()
    M = sp.block_diag([space.M] * 3).tocsr()
    return J, M


@dataclass(frozen=True)
class Spectrum:
    """Eigenvalues of the linearisation nearest the shifts, largest real part first (the
    mass-changing zero mode excluded)."""

    eigenvalues: np.ndarray

    @property
    def largest(self) -> complex:
        """The eigenvalue of largest real part."""
        return complex(self.eigenvalues[0])


def eigs_near(A: sp.csc_matrix, B: sp.csc_matrix, shifts: tuple[float, ...], k: int
               ) -> np.ndarray:
    r"""Finite eigenvalues of ``A x = lambda B x`` nearest each shift, merged (shift-invert on
    :math:`(A - \sigma B)^{-1}B`, whose eigenvalues are :math:`1/(\lambda - \sigma)`)."""
    found: list[complex] = []
    for sigma in shifts:
        lu = spla.splu((A - sigma * B).tocsc())
        op = spla.LinearOperator(A.shape, matvec=lambda x, lu=lu: lu.solve(B @ x), dtype=float)
        for nu in spla.eigs(op, k=k, which="LM", tol=1e-12, maxiter=20000,
                            return_eigenvectors=False):
            if abs(nu) < 1e-12:  # an infinite eigenvalue (singular B)
                continue
            lam = sigma + 1 / nu
            if all(abs(lam - f) > 1e-7 * max(1.0, abs(lam)) for f in found):
                found.append(lam)
    return np.array(found)


def stability(sol: OscillonSolution, k: int = 8,
              shifts: tuple[float, ...] = (0.0, 0.3)) -> Spectrum:
    r"""Eigenvalues of :math:`Jx = \lambda Mx` near each shift, for axisymmetric perturbations.

    The mass-changing zero mode is removed with a Lagrange multiplier :math:`\nu`:

    .. math:: \begin{pmatrix} J & M e_\rho \\ (M e_\rho)^T & 0 \end{pmatrix}
              \begin{pmatrix} x \\ \nu \end{pmatrix} = \lambda
              \begin{pmatrix} M & 0 \\ 0 & 0 \end{pmatrix}
              \begin{pmatrix} x \\ \nu \end{pmatrix},

    :math:`e_\rho` being :math:`\rho' = 1`, so the last row is :math:`\int r\rho'\,dr = 0`.
    The density rows of *J* sum to zero, :math:`e_\rho^T J = 0`, so the first rows give
    :math:`\nu\, e_\rho^T M e_\rho = \lambda\, e_\rho^T M x = 0` on every finite eigenpair:
    :math:`\nu = 0`, the eigenpairs are those of *J* with :math:`\lambda \ne 0`, and the
    bordered matrix is regular at :math:`\sigma = 0`. ARPACK runs on
    :math:`(A - \sigma B)^{-1}B` (``scipy.sparse.linalg.eigs``, shift-invert), the two
    infinite eigenvalues mapping to 0; ``k`` eigenvalues nearest each shift are merged.
    """
    J, M = linearisation(sol)
    n = sol.space.n
    e = np.zeros(3 * n)
    e[2 * n:] = 1.0
    c = (M @ e)[:, None]
    A = sp.bmat([[J, sp.csr_matrix(c)], [sp.csr_matrix(c.T), None]]).tocsc()
    B = sp.block_diag([M, sp.csr_matrix((1, 1))]).tocsc()
    lam = eigs_near(A, B, shifts, k)
    return Spectrum(lam[np.argsort(-lam.real)])


def slaved_stability(sol: OscillonSolution, k: int = 8,
                     shifts: tuple[float, ...] = (0.0, 0.3)) -> complex:
    r"""Largest eigenvalue of :math:`J_s x = \lambda M x`, :math:`J_s` the Jacobian of the
    far-field steady problem (density slaved at fixed :math:`\rho_0`)."""
    _, J = residual_and_jacobian(sol.space, sol.params, sol.X[:2 * sol.space.n], FAR_FIELD)
    lam = eigs_near(J.tocsc(), metric(sol.space, FAR_FIELD).tocsc(), shifts, k)
    return complex(lam[np.argmax(lam.real)])
