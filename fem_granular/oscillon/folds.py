r"""Two-parameter continuation of the radial oscillon's folds: :math:`\gamma_{c1}` and
:math:`\gamma_{c2}` as functions of a second parameter (the mean density :math:`\mu` at fixed
:math:`\eta`, :func:`fixed_eta_mu`, or :math:`\eta` at fixed :math:`\mu`, :func:`fixed_mu`).

A fold of the branch in :math:`\gamma` (:mod:`fem_granular.oscillon.continuation`) is a
regular solution of the extended system (Moore and Spence) in :math:`Z = (X, \phi,
\gamma)`, at each value *v* of the second parameter:

.. math::

    F(X; \gamma, v) = 0, \qquad J(X; \gamma, v)\,\phi = 0, \qquad
    \ell^T\phi - 1 = 0,

with :math:`J = \partial F/\partial X` and :math:`\phi` its null vector, normalised by
:math:`\ell` (the last null vector in the metric *W*, :math:`\ell = W\phi_{k-1}/
\phi_{k-1}^TW\phi_{k-1}`). Its Jacobian is

.. math::

    \begin{pmatrix} J & 0 & F_\gamma \\ H_\phi & J & (J\phi)_\gamma \\
                    0 & \ell^T & 0 \end{pmatrix},
    \qquad H_\phi = \frac{d}{d\epsilon} J(X + \epsilon\phi)\Big|_0,

:math:`H_\phi\,\delta = F''[\phi, \delta]` (the second derivative is symmetric, so this
directional derivative of *J* is the block). It is regular at a quadratic fold whose
:math:`F_\gamma` is not in the range of *J*. :math:`H_\phi` and :math:`(J\phi)_\gamma` are
central differences of the exact Jacobian (step :math:`10^{-5}` relative; *F* is cubic in
(u, v) apart from the density :math:`e^{-\eta q}`, so the error is :math:`O(10^{-10})`,
far below what Newton's convergence needs). *v* is stepped (natural parametrisation, a
secant predictor, the step halved when Newton fails): the curve must be a graph over *v*,
which it is until :math:`\gamma_{c1}` and :math:`\gamma_{c2}` meet in a cusp, where this
stops. Method, results and limits: ``docs/steady_folds.md``.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields, replace

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..model import ModelParams, threshold
from .continuation import Fold, _Continuation, fig3_params
from .radial import FIG2, ConvergenceError, OscillonSolution

#: ``params_of(gamma, value)``: the model at a drive and a value of the second parameter.
ParamsOf = Callable[[float, float], ModelParams]


def fig3_mu(gamma: float, mu: float) -> ModelParams:
    r"""Fig. 3's family (:math:`\eta = 5/\gamma`, :func:`fig3_params`) at mean density
    :math:`\mu`."""
    return replace(fig3_params(gamma), mu=mu)


def fixed_eta_mu(eta: float = FIG2.eta) -> ParamsOf:
    r"""Fig. 2's parameters at fixed :math:`\eta` (2.78 by default) with :math:`\gamma` and
    :math:`\mu` free: the family of ``cases/oscillon_disk.toml`` and of the 2D
    continuation, whose :math:`\beta` is fixed."""
    return lambda gamma, mu: _fig2(gamma, eta, mu)


def fixed_mu(mu: float = FIG2.mu) -> ParamsOf:
    r"""Fig. 2's parameters at fixed mean density :math:`\mu` (0.527 by default) with
    :math:`\gamma` and :math:`\eta = \alpha/\beta` free (β follows η, α = 1 stays): the
    family of Fig. 1's :math:`(\gamma, \mu\eta)` plane, ``params_of(gamma, eta)``."""
    return lambda gamma, eta: _fig2(gamma, eta, mu)


def _fig2(gamma: float, eta: float, mu: float) -> ModelParams:
    """Fig. 2's parameters at this drive, η (through β = α/η) and mean density."""
    return replace(FIG2, gamma=gamma, beta=FIG2.alpha / eta, mu=mu)


@dataclass(frozen=True)
class FoldPoint:
    r"""One point of a fold curve.

    Attributes
    ----------
    value, gamma
        The second parameter and the fold's drive.
    mu_eta
        :math:`\mu\eta` there (the abscissa of Fig. 1).
    gamma_c
        The flat state's threshold :math:`\gamma_c` at the far-field density (``rho0``).
    psi0, mass_deficit, rho0
        Of the oscillon at the fold.
    residual
        Euclidean norm of the extended system's residual.
    solution
        The oscillon at the fold.
    """

    value: float
    gamma: float
    mu_eta: float
    gamma_c: float
    psi0: float
    mass_deficit: float
    rho0: float
    residual: float
    solution: OscillonSolution


@dataclass
class FoldCurve:
    """A fold traced over the second parameter: its points (in the order of the values
    asked for) and why it stopped."""

    name: str
    points: list[FoldPoint]
    stopped: str

    def table(self) -> list[dict[str, float]]:
        """One row per point: the value, gamma, mu*eta, gamma_c, ``|psi(0)|``, m, rho0."""
        return [{self.name: q.value, "gamma": q.gamma, "mu_eta": q.mu_eta,
                 "gamma_c": q.gamma_c, "psi0": q.psi0, "mass_deficit": q.mass_deficit,
                 "rho0": q.rho0} for q in self.points]

    def slopes(self) -> np.ndarray:
        r""":math:`d\gamma/dv` at every point (second-order differences,
        :func:`numpy.gradient` on the values)."""
        return np.gradient([q.gamma for q in self.points], [q.value for q in self.points])


class _FoldSystem:
    """The extended system of the module docstring at one value of the second parameter."""

    def __init__(self, params_of: ParamsOf, value: float, start: OscillonSolution,
                 tol: float) -> None:
        self.cont = _Continuation(lambda g: params_of(g, value), start.space, start.mode, tol)
        self.n = start.X.size

    def _jacobian(self, X: np.ndarray, gamma: float) -> sp.csr_matrix:
        return self.cont.residual(X, gamma)[1]

    def residual(self, Z: np.ndarray, ell: np.ndarray) -> np.ndarray:
        n = self.n
        X, phi, gamma = Z[:n], Z[n:2 * n], Z[-1]
        F, J = self.cont.residual(X, gamma)
        return np.concatenate([F, J @ phi, [ell @ phi - 1.0]])

    def matrix(self, Z: np.ndarray, ell: np.ndarray) -> sp.csc_matrix:
        n = self.n
        X, phi, gamma = Z[:n], Z[n:2 * n], Z[-1]
        J = self._jacobian(X, gamma)
        e = 1e-5 * max(1.0, np.abs(X).max()) / np.abs(phi).max()
        H = (self._jacobian(X + e * phi, gamma) - self._jacobian(X - e * phi, gamma)) / (2 * e)
        d = 1e-6
        Jphi_g = (self._jacobian(X, gamma + d) @ phi
                  - self._jacobian(X, gamma - d) @ phi) / (2 * d)
        col = sp.csr_matrix(np.concatenate([self.cont.d_gamma(X, gamma), Jphi_g])[:, None])
        top = sp.bmat([[J, None], [H, J]])
        return sp.bmat([[top, col], [sp.csr_matrix(np.append(np.zeros(n), ell)[None, :]),
                                     None]]).tocsc()

    def newton(self, Z: np.ndarray, ell: np.ndarray, max_iter: int = 12
               ) -> tuple[np.ndarray, float]:
        """Newton's method from ``Z``; raises :class:`ConvergenceError` if it fails."""
        norm = np.inf
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", spla.MatrixRankWarning)
            for _ in range(max_iter):
                G = self.residual(Z, ell)
                norm = float(np.linalg.norm(G))
                if norm < self.cont.tol:
                    return Z, norm
                if not np.isfinite(norm):
                    break
                Z = Z - spla.spsolve(self.matrix(Z, ell), G)
        raise ConvergenceError(f"fold system: residual {norm:.3g} after {max_iter} steps")


def null_vector(sol: OscillonSolution, iterations: int = 3) -> np.ndarray:
    """The null vector of the steady Jacobian at a fold, by inverse iteration (unit norm
    in the metric of :mod:`fem_granular.oscillon.continuation`)."""
    cont = _Continuation(lambda g: sol.params, sol.space, sol.mode, 1e-10)
    J = cont.residual(sol.X, sol.params.gamma)[1].tocsc()
    phi = np.random.default_rng(0).standard_normal(sol.X.size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", spla.MatrixRankWarning)
        lu = spla.splu(J)
        for _ in range(iterations):
            phi = lu.solve(cont.W[:-1, :-1] @ phi)
            phi /= np.sqrt(phi @ (cont.W[:-1, :-1] @ phi))
    return phi


def _matches(a: ModelParams, b: ModelParams) -> bool:
    return all(np.isclose(getattr(a, f.name), getattr(b, f.name), rtol=1e-12, atol=0.0)
               for f in fields(ModelParams) if f.name != "given_eta")


def fold_curve(fold: Fold, params_of: ParamsOf, values: Sequence[float], *,
               name: str = "mu", tol: float = 1e-10, min_step: float | None = None
               ) -> FoldCurve:
    r"""Trace a fold of the radial branch over a second parameter.

    Parameters
    ----------
    fold
        A fold of :func:`fem_granular.oscillon.continue_branch` (e.g. from
        :meth:`~fem_granular.oscillon.Branch.bounding_folds`); its space and mode are kept.
    params_of
        ``params_of(gamma, value)``, e.g. :func:`fig3_mu` or :func:`fixed_eta_mu`; at
        ``values[0]`` and the fold's drive it must give the fold's parameters.
    values
        The values of the second parameter, monotone, the fold's own first. Every value
        is a point of the curve; between two, steps are halved (down to ``min_step``,
        default 1/64 of the first spacing) when Newton's method fails.
    name
        The second parameter's name, for the table.

    Returns
    -------
    FoldCurve
        ``stopped`` is ``"reached"`` or says at which value the steps ran out (a cusp, or
        the end of the oscillon's existence).

    Raises
    ------
    ValueError
        If ``params_of(fold.gamma, values[0])`` is not the fold's model, or the values are
        not monotone.
    """
    values = np.asarray(values, dtype=float)
    sol = fold.solution
    if not _matches(params_of(fold.gamma, values[0]), sol.params):
        raise ValueError(f"params_of(gamma, {values[0]:g}) is not the fold's model {sol.params}")
    steps = np.diff(values)
    if values.size < 2 or not (np.all(steps > 0) or np.all(steps < 0)):
        raise ValueError("values: give at least two, strictly monotone")
    min_step = min_step or abs(steps[0]) / 64
    W = _Continuation(lambda g: sol.params, sol.space, sol.mode, tol).W[:-1, :-1]
    n = sol.X.size

    def solve_at(v: float, guess: np.ndarray) -> tuple[np.ndarray, float]:
        phi = guess[n:2 * n]
        ell = W @ phi / (phi @ (W @ phi))
        return _FoldSystem(params_of, v, sol, tol).newton(guess, ell)

    v = float(values[0])
    Z, res = solve_at(v, np.concatenate([sol.X, null_vector(sol), [fold.gamma]]))
    points = [_point(params_of, sol, Z, v, res)]
    queue = [(float(x), True) for x in values[1:]]     # (value, asked for)
    previous, stopped = None, "reached"
    while queue:
        target, asked = queue[0]
        guess = Z if previous is None else Z + (Z - previous[1]) * (target - v) / (v - previous[0])
        try:
            Z_new, res = solve_at(target, guess)
        except ConvergenceError:
            if abs(target - v) / 2 < min_step:
                stopped = f"no fold found at {name} = {target:.6g} (steps below {min_step:.3g})"
                break
            queue.insert(0, ((v + target) / 2, False))
            continue
        queue.pop(0)
        previous, Z, v = (v, Z), Z_new, target
        if asked:
            points.append(_point(params_of, sol, Z, v, res))
    return FoldCurve(name, points, stopped)


def _point(params_of: ParamsOf, start: OscillonSolution, Z: np.ndarray, value: float,
           residual: float) -> FoldPoint:
    gamma = float(Z[-1])
    p = params_of(gamma, value)
    sol = OscillonSolution(p, start.space, start.mode, Z[:start.X.size].copy(), residual)
    return FoldPoint(value, gamma, p.mu * p.eta, threshold(p, sol.rho0).gamma_c,
                     sol.psi0, sol.mass_deficit, sol.rho0, residual, sol)
