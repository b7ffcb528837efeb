r"""The stepper: IMEX multistep schemes (SBDF1, SBDF2) with factorizations made once per dt.

For :math:`m\dot y = L y + F(y)` the semi-implicit backward differentiation schemes are

.. math::

    \text{SBDF1:}\quad (m - \Delta t L)\, y^{n+1} &= m y^n + \Delta t F^n \\
    \text{SBDF2:}\quad (c_0 m - \Delta t L)\, y^{n+1} &=
        m\big((1 + \omega) y^n - \tfrac{\omega^2}{1 + \omega} y^{n-1}\big)
        + \Delta t \big((1 + \omega) F^n - \omega F^{n-1}\big),
    \quad c_0 = \frac{1 + 2\omega}{1 + \omega}

with the step ratio :math:`\omega = \Delta t_n/\Delta t_{n-1}` (at a fixed step
:math:`\omega = 1`: :math:`\tfrac32, 2, -\tfrac12, 2, -1`). Variable-step BDF2 is
zero-stable for :math:`\omega < 1 + \sqrt 2`; the adaptive controller only halves or
doubles.

applied to :math:`\psi` (the real 2N block) and to :math:`\rho` (an N block) side by side,
both with explicit terms from level *n*. SBDF2 takes its first step with SBDF1, whose local
error :math:`O(\Delta t^2)` keeps the global order 2. That one SBDF1 system
:math:`A_1 = m - \Delta t L` is not factorized: it is solved by iterative refinement
preconditioned with the SBDF2 factors of :math:`A_2 = A_1 + \tfrac12 m`, which contracts by
:math:`|\tfrac12/(\tfrac32 - \Delta t\lambda)| \le \tfrac12` per iteration where
:math:`\Delta t\,\mathrm{Re}\,\lambda \le \tfrac12` (guaranteed by the dt check), and is
run to round-off. A second factorization would double the peak memory. The matrices are
factorized once (SuperLU, in the nested-dissection order of :mod:`fem_granular.ordering`
where that fills in less than SuperLU's own ``MMD_AT_PLUS_A``).
A time step is then two triangular solves and a handful of sparse products: no assembly,
no factorization. The ψ and ρ systems are independent within a step, and SuperLU releases
the GIL, so with :func:`solver_threads` = 2 the ρ factorization and solve run on a second
thread beside the ψ ones (opt-in: ``FEM_GRANULAR_THREADS=2``).

Mass: with :math:`\mathbf 1^T K = 0` and :math:`\mathbf 1^T F_\rho = 0` every step keeps
:math:`\sum_i m_i\rho_i` fixed up to the round-off of the solve.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from .errors import InputError
from .ordering import fill_reducing_order
from .pde import TsimringAranson
from .state import Level, State

SCHEME_ORDER = {"sbdf1": 1, "sbdf2": 2}
#: Factorizations kept at once: the adaptive ladder visits a few (c0, dt) pairs.
CACHE = 6
#: Iterations of the preconditioned start-up solve (it contracts by 1/2 or faster).
STARTUP_ITERATIONS = 80


#: Environment variable: threads for the two solves (1 or 2; default 1).
THREADS_ENV = "FEM_GRANULAR_THREADS"


def solver_threads() -> int:
    """Threads a stepper uses for its ψ and ρ solves: ``$FEM_GRANULAR_THREADS`` (1 or 2),
    default 1. Two save 8 % of a step and 14 % of the factorization at 10^5 nodes on an
    idle 2-core machine, but cost 10-50 % when the other core is busy (another run, a
    study's other worker), so they are opt-in."""
    value = os.environ.get(THREADS_ENV)
    if value is None:
        return 1
    if value not in ("1", "2"):
        raise InputError(f"${THREADS_ENV} must be 1 or 2, not {value!r}")
    return int(value)


def coefficients(order: int, omega: float = 1.0) -> tuple[float, float, float, float, float]:
    """``(c0, a0, a1, b0, b1)``: weights of y^{n+1}; y^n, y^{n-1}; F^n, F^{n-1}."""
    if order == 1:
        return 1.0, 1.0, 0.0, 1.0, 0.0
    return (1 + 2 * omega) / (1 + omega), 1 + omega, -omega**2 / (1 + omega), 1 + omega, -omega


def factorize(A: sp.spmatrix, perm: np.ndarray | None = None):
    """Sparse LU of ``A``: in the order ``perm`` if given, else SuperLU's ``MMD_AT_PLUS_A``
    (the best of its own orderings on RCM-numbered meshes)."""
    if perm is None:
        return splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A")
    return PermutedLU(A, perm)


class PermutedLU:
    """LU of :math:`P A P^T` for a given order, with ``solve`` in the original numbering."""

    def __init__(self, A: sp.spmatrix, perm: np.ndarray) -> None:
        self.perm = perm
        A = sp.csr_matrix(A)
        self.lu = splu(sp.csc_matrix(A[perm][:, perm]), permc_spec="NATURAL")
        self.nnz = self.lu.nnz

    def solve(self, b: np.ndarray) -> np.ndarray:
        x = np.empty_like(b)
        x[self.perm] = self.lu.solve(b[self.perm])
        return x


class IMEXStepper:
    """SBDF1 or SBDF2 for the Tsimring-Aranson model, at a base step ``dt`` or any other.

    Parameters
    ----------
    pde
        The semi-discrete model.
    scheme
        ``"sbdf1"`` or ``"sbdf2"``.
    dt
        The (base) time step.

    Attributes
    ----------
    factorizations
        How many pairs of LU factorizations have been made (each new (c0, dt) costs one).
    """

    def __init__(self, pde: TsimringAranson, scheme: str, dt: float) -> None:
        self.pde = pde
        self.order = SCHEME_ORDER[scheme]
        self.dt = float(dt)
        self._L_psi = pde.linear_psi()
        self._L_rho = pde.linear_rho()
        self._lu: dict[tuple[float, float], tuple] = {}
        self.factorizations = 0
        ops = pde.ops
        self._perm = fill_reducing_order(ops.points, ops.K, ops.m, factorize)
        # the psi unknowns are node pairs: keep each pair together, in the node order
        self._perm2 = (None if self._perm is None else
                       np.column_stack([2 * self._perm, 2 * self._perm + 1]).ravel())
        self._pool = ThreadPoolExecutor(1) if solver_threads() > 1 else None

    def _both(self, f_psi, args_psi: tuple, f_rho, args_rho: tuple) -> tuple:
        """``f_psi(*args_psi), f_rho(*args_rho)``, the second on the helper thread if any."""
        if self._pool is None:
            return f_psi(*args_psi), f_rho(*args_rho)
        pending = self._pool.submit(f_rho, *args_rho)
        return f_psi(*args_psi), pending.result()

    def _factors(self, c0: float, dt: float) -> tuple:
        key = (c0, dt)
        if key not in self._lu:
            if len(self._lu) >= CACHE:
                self._lu.pop(next(iter(self._lu)))      # the oldest
            self._lu[key] = self._both(
                factorize, (sp.diags(c0 * self.pde.m2) - dt * self._L_psi, self._perm2),
                factorize, (sp.diags(c0 * self.pde.ops.m) - dt * self._L_rho, self._perm))
            self.factorizations += 1
        else:
            self._lu[key] = self._lu.pop(key)           # most recently used last
        return self._lu[key]

    def prepare(self) -> None:
        """Factorize for the base step up front (otherwise done when first needed)."""
        self._factors(coefficients(self.order)[0], self.dt)

    def step(self, state: State, dt: float | None = None) -> State:
        """Advance ``state`` by one step and return the new state.

        With ``dt`` None the base step is taken and the new time is ``(step + 1) * dt``,
        not a running sum, so saved times stay exact multiples; otherwise ``state.t + dt``.
        """
        pde = self.pde
        F_psi, F_rho = pde.explicit(state.U, state.rho)
        order = 1 if state.prev is None else self.order
        h = self.dt if dt is None else dt
        p = state.prev
        c0, a0, a1, b0, b1 = coefficients(order, h / p.dt if order == 2 else 1.0)
        rhs_psi = pde.m2 * (a0 * state.U) + h * (b0 * F_psi)
        rhs_rho = pde.ops.m * (a0 * state.rho) + h * (b0 * F_rho)
        if order == 2:
            rhs_psi += pde.m2 * (a1 * p.U) + h * (b1 * p.F_psi)
            rhs_rho += pde.ops.m * (a1 * p.rho) + h * (b1 * p.F_rho)
        if order < self.order:       # the SBDF1 start of SBDF2: reuse the SBDF2 factors
            lu_psi, lu_rho = self._factors(coefficients(self.order)[0], h)
            U, rho = self._both(
                _refine, (sp.diags(c0 * pde.m2) - h * self._L_psi, lu_psi, rhs_psi),
                _refine, (sp.diags(c0 * pde.ops.m) - h * self._L_rho, lu_rho, rhs_rho))
        else:
            lu_psi, lu_rho = self._factors(c0, h)
            U, rho = self._both(lu_psi.solve, (rhs_psi,), lu_rho.solve, (rhs_rho,))
        return State(
            t=(state.step + 1) * h if dt is None else state.t + h,
            step=state.step + 1,
            U=U,
            rho=rho,
            prev=Level(state.U, state.rho, F_psi, F_rho, h) if self.order == 2 else None,
            control=state.control,
        )

    def rate(self, U: np.ndarray, rho: np.ndarray, F_psi: np.ndarray,
             F_rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Time derivatives :math:`m^{-1}(L y + F)` of both fields, from given explicit terms."""
        pde = self.pde
        return ((self._L_psi @ U + F_psi) / pde.m2, (self._L_rho @ rho + F_rho) / pde.ops.m)



def _refine(A: sp.spmatrix, lu, b: np.ndarray) -> np.ndarray:
    """Solve ``A x = b`` by iterative refinement with the factors ``lu`` of a nearby matrix,
    until the residual stops falling (round-off), at most :data:`STARTUP_ITERATIONS` times."""
    x = lu.solve(b)
    best = np.inf
    for _ in range(STARTUP_ITERATIONS):
        r = b - A @ x
        size = float(np.abs(r).max())
        if size == 0.0 or size >= best:
            break
        best = size
        x = x + lu.solve(r)
    return x
