r"""The stepper: IMEX multistep schemes (SBDF1, SBDF2) with factorizations made once per dt.

For :math:`m\dot y = L y + F(y)` the semi-implicit backward differentiation schemes are

.. math::

    \text{SBDF1:}\quad (m - \Delta t L)\, y^{n+1} &= m y^n + \Delta t F^n \\
    \text{SBDF2:}\quad (\tfrac32 m - \Delta t L)\, y^{n+1} &=
        m(2 y^n - \tfrac12 y^{n-1}) + \Delta t (2F^n - F^{n-1})

applied to :math:`\psi` (the real 2N block) and to :math:`\rho` (an N block) side by side,
both with explicit terms from level *n*. SBDF2 takes its first step with SBDF1, whose local
error :math:`O(\Delta t^2)` keeps the global order 2. The matrices are factorized once
(SuperLU, ``MMD_AT_PLUS_A`` ordering, which pays off only on a node numbering with a small
bandwidth: meshes are reverse-Cuthill-McKee renumbered when loaded). A time step is then
two triangular solves and a handful of sparse products: no assembly, no factorization.

Mass: with :math:`\mathbf 1^T K = 0` and :math:`\mathbf 1^T F_\rho = 0` every step keeps
:math:`\sum_i m_i\rho_i` fixed up to the round-off of the solve.
"""

from __future__ import annotations

import scipy.sparse as sp
from scipy.sparse.linalg import splu

from .pde import TsimringAranson
from .state import Level, State

#: Order -> (c0, weights of y^n, y^{n-1}, weights of F^n, F^{n-1}).
SCHEMES = {
    1: (1.0, (1.0, 0.0), (1.0, 0.0)),
    2: (1.5, (2.0, -0.5), (2.0, -1.0)),
}
SCHEME_ORDER = {"sbdf1": 1, "sbdf2": 2}


def factorize(A: sp.spmatrix):
    """Sparse LU of ``A`` with the ordering measured fastest on RCM-numbered meshes."""
    return splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A")


class IMEXStepper:
    """SBDF1 or SBDF2 for the Tsimring-Aranson model at a fixed step ``dt``.

    Parameters
    ----------
    pde
        The semi-discrete model.
    scheme
        ``"sbdf1"`` or ``"sbdf2"``.
    dt
        Time step.
    """

    def __init__(self, pde: TsimringAranson, scheme: str, dt: float) -> None:
        self.pde = pde
        self.order = SCHEME_ORDER[scheme]
        self.dt = float(dt)
        self._L_psi = pde.linear_psi()
        self._L_rho = pde.linear_rho()
        self._lu: dict[float, tuple] = {}

    def _factors(self, c0: float) -> tuple:
        if c0 not in self._lu:
            m, dt = self.pde.ops.m, self.dt
            self._lu[c0] = (
                factorize(sp.diags(c0 * self.pde.m2) - dt * self._L_psi),
                factorize(sp.diags(c0 * m) - dt * self._L_rho),
            )
        return self._lu[c0]

    def prepare(self) -> None:
        """Factorize up front (otherwise done on the first step that needs it)."""
        self._factors(SCHEMES[self.order][0])

    def step(self, state: State) -> State:
        """Advance ``state`` by one step ``dt`` and return the new state."""
        pde, dt = self.pde, self.dt
        F_psi, F_rho = pde.explicit(state.U, state.rho)
        order = 1 if state.prev is None else self.order
        c0, (a0, a1), (b0, b1) = SCHEMES[order]
        rhs_psi = pde.m2 * (a0 * state.U) + dt * (b0 * F_psi)
        rhs_rho = pde.ops.m * (a0 * state.rho) + dt * (b0 * F_rho)
        if order == 2:
            p = state.prev
            rhs_psi += pde.m2 * (a1 * p.U) + dt * (b1 * p.F_psi)
            rhs_rho += pde.ops.m * (a1 * p.rho) + dt * (b1 * p.F_rho)
        lu_psi, lu_rho = self._factors(c0)
        prev = Level(state.U, state.rho, F_psi, F_rho) if self.order == 2 else None
        return State(
            t=(state.step + 1) * dt,  # not a running sum: saved times stay k * save_every
            step=state.step + 1,
            U=lu_psi.solve(rhs_psi),
            rho=lu_rho.solve(rhs_rho),
            prev=prev,
        )

    def release_startup(self) -> None:
        """Drop the SBDF1 start-up factors of an SBDF2 stepper once they are no longer needed."""
        if self.order == 2:
            self._lu.pop(SCHEMES[1][0], None)
