r"""Axisymmetric oscillons: radial steady states, their stability, and their branch (Figs. 2-3).

Steady states
-------------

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

Tails
-----

Linearising about :math:`\psi = 0,\ \rho = \rho_0`, a radial solution behaves as
:math:`K_0(\kappa r) \sim \sqrt{\pi/(2\kappa r)}\, e^{-\kappa r}`, where :math:`P = \kappa^2`
turns the Fourier symbol :math:`k^2 \to -P` into a neutral mode, :math:`(1 + \rho_0 - P)^2
+ (\omega + bP)^2 = \gamma^2`, i.e.

.. math:: P = -k_c^2 \pm \sqrt{\frac{\gamma^2 - \gamma_c^2}{1 + b^2}}

(the paper's formula, with :math:`p = -\kappa`; it holds with :math:`k_c, \gamma_c` of
:math:`\rho_0`). For :math:`\gamma < \gamma_c` the root is imaginary, so
:math:`p = -\sqrt{P}` is complex: the tail decays at :math:`-\mathrm{Re}\,p` and oscillates
with wavenumber :math:`|\mathrm{Im}\,p|`.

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
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.special import iv, kv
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

from .errors import InputError
from .model import (
    ModelParams,
    boltzmann_density,
    psi_linear_blocks,
    supercriticality,
    threshold,
)
from .theory import unstable_phase
from .validation import real

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "FAR_FIELD",
    "FIG2",
    "FIXED_MASS",
    "Branch",
    "BranchPoint",
    "ConvergenceError",
    "Fold",
    "OscillonSolution",
    "RadialSpace",
    "Spectrum",
    "TailFit",
    "continue_branch",
    "convergence_study",
    "fig3_params",
    "initial_guess",
    "linearisation",
    "model_params",
    "plot_branch",
    "plot_profile",
    "predicted_tail_exponent",
    "profile_function",
    "radial_space",
    "slaved_stability",
    "solve",
    "stability",
    "stable_points",
    "tail_fit",
    "write_csv",
]

FAR_FIELD = "far-field"
FIXED_MASS = "mass"
_MODES = (FAR_FIELD, FIXED_MASS)


def model_params(gamma: float, mu: float, b: float, omega: float, alpha: float,
                 eta: float) -> ModelParams:
    r"""Model parameters from the command line's values, with :math:`\beta = \alpha/\eta`.

    Checked like the case file's ``[model]`` (:mod:`fem_granular.validation`).

    Raises
    ------
    InputError
        If ``alpha`` or ``eta`` is not positive, ``gamma`` or ``mu`` is negative, or any
        value is not finite.
    """
    def flag(name: str, value: float, low: float | None = None, strict: bool = False) -> float:
        return real(f"--{name}", value, low=low, strict=strict, error=InputError)

    return ModelParams(gamma=flag("gamma", gamma, 0), omega=flag("omega", omega),
                       b=flag("b", b), alpha=flag("alpha", alpha, 0, strict=True),
                       beta=alpha / flag("eta", eta, 0, strict=True),
                       mu=flag("mu", mu, 0), given_eta=True)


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

    def integrate(self, values: np.ndarray) -> float:
        r""":math:`\int_0^R r f\,dr` of quadrature-point values ``values``."""
        return float(asm(_integral, self.basis, f=values))

    def weighted_mass(self, c: np.ndarray) -> sp.csr_matrix:
        r""":math:`\int r c\,\phi_j\phi_i` for quadrature-point values ``c``."""
        return asm(_weighted_mass, self.basis, c=c).tocsr()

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


def _linear_blocks(space: RadialSpace, p: ModelParams) -> sp.csr_matrix:
    """The constant linear part of the (u, v) residual, a 2x2 block operator: the model's
    blocks (:func:`fem_granular.model.psi_linear_blocks`) on the r-weighted M and K."""
    B0, B2 = psi_linear_blocks(p)
    M, K = space.M, space.K
    return sp.bmat([[B0[i, j] * M + B2[i, j] * K for j in range(2)] for i in range(2)]).tocsr()


def _fields(space: RadialSpace, U: np.ndarray) -> tuple[object, object]:
    n = space.n
    return space.at(U[:n]), space.at(U[n:2 * n])


def _residual_and_jacobian(space: RadialSpace, p: ModelParams, X: np.ndarray, mode: str,
                           jac: bool = True) -> tuple[np.ndarray, sp.csr_matrix | None]:
    r"""Residual :math:`F(X)` and its Jacobian; ``X = [u, v]`` or ``[u, v, rho0]``.

    With :data:`FIXED_MASS` the last equation is
    :math:`(\int r\rho_0 e^{-\eta q}\,dr - \mu R^2/2)/(R^2/2) = 0`.
    """
    n, eta = space.n, p.eta
    fu, fv = _fields(space, X)
    u, v = np.asarray(fu), np.asarray(fv)
    rho0 = X[2 * n] if mode == FIXED_MASS else p.mu
    g = boltzmann_density(u**2 + v**2, eta)
    rho = rho0 * g
    c = u**2 + v**2 + rho
    L = _linear_blocks(space, p)
    F = L @ X[:2 * n] - np.concatenate([space.load(c * u), space.load(c * v)])
    area = space.R**2 / 2
    if mode == FIXED_MASS:
        F = np.append(F, (rho0 * space.integrate(g) - p.mu * area) / area)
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
                     [sp.csr_matrix(row[None, :]), sp.csr_matrix([[space.integrate(g) / area]])]])
    return F, J.tocsr()


def _metric(space: RadialSpace, mode: str) -> sp.csr_matrix:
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
    def R(self) -> float:
        """Radius of the disk."""
        return self.space.R

    @property
    def r(self) -> np.ndarray:
        """Dof radii, increasing."""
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
        fu, fv = _fields(self.space, self.X)
        g = boltzmann_density(np.asarray(fu) ** 2 + np.asarray(fv) ** 2, self.params.eta)
        return 2 * np.pi * self.rho0 * self.space.integrate(g - 1)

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
        return _residual_and_jacobian(space, params, Y, mode, jac)

    X, res, its = _newton(fun, X, _metric(space, mode), tol, max_iter, tau0)
    sol = OscillonSolution(params, space, mode, X, res, its)
    if np.max(np.abs(sol.psi)) < 1e-6:
        raise ConvergenceError(
            f"converged to the flat state psi = 0 (|psi(0)| = {sol.psi0:.2g}), not to an "
            "oscillon; try a larger initial amplitude or a gamma closer to gamma_c")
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


# ----------------------------------------------------------------------------- tails


def predicted_tail_exponent(params: ModelParams, rho0: float | None = None) -> complex:
    r"""The decaying tail exponent :math:`p` (:math:`\mathrm{Re}\,p < 0 \le \mathrm{Im}\,p`).

    :math:`p^2 = P = -k_c^2 + \sqrt{(\gamma^2 - \gamma_c^2)/(1 + b^2)}` with :math:`k_c,
    \gamma_c` of the far-field density ``rho0`` (default :math:`\mu`). For
    :math:`\gamma < \gamma_c` the square root is :math:`+i\sqrt{(\gamma_c^2 - \gamma^2)/(1 +
    b^2)}`; the other sign gives the complex conjugate, the same real tail.
    """
    rho0 = params.mu if rho0 is None else rho0
    th = threshold(params, rho0)
    root = np.sqrt(complex((params.gamma**2 - th.gamma_c**2) / (1 + params.b**2)))
    p = -np.sqrt(-th.k_c**2 + root)
    return complex(p.real, abs(p.imag))


@dataclass(frozen=True)
class TailFit:
    r"""The oscillating tail measured from a solution.

    Attributes
    ----------
    p
        Measured :math:`p`, from the fit :math:`\psi \approx \mathrm{Re}[C K_0(-pr)] +
        \mathrm{Re}[D I_0(-pr)]` (component-wise, the :math:`I_0` part being the reflection
        from the wall) on ``window``.
    p_asymptotic
        Measured :math:`p` from the plain fit :math:`\sqrt r\,\psi \approx \mathrm{Re}[C
        e^{pr}] + \mathrm{Re}[D e^{-pr}]` (the :math:`r^{-1/2}e^{pr}` form of the paper).
    p_predicted
        :func:`predicted_tail_exponent` at the solution's :math:`\rho_0`.
    window
        The radii fitted.
    misfit
        Relative root-mean-square misfit of the Bessel fit.
    """

    p: complex
    p_asymptotic: complex
    p_predicted: complex
    window: tuple[float, float]
    misfit: float


def _tail_columns(kind: str, p: complex, r: np.ndarray) -> np.ndarray:
    """Real basis functions of the two-sided tail: decaying and reflected, Re and Im parts."""
    if kind == "bessel":
        z = -p * r
        # scaled so that neither column under- or overflows across the window
        dec, ref = kv(0, z) / kv(0, z[0]), iv(0, z) / iv(0, z[-1])
    else:
        dec, ref = np.exp(p * (r - r[0])), np.exp(-p * (r - r[-1]))
    return np.stack([dec.real, dec.imag, ref.real, ref.imag], axis=1)


def _misfit(kind: str, p: complex, r: np.ndarray, Y: np.ndarray) -> np.ndarray:
    A = _tail_columns(kind, p, r)
    coef, *_ = np.linalg.lstsq(A, Y, rcond=None)
    return (Y - A @ coef).ravel()


def tail_fit(sol: OscillonSolution, window: tuple[float, float] | None = None) -> TailFit:
    r"""Fit the decay of :math:`\psi` at large *r* and compare with the linear prediction.

    Both components :math:`u, v` share the exponent; for each trial :math:`p` the four
    real amplitudes per component are a linear least-squares fit (variable projection),
    and :math:`p` minimises the misfit (``scipy.optimize.least_squares``). The start is the
    prediction's magnitude with a generic phase, so the fit is not steered onto it.
    ``window`` defaults to :math:`[R/2, R]`, where the nonlinear terms,
    :math:`O(|\psi|^2)` relative, are below :math:`10^{-5}` of the linear ones.
    """
    from scipy.optimize import least_squares

    lo, hi = window if window is not None else (sol.R / 2, sol.R)
    keep = (sol.r >= lo) & (sol.r <= hi)
    r, psi = sol.r[keep], sol.psi[keep]
    pred = predicted_tail_exponent(sol.params, sol.rho0)
    out = {}
    for kind, Y in (("bessel", np.stack([psi.real, psi.imag], axis=1)),
                    ("exp", np.sqrt(r)[:, None] * np.stack([psi.real, psi.imag], axis=1))):
        scale = np.linalg.norm(Y)
        start = abs(pred) * np.array([-0.5, 0.8])
        fit = least_squares(lambda x, k=kind, Y=Y, s=scale: _misfit(k, complex(*x), r, Y) / s,
                            start, xtol=1e-14, ftol=1e-14, gtol=1e-14)
        out[kind] = (complex(fit.x[0], abs(fit.x[1])), float(np.sqrt(2 * fit.cost / Y.size)))
    return TailFit(out["bessel"][0], out["exp"][0], pred, (float(r[0]), float(r[-1])),
                   out["bessel"][1])


# ----------------------------------------------------------------------------- stability


def linearisation(sol: OscillonSolution) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    r"""The full linearisation :math:`(J, M)` about ``sol`` for :math:`x = (u', v', \rho')`.

    Rows and columns are blocks of scikit-fem dofs, :math:`u', v', \rho'`. The base density
    :math:`\rho_s = \rho_0 e^{-\eta q_0}` is evaluated exactly at the quadrature points, so
    its flux :math:`\alpha\rho_s q_0' + \beta\rho_s'` vanishes there and the base state is an
    exact steady state of the discretised full dynamics.
    """
    space, p = sol.space, sol.params
    fu, fv = _fields(space, sol.X)
    u, v, du, dv = np.asarray(fu), np.asarray(fv), fu.grad[0], fv.grad[0]
    q = u**2 + v**2
    rho = boltzmann_density(q, p.eta, sol.rho0)
    W = space.weighted_mass
    b = space.basis
    Wpsi = sp.bmat([[W(q + rho + 2 * u**2), W(2 * u * v)], [W(2 * u * v), W(q + rho + 2 * v**2)]])
    Jpsi = _linear_blocks(space, p) - Wpsi
    # psi rows, rho' column: -rho' psi0
    Jpr = sp.vstack([-W(u), -W(v)])
    # rho rows: -(alpha rho' q0_r + alpha rho_s q'_r + beta rho'_r, phi_r), q' = 2(u0 u' + v0 v')
    dq = 2 * (u * du + v * dv)

    def coupling(f: np.ndarray, df: np.ndarray) -> sp.csr_matrix:
        # -(2 alpha rho_s (f' u' + f u'_r), phi_r)
        return -(asm(_value_times_test_slope, b, c=2 * p.alpha * rho * df)
                 + asm(_weighted_stiffness, b, c=2 * p.alpha * rho * f))

    Jrr = -(asm(_value_times_test_slope, b, c=p.alpha * dq) + p.beta * space.K)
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


def _eigs_near(A: sp.csc_matrix, B: sp.csc_matrix, shifts: tuple[float, ...], k: int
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
    lam = _eigs_near(A, B, shifts, k)
    return Spectrum(lam[np.argsort(-lam.real)])


# ----------------------------------------------------------------------------- continuation


def fig3_params(gamma: float) -> ModelParams:
    r"""Fig. 3's family: :math:`\mu = 0.527`, :math:`b = 2`, :math:`\omega = \alpha = 1`,
    :math:`\eta = 5/\gamma` (so :math:`\beta = \alpha/\eta = \gamma/5`)."""
    return ModelParams(gamma=gamma, omega=1.0, b=2.0, alpha=1.0, beta=gamma / 5.0, mu=0.527,
                       given_eta=True)


@dataclass
class BranchPoint:
    r"""One converged point of a branch.

    Attributes
    ----------
    gamma, psi0, mass_deficit, rho0
        Drive, :math:`|\psi(0)|`, *m* and far-field density.
    tangent_gamma
        :math:`d\gamma/ds` of the unit tangent (its sign change marks a fold).
    lam
        Largest real part of the full (mass-conserving) spectrum, :func:`stability`.
    lam_slaved
        Largest real part of the spectrum with the density slaved,
        :math:`\rho = \rho_0 e^{-\eta|\psi|^2}` at fixed :math:`\rho_0` (the Jacobian of the
        steady problem, :math:`\beta \to \infty`): it vanishes exactly at the folds.
    solution
        The solution itself.
    """

    gamma: float
    psi0: float
    mass_deficit: float
    rho0: float
    tangent_gamma: float
    solution: OscillonSolution
    lam: float = float("nan")
    lam_slaved: float = float("nan")

    @property
    def stable(self) -> bool:
        """All eigenvalues of the full linearisation in the left half-plane."""
        return bool(self.lam < 0)


@dataclass(frozen=True)
class Fold:
    """A fold (saddle-node) of a branch, :math:`d\\gamma/ds = 0`, between the branch points
    ``index`` and ``index + 1``; ``solution`` is the solution there."""

    gamma: float
    psi0: float
    mass_deficit: float
    index: int
    solution: OscillonSolution


@dataclass
class Branch:
    """A continued branch: its points in arclength order, its folds, its zero crossings."""

    points: list[BranchPoint]
    folds: list[Fold]
    crossings: list[float] = field(default_factory=list)
    start: int = 0

    def bounding_folds(self) -> tuple[Fold | None, Fold | None]:
        r"""The folds nearest the starting point on either side: :math:`\gamma_{c1}` and
        :math:`\gamma_{c2}` when the start is on the stable oscillon."""
        before = [f for f in self.folds if f.index < self.start]
        after = [f for f in self.folds if f.index >= self.start]
        return (before[-1] if before else None, after[0] if after else None)

    def table(self) -> list[dict[str, float | int]]:
        """One row per point: gamma, eta, |psi(0)|, m, rho0, lambda, lambda_slaved, stable."""
        return [{"gamma": q.gamma, "eta": q.solution.params.eta, "psi0": q.psi0,
                 "mass_deficit": q.mass_deficit, "rho0": q.rho0, "lambda": q.lam,
                 "lambda_slaved": q.lam_slaved, "stable": int(q.stable)} for q in self.points]


def _bordered(J: sp.csr_matrix, column: np.ndarray, row: np.ndarray) -> sp.csc_matrix:
    """``[[J, column], [row]]``: the Jacobian of the system extended by gamma and one equation."""
    return sp.vstack([sp.hstack([J, sp.csr_matrix(column[:, None])]),
                      sp.csr_matrix(row[None, :])]).tocsc()


def write_csv(rows: list[dict], path: str) -> None:
    """Write table rows (dicts with the same keys) as CSV."""
    import csv

    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


class _Continuation:
    """Pseudo-arclength continuation in gamma of the steady problem of one space and mode.

    Unknowns ``Y = [X, gamma]``; the arclength metric is the r-weighted L2 norm for
    ``(u, v)`` plus plain squares for ``rho0`` and ``gamma``.
    """

    def __init__(self, params_of: Callable[[float], ModelParams], space: RadialSpace,
                 mode: str, tol: float) -> None:
        self.params_of, self.space, self.mode, self.tol = params_of, space, mode, tol
        W = _metric(space, mode).tolil()
        if mode == FIXED_MASS:
            W[-1, -1] = 1.0
        self.W = sp.block_diag([W.tocsr(), sp.identity(1)]).tocsr()

    def residual(self, X: np.ndarray, gamma: float, jac: bool = True
                 ) -> tuple[np.ndarray, sp.csr_matrix | None]:
        return _residual_and_jacobian(self.space, self.params_of(gamma), X, self.mode, jac)

    def d_gamma(self, X: np.ndarray, gamma: float) -> np.ndarray:
        # central difference: F is smooth in gamma; the error (~1e-10) is far below what
        # the tangents and fold locations need
        d = 1e-6
        return (self.residual(X, gamma + d, False)[0]
                - self.residual(X, gamma - d, False)[0]) / (2 * d)

    def tangent(self, Y: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """Unit tangent at ``Y``, oriented along ``previous``."""
        X, gamma = Y[:-1], Y[-1]
        _, J = self.residual(X, gamma)
        A = _bordered(J, self.d_gamma(X, gamma), self.W @ previous)
        rhs = np.zeros(Y.size)
        rhs[-1] = 1.0
        t = spla.spsolve(A, rhs)
        return t / np.sqrt(t @ (self.W @ t))

    def correct(self, Y0: np.ndarray, t: np.ndarray, sigma: float, max_iter: int = 10
                ) -> tuple[np.ndarray, int]:
        """Solve :math:`F(Y) = 0`, :math:`\\langle t, Y - Y_0\\rangle_W = \\sigma` from the
        predictor :math:`Y_0 + \\sigma t`."""
        Y = Y0 + sigma * t
        Wt = self.W @ t
        first = None
        # a diverging corrector (too long a step) overflows before it is caught: quietly
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", spla.MatrixRankWarning)
            for it in range(max_iter):
                X, gamma = Y[:-1], Y[-1]
                F, J = self.residual(X, gamma)
                G = np.append(F, Wt @ (Y - Y0) - sigma)
                norm = float(np.linalg.norm(G))
                first = norm if first is None else first
                if norm < self.tol:
                    return Y, it
                if not np.isfinite(norm) or norm > 1e3 * max(first, 1e-8):
                    break
                Y = Y - spla.spsolve(_bordered(J, self.d_gamma(X, gamma), Wt), G)
        raise ConvergenceError(f"corrector: residual {norm:.3g} after {it + 1} iterations")

    def point(self, Y: np.ndarray, t: np.ndarray, eigen: bool) -> BranchPoint:
        X, gamma = Y[:-1], float(Y[-1])
        p = self.params_of(gamma)
        F, J = self.residual(X, gamma)
        sol = OscillonSolution(p, self.space, self.mode, X.copy(), float(np.linalg.norm(F)))
        q = BranchPoint(gamma, sol.psi0, sol.mass_deficit, sol.rho0, float(t[-1]), sol)
        if eigen:
            q.lam = stability(sol).largest.real
            q.lam_slaved = slaved_stability(sol).real
        return q


def slaved_stability(sol: OscillonSolution, k: int = 8,
                     shifts: tuple[float, ...] = (0.0, 0.3)) -> complex:
    r"""Largest eigenvalue of :math:`J_s x = \lambda M x`, :math:`J_s` the Jacobian of the
    far-field steady problem (density slaved at fixed :math:`\rho_0`)."""
    _, J = _residual_and_jacobian(sol.space, sol.params, sol.X[:2 * sol.space.n], FAR_FIELD)
    lam = _eigs_near(J.tocsc(), _metric(sol.space, FAR_FIELD).tocsc(), shifts, k)
    return complex(lam[np.argmax(lam.real)])


#: Successive unit tangents closer than this (cosine) are accepted as the same branch.
MIN_TANGENT_COSINE = 0.98


def continue_branch(start: OscillonSolution,
                    params_of: Callable[[float], ModelParams] = fig3_params, *,
                    ds: float = 0.05, ds_max: float = 0.1,
                    gamma_range: tuple[float, float] = (1.6, 1.86),
                    psi0_min: float = 0.1, max_steps: int = 400, max_folds: int = 1,
                    eigen: bool = True,
                    tol: float = 1e-10) -> Branch:
    r"""Pseudo-arclength continuation in :math:`\gamma` from ``start``, both directions.

    Parameters
    ----------
    start
        A converged solution; its ``params.gamma`` is the starting drive, and
        ``params_of(gamma)`` gives the parameters along the branch (default: Fig. 3's
        :math:`\eta = 5/\gamma`). Its space and mode are kept.
    ds, ds_max
        First and largest arclength step (r-weighted L2 norm of :math:`\psi` plus
        :math:`\gamma`); the step grows by 1.5 after an easy corrector and halves on failure.
    gamma_range, psi0_min, max_steps, max_folds
        Stop a direction when :math:`\gamma` leaves the range, :math:`|\psi(0)|` falls below
        ``psi0_min`` (the branch approaching the flat state needs an ever wider disk), after
        ``max_steps`` points, or at the first point past ``max_folds`` folds.
    eigen
        Compute the spectra (:func:`stability`, :func:`slaved_stability`) at every point,
        and the zero crossings of :math:`\lambda`.

    Returns
    -------
    Branch
        Points ordered along the branch, folds refined to the arclength where
        :math:`d\gamma/ds = 0` (``scipy.optimize.brentq`` to :math:`10^{-10}` in arclength;
        :math:`\gamma` is stationary there, so its error is quadratically smaller), and the
        drives where :math:`\lambda` changes sign (brentq on the same parametrisation).
    """
    from scipy.optimize import brentq

    cont = _Continuation(params_of, start.space, start.mode, tol)
    X0 = start.X
    if abs(params_of(start.params.gamma).eta - start.params.eta) > 1e-12:
        X0 = solve(params_of(start.params.gamma), guess=start.X, space=start.space,
                   mode=start.mode).X
    Y0 = np.append(X0, start.params.gamma)
    e_gamma = np.zeros(Y0.size)
    e_gamma[-1] = 1.0
    t0 = cont.tangent(Y0, e_gamma)
    halves: list[list[tuple[np.ndarray, np.ndarray, float]]] = []
    for direction in (-1.0, 1.0):
        Y, t, step, turns = Y0, direction * t0, ds, 0
        chain = [(Y, t, 0.0)]
        while len(chain) < max_steps:
            try:
                Y_new, its = cont.correct(Y, t, step)
                t_new = cont.tangent(Y_new, t)
                # a sharp turn of the tangent means the corrector jumped to another branch
                ok = t_new @ (cont.W @ t) > MIN_TANGENT_COSINE
            except (ConvergenceError, RuntimeError):
                ok = False
            if not ok:
                step /= 2
                if step < 1e-6:
                    break
                continue
            Y, t = Y_new, t_new
            chain.append((Y, t, step))
            step = min(step * 1.5, ds_max) if its <= 3 else step
            gamma, psi0 = Y[-1], OscillonSolution(params_of(Y[-1]), start.space, start.mode,
                                                  Y[:-1], 0.0).psi0
            turns += np.sign(t[-1]) != np.sign(chain[-2][1][-1])
            if (not gamma_range[0] <= gamma <= gamma_range[1] or psi0 < psi0_min
                    or turns > max_folds):
                break
        halves.append(chain)
    # one chain in arclength order: the first half reversed (tangents flipped), then the second
    back = [(Y, -t, s) for Y, t, s in halves[0][::-1]]
    chain = back + halves[1][1:]
    points = [cont.point(Y, t, eigen) for Y, t, _ in chain]

    def refine(i: int, quantity: Callable[[np.ndarray, np.ndarray], float],
               xtol: float) -> np.ndarray:
        Yi, ti, _ = chain[i]
        span = ti @ (cont.W @ (chain[i + 1][0] - Yi))

        def f(sigma: float) -> float:
            Y = cont.correct(Yi, ti, sigma)[0] if sigma > 0 else Yi
            return quantity(Y, cont.tangent(Y, ti))

        sigma = brentq(f, 0.0, span, xtol=xtol)
        return cont.correct(Yi, ti, sigma)[0] if sigma > 0 else Yi

    folds = []
    for i in range(len(points) - 1):
        if np.sign(points[i].tangent_gamma) != np.sign(points[i + 1].tangent_gamma):
            Y = refine(i, lambda Y, t: float(t[-1]), 1e-10)
            sol = OscillonSolution(params_of(Y[-1]), start.space, start.mode, Y[:-1], 0.0)
            folds.append(Fold(float(Y[-1]), sol.psi0, sol.mass_deficit, i, sol))
    crossings = []
    if eigen:
        for i in range(len(points) - 1):
            if np.sign(points[i].lam) != np.sign(points[i + 1].lam):
                def lam(Y: np.ndarray, t: np.ndarray) -> float:
                    sol = OscillonSolution(params_of(Y[-1]), start.space, start.mode, Y[:-1],
                                           0.0)
                    return stability(sol).largest.real

                # gamma is not stationary here: 1e-8 in arclength is ~1e-10 in gamma
                crossings.append(float(refine(i, lam, 1e-8)[-1]))
    return Branch(points, folds, crossings, start=len(back) - 1)


# ----------------------------------------------------------------------------- figures


def _figure(width: float, height: float) -> Figure:
    """A figure on the Agg canvas (not pyplot, so a notebook's backend is left alone);
    matplotlib is imported here, on the first figure, not with the solver."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height))
    FigureCanvasAgg(fig)
    return fig


def plot_profile(sol: OscillonSolution, path: str, tail: TailFit | None = None) -> None:
    r"""Fig. 2: :math:`\mathrm{Re}\,\psi`, :math:`\mathrm{Im}\,\psi`; :math:`|\psi|` (log,
    with the fitted tail); :math:`\rho` against *r*."""
    p, r, psi = sol.params, sol.r, sol.psi
    fig = _figure(6, 8)
    ax = fig.subplots(3, 1, sharex=True)
    ax[0].plot(r, psi.real, label=r"Re $\psi$")
    ax[0].plot(r, psi.imag, label=r"Im $\psi$")
    ax[0].axhline(0, color="0.6", lw=0.5)
    ax[0].legend()
    ax[0].set_title(rf"$\gamma$ = {p.gamma:g}, $\mu$ = {p.mu:g}, b = {p.b:g}, "
                    rf"$\omega$ = {p.omega:g}, $\alpha$ = {p.alpha:g}, $\eta$ = {p.eta:.4g}: "
                    rf"$|\psi(0)|$ = {sol.psi0:.6f}, m = {sol.mass_deficit:.4f}", fontsize=8)
    ax[1].semilogy(r, np.abs(psi), label=r"$|\psi|$")
    if tail is not None:
        env = np.abs(kv(0, -tail.p * r[1:]))
        ref = np.searchsorted(r, tail.window[0])
        ax[1].semilogy(r[1:], env * np.abs(psi[ref]) / env[ref - 1], "--",
                       label=rf"$|K_0(-pr)|$, p = {tail.p.real:.5f} + {tail.p.imag:.5f}i")
    ax[1].set_ylim(1e-8, 2)
    ax[1].legend(fontsize=8)
    ax[2].plot(r, sol.rho, color="tab:brown", label=r"$\rho = \rho_0 e^{-\eta|\psi|^2}$")
    ax[2].legend()
    ax[2].set_xlabel("r")
    ax[2].set_xlim(0, min(sol.R, 50))
    fig.tight_layout()
    fig.savefig(path, dpi=150)


def _segments(points: list[BranchPoint]) -> list[tuple[bool, list[BranchPoint]]]:
    """Consecutive runs of equal stability, each sharing its end point with the next."""
    runs: list[tuple[bool, list[BranchPoint]]] = []
    for q in points:
        if runs and runs[-1][0] == q.stable:
            runs[-1][1].append(q)
        else:
            if runs:
                runs[-1][1].append(q)
            runs.append((q.stable, [q]))
    return runs


def plot_branch(branch: Branch, path: str) -> None:
    r"""Fig. 3: largest eigenvalue, :math:`|\psi(0)|` and *m* against :math:`\gamma`; stable
    solid, unstable dashed; folds marked."""
    fig = _figure(6, 9)
    ax = fig.subplots(3, 1, sharex=True)
    for stable, run in _segments(branch.points):
        g = [q.gamma for q in run]
        style = dict(color="k", ls="-" if stable else "--", lw=1.4 if stable else 1.0)
        ax[0].plot(g, [q.lam for q in run], **style)
        ax[1].plot(g, [q.psi0 for q in run], **style)
        ax[2].plot(g, [q.mass_deficit for q in run], **style)
    ax[0].axhline(0, color="0.6", lw=0.5)
    ax[0].set_ylabel(r"largest $\mathrm{Re}\,\lambda$")
    for f in branch.folds:
        ax[1].plot(f.gamma, f.psi0, "o", color="tab:red", ms=4)
        ax[2].plot(f.gamma, f.mass_deficit, "o", color="tab:red", ms=4)
    for i, f in enumerate(f for f in branch.bounding_folds() if f is not None):
        for a in ax:
            a.axvline(f.gamma, color="tab:red", lw=0.5, ls=":")
        ax[1].annotate(rf"$\gamma_{{c{i + 1}}}$ = {f.gamma:.5f}", (f.gamma, f.psi0),
                       fontsize=8, xytext=(4, -12 if i else 6), textcoords="offset points")
    ax[1].set_ylabel(r"$|\psi(0)|$")
    ax[2].set_ylabel("m")
    ax[2].set_xlabel(r"$\gamma$  ($\mu$ = 0.527, b = 2, $\omega = \alpha$ = 1, $\eta = 5/\gamma$)")
    fig.tight_layout()
    fig.savefig(path, dpi=150)


# ----------------------------------------------------------------------------- Fig. 1 dots


def stable_points(R: float = 60.0, h: float = 0.1, n: int = 8) -> list[dict[str, float]]:
    r"""Stable oscillons to mark in the :math:`(\mu\eta, \varepsilon)` plane of Fig. 1.

    The Fig. 2 oscillon and ``n`` points spread over the Fig. 3 branch between its folds
    (found by a continuation without spectra), each kept only if :func:`stability` finds
    every eigenvalue in the left half-plane. :math:`\varepsilon` is
    :func:`fem_granular.model.supercriticality` at :math:`\rho_0 = \mu`.
    """
    space = radial_space(R, h)
    fig2 = solve(FIG2, space=space)
    candidates = [("Fig. 2", fig2)]
    start = solve(fig3_params(1.8), space=space, guess=fig2.X)
    branch = continue_branch(start, ds_max=0.1, max_folds=0, eigen=False)
    c1, c2 = branch.bounding_folds()
    if c1 is not None and c2 is not None:
        segment = branch.points[c1.index + 1:c2.index + 1]
        gammas = np.array([q.gamma for q in segment])
        picks = {int(np.argmin(abs(gammas - g))) for g in np.linspace(c1.gamma, c2.gamma, n)}
        candidates += [("Fig. 3", segment[j].solution) for j in sorted(picks)]
    out = []
    for label, sol in candidates:
        lam = stability(sol).largest.real
        if lam < 0:
            out.append({"label": label, "gamma": sol.params.gamma, "eta": sol.params.eta,
                        "mu_eta": sol.params.mu * sol.params.eta,
                        "eps": supercriticality(sol.params), "lambda": lam})
    return out


# ----------------------------------------------------------------------------- convergence


#: The parameters of Fig. 2.
FIG2 = ModelParams(gamma=1.8, omega=1.0, b=2.0, alpha=1.0, beta=1 / 2.78, mu=0.527,
                   given_eta=True)


def convergence_study(Rs: tuple[float, ...] = (40.0, 60.0, 80.0),
                      hs: tuple[float, ...] = (0.2, 0.1, 0.05), order: int = 2,
                      mode: str = FAR_FIELD) -> list[dict[str, float]]:
    r""":math:`|\psi(0)|`, *m* (Fig. 2) and the folds :math:`\gamma_{c1}, \gamma_{c2}` (Fig. 3)
    for every radius and element length.

    Each row continues the Fig. 3 branch from :math:`\gamma = 1.8` to the first fold on
    either side (no spectra), so it costs a few seconds.
    """
    rows = []
    for R in Rs:
        for h in hs:
            space = radial_space(R, h, order)
            fig2 = solve(FIG2, space=space, mode=mode)
            start = solve(fig3_params(1.8), space=space, mode=mode, guess=fig2.X)
            branch = continue_branch(start, ds_max=0.1, max_folds=0, eigen=False)
            c1, c2 = branch.bounding_folds()
            rows.append({"R": R, "h": h, "psi0": fig2.psi0, "mass_deficit": fig2.mass_deficit,
                         "gamma_c1": c1.gamma if c1 else float("nan"),
                         "gamma_c2": c2.gamma if c2 else float("nan")})
    return rows
