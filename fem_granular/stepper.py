r"""The stepper: IMEX multistep schemes (:mod:`fem_granular.schemes`) with factorizations
made once per (c0, dt).

For :math:`m\dot y = L y + F(y)` a scheme of :mod:`~fem_granular.schemes` takes

.. math::

    (c_0 m - \Delta t L)\, y^{n+1} = m \sum_j a_j y^{n-j} + \Delta t \sum_j b_j F^{n-j}

applied to :math:`\psi` (the real 2N block) and to :math:`\rho` (an N block) side by side,
with the scheme's coefficients and the history levels kept in the state. Until the history
is full (the first ``levels`` steps) a step is taken by the scheme's one-step start-up
method (IMEX Euler for SBDF2, ARS(4,4,3) for SBDF3 and SBDF4). SBDF2's one start-up system
is not factorized: it is solved by iterative refinement preconditioned with the SBDF2
factors, run to round-off, its products matrix-free (nothing 2N×2N is formed: the ψ
operator :math:`L_\psi` is applied to the (N, 2) array of node pairs by
:meth:`~fem_granular.pde.TsimringAranson.linear_psi_times` and assembled only to factorize
the real form, b = 0); ARS(4,4,3)'s matrix is factorized for the start-up and freed
before the scheme's own is made (:meth:`IMEXStepper._one_step`), so the peak memory is
that of one set of factors in both cases. The matrices are factorized once per (c0, dt)
(SuperLU, in the nested-dissection order of :mod:`fem_granular.ordering` where that fills
in less than SuperLU's own ``MMD_AT_PLUS_A``). A time step is then two triangular solves
and a handful of sparse products: no assembly, no factorization. The ψ and ρ systems are
independent within a step, and SuperLU releases the GIL, so with :func:`solver_threads` =
2 the ρ factorization and solve run on a second thread beside the ψ ones (opt-in:
``FEM_GRANULAR_THREADS=2``).

Noise (``[noise] psi``, :mod:`fem_granular.noise`): each step draws one increment
:math:`\sigma\Delta B` from the generator state the state carries and adds it to the ψ
right-hand side, a multistep step with the weights of
:func:`~fem_granular.noise.multistep_weights` on it and the increments of the history
levels, a Runge–Kutta stage with its explicit abscissa (noise as a force constant over the
step). Without noise nothing of this runs.

Mass: with :math:`\mathbf 1^T K = 0` and :math:`\mathbf 1^T F_\rho = 0` every step keeps
:math:`\sum_i m_i\rho_i` fixed up to the round-off of the solve (the start-up stages too:
they are combinations of such solves).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from functools import cache, partial
from typing import Protocol

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu
from threadpoolctl import ThreadpoolController

from .errors import InputError
from .mass import Mass
from .noise import PsiNoise, multistep_weights
from .ordering import fill_reducing_order
from .pde import TsimringAranson
from .schemes import SCHEMES, Scheme, Tableau
from .state import Level, State

#: Factorizations kept at once (least recently used evicted). An adaptive step factorizes
#: only the scheme's own c0 at its dt (:meth:`IMEXStepper._solvers`): one pair a ladder
#: level, so 6 keep six levels, more than a run moving between neighbouring levels needs.
CACHE = 6
#: Iterations of the preconditioned start-up solves (they contract by 1/2 or faster).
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


class ComplexPsiLU:
    r"""The ψ system :math:`(m \otimes C_m + K \otimes C_k)\,x = b` (2N real unknowns,
    interleaved (u, v) per node) solved as one complex N×N system.

    With :math:`C_k^{-1} C_m = V\,\mathrm{diag}(\lambda, \bar\lambda)\,V^{-1}` (a complex
    pair) and :math:`X` the N×2 array of x, the system reads
    :math:`m X C_m^T + K X C_k^T = B`, and :math:`Z = X V^{-T}` decouples it into
    :math:`(\lambda m + K) z = B w` with :math:`w` the first row of
    :math:`V^{-1} C_k^{-1}`; the second column is the conjugate, so :math:`X = 2\,
    \mathrm{Re}(z v^T)`, :math:`v` the first column of V. One complex factor of N×N holds
    4x fewer entries than the real 2N×2N one (a complex number per node pair instead of a
    2×2 block) and its solves, which are memory-bound, are 1.9–2.8x faster (measured with
    ``benchmarks/solvers.py``, docs/performance.md). The implicit ψ matrix
    :math:`c_0 m - \Delta t L` has :math:`C_m = c_0 I - \Delta t B_0`,
    :math:`C_k = -\Delta t B_2` (:func:`fem_granular.model.psi_linear_blocks`); the pair
    is complex whenever :math:`b \ne 0` (:meth:`applies`).
    """

    def __init__(self, mass: Mass, K: sp.spmatrix, C_m: np.ndarray, C_k: np.ndarray,
                 perm: np.ndarray | None = None) -> None:
        lam, V = np.linalg.eig(np.linalg.solve(C_k, C_m))
        k = int(np.argmax(lam.imag))                  # the pair as (λ, conj λ)
        V = np.column_stack([V[:, k], V[:, k].conj()])
        self.v = V[:, 0]
        self.w = (np.linalg.inv(V) @ np.linalg.inv(C_k))[0]
        with _one_blas_thread():
            self.lu = factorize(mass.scaled(lam[k]) + sp.csr_matrix(K, dtype=complex), perm)
        self.nnz = self.lu.nnz

    @staticmethod
    def applies(C_m: np.ndarray, C_k: np.ndarray) -> bool:
        """Whether :math:`C_k^{-1} C_m` has a complex pair (else the real form is used)."""
        lam = np.linalg.eigvals(np.linalg.solve(C_k, C_m))
        return bool(abs(lam[0].imag) > 1e-9 * abs(lam[0]))

    def solve(self, b: np.ndarray) -> np.ndarray:
        """The real 2N solution x of the real 2N system for ``b``."""
        with _one_blas_thread():
            z = self.lu.solve(b.reshape(-1, 2) @ self.w)
        return 2.0 * np.real(np.outer(z, self.v)).ravel()


@cache
def _blas() -> ThreadpoolController:
    return ThreadpoolController()


def _one_blas_thread():
    """SuperLU's complex kernels call BLAS on tiny blocks, where OpenBLAS's threads cost
    far more than they bring: on 2 cores a complex factorization at 1.2e5 nodes took 26 s
    with OpenBLAS's 2 threads and 1.3 s with 1 (the solve 220 ms against 65 ms; the real
    kernels do not care). The limit is set for the call only (16 us), so that the rest of
    a user's process keeps its BLAS threads."""
    return _blas().limit(limits=1, user_api="blas")


class Stepper(Protocol):
    """What the controller (:mod:`fem_granular.controller`) asks of a stepper: the loop
    knows neither the model nor the scheme's arithmetic, only these."""

    dt: float
    scheme: Scheme

    def step(self, state: State, dt: float | None = None) -> State:
        """The state one step (``dt``, default the base step) after ``state``."""

    def check(self, state: State) -> str | None:
        """Why ``state`` is not acceptable (a blow-up), or ``None``."""

    def error_estimate(self, state: State, new: State, dt: float) -> float | None:
        """The local error estimate of the step ``state -> new``, or ``None`` while the
        scheme cannot estimate it (its start-up steps)."""


class IMEXStepper:
    """A :mod:`~fem_granular.schemes` scheme for the Tsimring-Aranson model, at a base step
    ``dt`` or any other.

    Parameters
    ----------
    pde
        The semi-discrete model.
    scheme
        A name in :data:`fem_granular.schemes.SCHEMES`.
    dt
        The (base) time step.
    noise
        The noise increments of ``[noise] psi`` (``None``: none, the deterministic scheme).

    Attributes
    ----------
    scheme
        The :class:`~fem_granular.schemes.Scheme`.
    factorizations
        How many pairs of LU factorizations have been made (each new (c0, dt) costs one).
    factored
        The (c0, dt) of each of them, in order (a pair evicted from the cache and needed
        again appears twice).
    """

    def __init__(self, pde: TsimringAranson, scheme: str, dt: float,
                 noise: PsiNoise | None = None) -> None:
        self.pde = pde
        self.noise = noise
        self.scheme = SCHEMES[scheme]
        self.dt = float(dt)
        self._blocks = pde.psi_blocks()
        self._L_rho = pde.linear_rho()
        self._lu: dict[tuple[float, float], tuple] = {}
        self.factorizations = 0
        self.factored: list[tuple[float, float]] = []
        ops = pde.ops
        self._perm = fill_reducing_order(ops.points, pde.mass_rho.scaled(1.0) + ops.K,
                                         factorize, ops.order)
        #: What factorizes and in which order (recorded in a run's provenance).
        self.solver = {"factorization": "SuperLU (scipy.sparse.linalg.splu); psi as one "
                       "complex N x N system where b != 0",
                       "ordering": ("nested dissection" if self._perm is not None
                                    else "MMD_AT_PLUS_A"), "threads": solver_threads()}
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
                self._factor_psi, (c0, dt),
                factorize, (self.pde.mass_rho.scaled(c0) - dt * self._L_rho, self._perm))
            self.factorizations += 1
            self.factored.append(key)
        else:
            self._lu[key] = self._lu.pop(key)           # most recently used last
        return self._lu[key]

    def _factor_psi(self, c0: float, dt: float):
        r"""The factor of :math:`c_0 m - \Delta t L_\psi`: complex N×N where it applies."""
        B0, B2 = self._blocks
        C_m, C_k = c0 * np.eye(2) - dt * B0, -dt * B2
        if ComplexPsiLU.applies(C_m, C_k):
            return ComplexPsiLU(self.pde.mass_rho, self.pde.ops.K, C_m, C_k, self._perm)
        # L_psi assembled for this only (b = 0): the steps apply it matrix-free
        return factorize(self.pde.mass_psi.scaled(c0) - dt * self.pde.linear_psi(),
                         self._perm2)

    def _solvers(self, c0: float, dt_n: float) -> tuple:
        r"""The solves of :math:`(c_0 m - \Delta t_n L) y = r` for ψ and ρ.

        At the scheme's own :math:`c_0'` (every fixed step) by its factors. At another
        :math:`c_0` (an adaptive step with ratio :math:`\omega \ne 1`: SBDF2's
        :math:`c_0 = (1+2\omega)/(1+\omega)` = 4/3, 5/3 for :math:`\omega` = 1/2, 2) by
        :func:`_refine` with the factors of :math:`c_0' m - \Delta t_n L` at the same step, with no
        matrix formed: the error contracts by :math:`|c_0 - c_0'| / |c_0' - \Delta t_n\lambda|
        \le (1/6)/1` on the modes of :math:`(L, m)` (:math:`\Delta t_n\,\mathrm{Re}\,\lambda \le
        \tfrac12`), 1/9 on the slow ones: 15-17 solves to round-off (measured), against the
        42 solves a factorization costs at 1.7·10^4 nodes (measured), and no second factor
        set. So a ladder level costs one factorization, which its steps at
        :math:`\omega = 1` need anyway.
        """
        own = self.scheme.fixed.c0
        if c0 == own:
            lu_psi, lu_rho = self._factors(c0, dt_n)
            return lu_psi.solve, lu_rho.solve
        lu_psi, lu_rho = self._factors(own, dt_n)
        return self._refined(c0, dt_n, lu_psi, lu_rho)

    def _refined(self, c0: float, dt_n: float, lu_psi, lu_rho) -> tuple:
        r"""The solves of :math:`(c_0 m - \Delta t_n L) y = r` by :func:`_refine` with the
        factors of a nearby matrix, the products matrix-free (:func:`_pencil`)."""
        pde = self.pde
        return (partial(_refine, _pencil(pde.mass_psi, c0, dt_n, pde.linear_psi_times), lu_psi),
                partial(_refine, _pencil(pde.mass_rho, c0, dt_n, self._L_rho.dot), lu_rho))

    def prepare(self) -> None:
        """Factorize for the base step up front (otherwise done when first needed)."""
        self._factors(self.scheme.fixed.c0, self.dt)

    def step(self, state: State, dt: float | None = None) -> State:
        """Advance ``state`` by one step and return the new state.

        A one-step scheme's steps, and a multistep scheme's steps while ``state.history``
        is shorter than it keeps (its start-up), are Runge–Kutta steps (:meth:`_one_step`).
        With ``dt`` None the base step is taken and the new time
        is ``(step + 1) * dt``, not a running sum, so saved times stay exact multiples;
        otherwise ``state.t + dt``.
        """
        pde, hist = self.pde, state.history
        dt_n = self.dt if dt is None else dt
        B, rng = self.noise.draw(state.rng, dt_n) if self.noise is not None else (None, None)
        if self.scheme.tableau is not None:
            U, rho, F_psi, F_rho = self._one_step(state, dt_n, self.scheme.tableau, B)
        elif len(hist) < self.scheme.levels:
            U, rho, F_psi, F_rho = self._one_step(state, dt_n, self.scheme.startup, B)
        else:
            F_psi, F_rho = pde.explicit(state.U, state.rho)
            co = self.scheme.coefficients((dt_n, *(level.dt for level in hist)))
            M_psi, M_rho = pde.mass_psi, pde.mass_rho
            rhs_psi = M_psi @ (co.a[0] * state.U) + dt_n * (co.b[0] * F_psi)
            rhs_rho = M_rho @ (co.a[0] * state.rho) + dt_n * (co.b[0] * F_rho)
            for a, b, level in zip(co.a[1:], co.b[1:], hist, strict=True):
                rhs_psi += M_psi @ (a * level.U) + dt_n * (b * level.F_psi)
                rhs_rho += M_rho @ (a * level.rho) + dt_n * (b * level.F_rho)
            if B is not None:
                rhs_psi += sum(g * dB for g, dB in zip(
                    multistep_weights(co), (B, *(level.B_psi for level in hist)), strict=True))
            solve_psi, solve_rho = self._solvers(co.c0, dt_n)
            U, rho = self._both(solve_psi, (rhs_psi,), solve_rho, (rhs_rho,))
        new_level = Level(state.U, state.rho, F_psi, F_rho, dt_n, B)
        return State(
            t=(state.step + 1) * dt_n if dt is None else state.t + dt_n,
            step=state.step + 1,
            U=U,
            rho=rho,
            history=(new_level, *hist)[:self.scheme.levels],
            control=state.control,
            rng=rng,
        )

    def _one_step(self, state: State, dt_n: float, rk: Tableau,
                  B: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        r"""One step of length ``dt_n`` by the one-step method ``rk``: a one-step scheme's
        own, or a multistep scheme's start-up. Returns the new fields and the explicit
        terms at ``state``. A noise increment ``B`` enters as the constant force
        :math:`B/\Delta t_n` over the step: stage i gets :math:`c_i B`, :math:`c_i` its
        explicit abscissa (1 at the last stage, so the step adds all of B).

        Its stages solve :math:`(\gamma^{-1} m - \Delta t_n L) Y_i = r_i`. For a one-step scheme
        that is the factorized matrix (:math:`c_0 = \gamma^{-1}`). A start-up of one stage
        (IMEX Euler, SBDF2's) is solved by :func:`_refine` with matrix-free products
        (:meth:`_refined`; an assembled 2N×2N matrix held 92 M entries at 10^6 P2 dofs),
        preconditioned with the
        scheme's own factors of :math:`c_0 m - \Delta t_n L`: the error contracts by
        :math:`|c_0 - \gamma^{-1}| / |c_0 - \Delta t_n\lambda| \le 1/2` on the modes :math:`\lambda`
        of the pencil :math:`(L, m)` (the dt check keeps :math:`\Delta t_n\,\mathrm{Re}\,\lambda \le
        \tfrac12`), about 33 solves, the cost of one factorization at 10^4-10^5 nodes, and
        no second set of factors in memory. A start-up of several stages and steps
        (ARS(4,4,3), SBDF3's and SBDF4's: 4 stages in 2 or 3 steps) would need 13-17 solves
        a stage, 110-170 in all, against the 18-67 solves a factorization costs from 10^4
        to 10^6 nodes; so its matrix is factorized, before the scheme's own (which the
        start-up does not need) and dropped after the start-up: memory never holds both.
        """
        pde, scale = self.pde, 1.0 / rk.gamma
        start_up = rk is self.scheme.startup
        if not start_up or len(rk.explicit) > 1:
            lu_psi, lu_rho = self._factors(scale, dt_n)
            solves = (lu_psi.solve, lu_rho.solve)
            if start_up and len(state.history) + 1 == self.scheme.levels:
                self._lu.pop((scale, dt_n))           # the last start-up step: free its factors
        else:
            solves = self._refined(scale, dt_n, *self._factors(self.scheme.fixed.c0, dt_n))
        Y = [(state.U, state.rho)]
        F = [pde.explicit(state.U, state.rho)]
        LY: list[tuple[np.ndarray, np.ndarray]] = []
        for i, (row_f, row_l) in enumerate(zip(rk.explicit, rk.implicit, strict=True)):
            rhs_psi = pde.mass_psi @ (scale * state.U)
            rhs_rho = pde.mass_rho @ (scale * state.rho)
            for j, (af, al) in enumerate(zip(row_f, row_l, strict=True)):
                if af:
                    rhs_psi += dt_n * ((scale * af) * F[j][0])
                    rhs_rho += dt_n * ((scale * af) * F[j][1])
                if al:
                    rhs_psi += dt_n * ((scale * al) * LY[j - 1][0])
                    rhs_rho += dt_n * ((scale * al) * LY[j - 1][1])
            if B is not None:
                rhs_psi += (scale * sum(row_f)) * B
            Y.append(self._both(solves[0], (rhs_psi,), solves[1], (rhs_rho,)))
            if i + 1 < len(rk.explicit):                 # the last stage is y^{n+1}
                F.append(pde.explicit(*Y[-1]))
                LY.append((pde.linear_psi_times(Y[-1][0]), self._L_rho @ Y[-1][1]))
        return (*Y[-1], *F[0])

    def check(self, state: State) -> str | None:
        """The PDE's guard (:meth:`fem_granular.pde.TsimringAranson.check`) on ``state``."""
        return self.pde.check(state.U, state.rho)

    def error_estimate(self, state: State, new: State, dt: float) -> float | None:
        r"""Max-norm of :math:`y^{n+1} - y_p`, :math:`y_p` the scheme's Hermite predictor
        (:meth:`~fem_granular.schemes.Scheme.predictor`) through the last ``order`` levels
        and the slope :math:`f^n = m^{-1}(L y^n + F^n)` (two sparse products; :math:`F^n`
        is the one the step stored, recomputed only by a scheme that keeps no history).
        :math:`\rho` is measured relative to the PDE's ``rho_scale`` (:math:`\mu`).
        ``None`` while the history is too short (the start-up steps), which are accepted
        without an estimate.
        """
        k = self.scheme.order
        if len(state.history) < k - 1:
            return None
        levels = (state, *state.history[:k - 1])
        if new.history:
            F_psi, F_rho = new.history[0].F_psi, new.history[0].F_rho
        else:
            F_psi, F_rho = self.pde.explicit(state.U, state.rho)
        f_U, f_rho = self.rate(state.U, state.rho, F_psi, F_rho)
        w, w_f = self.scheme.predictor((dt, *(level.dt for level in state.history[:k - 1])))

        def gap(y_new, ys, f):
            return np.max(np.abs(y_new - sum(wj * y for wj, y in zip(w, ys, strict=True))
                                 - (w_f * dt) * f))

        return float(max(gap(new.U, [lv.U for lv in levels], f_U),
                         gap(new.rho, [lv.rho for lv in levels], f_rho) / self.pde.rho_scale))

    def rate(self, U: np.ndarray, rho: np.ndarray, F_psi: np.ndarray,
             F_rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Time derivatives :math:`M^{-1}(L y + F)` of both fields, from given explicit terms."""
        pde = self.pde
        return (pde.mass_psi.solve(pde.linear_psi_times(U) + F_psi),
                pde.mass_rho.solve(self._L_rho @ rho + F_rho))


def _pencil(mass: Mass, c0: float, dt_n: float,
            L: Callable[[np.ndarray], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    r""":math:`x \mapsto c_0 M x - \Delta t_n L x`, ``L`` a product: nothing assembled."""
    return lambda x: mass.scaled_times(c0, x) - dt_n * L(x)


def _refine(A: Callable[[np.ndarray], np.ndarray], lu, b: np.ndarray) -> np.ndarray:
    """Solve ``A(x) = b`` (``A`` a product) by iterative refinement with the factors ``lu``
    of a nearby matrix, until the residual stops falling (round-off), at most
    :data:`STARTUP_ITERATIONS` times."""
    x = lu.solve(b)
    best = np.inf
    for _ in range(STARTUP_ITERATIONS):
        r = b - A(x)
        size = float(np.abs(r).max())
        if size == 0.0 or size >= best:
            break
        best = size
        x = x + lu.solve(r)
    return x
