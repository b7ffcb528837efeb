r"""The oscillon branch (Fig. 3): pseudo-arclength continuation in :math:`\gamma`, its folds
and stability changes, and the studies built on it (Fig. 1's stable dots, convergence).

Unknowns :math:`Y = (X, \gamma)` with :math:`X` the steady problem's
(:func:`fem_granular.oscillon.radial.residual_and_jacobian`); the corrector solves
:math:`F(Y) = 0` with :math:`\langle t, Y - Y_0\rangle_W = \sigma` (the r-weighted metric),
and the tangent :math:`t` comes from the same bordered Jacobian. Spectra along the branch:
:mod:`fem_granular.oscillon.stability`.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..model import ModelParams, supercriticality
from . import radial
from .radial import (
    ConvergenceError,
    OscillonSolution,
    RadialSpace,
    metric,
    radial_space,
    residual_and_jacobian,
    solve,
)
from .stability import slaved_stability, stability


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
        """One row per point: gamma, eta, ``|psi(0)|``, m, rho0, lambda, lambda_slaved, stable."""
        return [{"gamma": q.gamma, "eta": q.solution.params.eta, "psi0": q.psi0,
                 "mass_deficit": q.mass_deficit, "rho0": q.rho0, "lambda": q.lam,
                 "lambda_slaved": q.lam_slaved, "stable": int(q.stable)} for q in self.points]


def _bordered(J: sp.csr_matrix, column: np.ndarray, row: np.ndarray) -> sp.csc_matrix:
    """``[[J, column], [row]]``: the Jacobian of the system extended by gamma and one equation."""
    return sp.vstack([sp.hstack([J, sp.csr_matrix(column[:, None])]),
                      sp.csr_matrix(row[None, :])]).tocsc()


class _Continuation:
    """Pseudo-arclength continuation in gamma of the steady problem of one space and mode.

    Unknowns ``Y = [X, gamma]``; the arclength metric is the r-weighted L2 norm for
    ``(u, v)`` plus plain squares for ``rho0`` and ``gamma``.
    """

    def __init__(self, params_of: Callable[[float], ModelParams], space: RadialSpace,
                 mode: str, tol: float) -> None:
        self.params_of, self.space, self.mode, self.tol = params_of, space, mode, tol
        W = metric(space, mode).tolil()
        if mode == radial.FIXED_MASS:
            W[-1, -1] = 1.0
        self.W = sp.block_diag([W.tocsr(), sp.identity(1)]).tocsr()

    def residual(self, X: np.ndarray, gamma: float, jac: bool = True
                 ) -> tuple[np.ndarray, sp.csr_matrix | None]:
        return residual_and_jacobian(self.space, self.params_of(gamma), X, self.mode, jac)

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


# ----------------------------------------------------------------------------- Fig. 1 dots


def stable_points(R: float = 60.0, h: float = 0.1, n: int = 8) -> list[dict[str, float]]:
    r"""Stable oscillons to mark in the :math:`(\mu\eta, \varepsilon)` plane of Fig. 1.

    The Fig. 2 oscillon and ``n`` points spread over the Fig. 3 branch between its folds
    (found by a continuation without spectra), each kept only if :func:`stability` finds
    every eigenvalue in the left half-plane. :math:`\varepsilon` is
    :func:`fem_granular.model.supercriticality` at :math:`\rho_0 = \mu`.
    """
    space = radial_space(R, h)
    fig2 = solve(radial.FIG2, space=space)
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


def convergence_study(Rs: tuple[float, ...] = (40.0, 60.0, 80.0),
                      hs: tuple[float, ...] = (0.2, 0.1, 0.05), order: int = 2,
                      mode: str = radial.FAR_FIELD) -> list[dict[str, float]]:
    r""":math:`|\psi(0)|`, *m* (Fig. 2) and the folds :math:`\gamma_{c1}, \gamma_{c2}` (Fig. 3)
    for every radius and element length.

    Each row continues the Fig. 3 branch from :math:`\gamma = 1.8` to the first fold on
    either side (no spectra), so it costs a few seconds.
    """
    rows = []
    for R in Rs:
        for h in hs:
            space = radial_space(R, h, order)
            fig2 = solve(radial.FIG2, space=space, mode=mode)
            start = solve(fig3_params(1.8), space=space, mode=mode, guess=fig2.X)
            branch = continue_branch(start, ds_max=0.1, max_folds=0, eigen=False)
            c1, c2 = branch.bounding_folds()
            rows.append({"R": R, "h": h, "psi0": fig2.psi0, "mass_deficit": fig2.mass_deficit,
                         "gamma_c1": c1.gamma if c1 else float("nan"),
                         "gamma_c2": c2.gamma if c2 else float("nan")})
    return rows
