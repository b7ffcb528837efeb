r"""Pseudo-arclength continuation of a 2D steady state on the mesh in one model parameter.

The unknowns of :mod:`fem_granular.steady`, :math:`X = (U, \rho, \ell)`, are extended by
the parameter *p* (γ by default, any float field of
:class:`~fem_granular.model.ModelParams`), and one equation is added, the pseudo-arclength
condition along the unit tangent *t* of the last point :math:`Y_0`:

.. math::

    R(X, p) + c\,\ell = 0, \qquad b^TX = \mathrm{mass}(p), \qquad
    \langle t, Y - Y_0\rangle_W = \Delta s,

with :math:`\langle a, b\rangle_W = a_U^T M b_U + a_p b_p` (the :math:`L^2` product of ψ
plus the parameter; ρ follows ψ through the equations and the mass). The Jacobian is the
bordered one of :mod:`fem_granular.steady` with one more column, :math:`\partial R/\partial
p` (exact: *R* is affine in each parameter, :func:`parameter_derivative`), and the row
:math:`(Wt)^T`; it stays regular at a fold, where the steady problem's is singular. The
corrector is the damped, translation-pinned Newton of :func:`fem_granular.steady.newton`
on this system; the tangent solves the same matrix (pinned, so that it carries no
translation) for :math:`(0, 0, 1)`. The step grows by 1.5 after an easy corrector and
halves when the corrector fails or the tangent turns by more than
:data:`MIN_TANGENT_COSINE`.

A fold is a sign change of :math:`dp/ds`, located on the cubic Hermite interpolant of
:math:`p(s)` between the two points (their values and tangents). The leading eigenvalues
(:func:`fem_granular.steady.eigenvalues`) at every point flag the stability changes: a
real eigenvalue crossing zero (at a fold, or else a branch point) or a complex pair (a
Hopf point). Method, validation and limits: ``docs/steady.md``, section 5.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import ArpackNoConvergence

from .errors import InputError
from .jacobian import jacobian, residual
from .pde import TsimringAranson
from .steady import (
    SteadyStateError,
    System,
    converge,
    eigenvalues,
    newton,
    start_from,
    state_numbers,
)

if TYPE_CHECKING:
    from matplotlib.figure import Figure

#: The parameters that can be continued, ``model.KEY`` (the float fields of ModelParams).
PARAMETERS = ("gamma", "omega", "b", "alpha", "beta", "mu")
#: Successive unit tangents closer than this (cosine) are accepted as the same branch.
MIN_TANGENT_COSINE = 0.98
#: Most factorisations of one corrector; one that needs more is retried with half the step.
CORRECTOR_STEPS = 12
#: Eigenvalues with ``|Im|`` at most this are counted as real.
REAL_TOL = 1e-12


class ContinuationError(InputError):
    """A continuation that cannot start: an unknown parameter, or a target it cannot have."""


def parameter(name: str) -> str:
    """The :class:`~fem_granular.model.ModelParams` field of ``name`` (``model.gamma`` or
    ``gamma``).

    Raises
    ------
    ContinuationError
        Not one of :data:`PARAMETERS`.
    """
    key = name.strip().removeprefix("model.")
    if key not in PARAMETERS:
        raise ContinuationError(
            f"--param {name!r}: not a parameter that can be continued; give model.KEY with "
            f"KEY one of {', '.join(PARAMETERS)} (eta is alpha/beta: continue beta).")
    return key


def _check_value(name: str, value: float) -> None:
    lowest, strict = {"beta": (0.0, True), "mu": (0.0, True), "gamma": (0.0, False),
                      "alpha": (0.0, False)}.get(name, (-np.inf, False))
    if not np.isfinite(value) or value < lowest or (strict and value == lowest):
        raise ContinuationError(
            f"model.{name} = {value!r}: not a value the model allows; give a finite number"
            + ("" if lowest == -np.inf else f" {'>' if strict else '>='} {lowest:g}") + ".")


def at_parameter(pde: TsimringAranson, name: str, value: float) -> TsimringAranson:
    """``pde`` with ``params.name = value`` (the operators shared; the masses are cheap to
    rebuild: a consistent mass is factorised only when first solved with)."""
    return TsimringAranson(replace(pde.params, **{name: float(value)}), pde.ops, pde.shift)


def parameter_derivative(pde: TsimringAranson, U: np.ndarray, rho: np.ndarray,
                         name: str) -> np.ndarray:
    r""":math:`\partial R/\partial p` of :func:`fem_granular.jacobian.residual` (3N), exact.

    *R* is affine in each parameter: γ enters as :math:`M\otimes\mathrm{diag}(1, -1)` on
    *U* (the drive :math:`\gamma\bar\psi`), ω as :math:`M\otimes((0, -1), (1, 0))`, *b* as
    :math:`K\otimes((0, 1), (-1, 0))`, α as the drift :math:`F_\rho/\alpha`, β as
    :math:`-K\rho`; μ does not enter *R* (only the mass, :class:`_Arclength`).
    """
    n = pde.n_nodes
    u, v = U[0::2], U[1::2]
    out = np.zeros(3 * n)
    psi = out[:2 * n]
    if name == "gamma":
        psi[0::2], psi[1::2] = u, -v
        psi[:] = pde.mass_psi @ psi
    elif name == "omega":
        psi[0::2], psi[1::2] = -v, u
        psi[:] = pde.mass_psi @ psi
    elif name == "b":
        psi[0::2], psi[1::2] = pde.ops.K @ v, -(pde.ops.K @ u)
    elif name == "alpha":
        out[2 * n:] = at_parameter(pde, "alpha", 1.0).explicit(U, rho)[1]
    elif name == "beta":
        out[2 * n:] = -(pde.ops.K @ rho)
    return out


class _Arclength(System):
    r"""The steady system of :mod:`fem_granular.steady` extended by the parameter and the
    arclength row: unknowns ``Y = (U, rho, l, p)``; the row is
    :math:`\langle t, Y - Y_0\rangle_W - \Delta s` with :attr:`Y0`, :attr:`t`, :attr:`ds`.
    At a mean density μ (``name == "mu"``) the mass is :math:`\mathrm{mass}_0\,\mu/\mu_0`.
    """

    def __init__(self, pde: TsimringAranson, name: str, mass0: float) -> None:
        super().__init__(pde, mass0)
        self.name, self.p0 = name, float(getattr(pde.params, name))
        self.Y0 = self.t = np.zeros(3 * self.n + 2)
        self.ds = 0.0

    def mass_slope(self) -> float:
        """:math:`d\\,\\mathrm{mass}/dp`."""
        return self.mass0 / self.p0 if self.name == "mu" else 0.0

    def weigh(self, t: np.ndarray) -> np.ndarray:
        """:math:`Wt`: the mass on ψ, 1 on the parameter, 0 on ρ and ℓ."""
        Wt = np.zeros_like(t)
        Wt[:2 * self.n] = self.pde.mass_psi @ t[:2 * self.n]
        Wt[-1] = t[-1]
        return Wt

    def residual(self, Y: np.ndarray) -> np.ndarray:
        p = Y[-1]
        R = np.concatenate(residual(at_parameter(self.pde, self.name, p), *self.split(Y)))
        mass = self.mass0 + self.mass_slope() * (p - self.p0)
        return np.concatenate([R + self.border * Y[-2],
                               [(self.border @ Y[:3 * self.n] - mass) / self.mass0,
                                self.weigh(self.t) @ (Y - self.Y0) - self.ds]])

    def matrix(self, Y: np.ndarray, tau: float | None = None) -> sp.csc_matrix:
        pde, (U, rho) = at_parameter(self.pde, self.name, Y[-1]), self.split(Y)
        Wt = self.weigh(self.t)
        cols = np.column_stack([self.border, parameter_derivative(pde, U, rho, self.name)])
        rows = np.vstack([self.border, Wt[:3 * self.n]])
        corner = np.array([[0.0, -self.mass_slope()], Wt[-2:]])
        return sp.bmat([[jacobian(pde, U, rho), sp.csc_matrix(cols)],
                        [sp.csr_matrix(rows), sp.csr_matrix(corner)]], format="csc")

    def correct(self, Y0: np.ndarray, t: np.ndarray, ds: float, tol: float, pin: bool,
                start: np.ndarray | None = None) -> tuple[np.ndarray, int]:
        """The point at arclength ``ds`` from ``Y0`` along ``t`` (from the predictor
        ``Y0 + ds t``, or ``start``): ``(Y, factorisations)``."""
        self.Y0, self.t, self.ds = Y0, t, ds
        self.steps, self.max_steps = 0, CORRECTOR_STEPS
        Y = Y0 + ds * t if start is None else start
        return converge(self, Y, self.residual(Y), tol, pin)[0], self.steps

    def tangent(self, Y: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """The unit tangent at ``Y`` (no translation in it), oriented along ``previous``."""
        self.t = previous
        rhs = np.zeros(Y.size)
        rhs[-1] = 1.0
        t = self.solve(Y, rhs, self.translations(Y))
        return t / np.sqrt(t @ self.weigh(t))


@dataclass(frozen=True)
class SteadyPoint:
    r"""One converged point of a branch.

    Attributes
    ----------
    parameter
        The parameter's value.
    U, rho
        The state (as :class:`~fem_granular.steady.SteadyState`).
    norm
        :math:`\|\psi\|_{L^2}`.
    psi_abs_max, psi_abs_center, mass
        As :class:`~fem_granular.steady.SteadyState`.
    tangent
        :math:`dp/ds` of the unit tangent; its sign changes at a fold.
    arclength
        Pseudo-arclength from the start.
    eigenvalues
        The leading eigenvalues, largest real part first (empty if none were asked for).
    """

    parameter: float
    U: np.ndarray
    rho: np.ndarray
    norm: float
    psi_abs_max: float
    psi_abs_center: float
    mass: float
    tangent: float
    arclength: float
    eigenvalues: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=complex))

    @property
    def stable(self) -> bool | None:
        """Every leading eigenvalue in the left half-plane; ``None`` without eigenvalues."""
        return None if not self.eigenvalues.size else bool(np.all(self.eigenvalues.real < 0))

    def unstable(self) -> tuple[int, int]:
        """How many leading eigenvalues have a positive real part: (real, complex)."""
        lam = self.eigenvalues[self.eigenvalues.real > 0]
        real = int(np.sum(np.abs(lam.imag) <= REAL_TOL))
        return real, lam.size - real


@dataclass(frozen=True)
class BranchEvent:
    """A fold, branch point or Hopf point between the points ``index`` and ``index + 1``.

    Attributes
    ----------
    kind
        ``"fold"`` (:math:`dp/ds = 0`), ``"branch point"`` (a real eigenvalue crosses zero
        away from a fold) or ``"hopf"`` (a complex pair crosses).
    parameter, psi_abs_center
        Where: at a fold, the extremum of the cubic Hermite interpolant of *p(s)*; else the
        zero of the crossing eigenvalue's real part, interpolated linearly.
    index
        The point before it.
    """

    kind: str
    parameter: float
    psi_abs_center: float
    index: int


@dataclass
class SteadyBranch:
    """A continued branch: its points in order from the start, its folds and stability
    changes, and why it stopped.

    Attributes
    ----------
    name
        The parameter, ``model.KEY``.
    points
        The converged points, the start first.
    events
        Folds, branch points and Hopf points (:class:`BranchEvent`), in order.
    stopped
        ``"reached"`` (the target), ``"turned back"`` (past the start after a fold),
        ``"folds"``, ``"max-steps"``, ``"stalled"`` (the corrector failed at the smallest
        step) or ``"interrupted"``.
    message
        One sentence on why it stopped.
    """

    name: str
    points: list[SteadyPoint]
    events: list[BranchEvent]
    stopped: str
    message: str

    @property
    def folds(self) -> list[BranchEvent]:
        """The folds among :attr:`events`."""
        return [e for e in self.events if e.kind == "fold"]

    @property
    def complete(self) -> bool:
        """Whether it stopped for a reason asked for (not stalled nor interrupted)."""
        return self.stopped not in ("stalled", "interrupted")

    def table(self) -> list[dict[str, float | str]]:
        """One row per point: the parameter, the norm, ``psi_abs_max``,
        ``psi_abs_center``, the mass, the tangent's parameter component, the arclength, the
        leading eigenvalues (real and imaginary parts) and the stable flag (1, 0, or empty
        without eigenvalues)."""
        key = self.name.removeprefix("model.")
        rows = []
        for q in self.points:
            row = {key: q.parameter, "norm": q.norm, "psi_abs_max": q.psi_abs_max,
                   "psi_abs_center": q.psi_abs_center, "mass": q.mass, "tangent": q.tangent,
                   "arclength": q.arclength}
            for j, lam in enumerate(q.eigenvalues, 1):
                row[f"lambda{j}_re"], row[f"lambda{j}_im"] = float(lam.real), float(lam.imag)
            row["stable"] = "" if q.stable is None else int(q.stable)
            rows.append(row)
        return rows

    def csv(self) -> str:
        """:meth:`table` as CSV text."""
        out = io.StringIO()
        rows = self.table()
        writer = csv.DictWriter(out, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        return out.getvalue()

    def summary(self) -> dict:
        """The branch as a JSON-ready dict: the table, the events, why it stopped."""
        rows = [{k: (None if v == "" else v) for k, v in r.items()} for r in self.table()]
        return {"parameter": self.name, "stopped": self.stopped, "message": self.message,
                "points": rows, "events": [e.__dict__ for e in self.events]}

    def figure(self) -> Figure:
        """The modulus of ψ at the centre and the leading real part against the parameter
        (stable solid, unstable dashed, events marked): a matplotlib Figure on the Agg
        canvas."""
        from .oscillon.figures import _figure

        fig = _figure(6, 6)
        top, bottom = fig.subplots(2, 1, sharex=True)
        p = np.array([q.parameter for q in self.points])
        amp = np.array([q.psi_abs_center for q in self.points])
        stable = [q.stable for q in self.points]
        for i in range(len(p) - 1):
            top.plot(p[i:i + 2], amp[i:i + 2], color="tab:blue",
                     ls="-" if stable[i] is not False and stable[i + 1] is not False else "--")
        top.plot(p[:1], amp[:1], "o", color="tab:blue", label="start")
        for e in self.events:
            top.plot([e.parameter], [e.psi_abs_center], "x" if e.kind == "fold" else "s",
                     color="tab:red", label=f"{e.kind} {e.parameter:.6g}")
        top.set_ylabel(r"$|\psi|$ at the centre")
        top.legend(fontsize=8)
        top.set_title(f"continuation in {self.name}: {len(p)} points, {self.stopped}"
                      + ("" if stable[0] is not None else " (no eigenvalues)"), fontsize=9)
        if stable[0] is not None:
            bottom.plot(p, [q.eigenvalues[0].real if q.eigenvalues.size else np.nan
                            for q in self.points], ".-", color="tab:green")
            bottom.axhline(0.0, color="0.6", lw=0.5)
        bottom.set_ylabel(r"largest Re $\lambda$")
        bottom.set_xlabel(self.name.removeprefix("model."))
        fig.tight_layout()
        return fig

    def png(self) -> bytes:
        """:meth:`figure` as PNG bytes."""
        out = io.BytesIO()
        self.figure().savefig(out, format="png", dpi=120)
        return out.getvalue()


#: The files :func:`outputs` names in the output folder.
OUTPUT_FILES = ("branch.csv", "branch.json", "branch.png")


def continue_branch(source, param: str = "model.gamma", to: float | None = None, *,
                    frame: str | int = "last", ds: float = 0.05, ds_max: float | None = None,
                    eigs: int = 6, sigma: float = 0.1, tol: float = 1e-10,
                    max_steps: int = 100, max_folds: int = 2, max_iter: int = 50,
                    pin: bool = True) -> SteadyBranch:
    r"""Continue the steady state nearest a run's frame (or a case's initial state) in one
    parameter, towards ``to``, by pseudo-arclength.

    Parameters
    ----------
    source, frame
        As :func:`fem_granular.steady.steady`: Newton's method there gives the start.
    param
        ``model.KEY``, KEY one of :data:`PARAMETERS` (γ by default).
    to
        The parameter value to reach (required).
    ds, ds_max
        First and largest arclength step, in :math:`(\|\delta\psi\|_{L^2}^2 +
        \delta p^2)^{1/2}` (``ds_max`` defaults to ``8 ds``); the smallest is ``ds/1000``.
    eigs, sigma
        Leading eigenvalues at every point (0 for none), as
        :func:`fem_granular.steady.eigenvalues`.
    tol, max_iter, pin
        As :func:`fem_granular.steady.newton` (``max_iter`` for the start only).
    max_steps, max_folds
        Stop after that many points, or past that many folds.

    Returns
    -------
    SteadyBranch
        Also when it stops early (a corrector that fails at the smallest step, Ctrl-C):
        what it found, :attr:`SteadyBranch.stopped` saying why.

    Raises
    ------
    fem_granular.errors.InputError
        A bad source or frame, an unknown parameter or target
        (:class:`ContinuationError`), or a start at which Newton's method does not
        converge (:class:`~fem_granular.steady.SteadyStateError`).
    """
    name = parameter(param)
    if to is None:
        raise ContinuationError("--to: give the parameter value to continue to.")
    _check_value(name, float(to))            # before the mesh is built
    pde, U, rho = start_from(source, frame)
    p0, to = float(getattr(pde.params, name)), float(to)
    if to == p0:
        raise ContinuationError(f"--to {to:g}: the start already has model.{name} = {p0:g}; "
                                "give another value.")
    if not (ds > 0 and np.isfinite(ds)):
        raise ContinuationError(f"--ds {ds!r}: give a positive arclength step.")
    if eigs < 0:
        raise ContinuationError(f"--eigs {eigs}: give how many eigenvalues, 0 for none.")
    U, rho, _, _ = newton(pde, U, rho, tol=tol, max_iter=max_iter, pin=pin)
    system = _Arclength(pde, name, pde.mass_rho @ np.ones(pde.n_nodes) @ rho)
    cont = _Walk(system, np.sign(to - p0), to, tol, pin)
    chain, stopped = cont.run(np.concatenate([U, rho, [0.0, p0]]), ds, ds_max or 8 * ds,
                              max_steps, max_folds)
    points = []
    for Y, t, s in chain:
        try:
            points.append(_point(system, Y, t, s, eigs, sigma))
        except KeyboardInterrupt:    # keep the points whose spectra are done
            if not points:
                raise
            stopped = "interrupted"
            break
    messages = {
        "reached": f"reached model.{name} = {to:g}",
        "turned back": f"turned back past the start (model.{name} = {p0:g}) after a fold",
        "folds": f"stopped past {max_folds} folds",
        "max-steps": f"stopped after {max_steps} points",
        "stalled": "the corrector failed at the smallest step (a branch point, a sharp turn "
                   "or a state that leaves the model's range)",
        "interrupted": "interrupted"}
    return SteadyBranch(f"model.{name}", points, _events(points), stopped,
                        f"{messages[stopped]}; {len(points)} points, the last at model.{name}"
                        f" = {points[-1].parameter:.8g}.")


class _Walk:
    """The predictor-corrector loop of :func:`continue_branch` in one direction."""

    def __init__(self, system: _Arclength, direction: float, to: float, tol: float,
                 pin: bool) -> None:
        self.system, self.direction, self.to, self.tol, self.pin = (
            system, direction, to, tol, pin)

    def _past(self, p: float) -> bool:
        return (p - self.to) * self.direction >= 0

    def _land(self, Y: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The point at exactly ``to`` from ``(Y, t)``: the arclength row replaced by
        :math:`p = to`; None if that corrector fails."""
        e = np.zeros(Y.size)
        e[-1] = 1.0
        dp = self.to - Y[-1]
        try:
            Z = self.system.correct(Y, e, dp, self.tol, self.pin,
                                    start=Y + t * dp / t[-1])[0]
            return Z, self.system.tangent(Z, t)
        except SteadyStateError:
            return None

    def run(self, Y: np.ndarray, ds: float, ds_max: float, max_steps: int, max_folds: int
            ) -> tuple[list[tuple[np.ndarray, np.ndarray, float]], str]:
        """``([(Y, t, arclength), ...], why it stopped)`` from ``Y``."""
        system, p0 = self.system, Y[-1]
        e = np.zeros(Y.size)
        e[-1] = self.direction
        t = system.tangent(Y, e)
        chain, folds, step, s = [(Y, t, 0.0)], 0, ds, 0.0
        try:
            while len(chain) < max_steps:
                try:
                    Y_new, its = system.correct(Y, t, step, self.tol, self.pin)
                    t_new = system.tangent(Y_new, t)
                    ok = t_new @ system.weigh(t) > MIN_TANGENT_COSINE
                except SteadyStateError:
                    ok = False
                if not ok:
                    step /= 2
                    if step < ds / 1000:
                        return chain, "stalled"
                    continue
                if self._past(Y_new[-1]):
                    landed = self._land(Y, t)
                    Y_new, t_new = landed or (Y_new, t_new)
                    s += t @ system.weigh(Y_new - Y)
                    chain.append((Y_new, t_new, s))
                    return chain, "reached"
                s += step
                folds += int(np.sign(t_new[-1]) != np.sign(t[-1]))
                chain.append((Y_new, t_new, s))
                Y, t = Y_new, t_new
                if (Y[-1] - p0) * self.direction < 0:
                    return chain, "turned back"
                if folds > max_folds:
                    return chain, "folds"
                step = min(step * 1.5, ds_max) if its <= 4 else step
            return chain, "max-steps"
        except KeyboardInterrupt:
            return chain, "interrupted"


def _point(system: _Arclength, Y: np.ndarray, t: np.ndarray, s: float, eigs: int,
           sigma: float) -> SteadyPoint:
    U, rho = system.split(Y)
    pde = at_parameter(system.pde, system.name, Y[-1])
    lam = np.zeros(0, dtype=complex)
    if eigs:
        try:
            lam = eigenvalues(pde, U, rho, eigs, sigma)
        except (ArpackNoConvergence, SteadyStateError):   # keep the point, without them
            pass
    return SteadyPoint(float(Y[-1]), U.copy(), rho.copy(),
                       float(np.sqrt(U @ (pde.mass_psi @ U))), *state_numbers(pde, U, rho),
                       float(t[-1]), float(s), lam)


def _hermite_extremum(a: SteadyPoint, b: SteadyPoint) -> tuple[float, float]:
    r"""Where the cubic Hermite interpolant of :math:`p(s)` between ``a`` and ``b`` (values
    and slopes :math:`dp/ds`) is stationary: ``(p, fraction of the interval)``."""
    h = b.arclength - a.arclength
    # p(x) = p_a + d_a x + c2 x^2 + c3 x^3, x in [0, h]
    c2 = (3 * (b.parameter - a.parameter) / h - 2 * a.tangent - b.tangent) / h
    c3 = (a.tangent + b.tangent - 2 * (b.parameter - a.parameter) / h) / h**2
    roots = np.roots([3 * c3, 2 * c2, a.tangent])
    real = [r.real for r in roots if abs(r.imag) < 1e-12 and -1e-9 <= r.real <= h * (1 + 1e-9)]
    x = min(real, key=lambda r: abs(r - h / 2)) if real else h / 2
    return float(a.parameter + a.tangent * x + c2 * x**2 + c3 * x**3), float(x / h)


def _crossing(a: SteadyPoint, b: SteadyPoint, complex_pair: bool) -> float:
    """Where the largest real part of the real (or complex) leading eigenvalues is zero,
    linearly between ``a`` and ``b``, as a fraction of the interval."""
    def largest(q: SteadyPoint) -> float:
        lam = q.eigenvalues[(np.abs(q.eigenvalues.imag) > REAL_TOL) == complex_pair]
        return float(lam.real.max()) if lam.size else np.nan

    la, lb = largest(a), largest(b)
    return float(np.clip(la / (la - lb), 0.0, 1.0)) if np.isfinite(la - lb) and la != lb \
        else 0.5


def _events(points: list[SteadyPoint]) -> list[BranchEvent]:
    """Folds, branch points and Hopf points between consecutive points."""
    events = []
    for i, (a, b) in enumerate(zip(points, points[1:], strict=False)):
        fold = np.sign(a.tangent) != np.sign(b.tangent)

        def at(x: float, a=a, b=b) -> float:
            return a.psi_abs_center + x * (b.psi_abs_center - a.psi_abs_center)

        if fold:
            p, x = _hermite_extremum(a, b)
            events.append(BranchEvent("fold", p, at(x), i))
        if not (a.eigenvalues.size and b.eigenvalues.size):
            continue
        (ra, ca), (rb, cb) = a.unstable(), b.unstable()
        for kind, changed, pair in (("branch point", ra != rb and not fold, False),
                                    ("hopf", ca != cb, True)):
            if changed:
                x = _crossing(a, b, pair)
                events.append(BranchEvent(kind, a.parameter + x * (b.parameter - a.parameter),
                                          at(x), i))
    return events


# -------------------------------------------------------------------------- the outputs


def outputs(folder: str | Path) -> list:
    """The checked destinations of :data:`OUTPUT_FILES` in ``folder`` (made when written;
    an existing file is refused: a continuation never overwrites an earlier one)."""
    from .destination import destination

    return [destination("-o", Path(folder) / name, replace=False, make_folders=True)
            for name in OUTPUT_FILES]


def default_folder(source: str | Path, name: str) -> Path:
    """``branches/SOURCE_KEY``: ``SOURCE`` the run folder's name (a case file's stem),
    ``KEY`` the parameter's."""
    path = Path(source).resolve()
    return Path("branches") / f"{path.name if path.is_dir() else path.stem}_{name}"


def write_outputs(branch: SteadyBranch, dests: list) -> dict:
    """Write ``branch`` into the checked destinations of :func:`outputs` (``branch.csv``,
    ``branch.json``, ``branch.png``); return what ``branch.json`` holds: the summary, with
    the table's and the figure's paths."""
    csv_dest, json_dest, png_dest = dests
    data = {**branch.summary(), "table": str(csv_dest.path), "figure": str(png_dest.path)}
    csv_dest.write(branch.csv())
    json_dest.write(json.dumps(data, indent=2, allow_nan=False) + "\n")
    png_dest.write(branch.png())
    return data
