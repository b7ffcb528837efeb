r"""Rolls and squares as steady states on the mesh, continued in ε, against Eq. (A).

A rectangle whose sides are whole multiples of half a critical wavelength, π/k_c, holds the
seeds ``[initial] psi = "rolls"`` (:math:`A e^{i\phi_u}\cos k_c x'`) and ``"squares"``
(:math:`A e^{i\phi_u}[\cos k_c x' + \cos k_c y']`) with the no-flux walls' Neumann
condition exactly (:mod:`fem_granular.initial`). Started from the seed at the amplitude of
Eq. (A) (:mod:`fem_granular.amplitude`), Newton's method on the mesh
(:mod:`fem_granular.steady`) finds the steady pattern, and pseudo-arclength continuation in
γ (:mod:`fem_granular.branch`) follows it over ε, with the leading eigenvalues of the full
linearisation (ψ and ρ, mass held) at every point.

What a box sees: the linearisation about a pattern of a Neumann rectangle
:math:`L_x \times L_y` has the perturbations that satisfy the walls' condition, i.e. the
cosines :math:`\cos(m\pi x/L_x)\cos(n\pi y/L_y)` times the pattern's harmonics. A cell of
half a wavelength each way (:math:`L = \pi/k_c`) sees the uniform mode (k = 0), the
harmonics and, for rolls, the cross-rolls :math:`\cos k_c y` (for squares their
difference mode A − B): Eq. (A)'s perturbations and no others. A box of *n* wavelengths
each way sees modulations of wavenumber :math:`q = j k_c/(2n)` along and across the rolls
(Eckhaus, zigzag, the beading of rolls into spots), for whole *j*; none with a smaller q.

The amplitudes *A*, *B* are the lumped-mass projections of
:math:`\mathrm{Re}(\psi e^{-i\phi_u})` on :math:`\cos k_c x'` and :math:`\cos k_c y'`
(:math:`\phi_u` the flat state's growing phase at the point's γ), the quantities of
Eq. (A). Method, results and limits: ``docs/steady_patterns.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from .amplitude import DENSITY, fixed_points
from .bound_states import crossed_grid
from .branch import SteadyBranch, continue_branch
from .model import ModelParams
from .pde import TsimringAranson
from .theory import supercriticality, threshold, unstable_phase
from .triangulation import Mesh2D

#: The two patterns, ``[initial] psi`` kinds.
KINDS = ("rolls", "squares")
#: The parameters of the study (docs/model.md, Fig. 2) but η, γ: μη = 0.527 η.
BASE = ModelParams(gamma=1.85, omega=1.0, b=2.0, alpha=1.0, beta=1.0 / 2.78, mu=0.527)


def params(eta: float, eps: float, base: ModelParams = BASE) -> ModelParams:
    r"""``base`` with η (β = α/η) and the γ of supercriticality ε: the inverse of
    :math:`\varepsilon = \gamma_c(\gamma - \gamma_c)/(1 + \mu + k_c^2)`."""
    p = dataclasses.replace(base, beta=base.alpha / eta)
    th = threshold(p)
    return dataclasses.replace(p, gamma=th.gamma_c + eps * (1 + p.mu + th.k_c**2) / th.gamma_c)


def epsilon(p: ModelParams) -> float:
    """ε of ``p`` (:func:`fem_granular.theory.supercriticality`)."""
    return float(supercriticality(p))


def uniform_onset(p: ModelParams) -> float:
    r"""The ε above which the flat state's uniform mode (k = 0) grows.

    :math:`\lambda_+(0) = -(1 + \mu) + \sqrt{\gamma^2 - \omega^2}` (``docs/model.md`` §4)
    vanishes at :math:`\gamma_0(0) = \sqrt{(1 + \mu)^2 + \omega^2}`; in ε,
    :math:`\varepsilon_0 = \gamma_c(\gamma_0(0) - \gamma_c)/(1 + \mu + k_c^2)`, and
    :math:`\gamma_0(0)^2 = \gamma_c^2 + (1 + b^2)k_c^4` in the finite-k case (the neutral
    curve is a parabola in :math:`k^2` about :math:`k_c^2`, which also puts
    :math:`|k| = \sqrt2 k_c` neutral there). η does not enter."""
    th = threshold(p)
    g0 = float(np.hypot(1 + p.mu, p.omega))
    return th.gamma_c * (g0 - th.gamma_c) / (1 + p.mu + th.k_c**2)


def eq_a_amplitude(kind: str, p: ModelParams, kappa: float = DENSITY) -> float:
    """Eq. (A)'s amplitude *A* of ``kind`` at ``p`` (the upper squares branch), NaN where it
    has none."""
    found = [fp.A for fp in fixed_points(epsilon(p), p.mu, p.eta, kappa) if fp.kind == kind]
    return float(max(found)) if found else float("nan")


def case(kind: str, p: ModelParams, cells: tuple[int, int] = (1, 1), h: float = 0.5,
         amplitude: float | None = None) -> dict:
    """A case dictionary: a rectangle of ``cells`` half-wavelengths π/k_c, P1 mesh of size
    ``h``, the noiseless ``kind`` seed at ``amplitude`` (default Eq. (A)'s with κ = 1/2),
    ρ in equilibrium with mean μ."""
    if kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}, not {kind!r}")
    half = np.pi / threshold(p).k_c
    amp = eq_a_amplitude(kind, p) if amplitude is None else amplitude
    return {
        "model": {"gamma": p.gamma, "omega": p.omega, "b": p.b, "alpha": p.alpha,
                  "eta": p.eta, "mu": p.mu},
        "container": {"shape": "rectangle", "lx": cells[0] * half, "ly": cells[1] * half},
        "mesh": {"h": h},
        "initial": {"psi": kind, "amplitude": float(amp), "noise": 0.0},
        # a case needs them; nothing is stepped and nothing is written
        "time": {"dt": 0.5, "t_end": 0.5},
        "output": {"folder": "runs/patterns_unused", "save_every": 0.5},
    }


def symmetric_mesh(lx: float, ly: float, h: float) -> Mesh2D:
    """A structured mesh of the rectangle [0, lx] x [0, ly]: squares of side about ``h``,
    each cut into four triangles at its centre, so that the mesh has the rectangle's
    reflections (and, for lx = ly, the diagonal's). A pattern and its reflection are then
    the same discrete problem, and a symmetry-breaking bifurcation of rolls or squares is a
    true pitchfork on the mesh, not the imperfect one of an unstructured mesh, on which a
    continuation slides off the symmetric branch."""
    nx, ny = (max(1, int(np.ceil(s / h))) for s in (lx, ly))
    return crossed_grid(np.linspace(0.0, lx, nx + 1), np.linspace(0.0, ly, ny + 1),
                        "symmetric mesh")


def amplitudes(pde: TsimringAranson, U: np.ndarray) -> tuple[float, float]:
    r"""*A* and *B* of a state: the lumped-mass projections of
    :math:`\mathrm{Re}(\psi e^{-i\phi_u})` on :math:`\cos k_c x'` and :math:`\cos k_c y'`
    (module docstring)."""
    p, ops = pde.params, pde.ops
    k = threshold(p).k_c
    g = ((U[0::2] + 1j * U[1::2]) * np.exp(-1j * unstable_phase(k, p))).real
    xy = ops.points - ops.points.min(axis=0)
    m = np.asarray(ops.m)
    cx, cy = np.cos(k * xy[:, 0]), np.cos(k * xy[:, 1])
    return float(m @ (g * cx) / (m @ cx**2)), float(m @ (g * cy) / (m @ cy**2))


@dataclass
class PatternBranch:
    """A rolls or squares branch over ε, its amplitudes and spectra.

    Attributes
    ----------
    kind, eta, cells, h
        The pattern, η, the box in half-wavelengths and the mesh size.
    branch
        The continuation in γ (:class:`~fem_granular.branch.SteadyBranch`).
    eps, A, B, psi_max, leading
        Per point: ε, the amplitudes, max |ψ| and the leading eigenvalue's real part
        (NaN without eigenvalues).
    """

    kind: str
    eta: float
    cells: tuple[int, int]
    h: float
    branch: SteadyBranch
    eps: np.ndarray = field(init=False)
    A: np.ndarray = field(init=False)
    B: np.ndarray = field(init=False)
    psi_max: np.ndarray = field(init=False)
    leading: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        pts = self.branch.points
        base = dataclasses.replace(BASE, beta=BASE.alpha / self.eta)
        self.eps = np.array([epsilon(dataclasses.replace(base, gamma=q.parameter))
                             for q in pts])
        self.psi_max = np.array([q.psi_abs_max for q in pts])
        self.leading = np.array([q.eigenvalues[0].real if q.eigenvalues.size else np.nan
                                 for q in pts])
        self.A, self.B = np.zeros(len(pts)), np.zeros(len(pts))

    def set_amplitudes(self, pde: TsimringAranson) -> None:
        """Fill :attr:`A`, :attr:`B` from the points' states (``pde`` of the branch's mesh)."""
        from .branch import at_parameter

        for i, q in enumerate(self.branch.points):
            self.A[i], self.B[i] = amplitudes(at_parameter(pde, "gamma", q.parameter), q.U)

    def edges(self) -> list[float]:
        """ε where the leading real part changes sign, linearly between points."""
        lam, e = self.leading, self.eps
        return [float(e[i] + (e[i + 1] - e[i]) * lam[i] / (lam[i] - lam[i + 1]))
                for i in range(len(e) - 1)
                if np.isfinite(lam[i] * lam[i + 1]) and np.sign(lam[i]) != np.sign(lam[i + 1])]

    def rows(self) -> list[dict[str, float | str]]:
        """One row per point: ε, A, B, max|ψ|, the leading real part, the Eq. (A)
        amplitudes (κ = 2 and 1/2)."""
        from .amplitude import PRINTED

        base = dataclasses.replace(BASE, beta=BASE.alpha / self.eta)
        out = []
        for i, e in enumerate(self.eps):
            p = dataclasses.replace(base, gamma=self.branch.points[i].parameter)
            out.append({"kind": self.kind, "mu_eta": p.mu * p.eta, "cells": "x".join(
                map(str, self.cells)), "h": self.h, "eps": float(e), "A": float(self.A[i]),
                "B": float(self.B[i]), "psi_max": float(self.psi_max[i]),
                "leading": float(self.leading[i]),
                "A_kappa2": eq_a_amplitude(self.kind, p, PRINTED),
                "A_kappa05": eq_a_amplitude(self.kind, p, DENSITY)})
        return out


def build_pattern(kind: str, p: ModelParams, cells: tuple[int, int], h: float,
                  amplitude: float | None = None):
    """The :class:`~fem_granular.simulation.Simulation` of :func:`case` on the
    :func:`symmetric_mesh` of its rectangle."""
    from .simulation import build

    c = case(kind, p, cells, h, amplitude)
    return build(c, mesh=symmetric_mesh(c["container"]["lx"], c["container"]["ly"], h))


def continue_pattern(kind: str, eta: float, eps_start: float, eps_end: float, *,
                     cells: tuple[int, int] = (1, 1), h: float = 0.5, eigs: int = 4,
                     ds: float = 0.05, ds_max: float | None = None, sigma: float = 0.1,
                     max_steps: int = 100) -> PatternBranch:
    """Newton for ``kind`` from its Eq. (A) seed at ``eps_start``, continued in γ to
    ``eps_end`` with ``eigs`` leading eigenvalues per point (module docstring).

    The translations are not pinned: the walls hold a pattern in place."""
    sim = build_pattern(kind, params(eta, eps_start), cells, h)
    target = params(eta, eps_end).gamma
    branch = continue_branch(sim, "model.gamma", target, ds=ds, ds_max=ds_max, eigs=eigs,
                             sigma=sigma, max_steps=max_steps, pin=False)
    out = PatternBranch(kind, eta, cells, h, branch)
    out.set_amplitudes(sim.pde)
    return out


def swap_parity(pde: TsimringAranson, v: np.ndarray) -> float:
    r""":math:`\langle \psi, S\psi\rangle / \langle\psi, \psi\rangle` (lumped mass) of the
    ψ part of ``v`` under the exchange *S* of x' and y': +1 for a mode even under it (the
    squares' symmetric mode), −1 for an odd one (A − B). The mesh must have the diagonal
    reflection (a :func:`symmetric_mesh` of a square)."""
    ops = pde.ops
    xy = ops.points - ops.points.min(axis=0)
    scale = 1e-7 * float(np.ptp(xy))
    index = {tuple(np.round(q / scale).astype(np.int64)): i for i, q in enumerate(xy)}
    swap = np.array([index[tuple(np.round(q[::-1] / scale).astype(np.int64))] for q in xy])
    m = np.asarray(ops.m)
    u, w = v[0:2 * pde.n_nodes:2], v[1:2 * pde.n_nodes:2]
    inner = m @ (np.conj(u) * u[swap] + np.conj(w) * w[swap])
    return float(inner.real / (m @ (np.abs(u) ** 2 + np.abs(w) ** 2)))


class Edge(NamedTuple):
    r"""A stability edge from :func:`refine_edge`: the last trial γ, the leading real part
    there, the bracket ``(lo, hi)`` of γ that still holds the zero, and whether
    :math:`|\mathrm{Re}\,\lambda|` fell below the tolerance (if not, ``gamma`` is only
    the best trial inside the bracket)."""

    gamma: float
    lam: float
    bracket: tuple[float, float]
    converged: bool


def refine_edge(pde: TsimringAranson, a, b, tol: float = 1e-6, steps: int = 6,
                sigma: float = 0.1) -> Edge:
    r"""The γ between two branch points ``a``, ``b``
    (:class:`~fem_granular.branch.SteadyPoint`) where the leading eigenvalue's real part
    is zero, by regula falsi (Illinois) on it: at each trial γ Newton's method starts from
    the states interpolated linearly in γ, at the points' mass. ``pde`` is the branch's (at
    any γ). Returns an :class:`Edge`; stops when :math:`|\mathrm{Re}\,\lambda| <` ``tol``
    (``converged``) or after ``steps`` trials (not ``converged``: the caller must say so)."""
    from .branch import at_parameter
    from .steady import eigenvalues, newton

    def leading(g: float, U: np.ndarray, rho: np.ndarray) -> tuple[float, tuple]:
        at = at_parameter(pde, "gamma", g)
        U, rho, _, _ = newton(at, U, rho, mass0=a.mass, pin=False)
        return float(eigenvalues(at, U, rho, 1, sigma)[0].real), (U, rho)

    (ga, la, sa), (gb, lb, sb) = ((q.parameter, q.eigenvalues[0].real if q.eigenvalues.size
                                   else np.nan, (q.U, q.rho)) for q in (a, b))
    if not np.isfinite(la):
        la, sa = leading(ga, *sa)
    if not np.isfinite(lb):
        lb, sb = leading(gb, *sb)
    if np.sign(la) == np.sign(lb):
        raise ValueError("the two points do not bracket a zero of the leading eigenvalue")
    g, lam, side = ga, la, 0
    for _ in range(steps):
        g = gb + (ga - gb) * lb / (lb - la)
        x = (g - ga) / (gb - ga)
        lam, state = leading(g, *((1 - x) * u + x * v for u, v in zip(sa, sb, strict=True)))
        if abs(lam) < tol:
            break
        if np.sign(lam) == np.sign(la):
            ga, la, sa = g, lam, state
            lb, side = (lb / 2, side) if side == -1 else (lb, -1)
        else:
            gb, lb, sb = g, lam, state
            la, side = (la / 2, side) if side == 1 else (la, 1)
    return Edge(float(g), float(lam), (float(min(ga, gb)), float(max(ga, gb))),
                bool(abs(lam) < tol))


def mode_content(pde: TsimringAranson, v: np.ndarray, cells: tuple[int, int],
                 top: int = 2) -> list[tuple[float, float, float]]:
    r"""The ``top`` Neumann cosines :math:`\cos(m\pi x'/L_x)\cos(n\pi y'/L_y)` that carry
    most of the ψ part of ``v``: ``(m k_c / q_x, n k_c / q_y, share)``, the wavevector in
    units of k_c (:math:`L = \text{cells}\cdot\pi/k_c`, so :math:`m\pi/L_x = (m/c_x)k_c`)
    and the share of :math:`\|\psi\|^2` (lumped mass), largest first. (0, 0) is the
    uniform mode; for rolls along y, (0, 1) the cross-rolls, (1, q) a modulation along the
    rolls."""
    ops = pde.ops
    m = np.asarray(ops.m)
    xy = ops.points - ops.points.min(axis=0)
    k = threshold(pde.params).k_c
    u, w = v[0:2 * pde.n_nodes:2], v[1:2 * pde.n_nodes:2]
    total = float(m @ (np.abs(u) ** 2 + np.abs(w) ** 2))
    found = []
    for i in range(2 * cells[0] + 1):
        cx = np.cos(i / cells[0] * k * xy[:, 0])
        for j in range(2 * cells[1] + 1):
            f = cx * np.cos(j / cells[1] * k * xy[:, 1])
            f = f / np.sqrt(m @ f**2)
            share = (abs(m @ (u * f)) ** 2 + abs(m @ (w * f)) ** 2) / total
            found.append((i / cells[0], j / cells[1], float(share)))
    return sorted(found, key=lambda t: -t[2])[:top]


__all__ = ["BASE", "KINDS", "PatternBranch", "amplitudes", "case", "continue_pattern",
           "epsilon", "eq_a_amplitude", "mode_content", "params", "Edge", "refine_edge",
           "swap_parity", "symmetric_mesh", "build_pattern", "uniform_onset"]
