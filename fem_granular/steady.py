r"""Steady states on the mesh by Newton's method, and their linear stability.

A steady state of the semi-discrete model (:mod:`fem_granular.jacobian`) solves
:math:`R(X) = 0`, :math:`X = (U, \rho)`. The ρ rows of the Jacobian *J* sum to zero (the
mass :math:`\mathbf 1^T M\rho` is conserved), so *J* is singular and the steady states
come in a family parametrised by the mass. The mass closes the system as a bordered one,

.. math::

    \begin{pmatrix} J & c\\ b^T & 0\end{pmatrix}
    \begin{pmatrix}\delta X\\ \delta\ell\end{pmatrix}
    = -\begin{pmatrix} R + c\,\ell\\ b^T X - \mathrm{mass}_0\end{pmatrix},
    \qquad b = c = (0, M\mathbf 1),

with a Lagrange multiplier ℓ: summing the ρ rows of :math:`R + c\ell = 0` gives
:math:`\ell\,\mathbf 1^TM\mathbf 1 = 0`, so ℓ = 0 at a solution and the bordered matrix is
regular wherever the family is regular. One sparse LU (``splu``) per step; the step is
damped by backtracking on the residual norm, and optionally preceded by pseudo-transient
steps (:math:`J - M/\tau`, τ growing as the residual falls) as in
:mod:`fem_granular.oscillon.radial`.
The translations are pinned while the rest converges (two more bordering rows and
columns, :math:`M\partial_x X` and :math:`M\partial_y X`): a localized state has a
near-null translation mode that makes plain Newton crawl (:func:`newton`).

The residual norm is :math:`\|R\|_{M^{-1}} = (R^T M^{-1} R)^{1/2}`: *R* is a weak
residual (integrals against the basis functions), and this is the :math:`L^2` norm of the
field it integrates, the same quantity on every mesh.

The spectrum solves :math:`J v = \lambda M v` with ψ and ρ both perturbed, restricted to
perturbations of zero mass, :math:`\mathbf 1^T M\delta\rho = 0`: shift-invert with the same
bordered matrix (σ in place of the Newton step), whose image lies in that subspace, so
the mass mode (λ = 0 exactly) never appears. Method, validation and limits:
``docs/steady.md``.
"""

from __future__ import annotations

import sys
import types
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .errors import InputError
from .jacobian import jacobian, residual
from .operators import LagrangeOperators
from .pde import TsimringAranson

if TYPE_CHECKING:
    from .simulation import Simulation

#: Pivots of the bordered LU below this times the largest are reported as (near) singular.
TINY_PIVOT = 1e-13


class SteadyStateError(InputError):
    """Newton's method did not converge, or its matrix is singular, from the state given."""


@dataclass(frozen=True)
class SteadyState:
    r"""A converged steady state on the mesh.

    Attributes
    ----------
    U, rho
        The interleaved ψ unknowns (2N) and the density (N), in the solver's node order.
    residual
        :math:`\|R\|_{M^{-1}}` at the solution (module docstring).
    iterations
        Newton (and pseudo-transient) steps taken.
    psi_abs_max
        :math:`\max|\psi|` over the nodes.
    psi_abs_center
        :math:`|\psi|` at the node nearest the container's centroid (of the node masses).
    mass
        :math:`\mathbf 1^T M\rho`.
    eigenvalues
        The leading eigenvalues (largest real part first, mass mode removed), or an empty
        array if none were asked for.
    eigenvectors
        Their eigenvectors as columns over the unknowns ``(U, rho)`` (complex), if asked
        for (``vectors=True``), else None.
    """

    U: np.ndarray
    rho: np.ndarray
    residual: float
    iterations: int
    psi_abs_max: float
    psi_abs_center: float
    mass: float
    eigenvalues: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=complex))
    eigenvectors: np.ndarray | None = None

    @property
    def psi(self) -> np.ndarray:
        """Complex ψ at the nodes."""
        return self.U[0::2] + 1j * self.U[1::2]


def _mass_matrix(pde: TsimringAranson) -> sp.csr_matrix:
    """The mass of all unknowns, block-diagonal (ψ, ρ)."""
    return sp.block_diag([pde.mass_psi.scaled(1.0), pde.mass_rho.scaled(1.0)]).tocsr()


def _with_borders(A: sp.spmatrix, borders: list[np.ndarray]) -> sp.csc_matrix:
    """:math:`[[A, B], [B^T, 0]]`, the columns of *B* being ``borders`` (none: *A*)."""
    if not len(borders):
        return sp.csc_matrix(A)
    cols = sp.csc_matrix(np.column_stack(borders))
    return sp.bmat([[A, cols], [cols.T, None]], format="csc")


def _bordered(A: sp.spmatrix, borders: list[np.ndarray]) -> spla.SuperLU:
    """The LU of :math:`[[A, B], [B^T, 0]]` (the columns of *B* are ``borders``), or
    :class:`SteadyStateError` if it is singular or has a pivot below :data:`TINY_PIVOT`
    times the largest."""
    B = _with_borders(A, borders)
    try:   # symmetric mode keeps the dense border last instead of pivoting it up (fill);
        # the minimum degree of A + A^T fills a quarter of COLAMD's (docs/steady.md)
        lu = spla.splu(B, permc_spec="MMD_AT_PLUS_A", options={"SymmetricMode": True},
                       diag_pivot_thresh=0.1)
    except RuntimeError as err:   # "Factor is exactly singular"
        raise SteadyStateError(_singular(f"the factorisation failed ({err})")) from None
    pivots = np.abs(lu.U.diagonal())
    if pivots.min() < TINY_PIVOT * pivots.max():
        raise SteadyStateError(_singular(f"a pivot is {pivots.min() / pivots.max():.1e} of "
                                         "the largest"))
    return lu


def _singular(why: str) -> str:
    return (f"the bordered Newton matrix is singular: {why}. The state is at (or near) a "
            "continuous symmetry (a rotation on a disk or annulus, the translation of a "
            "localized state far from the walls) or a fold of the branch; start from a "
            "state away from it.")


def _gradient(pde: TsimringAranson, f: np.ndarray, axis: int) -> np.ndarray:
    r"""The :math:`L^2` projection of :math:`\partial f/\partial x_{axis}` on the space:
    P1 with the lumped mass (the area-weighted mean of the element gradients at a node),
    orders 2-4 with the consistent mass."""
    ops = pde.ops
    if isinstance(ops, LagrangeOperators):
        return pde.mass_rho.solve(ops.Phi.T @ (ops.w * ((ops.Dx, ops.Dy)[axis] @ f)))
    ne = ops.area.size
    return (ops.A.T @ (ops.area * (ops.G @ f)[axis * ne:(axis + 1) * ne])) / ops.m


class System:
    """The residual, its norms and the bordered solves of one PDE at a fixed mass; counts
    the factorisations in :attr:`steps`. The unknowns are ``X = (U, rho, l)``; a subclass
    may append more (:mod:`fem_granular.branch` appends the parameter) by overriding
    :meth:`residual`, :meth:`norm` and :meth:`matrix`."""

    def __init__(self, pde: TsimringAranson, mass0: float, max_steps: int = 0) -> None:
        self.pde, self.mass0, self.n = pde, float(mass0), pde.n_nodes
        self.M = _mass_matrix(pde)
        self.border = np.concatenate([np.zeros(2 * self.n), pde.mass_rho @ np.ones(self.n)])
        self.steps, self.max_steps = 0, max_steps

    def split(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return X[:2 * self.n], X[2 * self.n:3 * self.n]

    def residual(self, X: np.ndarray) -> np.ndarray:
        r""":math:`(R + c\ell, b^TX - \mathrm{mass}_0)`, ``X`` holding ℓ last."""
        R = np.concatenate(residual(self.pde, *self.split(X))) + self.border * X[-1]
        return np.append(R, (self.border @ X[:-1] - self.mass0) / self.mass0)

    def _inverse_mass(self, R: np.ndarray) -> np.ndarray:
        n2 = 2 * self.n
        return np.concatenate([self.pde.mass_psi.solve(R[:n2]), self.pde.mass_rho.solve(R[n2:])])

    def norm(self, F: np.ndarray) -> float:
        r""":math:`\|R\|_{M^{-1}}` plus the relative mass error (and the size of the rows a
        subclass appends)."""
        R = F[:3 * self.n]
        return float(np.sqrt(max(R @ self._inverse_mass(R), 0.0))
                     + np.sum(np.abs(F[3 * self.n:])))

    def translations(self, X: np.ndarray) -> list[np.ndarray]:
        r""":math:`M\partial_x X` and :math:`M\partial_y X`, the directions in which a
        translation moves the residual; none where they vanish (a flat state)."""
        fields = (X[0:2 * self.n:2], X[1:2 * self.n:2], X[2 * self.n:3 * self.n])
        pins = []
        for axis in (0, 1):
            T = np.empty(3 * self.n)
            T[0:2 * self.n:2], T[1:2 * self.n:2], T[2 * self.n:] = (
                _gradient(self.pde, f, axis) for f in fields)
            if np.max(np.abs(T[:2 * self.n])) > 1e-8:
                pins.append(self.M @ T)
        return pins

    def pinned_norm(self, F: np.ndarray, pins: list[np.ndarray]) -> float:
        """:meth:`norm` of ``F`` less its :math:`M^{-1}`-orthogonal projection on ``pins``."""
        if not pins:
            return self.norm(F)
        P = np.column_stack(pins)
        MinvP = np.column_stack([self._inverse_mass(p) for p in pins])
        coef = np.linalg.lstsq(P.T @ MinvP, MinvP.T @ F[:3 * self.n], rcond=None)[0]
        rest = F.copy()
        rest[:3 * self.n] -= P @ coef
        return self.norm(rest)

    def step(self, X: np.ndarray, F: np.ndarray, tau: float | None = None,
             pins: list[np.ndarray] = ()) -> np.ndarray:
        """The Newton step from ``X`` with residual ``F`` (with ``tau`` pseudo-transient;
        with ``pins`` orthogonal to them, their share of ``F`` left)."""
        if self.steps == self.max_steps:
            raise SteadyStateError(
                f"Newton's method did not converge in {self.max_steps} steps: the residual "
                f"is {self.norm(F):.3g}; raise max_iter, start nearer a steady state, or "
                "give tau0.")
        self.steps += 1
        rhs = F.copy()
        rhs[3 * self.n] *= self.mass0     # the constraint row is b^T X - mass0 unscaled
        return -self.solve(X, rhs, pins, tau)

    def solve(self, X: np.ndarray, rhs: np.ndarray, pins: list[np.ndarray] = (),
              tau: float | None = None) -> np.ndarray:
        """:meth:`matrix` at ``X``, bordered by ``pins`` (their rows ask for a solution
        orthogonal to them), solved for ``rhs``; the pins' multipliers are dropped."""
        lu = _bordered(self.matrix(X, tau), [np.append(p, np.zeros(X.size - p.size))
                                            for p in pins])
        return lu.solve(np.append(rhs, np.zeros(len(pins))))[:X.size]

    def matrix(self, X: np.ndarray, tau: float | None = None) -> sp.csc_matrix:
        """The Jacobian of :meth:`residual` (with ``tau``, less :math:`M/\tau`), bordered
        by the mass."""
        J = jacobian(self.pde, *self.split(X))
        return _with_borders(J if tau is None else J - self.M / tau, [self.border])


def _stalled(norm: float, steps: int) -> SteadyStateError:
    return SteadyStateError(
        f"Newton's method stalled at residual {norm:.3g} after {steps} steps: no step along "
        "the Newton direction lowers it. The start is too far from a steady state; start "
        "from a later frame of the run, or give tau0 for pseudo-transient steps.")


def _search(system: System, X: np.ndarray, dX: np.ndarray, measure, ref: float,
            shortest: float = 1.0 / 1024):
    """Backtracking from ``X`` along ``dX`` until ``measure(X', F')`` falls by the Armijo
    factor below ``ref``: ``(X', F', value)``."""
    t = 1.0
    while t >= shortest:
        Xt = X + t * dX
        Xt, Ft, value = measure(Xt, system.residual(Xt))
        if value <= (1.0 - 1e-4 * t) * ref:
            return Xt, Ft, value
        t /= 2.0
    raise _stalled(ref, system.steps)


def _pinned(system: System, X: np.ndarray, F: np.ndarray, tol: float):
    """Newton steps with the translations pinned, until the residual not along them is
    below a thousandth of the whole (or tol / 10): ``(X, F, norm)``."""
    norm = system.norm(F)
    while True:
        pins = system.translations(X)
        rest = system.pinned_norm(F, pins)
        if not pins or rest < max(1e-3 * norm, 0.1 * tol):
            return X, F, norm
        dX = system.step(X, F, pins=pins)
        X, F, _ = _search(system, X, dX, lambda Y, G, p=pins: (Y, G, system.pinned_norm(G, p)),
                          rest)
        norm = system.norm(F)


def newton(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray, *, mass0: float | None = None,
           tol: float = 1e-10, max_iter: int = 50, tau0: float | None = None,
           pin: bool = True) -> tuple[np.ndarray, np.ndarray, float, int]:
    r"""Solve :math:`R(U, \rho) = 0` at the mass ``mass0`` (default: that of ``rho``).

    With ``pin`` (default), the translation is pinned first: Newton steps orthogonal to
    :math:`(\partial_x X, \partial_y X)` (two more bordering rows) bring the rest of the
    residual down, then a full step moves the state, and each trial of its line search is
    pinned-corrected before it is judged. A localized state on a mesh far from the walls
    has a near-null translation mode (eigenvalue ~1e-7), and plain Newton needs 30-50
    damped steps to move it to where the mesh pins it; pinned, 6-14 (``docs/steady.md``).

    Parameters
    ----------
    pde
        The semi-discrete model.
    U, rho
        The start: interleaved ψ (2N) and density (N).
    mass0
        The total mass :math:`\mathbf 1^TM\rho` of the solution.
    tol
        Required :math:`\|R\|_{M^{-1}}` (module docstring).
    max_iter
        Most factorisations (Newton steps of any kind).
    tau0
        First pseudo-transient step, or ``None`` for damped Newton from the start.
    pin
        Pin the translations while the rest converges (above); ``False`` for plain
        damped Newton.

    Returns
    -------
    (U, rho, residual, iterations)
        ``iterations`` counts the factorisations.

    Raises
    ------
    SteadyStateError
        No convergence in ``max_iter`` steps, a line search that cannot lower the
        residual, or a singular matrix.
    """
    system = System(pde, pde.mass_rho @ np.ones(pde.n_nodes) @ rho if mass0 is None
                     else mass0, max_iter)
    X = np.concatenate([U, rho, [0.0]])
    F = system.residual(X)
    norm, tau = system.norm(F), tau0
    while tau is not None:    # pseudo-transient steps: no line search, tau grows
        X = X + system.step(X, F, tau)
        F, previous = system.residual(X), norm
        norm = system.norm(F)
        tau *= previous / max(norm, 1e-300)
        tau = None if tau > 1e8 else tau

    X, norm = converge(system, X, F, tol, pin)
    return *system.split(X), norm, system.steps


def converge(system: System, X: np.ndarray, F: np.ndarray, tol: float, pin: bool = True
             ) -> tuple[np.ndarray, float]:
    """Damped Newton on ``system`` from ``X`` (residual ``F``) to ``tol``, the translations
    pinned first if ``pin`` (:func:`newton`): ``(X, norm)``."""
    def pinned(Y: np.ndarray, G: np.ndarray):
        return _pinned(system, Y, G, tol) if pin else (Y, G, system.norm(G))

    X, F, norm = pinned(X, F)
    while norm >= tol:
        X, F, norm = _search(system, X, system.step(X, F), pinned, norm,
                             1.0 / 64 if pin else 1.0 / 1024)
    return X, norm


def eigenvalues(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray, k: int = 6,
                sigma: float = 0.1, extra: int = 10, vectors: bool = False):
    r"""The ``k`` leading eigenvalues of :math:`Jv = \lambda Mv` at :math:`(U, \rho)`,
    mass mode removed, largest real part first (with ``vectors``, and their eigenvectors
    as the columns of a complex (3N, k) array: ``(lam, V)``).

    Shift-invert about ``sigma`` on the zero-mass subspace (:func:`shift_invert`) finds the
    ``k + extra`` eigenvalues nearest σ; the ``k`` of largest real part among them are
    returned. They are the leading ones if σ lies above the spectrum's real parts and the
    ``k + extra`` nearest include them (a complex pair far from the real axis may be
    nearer σ than a real eigenvalue of larger real part: raise ``extra`` to be sure).
    """
    op = shift_invert(pde, U, rho, sigma)
    found = spla.eigs(op, k=min(k + extra, op.shape[0] - 2), which="LM",
                      return_eigenvectors=vectors, tol=1e-12)
    nu, V = found if vectors else (found, None)
    lam = sigma + 1.0 / nu
    order = np.lexsort((-lam.imag, -lam.real))[:k]
    return (lam[order], V[:, order]) if vectors else lam[order]


def shift_invert(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray,
                 sigma: float) -> spla.LinearOperator:
    r""":math:`(J - \sigma M)^{-1}M` on perturbations of zero mass, the bordered solve of
    the module docstring: an eigenvector ν of it is one of :math:`Jv = \lambda Mv`,
    λ = σ + 1/ν (:func:`eigenvalues`)."""
    system = System(pde, 1.0)
    M = system.M
    lu = _bordered(jacobian(pde, U, rho) - sigma * M, [system.border])
    n = M.shape[0]

    def op(y: np.ndarray) -> np.ndarray:
        return lu.solve(np.append(M @ y, 0.0))[:n]

    return spla.LinearOperator((n, n), matvec=op, dtype=float)


def _center_node(pde: TsimringAranson) -> int:
    """The node nearest the centroid of the container (of the node masses)."""
    pts, m = pde.ops.points, pde.ops.m
    return int(np.argmin(np.sum((pts - (m @ pts) / m.sum()) ** 2, axis=1)))


def solve(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray, *, eigs: int = 6,
          tol: float = 1e-10, max_iter: int = 50, tau0: float | None = None,
          sigma: float = 0.1, pin: bool = True, vectors: bool = False) -> SteadyState:
    """Newton from ``(U, rho)`` at its own mass (:func:`newton`), then the ``eigs``
    leading eigenvalues (:func:`eigenvalues`; 0 for none), with ``vectors`` their
    eigenvectors too."""
    U, rho, res, its = newton(pde, np.asarray(U, float), np.asarray(rho, float), tol=tol,
                              max_iter=max_iter, tau0=tau0, pin=pin)
    lam, V = np.zeros(0, dtype=complex), None
    if eigs:
        found = eigenvalues(pde, U, rho, eigs, sigma, vectors=vectors)
        lam, V = found if vectors else (found, None)
    return SteadyState(U, rho, res, its, *state_numbers(pde, U, rho), lam, V)


def state_numbers(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray
                  ) -> tuple[float, float, float]:
    r"""``(psi_abs_max, psi_abs_center, mass)`` of a state (:class:`SteadyState`)."""
    abspsi = np.hypot(U[0::2], U[1::2])
    return (float(abspsi.max()), float(abspsi[_center_node(pde)]),
            float(pde.mass_rho @ np.ones(pde.n_nodes) @ rho))


def start_from(source, frame: str | int = "last") -> tuple[TsimringAranson, np.ndarray,
                                                           np.ndarray]:
    """The model and start ``(pde, U, rho)`` of a run folder's frame, a built
    :class:`~fem_granular.simulation.Simulation`, or a case (path, dict or
    :class:`~fem_granular.case.Case`, built for its initial state): the model of
    :func:`start_simulation`."""
    sim, U, rho = start_simulation(source, frame)
    return sim.pde, U, rho


def start_simulation(source, frame: str | int = "last") -> tuple[Simulation, np.ndarray,
                                                                 np.ndarray]:
    """The built simulation and start ``(sim, U, rho)`` of a source as :func:`start_from`.

    A run folder is rebuilt from its ``case.toml`` and ``mesh.msh`` (the solver's node
    order), and the frame's points must be those nodes; a run file that is a symlink or of
    the wrong kind is refused, as by ``resume``.
    """
    from .simulation import Simulation, build

    if isinstance(source, Simulation):
        return source, source.state.U, source.state.rho
    if isinstance(source, str | Path) and Path(source).is_dir():
        return _from_run(Path(source), frame)
    sim = build(source)
    return sim, sim.state.U, sim.state.rho


def _from_run(folder: Path, frame: str | int) -> tuple[Simulation, np.ndarray, np.ndarray]:
    from .runfolder import MESH, RunFolderError, open_run, run_files_are_real, select_frames
    from .simulation import build
    from .triangulation import load_curved_mesh, load_mesh

    run = open_run(folder)
    run_files_are_real(folder)   # mesh.msh and case.toml are read by name: no links
    picked = select_frames(len(run), frame)
    if len(picked) != 1:
        raise RunFolderError(f"{folder}: frame {frame!r} selects {len(picked)} frames; give "
                             "one: first, last or a frame number.")
    case = run.case()
    mesh = (load_mesh(folder / MESH, renumber=False) if case.mesh.order == 1
            else load_curved_mesh(folder / MESH, case.mesh.order))
    sim = build(case, mesh=mesh)
    fr = run.frame(picked[0])
    if fr.points.shape[0] != sim.pde.n_nodes or not np.allclose(
            fr.points[:, :2], sim.pde.ops.points, rtol=0.0, atol=1e-9):
        raise RunFolderError(f"{run.label(picked[0])}: its points are not the nodes of "
                             f"{folder / MESH} in the solver's order, so it is not a frame "
                             "of this run's mesh.")
    U = np.empty(2 * sim.pde.n_nodes)
    U[0::2], U[1::2] = fr.psi.real, fr.psi.imag
    return sim, U, np.asarray(fr.rho, dtype=float)


def steady(source, frame: str | int = "last", eigs: int = 6, tol: float = 1e-10, *,
           max_iter: int = 50, tau0: float | None = None, sigma: float = 0.1,
           pin: bool = True) -> SteadyState:
    """The steady state nearest a run's frame or a case's initial state, and its spectrum.

    Parameters
    ----------
    source
        A run folder, a case (TOML path, dict or :class:`~fem_granular.case.Case`), or a
        built :class:`~fem_granular.simulation.Simulation`.
    frame
        The frame of a run folder: ``"last"`` (default), ``"first"`` or a number.
    eigs
        How many leading eigenvalues to compute (0 for none).
    tol
        Required residual :math:`\\|R\\|_{M^{-1}}`.
    max_iter, tau0, pin, sigma
        As :func:`newton` and :func:`eigenvalues`.

    Raises
    ------
    fem_granular.errors.InputError
        A bad run folder, frame or case; :class:`SteadyStateError` if Newton's method
        does not converge.
    """
    pde, U, rho = start_from(source, frame)
    return solve(pde, U, rho, eigs=eigs, tol=tol, max_iter=max_iter, tau0=tau0, sigma=sigma,
                 pin=pin)


class _CallableModule(types.ModuleType):
    """``fem_granular.steady`` is this module (however it was imported); calling it calls
    :func:`steady`, so ``fem_granular.steady(run)`` is the function and
    ``fem_granular.steady.solve`` the module's."""

    def __call__(self, *args, **kwargs) -> SteadyState:
        return steady(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
