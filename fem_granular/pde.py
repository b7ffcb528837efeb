r"""The PDE: the Tsimring-Aranson model, semi-discretised with Lagrange elements.

With :math:`\psi = u + iv` and :math:`q = |\psi|^2 = u^2 + v^2` the model is

.. math::

    \partial_t u &= (\gamma - 1) u - \omega v + \nabla^2 u - b\nabla^2 v - (q + \rho) u \\
    \partial_t v &= \omega u - (\gamma + 1) v + b\nabla^2 u + \nabla^2 v - (q + \rho) v \\
    \partial_t \rho &= \alpha\nabla\cdot(\rho\nabla q) + \beta\nabla^2\rho

with no-flux walls, which are the natural boundary conditions of the weak forms (nothing is
imposed on the boundary). The semi-discrete system, with lumped mass :math:`m` and
stiffness :math:`K`, is split into a constant linear part and an explicit remainder,

.. math::

    m\,\dot U = L_\psi U + F_\psi(U, \rho), \qquad m\,\dot\rho = -\beta K\rho + F_\rho(U, \rho),

where :math:`U = (u_0, v_0, u_1, v_1, \dots)` interleaves the two real parts node by node and

.. math::

    L_\psi &= \mathrm{diag}(m) \otimes \begin{pmatrix}\gamma - 1 - s & -\omega\\
              \omega & -\gamma - 1 - s\end{pmatrix}
            + K \otimes \begin{pmatrix}-1 & b\\ -b & -1\end{pmatrix},\\
    F_\psi &= -m\,(q + \rho - s)\,\psi, \qquad
    F_\rho = -\alpha\, d(\rho, q), \quad d_i = (\rho\nabla q, \nabla\phi_i).

The shift :math:`s` moves :math:`-s\psi` to the implicit side; it changes nothing in the
exact equations but widens the stable step of the IMEX schemes (``docs/numerics.md``).
The drive :math:`\gamma\bar\psi` stays implicit: it is linear in :math:`(u, v)`, only not
complex-linear, which is why the unknowns are real pairs. The model, its walls and its
theory: ``docs/model.md``.

That is the P1 form. With elements of order 2-4 (:class:`~fem_granular.operators.LagrangeOperators`)
the lumped :math:`m` becomes the consistent mass matrix :math:`M` in the same places
(:mod:`fem_granular.mass`); the cubic and coupling terms keep the nodal products,
:math:`F_\psi = -M[(q + \rho - s)\psi]`, and the drift is evaluated at the quadrature
points in its weak divergence form (:mod:`fem_granular.operators`), so the mass is
conserved to round-off at every order. On the Fig. 2 oscillon (P3 on a square of side 40,
:math:`|\psi(0)|` at t = 20 against P4 at h = 1) the nodal products were as accurate as
exact products at the quadrature points (errors 3.8e-4, 1.4e-5, 1.1e-6 against 3.6e-4,
1.6e-5, 1.3e-6 at h = 4, 2, 1) and cost a third as much.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .mass import ConsistentMass, LumpedMass, PairMass
from .model import ModelParams, psi_linear_blocks
from .operators import LagrangeOperators, Operators

#: ``|psi|`` beyond this is a blow-up: saturated states have ``|psi|^2`` of order gamma - 1.
PSI_MAX = 1e2
#: rho below -RHO_NEGATIVE_TOL * max(mu, 1) is a failure of the explicit drift, not round-off.
RHO_NEGATIVE_TOL = 1e-8


class TsimringAranson:
    """The semi-discrete Tsimring-Aranson model on one mesh.

    Parameters
    ----------
    params
        Model parameters.
    ops
        Assembled operators of the mesh: P1 (lumped mass, nodal nonlinear terms) or of
        order 2-4 (consistent mass, quadrature).
    shift
        Implicit shift :math:`s \\ge 0`.

    Attributes
    ----------
    mass_psi, mass_rho
        The mass of the interleaved ψ unknowns (2N) and of ρ (N).
    """

    def __init__(self, params: ModelParams, ops: Operators | LagrangeOperators,
                 shift: float = 1.0) -> None:
        self.params = params
        self.ops = ops
        self.shift = float(shift)
        if isinstance(ops, LagrangeOperators):
            self.mass_rho = ConsistentMass(ops.M)
            self.mass_psi = PairMass(self.mass_rho)
            self._terms = self._lagrange_terms
        else:
            self.mass_rho = LumpedMass(ops.m)
            self.mass_psi = LumpedMass(np.repeat(ops.m, 2))
            self._terms = self._nodal_terms

    @property
    def n_nodes(self) -> int:
        return self.ops.n_nodes

    def linear_psi(self) -> sp.csr_matrix:
        r"""The constant linear operator :math:`L_\psi` (2N x 2N, interleaved): the model's
        blocks (:func:`fem_granular.model.psi_linear_blocks`, the shift as the loss) on the
        lumped mass and the stiffness."""
        B0, B2 = self.psi_blocks()
        return (sp.kron(self.mass_rho.scaled(1.0), B0) + sp.kron(self.ops.K, B2)).tocsr()

    def linear_psi_times(self, U: np.ndarray) -> np.ndarray:
        r""":math:`L_\psi U` without the 2N×2N matrix: :math:`L_\psi = M \otimes B_0 + K
        \otimes B_2` acts on the (N, 2) array X of the node pairs as
        :math:`M X B_0^T + K X B_2^T`, two passes over the N×N matrices instead of one
        over the stored 2N×2N one of 4x their entries each (the same sums to round-off)."""
        B0, B2 = self.psi_blocks()
        X = np.reshape(U, (-1, 2))
        return ((self.mass_rho @ X) @ B0.T + (self.ops.K @ X) @ B2.T).ravel()

    def check(self, U: np.ndarray, rho: np.ndarray) -> str | None:
        """Why the fields are not an acceptable state (not finite, :math:`|\\psi|` beyond
        :data:`PSI_MAX`, :math:`\\rho` below :math:`-` :data:`RHO_NEGATIVE_TOL`
        :math:`\\max(\\mu, 1)`), or ``None`` if they are."""
        big = float(np.max(np.abs(U)))
        low = float(np.min(rho))
        if not (np.isfinite(big) and np.isfinite(low)):
            return "the fields are no longer finite (NaN or Inf)"
        if big > PSI_MAX:
            return f"|psi| reached {big:.3g}, beyond the bound {PSI_MAX:g}"
        if low < -RHO_NEGATIVE_TOL * max(self.params.mu, 1.0):
            return f"rho fell to {low:.3g} < 0 (the explicit drift overshoots)"
        return None

    @property
    def rho_scale(self) -> float:
        """The size against which errors of :math:`\\rho` are measured: :math:`\\mu`."""
        return max(self.params.mu, 1e-300)

    def psi_blocks(self) -> tuple[np.ndarray, np.ndarray]:
        r"""The 2x2 blocks :math:`(B_0, B_2)` of :math:`L_\psi` on the mass and the
        stiffness (:func:`fem_granular.model.psi_linear_blocks`, the shift as the loss)."""
        return psi_linear_blocks(self.params, loss=self.shift)

    def linear_rho(self) -> sp.csr_matrix:
        r"""The constant linear operator :math:`-\beta K` of the density."""
        return (-self.params.beta * self.ops.K).tocsr()

    def explicit(self, U: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""The explicit terms :math:`(F_\psi, F_\rho)`, already multiplied by the mass."""
        return self._terms(U, rho)

    def _nodal_terms(self, U: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """P1: nodal products on the lumped mass."""
        u, v = U[0::2], U[1::2]
        q = u * u + v * v
        g = np.repeat(self.ops.m * (q + rho - self.shift), 2)
        F_rho = -self.params.alpha * self.ops.drift(rho, q) if self.params.alpha else 0.0 * rho
        return -g * U, F_rho

    def _lagrange_terms(self, U: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""Order 2-4: the cubic and coupling terms on the interpolated products,
        :math:`F_\psi = -M\,[(q + \rho - s)\,\psi]` with the nodal product (the "group"
        form of P1, here with the consistent mass), and the drift in its weak divergence
        form at the quadrature points with :math:`\rho` and the interpolated :math:`q`."""
        ops = self.ops
        u, v = U[0::2], U[1::2]
        q = u * u + v * v
        F_psi = -(self.mass_psi @ (np.repeat(q + rho - self.shift, 2) * U))
        if not self.params.alpha:
            return F_psi, 0.0 * rho
        return F_psi, -self.params.alpha * ops.drift(ops.Phi @ rho, ops.Dx @ q, ops.Dy @ q)
