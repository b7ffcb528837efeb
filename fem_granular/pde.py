r"""The PDE: the Tsimring-Aranson model, semi-discretised with P1 elements.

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
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .model import ModelParams, psi_linear_blocks
from .operators import Operators


class TsimringAranson:
    """The semi-discrete Tsimring-Aranson model on one mesh.

    Parameters
    ----------
    params
        Model parameters.
    ops
        Assembled P1 operators of the mesh.
    shift
        Implicit shift :math:`s \\ge 0`.
    """

    def __init__(self, params: ModelParams, ops: Operators, shift: float = 1.0) -> None:
        self.params = params
        self.ops = ops
        self.shift = float(shift)
        self.m2 = np.repeat(ops.m, 2)

    @property
    def n_nodes(self) -> int:
        return self.ops.n_nodes

    def linear_psi(self) -> sp.csr_matrix:
        r"""The constant linear operator :math:`L_\psi` (2N x 2N, interleaved): the model's
        blocks (:func:`fem_granular.model.psi_linear_blocks`, the shift as the loss) on the
        lumped mass and the stiffness."""
        B0, B2 = psi_linear_blocks(self.params, loss=self.shift)
        return (sp.kron(sp.diags(self.ops.m), B0) + sp.kron(self.ops.K, B2)).tocsr()

    def linear_rho(self) -> sp.csr_matrix:
        r"""The constant linear operator :math:`-\beta K` of the density."""
        return (-self.params.beta * self.ops.K).tocsr()

    def explicit(self, U: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r"""The explicit terms :math:`(F_\psi, F_\rho)`, already multiplied by the mass."""
        u, v = U[0::2], U[1::2]
        q = u * u + v * v
        g = np.repeat(self.ops.m * (q + rho - self.shift), 2)
        F_rho = -self.params.alpha * self.ops.drift(rho, q) if self.params.alpha else 0.0 * rho
        return -g * U, F_rho
