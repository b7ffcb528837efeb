r"""The radial steady state of an axisymmetric oscillon (Fig. 2): its space, residual and
Newton solver.

A stationary, radially symmetric :math:`\psi(r) = u + iv` with zero density flux has
:math:`\rho = \rho_0 e^{-\eta|\psi|^2}` and solves, on :math:`0 < r < R`,

.. math::

    0 = (\gamma - 1)u - \omega v + \Delta_r u - b\Delta_r v - (q + \rho) u, \qquad
    0 = \omega u - (\gamma + 1)v + b\Delta_r u + \Delta_r v - (q + \rho) v,

with :math:`q = u^2 + v^2` and :math:`\Delta_r f = r^{-1}(r f')'`. The weak form is the 2D
one restricted to radial functions, i.e. every integral carries the weight :math:`r`:

.. math::

    F_u(\phi) = \int_0^R r\,[((\gamma - 1)u - \omega v - (q + \rho)u)\phi - u'\phi'
                + b v'\phi']\,dr,

and likewise :math:`F_v(\chi)`. The boundary terms :math:`[r f'\phi]_0^R` vanish at
:math:`r = 0` through the weight (regularity, :math:`f'(0) = 0`, comes out weakly) and at
:math:`R` by the natural Neumann condition, the container wall. Elements: scikit-fem's
``MeshLine`` with Lagrange P1 or P2 (default P2).

:math:`\rho_0` is fixed either by the far field, :math:`\rho_0 = \mu` (:data:`FAR_FIELD`, the
default: an oscillon in a large container, whose flat surroundings are at the mean
density), or by the mass, :math:`\int_0^R r\rho\,dr = \mu R^2/2` (:data:`FIXED_MASS`: the
disk of radius *R* holds mean density :math:`\mu`; :math:`\rho_0` is then one more
unknown, with that constraint as its equation). The two agree as :math:`R \to \infty`.
The mass deficit is :math:`m = 2\pi\rho_0\int_0^R r(e^{-\eta|\psi|^2} - 1)\,dr`.

Newton's method solves :math:`F = 0` with the exact Jacobian assembled from scikit-fem
forms; pseudo-transient steps (:math:`(M/\tau - J)\,\delta = F` with :math:`\tau` growing as
the residual falls) carry a rough initial guess into Newton's basin.

The solution's profile seeds 2D states (:func:`profile_function`); its tail is
:mod:`fem_granular.oscillon.tails`, its stability :mod:`fem_granular.oscillon.stability`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from skfem import (
    Basis,
    BilinearForm,
    ElementLineP1,
    ElementLineP2,
    Functional,
    LinearForm,
    MeshLine,
    asm,
)

from ..model import ModelParams, boltzmann_density, psi_linear_blocks, threshold
from ..theory import unstable_phase

FAR_FIELD = "far-field"
FIXED_MASS = "mass"
_MODES = (FAR_FIELD, FIXED_MASS)

#: The parameters of Fig. 2.
FIG2 = ModelParams(gamma=1.8, omega=1.0, b=2.0, alpha=1.0, beta=1 / 2.78, mu=0.527,
                   given_eta=True)


# ----------------------------------------------------------------------------- forms
# All integrals carry the weight r = w.x[0]: the 2D integral of a radial function / 2 pi.


@BilinearForm
def _mass(u, v, w):
    return w.x[0] * u * v


@BilinearForm
def _stiffness(u, v, w):
    return w.x[0] * u.grad[0] * v.grad[0]


@BilinearForm
def _weighted_mass(u, v, w):
    return w.x[0] * w.c * u * v


@BilinearForm
def _weighted_stiffness(u, v, w):
    return w.x[0] * w.c * u.grad[0] * v.grad[0]


@BilinearForm
def _value_times_test_slope(u, v, w):
    return w.x[0] * w.c * u * v.grad[0]


@LinearForm
def _load(v, w):
    return w.x[0] * w.f * v


@Functional
def _integral(w):
    return w.x[0] * w.f


# ----------------------------------------------------------------------------- the space


@dataclass(frozen=True)
class RadialSpace:
    """The 1D finite-element space on :math:`[0, R]` and its constant matrices.

    Attributes
    ----------
    R, h, order
        Radius, element length, polynomial degree (1 or 2).
    basis
        The scikit-fem basis; its dofs are in scikit-fem's order.
    M, K
        r-weighted mass :math:`\\int r\\phi_j\\phi_i` and stiffness
        :math:`\\int r\\phi_j'\\phi_i'`.
    order_r
        Permutation sorting the dofs by radius; ``r = basis.doflocs[0][order_r]``.
    """

    R: float
    h: float
    order: int
    basis: Basis
    M: sp.csr_matrix
    K: sp.csr_matrix
    order_r: np.ndarray

    @property
    def n(self) -> int:
        """Number of dofs of one scalar field."""
        return self.basis.N

    @property
    def r(self) -> np.ndarray:
        """Dof radii, increasing."""
        return self.basis.doflocs[0][self.order_r]

    def at(self, f: np.ndarray) -> object:
        """A dof vector interpolated at the quadrature points (value and derivative)."""
        return self.basis.interpolate(f)

    def integral(self, values: np.ndarray) -> float:
        r""":math:`\int_0^R r f\,dr` of quadrature-point values ``values``."""
        return float(asm(_integral, self.basis, f=values))

    def weighted_mass(self, c: np.ndarray) -> sp.csr_matrix:
        r""":math:`\int r c\,\phi_j\phi_i` for quadrature-point values ``c``."""
        return asm(_weighted_mass, self.basis, c=c).tocsr()

    def weighted_stiffness(self, c: np.ndarray) -> sp.spmatrix:
        r""":math:`\int r c\,\phi_j'\phi_i'` for quadrature-point values ``c``."""
        return asm(_weighted_stiffness, self.basis, c=c)

    def value_times_test_slope(self, c: np.ndarray) -> sp.spmatrix:
        r""":math:`\int r c\,\phi_j\phi_i'` for quadrature-point values ``c``."""
        return asm(_value_times_test_slope, self.basis, c=c)

    def load(self, f: np.ndarray) -> np.ndarray:
        r""":math:`\int r f\phi_i` for quadrature-point values ``f``."""
        return asm(_load, self.basis, f=f)


def radial_space(R: float, h: float, order: int = 2) -> RadialSpace:
    """Uniform elements of length about ``h`` on :math:`[0, R]`, degree ``order``.

    Quadrature of degree ``4 order + 4`` integrates the polynomial terms exactly and
    :math:`e^{-\\eta q}` to well below the discretisation error.
    """
    if order not in (1, 2):
        raise ValueError(f"order must be 1 or 2, not {order}")
    n_el = max(int(np.ceil(R / h - 1e-9)), 1)
    mesh = MeshLine(np.linspace(0.0, R, n_el + 1))
    element = ElementLineP2() if order == 2 else ElementLineP1()
    basis = Basis(mesh, element, intorder=4 * order + 4)
    return RadialSpace(R, R / n_el, order, basis, asm(_mass, basis).tocsr(),
                       asm(_stiffness, basis).tocsr(), np.argsort(basis.doflocs[0]))


# ----------------------------------------------------------------------------- residual


def linear_blocks(space: RadialSpace, p: ModelParams) -> sp.csr_matrix:
    """The constant linear part of the (u, v) residual, a 2x2 block operator: the model's
    blocks (:func:`fem_granular.model.psi_linear_blocks`) on the r-weighted M and K."""
    B0, B2 = psi_linear_blocks(p)
    M, K = space.M, space.K
    return sp.bmat([[B0[i, j] * M + B2[i, j] * K for j in range(2)] for i in range(2)]).tocsr()


def quadrature_fields(space: RadialSpace, U: np.ndarray) -> tuple[object, object]:
    n = space.n
    return space.at(U[:n]), space.at(U[n:2 * n])


def residual_and_jacobian(space: RadialSpace, p: ModelParams, X: np.ndarray, mode: str,
                           jac: bool = True) -> tuple[np.ndarray, sp.csr_matrix | None]:
    r"""Residual :math:`F(X)` and its Jacobian; ``X = [u, v]`` or ``[u, v, rho0]``.

    With :data:`FIXED_MASS` the last equation is
    :math:`(\int r\rho_0 e^{-\eta q}\,dr - \mu R^2/2)/(R^2/2) = 0`.
    """
    n, eta = space.n, p.eta
    fu, fv = quadrature_fields(space, X)
    u, v = np.asarray(fu), np.asarray(fv)
    rho0 = X[2 * n] if mode == FIXED_MASS else p.mu
    g = boltzmann_density(u**2 + v**2, eta)
    rho = rho0 * g
    c = u**2 + v**2 + rho
    L = linear_blocks(space, p)
    F = L @ X[:2 * n] - np.concatenate([space.load(c * u), space.load(c * v)])
    area = space.R**2 / 2
    if mode == FIXED_MASS:
        F = np.append(F, (rho0 * space.integral(g) - p.mu * area) / area)
    if not jac:
        return F, None
    s = 1 - eta * rho  # d(q + rho)/dq
    cuu = space.weighted_mass(c + 2 * u**2 * s)
    cuv = space.weighted_mass(2 * u * v * s)
    cvv = space.weighted_mass(c + 2 * v**2 * s)
    J = L - sp.bmat([[cuu, cuv], [cuv, cvv]])
    if mode == FIXED_MASS:
        col = -np.concatenate([space.load(g * u), space.load(g * v)])[:, None]
        row = -2 * eta * rho0 * np.concatenate([space.load(g * u), space.load(g * v)]) / area
        J = sp.bmat([[J, sp.csr_matrix(col)],
                     [sp.csr_matrix(row[None, :]), sp.csr_matrix([[space.integral(g) / area]])]])
    return F, J.tocsr()


def metric(space: RadialSpace, mode: str) -> sp.csr_matrix:
    """Mass matrix of the unknowns (the time derivative of the pseudo-transient steps)."""
    blocks = [space.M, space.M] + ([sp.csr_matrix((1, 1))] if mode == FIXED_MASS else [])
    return sp.block_diag(blocks).tocsr()


# ----------------------------------------------------------------------------- solution


@dataclass
class OscillonSolution:
    r"""A converged radial steady state.

    Attributes
    ----------
    params
        Model parameters.
    space
        The finite-element space it lives in.
    mode
        :data:`FAR_FIELD` (:math:`\rho_0 = \mu`) or :data:`FIXED_MASS`.
    X
        The unknowns in scikit-fem dof order: ``[u, v]`` or ``[u, v, rho0]``.
    residual
        Euclidean norm of the discrete weak residual at ``X``.
    iterations
        Newton (and pseudo-transient) iterations taken.
    """

    params: ModelParams
    space: RadialSpace
    mode: str
    X: np.ndarray
    residual: float
    iterations: int = 0

    @property
    def r(self) -> np.ndarray:
        """Dof radii, increasing (the disk's radius is :attr:`R`)."""
        return self.space.r

    @property
    def psi(self) -> np.ndarray:
        """Complex :math:`\\psi` at :attr:`r`."""
        n, o = self.space.n, self.space.order_r
        return self.X[:n][o] + 1j * self.X[n:2 * n][o]

    @property
    def rho0(self) -> float:
        """Far-field density :math:`\\rho_0`."""
        return float(self.X[2 * self.space.n]) if self.mode == FIXED_MASS else self.params.mu

    @property
    def rho(self) -> np.ndarray:
        """:math:`\\rho = \\rho_0 e^{-\\eta|\\psi|^2}` at :attr:`r`."""
        return boltzmann_density(np.abs(self.psi) ** 2, self.params.eta, self.rho0)

    @property
    def psi0(self) -> float:
        """:math:`|\\psi(0)|`."""
        return float(abs(self.psi[0]))

    @property
    def mass_deficit(self) -> float:
        r""":math:`m = 2\pi\rho_0\int_0^R r(e^{-\eta|\psi|^2} - 1)\,dr` (negative: a deficit)."""
        fu, fv = quadrature_fields(self.space, self.X)
        g = boltzmann_density(np.asarray(fu) ** 2 + np.asarray(fv) ** 2, self.params.eta)
        return 2 * np.pi * self.rho0 * self.space.integral(g - 1)

    @property
    def R(self) -> float:
        """Radius of the disk."""
        return self.space.R

    @property
    def mean_density(self) -> float:
        r"""Mean density of the disk, :math:`\int r\rho\,dr / (R^2/2)`."""
        return self.rho0 + self.mass_deficit / (np.pi * self.R**2)


def initial_guess(space: RadialSpace, p: ModelParams, amplitude: float = 1.0,
                  width: float = 4.0) -> np.ndarray:
    r"""A Gaussian :math:`A e^{i\phi} e^{-r^2/w^2}` in the phase of the growing mode at
    :math:`k_c` (:func:`fem_granular.theory.unstable_phase`), as ``[u, v]``."""
    r = space.basis.doflocs[0]
    phase = unstable_phase(threshold(p).k_c, p)
    bump = amplitude * np.exp(-(r**2) / width**2)
    return np.concatenate([np.cos(phase) * bump, np.sin(phase) * bump])


class ConvergenceError(RuntimeError):
    """Newton's method (or the continuation corrector) did not converge."""


def _newton(fun: Callable[[np.ndarray, bool], tuple[np.ndarray, sp.csr_matrix | None]],
            X: np.ndarray, metric: sp.csr_matrix, tol: float, max_iter: int,
            tau0: float | None) -> tuple[np.ndarray, float, int]:
    """Newton with backtracking; with ``tau0``, pseudo-transient steps first.

    The pseudo time step grows as the residual falls (switched evolution relaxation,
    :math:`\\tau_{k+1} = \\tau_k \\|F_{k-1}\\|/\\|F_k\\|`), so the iteration becomes
    Newton's method near the solution.
    """
    F, J = fun(X, True)
    norm = float(np.linalg.norm(F))
    tau = tau0
    for it in range(1, max_iter + 1):
        if norm < tol:
            return X, norm, it - 1
        A = J if tau is None else J - metric / tau
        dX = -spla.spsolve(A.tocsc(), F)
        step = 1.0
        while True:
            F_new, _ = fun(X + step * dX, False)
            new = float(np.linalg.norm(F_new))
            if new < norm or step < 1e-3 or tau is not None:
                break
            step /= 2
        X = X + step * dX
        F, J = fun(X, True)
        previous, norm = norm, float(np.linalg.norm(F))
        if tau is not None:
            tau = tau * previous / max(norm, 1e-300)
            if tau > 1e8:
                tau = None
    if norm < tol:
        return X, norm, max_iter
    raise ConvergenceError(f"no convergence in {max_iter} iterations: residual {norm:.3g}")


def solve(params: ModelParams, R: float = 60.0, h: float = 0.1, *, order: int = 2,
          mode: str = FAR_FIELD, guess: np.ndarray | Callable | None = None,
          tol: float = 1e-10, max_iter: int = 200, tau0: float | None = 1.0,
          space: RadialSpace | None = None) -> OscillonSolution:
    r"""Solve for the stationary axisymmetric oscillon.

    Parameters
    ----------
    params
        Model parameters (:math:`\eta = \alpha/\beta` sets the density profile).
    R, h, order
        Disk radius, element length and degree of the radial elements.
    mode
        :data:`FAR_FIELD` (:math:`\rho_0 = \mu`, default) or :data:`FIXED_MASS` (mean
        density :math:`\mu` over the disk).
    guess
        Starting ``[u, v]`` dof vector on this space, a callable ``r -> psi`` (complex),
        or ``None`` for :func:`initial_guess`.
    tol
        Required Euclidean norm of the discrete residual.
    tau0
        First pseudo-transient step; ``None`` for plain (damped) Newton.
    space
        Reuse a :func:`radial_space` (then ``R``, ``h``, ``order`` are ignored).

    Raises
    ------
    ConvergenceError
        If the residual does not fall below ``tol``, or the iteration lands on the flat
        state :math:`\psi = 0` instead of an oscillon.
    """
    if mode not in _MODES:
        raise ValueError(f"mode must be one of {_MODES}, not {mode!r}")
    space = space if space is not None else radial_space(R, h, order)
    if guess is None:
        X = initial_guess(space, params)
    elif callable(guess):
        psi = guess(space.basis.doflocs[0])
        X = np.concatenate([psi.real, psi.imag])
    else:
        X = np.asarray(guess, dtype=float)[:2 * space.n].copy()
    if mode == FIXED_MASS:
        X = np.append(X, params.mu)

    def fun(Y: np.ndarray, jac: bool) -> tuple[np.ndarray, sp.csr_matrix | None]:
        return residual_and_jacobian(space, params, Y, mode, jac)

    X, res, its = _newton(fun, X, metric(space, mode), tol, max_iter, tau0)
    sol = OscillonSolution(params, space, mode, X, res, its)
    if np.max(np.abs(sol.psi)) < 1e-6:
        raise ConvergenceError(
            f"converged to the flat state psi = 0 (|psi(0)| = {sol.psi0:.2g}), not to an "
            "oscillon; try a gamma closer to gamma_c (from Python, solve(..., guess=...) "
            "also takes a starting profile)")
    return sol


def profile_function(sol: OscillonSolution) -> Callable[[np.ndarray], tuple[np.ndarray,
                                                                              np.ndarray]]:
    r"""The radial solution as a function of :math:`r`, for seeding 2D states.

    Returns
    -------
    callable
        ``f(r) -> (psi, rho)``: complex :math:`\psi(r)` interpolated in the finite-element
        space, and :math:`\rho = \rho_0 e^{-\eta|\psi|^2}`; beyond *R*, :math:`\psi = 0`
        and :math:`\rho = \rho_0` (the flat far field).
    """
    space, n = sol.space, sol.space.n
    u_dofs, v_dofs = sol.X[:n].copy(), sol.X[n:2 * n].copy()
    rho0, eta = sol.rho0, sol.params.eta

    def f(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        r = np.asarray(r, dtype=float)
        flat = r.ravel()
        inside = flat <= space.R
        psi = np.zeros(flat.size, dtype=complex)
        if inside.any():
            P = space.basis.probes(flat[inside][None, :])
            psi[inside] = P @ u_dofs + 1j * (P @ v_dofs)
        psi = psi.reshape(r.shape)
        return psi, boltzmann_density(np.abs(psi) ** 2, eta, rho0)

    return f


@dataclass(frozen=True)
class RadialProfile:
    r"""The radial oscillon :math:`\phi(r)` and :math:`\phi'(r)` tabulated on a fine grid.

    Linear interpolation on a grid of step :math:`\delta` errs by
    :math:`|\phi''|\delta^2/8`: with :math:`|\phi''| \le 0.02` and :math:`\delta = 0.005`,
    :math:`6\times10^{-8}`, far below what the fits resolve. :math:`\phi'` is the central
    difference of the table. Beyond the table :math:`\phi = 0`, as in the seed.
    """

    r: np.ndarray
    phi: np.ndarray
    dphi: np.ndarray

    @classmethod
    def of(cls, profile: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
           extent: float, step: float = 0.005) -> RadialProfile:
        """Tabulate ``profile(r) -> (psi, rho)`` (as :func:`fem_granular.initial.
        oscillon_profile` returns it) on :math:`0 \\le r \\le` ``extent``."""
        r = np.arange(0.0, extent + step / 2, step)
        phi = profile(r)[0]
        return cls(r, phi, np.gradient(phi, step))

    def __call__(self, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:math:`(\\phi(r), \\phi'(r))`, complex."""
        def at(table: np.ndarray) -> np.ndarray:
            return (np.interp(r, self.r, table.real, right=0.0)
                    + 1j * np.interp(r, self.r, table.imag, right=0.0))
        return at(self.phi), at(self.dphi)
