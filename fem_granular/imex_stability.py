r"""Linear stability of the IMEX SBDF schemes: amplification factor against the time step.

For a linear(ised) system :math:`M\dot y = (J_I + J_E)\,y`, split into the part a scheme
treats implicitly, :math:`J_I`, and the rest, :math:`J_E`, the constant-step SBDF*k* scheme

.. math::

    \sum_{j=0}^{k} \alpha_j M y^{n+1-j} = \Delta t\, J_I y^{n+1}
        + \Delta t \sum_{j=1}^{k} \beta_j J_E y^{n+1-j}

advances the history :math:`Y^n = (y^n, \dots, y^{n-k+1})` by the companion matrix

.. math::

    C = \begin{pmatrix} A^{-1}B_1 & \cdots & A^{-1}B_k \\ I & & 0 \\ & \ddots & \end{pmatrix},
    \qquad A = \alpha_0 M - \Delta t J_I, \quad B_j = -\alpha_j M + \Delta t\beta_j J_E,

and the scheme is stable at :math:`\Delta t` when the spectral radius (the amplification
factor) :math:`\varrho(C) \le 1` (the linearised dynamics itself being stable; a mass zero
mode gives :math:`\varrho = 1` exactly). For a scalar :math:`y' = \lambda_I y + \lambda_E y`
the eigenvalues of *C* are the roots :math:`\zeta` of

.. math:: \sum_{j=0}^k \alpha_j\zeta^{k-j} = \Delta t\lambda_I\zeta^k
          + \Delta t\lambda_E \sum_{j=1}^k \beta_j \zeta^{k-j};

SBDF1 gives :math:`\zeta = (1 + \Delta t\lambda_E)/(1 - \Delta t\lambda_I)`.

Two linearisations of the Tsimring–Aranson model are provided:

* **the flat state** :math:`\psi = 0,\ \rho = \mu`: per wavenumber, the implicit symbol is
  the flat-state matrix at :math:`\rho_0 = 0` minus the shift, eigenvalues
  :math:`\lambda_\pm(k; 0) - s`, and the explicit part is :math:`(s - \mu)I`, which commutes
  with it (the density decouples and is implicit), so the scalar roots above decide;
* **the radial oscillon** (axisymmetric, :math:`m = 0`): the full Jacobian of
  :func:`fem_granular.oscillon.linearisation` split into named terms (:func:`radial_terms`),
  any of which can be moved to the implicit side (:func:`split`).

The coefficients are the constant-step SBDF family of Ascher, Ruuth & Wetton (1995), as in
Dedalus.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from .model import ModelParams, boltzmann_density, psi_linear_blocks
from .oscillon import OscillonSolution, linearisation
from .schemes import SCHEMES
from .theory import growth_rates


def _sbdf(order: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """``(alpha_0..alpha_k, beta_1..beta_k)`` of constant-step SBDF\\ ``order``, from the
    stepper's own coefficients (:data:`fem_granular.schemes.SCHEMES`):
    :math:`\\alpha = (c_0, -a_0, \\dots, -a_{k-1})`, :math:`\\beta = b`."""
    co = SCHEMES[f"sbdf{order}"].fixed
    return (co.c0, *(-a for a in co.a)), co.b


#: ``order -> (alpha_0..alpha_k, beta_1..beta_k)`` of constant-step SBDF.
SBDF: dict[int, tuple[tuple[float, ...], tuple[float, ...]]] = {k: _sbdf(k) for k in (1, 2, 3, 4)}

#: Terms of the explicit remainder, in the order :func:`radial_terms` returns them.
TERMS = ("cubic", "rho_s psi'", "rho' psi0", "drift rho_s grad q'", "drift rho' grad q0")


def scalar_amplification(lam_i: np.ndarray | complex, lam_e: np.ndarray | complex,
                         dt: float, order: int) -> np.ndarray:
    r"""Largest :math:`|\zeta|` of the scalar test equation :math:`y' = \lambda_I y +
    \lambda_E y` under SBDF\ ``order``, elementwise over broadcast ``lam_i, lam_e``.

    The roots of the characteristic polynomial (module docstring) are the eigenvalues of
    its companion matrix, computed for all inputs at once.
    """
    alpha, beta = SBDF[order]
    li, le = np.broadcast_arrays(np.asarray(lam_i, complex), np.asarray(lam_e, complex))
    lead = alpha[0] - dt * li
    C = np.zeros(li.shape + (order, order), complex)
    for j in range(1, order + 1):
        C[..., 0, j - 1] = (-alpha[j] + dt * beta[j - 1] * le) / lead
    for j in range(1, order):
        C[..., j, j - 1] = 1.0
    return np.abs(np.linalg.eigvals(C)).max(axis=-1)


def amplification(M: np.ndarray, J_i: np.ndarray, J_e: np.ndarray, dt: float,
                  order: int) -> float:
    r"""Spectral radius of the SBDF\ ``order`` companion matrix of
    :math:`M\dot y = (J_I + J_E)y` (dense; module docstring)."""
    alpha, beta = SBDF[order]
    n = M.shape[0]
    A_inv = np.linalg.inv(alpha[0] * M - dt * J_i)
    C = np.zeros((order * n, order * n))
    for j in range(1, order + 1):
        C[:n, (j - 1) * n:j * n] = A_inv @ (-alpha[j] * M + dt * beta[j - 1] * J_e)
    for j in range(1, order):
        C[j * n:(j + 1) * n, (j - 1) * n:j * n] = np.eye(n)
    return float(np.abs(np.linalg.eigvals(C)).max())


def largest_stable_dt(amp: Callable[[float], float], dt_max: float = 8.0,
                      dt_min: float = 0.05, ratio: float = 1.1, tol: float = 1e-7,
                      rtol: float = 2e-3) -> float:
    r"""The first :math:`\Delta t` at which ``amp(dt)`` exceeds :math:`1 + \text{tol}`.

    Scans a geometric grid from ``dt_min`` (factor ``ratio``) to ``dt_max``, then bisects
    the first failing interval to relative width ``rtol``. Returns the last stable step
    found (``inf`` if none fails up to ``dt_max``, 0 if ``dt_min`` already fails).
    ``tol`` = 1e-7 sits far above the round-off of the dense eigenvalues (about 1e-13 on
    the mass mode, whose amplification is exactly 1) and far below any growth that matters.
    """
    lo, dt = 0.0, dt_min
    while dt <= dt_max * (1 + 1e-12):
        if amp(dt) > 1 + tol:
            hi = dt
            while hi - lo > rtol * hi:
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if amp(mid) > 1 + tol else (mid, hi)
            return lo
        lo, dt = dt, dt * ratio
    return float("inf")


def flat_state_amplification(p: ModelParams, shift: float, dt: float, order: int,
                             k: np.ndarray | None = None) -> float:
    r"""Largest amplification over wavenumbers ``k`` (default 0..30) of the flat state
    :math:`\psi = 0,\ \rho = \mu`: :math:`\lambda_I = \lambda_\pm(k; \rho_0 = 0) - s`,
    :math:`\lambda_E = s - \mu` (the density modes, implicit pure diffusion, never grow)."""
    k = np.linspace(0.0, 30.0, 3001) if k is None else k
    lam_i = np.concatenate(growth_rates(k, p, rho0=0.0)) - shift
    return float(scalar_amplification(lam_i, shift - p.mu, dt, order).max())


@dataclass(frozen=True)
class RadialTerms:
    r"""The axisymmetric linearisation about a radial state, term by term.

    ``M`` is the lumped r-weighted mass of :math:`(u', v', \rho')` (the 2D code lumps),
    ``linear`` the constant operator of the unshifted model (drive, dispersion, damping,
    and :math:`-\beta K` for the density), ``shift`` the operator :math:`-I` on
    :math:`\psi` (times the mass), ``K`` the r-weighted stiffness of one field, and
    ``terms`` the rest of the Jacobian by name (:data:`TERMS`):
    ``linear + sum(terms) = J``. The shift is not a term of *J*: it is :math:`-s\psi` in
    :math:`J_I` and :math:`+s\psi` in :math:`J_E` (:func:`split`).
    """

    M: np.ndarray
    linear: np.ndarray
    shift: np.ndarray
    K: np.ndarray
    terms: dict[str, np.ndarray]


def radial_terms(sol: OscillonSolution) -> RadialTerms:
    r"""Split :func:`fem_granular.oscillon.linearisation` about ``sol`` into its terms.

    The blocks of *J* (rows/columns :math:`u', v', \rho'`) are: :math:`\psi\psi` = linear
    part :math:`-` the cubic :math:`(q_0 + 2u_0^2, 2u_0v_0; \cdot, q_0 + 2v_0^2)`
    :math:`-\rho_s` on the diagonal; :math:`\psi\rho` = :math:`-\rho'\psi_0`;
    :math:`\rho\psi` = the drift :math:`\alpha\nabla\cdot(\rho_s\nabla q')`; and
    :math:`\rho\rho` = :math:`-\beta K` + the drift :math:`\alpha\nabla\cdot(\rho'\nabla q_0)`.
    """
    J, Mc = (a.toarray() for a in linearisation(sol))
    space, p, n = sol.space, sol.params, sol.space.n
    Ms, Ks = space.M.toarray(), space.K.toarray()
    fu, fv = space.at(sol.X[:n]), space.at(sol.X[n:2 * n])
    rho_s = boltzmann_density(np.asarray(fu) ** 2 + np.asarray(fv) ** 2, p.eta, sol.rho0)
    Z = np.zeros((n, n))
    B0, B2 = psi_linear_blocks(p)
    lin = [[B0[i, j] * Ms + B2[i, j] * Ks for j in range(2)] + [Z] for i in range(2)]
    linear = np.block([*lin, [Z, Z, -p.beta * Ks]])
    psi, rho = slice(0, 2 * n), slice(2 * n, 3 * n)

    def only(rows: slice, cols: slice, block: np.ndarray) -> np.ndarray:
        out = np.zeros_like(J)
        out[rows, cols] = block
        return out

    W = space.weighted_mass(rho_s).toarray()
    rho_psi = np.block([[-W, Z], [Z, -W]])
    rest = J - linear
    terms = {
        "cubic": only(psi, psi, rest[psi, psi] - rho_psi),
        "rho_s psi'": only(psi, psi, rho_psi),
        "rho' psi0": only(psi, rho, rest[psi, rho]),
        "drift rho_s grad q'": only(rho, psi, rest[rho, psi]),
        "drift rho' grad q0": only(rho, rho, rest[rho, rho]),
    }
    shift = np.block([[-Ms, Z, Z], [Z, -Ms, Z], [Z, Z, Z]])
    return RadialTerms(np.diag(Mc.sum(axis=1)), linear, shift, Ks, terms)


def split(t: RadialTerms, shift: float, implicit: Iterable[str] = (),
          eyre: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    r"""``(J_I, J_E)`` for a shift *s* (:math:`-s\psi` implicit, :math:`+s\psi` explicit),
    with the named ``implicit`` terms (:data:`TERMS`) moved to :math:`J_I`.

    ``eyre`` = *c* adds the Eyre-type stabiliser :math:`-cK\rho'` to :math:`J_I` and
    :math:`+cK\rho'` to :math:`J_E` (an implicit extra density diffusion taken back
    explicitly). Always :math:`J_I + J_E = J`.
    """
    implicit = set(implicit)
    unknown = implicit - set(TERMS)
    if unknown:
        raise ValueError(f"unknown terms {sorted(unknown)}; known: {TERMS}")
    J = t.linear + sum(t.terms.values())
    J_i = t.linear + shift * t.shift + sum(t.terms[name] for name in implicit)
    n = t.K.shape[0]
    J_i[2 * n:, 2 * n:] -= eyre * t.K
    return J_i, J - J_i
