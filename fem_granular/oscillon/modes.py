r"""Non-axisymmetric stability of the radial oscillon: azimuthal modes :math:`e^{im\theta}`.

Perturbations :math:`(u', v', \rho') = (U(r), V(r), P(r))\cos m\theta` of an axisymmetric
steady state :math:`(u_0, v_0, \rho_s)(r)` of the full dynamics
(:func:`fem_granular.oscillon.linearisation`) stay in their azimuthal class: the base state
has no :math:`\theta` dependence, and the only :math:`\theta` derivatives are those of the
Laplacians and of :math:`\nabla\cdot(\rho_s\nabla q')`, where
:math:`\nabla f\cdot\nabla g \to f'g' + m^2 fg/r^2` after averaging over :math:`\theta`
(:math:`\nabla q_0` is radial, so :math:`\nabla\cdot(\rho'\nabla q_0)` keeps no
:math:`\theta` part). With test functions :math:`\phi(r)\cos m\theta` the weak form is the
axisymmetric one plus :math:`m^2` times the centrifugal terms

.. math::

    N_c = \int_0^R \frac{c}{r}\,\phi_j\phi_i\,dr, \qquad
    J_m = J_0 + m^2\begin{pmatrix} -N_1 & bN_1 & 0\\ -bN_1 & -N_1 & 0\\
          -N_{2\alpha\rho_s u_0} & -N_{2\alpha\rho_s v_0} & -\beta N_1\end{pmatrix},

the mass matrix *M* is unchanged (:math:`\sin m\theta` gives the same problem: the
spectrum of each :math:`m \ge 1` is doubly degenerate in 2D).

Regularity at :math:`r = 0`. For :math:`m = 0` it is :math:`f'(0) = 0`, natural in the
r-weighted form (:func:`fem_granular.oscillon.stability`). For :math:`m \ne 0` a smooth 2D
field :math:`f(r)\cos m\theta` needs :math:`f = O(r^{|m|})`; the form has finite energy
:math:`\int m^2 f^2/r\,dr` only if :math:`f(0) = 0`, which is imposed (the dofs at
:math:`r = 0` are removed), and the faster vanishing for :math:`|m| \ge 2` follows from the
equation. On the remaining dofs :math:`\phi_i\phi_j/r` is a polynomial on every element, so
:math:`N_1` is integrated exactly.

Mass. Only :math:`m = 0` changes the total mass: for :math:`m \ne 0`
:math:`\int\rho'\,dA = 0` identically, the density rows no longer sum to zero (the
:math:`-\beta m^2 N_1` term) and :math:`J_m` is regular; :math:`m = 0` is
:func:`fem_granular.oscillon.stability` with its mass constraint.

Neutral modes. :math:`m = 1` holds the translation :math:`\partial_x(u_0, v_0, \rho_s) =
(u_0', v_0', \rho_s')\cos\theta`, at :math:`\lambda = 0` up to the discretisation and the
wall at *R* (the tail there is :math:`\sim e^{\mathrm{Re}\,p R}`).

Far field. For large *m* the centrifugal barrier keeps perturbations out of the core and
the spectrum approaches that of the flat state in the disk: :math:`\lambda_\pm(k)` of
:func:`fem_granular.theory.growth_rates` and the density's :math:`-\beta k^2`, at the
Neumann wavenumbers :math:`J_m'(kR) = 0`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from skfem import BilinearForm, asm

from ..model import ModelParams, boltzmann_density
from .continuation import Branch, fig3_params
from .radial import OscillonSolution, RadialSpace, solve
from .stability import Spectrum, eigs_near, linearisation, stability

__all__ = [
    "ModeBranch",
    "mode_branch",
    "mode_linearisation",
    "mode_profile",
    "mode_spectrum",
    "onsets",
    "summary",
    "translation_eigenpair",
    "translation_mode",
]


@BilinearForm
def _centrifugal(u, v, w):
    # r * (c / r^2) * u * v: the m^2/r^2 part of the r-weighted gradient product
    return w.c * u * v / w.x[0]


def _regular_dofs(space: RadialSpace, m: int) -> np.ndarray:
    """Indices into ``[u', v', rho']`` of the dofs kept for mode ``m``: all for ``m = 0``,
    all but those at :math:`r = 0` otherwise."""
    inner = space.basis.doflocs[0] > 0 if m else np.ones(space.n, dtype=bool)
    return np.flatnonzero(np.tile(inner, 3))


def mode_linearisation(sol: OscillonSolution, m: int
                       ) -> tuple[sp.csr_matrix, sp.csr_matrix, np.ndarray]:
    r"""The linearisation :math:`(J_m, M)` about ``sol`` for perturbations
    :math:`\propto\cos m\theta`, on the regular dofs.

    Returns
    -------
    (J, M, dofs)
        The matrices restricted to ``dofs``, the indices into the full
        ``[u', v', rho']`` vector of :func:`fem_granular.oscillon.linearisation` that are
        kept (those at :math:`r = 0` are dropped for :math:`m \ne 0`).
    """
    if m < 0:
        raise ValueError(f"m must be non-negative (m and -m are the same problem), not {m}")
    J, M = linearisation(sol)
    dofs = _regular_dofs(sol.space, m)
    if m:
        space, p, n = sol.space, sol.params, sol.space.n
        u0, v0 = (np.asarray(space.at(sol.X[i * n:(i + 1) * n])) for i in (0, 1))
        rho = boltzmann_density(u0**2 + v0**2, p.eta, sol.rho0)

        def N(c: np.ndarray | float) -> sp.csr_matrix:
            return asm(_centrifugal, space.basis, c=c * np.ones_like(u0)).tocsr()

        N1 = N(1.0)
        D = sp.bmat([[-N1, p.b * N1, None], [-p.b * N1, -N1, None],
                     [-N(2 * p.alpha * rho * u0), -N(2 * p.alpha * rho * v0), -p.beta * N1]])
        J = J + m**2 * D
    return (J.tocsr()[dofs][:, dofs].tocsr(), M[dofs][:, dofs].tocsr(), dofs)


def mode_spectrum(sol: OscillonSolution, m: int, k: int = 8,
                  shifts: tuple[float, ...] = (0.0, 0.3)) -> Spectrum:
    r"""Eigenvalues of :math:`J_m x = \lambda Mx` nearest each shift, largest real part first.

    :math:`m = 0` is :func:`fem_granular.oscillon.stability` (the mass-changing zero mode
    removed); for :math:`m \ne 0` shift-invert ARPACK on the regular problem
    (:func:`mode_linearisation`). For :math:`m = 1` the neutral translation mode
    (:func:`translation_eigenpair`) is left out when it is identified (eigenvector within
    :data:`TRANSLATION_COSINE` of the translation): its :math:`\lambda` is zero up to the
    discretisation and the wall, so its sign carries no information.
    """
    if m == 0:
        return stability(sol, k, shifts)
    J, M, _ = mode_linearisation(sol, m)
    lam = eigs_near(J.tocsc(), M.tocsc(), shifts, k)
    if m == 1:
        lam_t, cos = translation_eigenpair(sol)
        if cos > TRANSLATION_COSINE:
            lam = np.delete(lam, np.argmin(abs(lam - lam_t)))
    return Spectrum(lam[np.argsort(-lam.real)])


#: An m = 1 eigenvector this close (cosine in the r-weighted L2 norm) to the translation is
#: the translation mode. Measured: 1 - 3e-5 at R = 40, 1 - 2e-7 at R = 60 (the wall mixes
#: in the nearest density mode); other m = 1 modes are far from it.
TRANSLATION_COSINE = 0.99


def translation_eigenpair(sol: OscillonSolution) -> tuple[complex, float]:
    r"""The :math:`m = 1` eigenvalue nearest zero whose eigenvector is closest to the
    translation (:func:`translation_mode`), and that cosine
    :math:`|\langle x_T, y\rangle_M| / (\|x_T\|_M\|y\|_M)`.

    Four eigenpairs nearest :math:`\sigma = 0` are compared (shift-invert ARPACK).
    """
    J, M, _ = mode_linearisation(sol, 1)
    x = translation_mode(sol)
    lam, V = spla.eigs(J.tocsc(), k=4, M=M.tocsc(), sigma=0.0)
    Mx = M @ x
    if not x @ Mx > 0:  # the flat state: nothing to translate
        return complex(lam[np.argmin(abs(lam))]), 0.0
    cos = np.abs(V.conj().T @ Mx) / np.sqrt((x @ Mx) * np.einsum("ij,ij->j", V.conj(), M @ V).real)
    i = int(np.argmax(cos))
    return complex(lam[i]), float(cos[i])


def translation_mode(sol: OscillonSolution) -> np.ndarray:
    r"""The translation :math:`\partial_x` of ``sol`` as an :math:`m = 1` vector
    :math:`(u_0', v_0', \rho_s')` on the regular dofs of :func:`mode_linearisation`.

    The derivatives are the :math:`L^2(r\,dr)` projections of the finite-element
    derivatives onto the space (a consistent mass solve), so the vector converges with the
    space; it is the expected neutral eigenvector.
    """
    space, n, eta = sol.space, sol.space.n, sol.params.eta
    fu, fv = (space.at(sol.X[i * n:(i + 1) * n]) for i in (0, 1))
    u0, v0 = np.asarray(fu), np.asarray(fv)
    drho = -2 * eta * sol.rho0 * boltzmann_density(u0**2 + v0**2, eta) * (u0 * fu.grad[0]
                                                                          + v0 * fv.grad[0])
    M = space.M.tocsc()
    x = np.concatenate([spla.spsolve(M, space.load(g)) for g in (fu.grad[0], fv.grad[0], drho)])
    return x[_regular_dofs(space, 1)]


def mode_profile(sol: OscillonSolution, m: int, sigma: float, adjoint: bool = False
                 ) -> tuple[complex, Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]]:
    r"""The order-*m* eigenpair nearest ``sigma``, the eigenvector as a function of *r*.

    With ``adjoint`` the left eigenvector, :math:`y^TJ = \lambda y^TM`: the modal amplitude
    of a perturbation :math:`\delta` is then :math:`\int Y\cdot\delta\,dA` (over the
    :math:`\cos m\theta` part; :math:`Y` the finite-element function of *y*), blind to every
    other mode, since :math:`y^TMx_k = 0` for the eigenvectors :math:`x_k` of the other
    eigenvalues.

    Returns
    -------
    (lambda, f)
        The eigenvalue and ``f(r) -> (psi', rho')``: the radial profiles
        :math:`U + iV` and :math:`P` of the perturbation
        :math:`(U + iV, P)(r)\cos m\theta` (zero beyond *R*; for :math:`m \ne 0` zero at
        :math:`r = 0`), scaled to :math:`\max|U + iV| = 1`. The eigenvalue must be real
        (the profiles are its real eigenvector). For :math:`m = 0` the mass-changing zero
        mode makes :math:`J_0` singular: take ``sigma`` away from zero.
    """
    J, M, dofs = mode_linearisation(sol, m)
    # off the given value by 1e-8, so that an eigenvalue passed as sigma (as it is to get
    # the left eigenvector of a known eigenvalue) does not make J - sigma M exactly singular
    shift = sigma + 1e-8 * max(1.0, abs(sigma))
    lam, V = spla.eigs((J.T if adjoint else J).tocsc(), k=1, M=M.tocsc(), sigma=shift)
    if abs(lam[0].imag) > 1e-9 * max(1.0, abs(lam[0])):
        raise ValueError(f"the eigenvalue nearest {sigma} is complex, {lam[0]:.4g}")
    space, n = sol.space, sol.space.n
    x = np.zeros(3 * n)
    x[dofs] = V[:, 0].real
    x /= np.max(np.hypot(x[:n], x[n:2 * n]))

    def f(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        flat = np.asarray(r, dtype=float).ravel()
        inside = flat <= space.R
        out = np.zeros((3, flat.size))
        if inside.any():
            P = space.basis.probes(flat[inside][None, :])
            out[:, inside] = [P @ x[i * n:(i + 1) * n] for i in range(3)]
        shape = np.shape(r)
        return (out[0] + 1j * out[1]).reshape(shape), out[2].reshape(shape)

    return complex(lam[0]), f


@dataclass
class ModeBranch:
    """The largest :math:`\\mathrm{Re}\\,\\lambda` of each azimuthal order along a branch.

    Attributes
    ----------
    branch
        The continued branch (:func:`fem_granular.oscillon.continue_branch`).
    modes
        The orders *m*.
    lam
        ``lam[i, j]``: largest real part of :func:`mode_spectrum` at point *i*, order
        ``modes[j]``.
    """

    branch: Branch
    modes: tuple[int, ...]
    lam: np.ndarray

    def stable_segment(self) -> slice:
        r"""Points strictly between :math:`\gamma_{c1}` and :math:`\gamma_{c2}` (empty if the
        branch lacks either fold)."""
        c1, c2 = self.branch.bounding_folds()
        if c1 is None or c2 is None:
            return slice(0, 0)
        return slice(c1.index + 1, c2.index + 1)

    def table(self) -> list[dict[str, float | int]]:
        """One row per point: gamma, |psi(0)|, mass deficit, on the stable segment or not, and
        ``lambda_m<m>`` for every order."""
        seg = self.stable_segment()
        inside = np.zeros(len(self.branch.points), dtype=bool)
        inside[seg] = True
        return [{"gamma": q.gamma, "psi0": q.psi0, "mass_deficit": q.mass_deficit,
                 "stable_segment": int(inside[i]),
                 **{f"lambda_m{m}": float(self.lam[i, j]) for j, m in enumerate(self.modes)}}
                for i, q in enumerate(self.branch.points)]


def mode_branch(branch: Branch, modes: tuple[int, ...] = tuple(range(7))) -> ModeBranch:
    """:func:`mode_spectrum` at every point of ``branch`` for every order in ``modes``."""
    lam = np.array([[mode_spectrum(q.solution, m).largest.real for m in modes]
                    for q in branch.points])
    return ModeBranch(branch, tuple(modes), lam.reshape(len(branch.points), len(modes)))


def onsets(mb: ModeBranch, params_of: Callable[[float], ModelParams] = fig3_params,
           xtol: float = 1e-9) -> dict[int, float]:
    r"""For each order whose largest :math:`\mathrm{Re}\,\lambda` turns positive on the
    stable segment, the drive where it first does.

    Between :math:`\gamma_{c1}` and :math:`\gamma_{c2}` the branch is a graph over
    :math:`\gamma`, so the bracketing points are refined by ``scipy.optimize.brentq`` in
    :math:`\gamma`, each trial a Newton solve (:func:`fem_granular.oscillon.solve`) from the
    left point's solution and its spectrum (:func:`mode_spectrum`).
    """
    from scipy.optimize import brentq

    seg, points, out = mb.stable_segment(), mb.branch.points, {}
    for j, m in enumerate(mb.modes):
        for i in range(seg.start, seg.stop - 1):
            if mb.lam[i, j] < 0 <= mb.lam[i + 1, j]:
                left = points[i].solution

                def lam(g: float, m: int = m, left: OscillonSolution = left) -> float:
                    sol = solve(params_of(g), space=left.space, mode=left.mode,
                                    guess=left.X, tau0=None)
                    return mode_spectrum(sol, m).largest.real

                out[m] = float(brentq(lam, points[i].gamma, points[i + 1].gamma, xtol=xtol))
                break
    return out


def summary(mb: ModeBranch, onset: dict[int, float] | None = None) -> list[str]:
    r"""Lines for the command line: per order, the largest :math:`\mathrm{Re}\,\lambda` on
    the stable segment and where it turns positive (:func:`onsets`)."""
    onset = onsets(mb) if onset is None else onset
    seg, g = mb.stable_segment(), np.array([q.gamma for q in mb.branch.points])
    if seg.stop <= seg.start:
        return ["no stable segment: the branch lacks a fold on either side of its start"]
    lines = [f"stable axisymmetric segment: {g[seg].min():.6f} < gamma < {g[seg].max():.6f} "
             f"({seg.stop - seg.start} points)"]
    for j, m in enumerate(mb.modes):
        i = seg.start + int(np.argmax(mb.lam[seg, j]))
        text = (f"m = {m}: largest Re lambda on it {mb.lam[i, j]:.3e} at gamma = {g[i]:.6f}; ")
        text += (f"unstable for gamma > {onset[m]:.7f}" if m in onset else "stable throughout")
        lines.append(text)
    return lines
