r"""The interaction law of two oscillons, from the tail and the translation mode.

Two stationary oscillons :math:`u_1` (at the origin) and :math:`u_2` (at
:math:`d\,\hat x`), each a radial solution (:func:`fem_granular.oscillon.solve`),
:math:`u = (\mathrm{Re}\,\psi, \mathrm{Im}\,\psi, \rho)`. Their superposition fails the
steady equations :math:`N(u) = 0` only where both are present. Near oscillon 1 the partner
is its small tail, so to first order in the tail

.. math:: N(u_1 + u_2) \approx \bigl(J[u_1] - J[0]\bigr)(\psi_2, 0) =: r,

:math:`J[u_1]` the full linearisation about oscillon 1 (:func:`~.stability.linearisation`)
and :math:`J[0]` that about the flat state at the far-field density :math:`\mu`
(:math:`J[0]u_2 \approx N(u_2) = 0` where the tail is linear). The partner's own density
deficit is :math:`O(|\psi_2|^2)` and drops out at this order. The difference is
multiplicative in the :math:`\psi` rows (:math:`-2|\psi_1|^2\psi' - \psi_1^2\bar\psi' -
(\rho_1 - \mu)\psi'`) but not in the density rows: the flux
:math:`\alpha\rho_1\nabla(2\,\mathrm{Re}\,\bar\psi_1\psi_2)` of the cross term of
:math:`|\psi|^2` reaches along the whole line between the two.

Writing :math:`u = u_1(x - X(t)) + w`, so that :math:`\partial_t u = -\dot X\partial_x u_1 +
\partial_t w`, and projecting :math:`M\dot u = Ju + r` on the left null vector
:math:`y^T J_1 = 0` of the :math:`m = 1` problem (:func:`~.modes.mode_linearisation`;
its right null vector is the translation :math:`T = \partial_x u_1`,
:func:`~.modes.translation_mode`) gives the drift

.. math:: \dot X_1 = -\frac{y^T r}{y^T M T},

with :math:`r` the :math:`\cos\theta` part of the residual (both sides carry the same
:math:`\int\cos^2\theta\,d\theta`). By symmetry oscillon 2 moves the other way and

.. math:: \dot d = -2\dot X_1 .

The tail. Far from its core a radial solution is
:math:`(u, v) \approx \mathrm{Re}[(C_u, C_v)K_0(\kappa r)]`, :math:`\kappa = -p`
(:mod:`~.tails`). Graf's addition theorem places the partner's tail about oscillon 1:
for :math:`r < d`

.. math:: K_0(\kappa|x - d\hat x|) = \sum_n (2 - \delta_{n0}) I_n(\kappa r)K_n(\kappa d)
          \cos n\theta,

so its :math:`\cos\theta` part is :math:`2I_1(\kappa r)K_1(\kappa d)`, and the drift is
real-linear in the complex number :math:`K_1(\kappa d)`. With :math:`\sigma = +1` for a
like-phase partner (:math:`\psi_2` the same profile) and :math:`-1` for opposite phase
(:math:`-\psi_2`):

.. math:: \dot X_1 = \sigma\,\mathrm{Re}[\mathcal K K_1(\kappa d)], \qquad
          \dot d = -2\sigma\,\mathrm{Re}[\mathcal K K_1(-pd)],

one complex constant :math:`\mathcal K` from the radial solution (:func:`interaction_law`).
With :math:`K_1(z) \sim \sqrt{\pi/2z}\,e^{-z}`,

.. math:: \dot d \approx A\,\frac{e^{\mathrm{Re}\,p\,d}}{\sqrt d}\cos(\mathrm{Im}\,p\,d +
          \varphi_\sigma), \qquad A = 2|\mathcal K|\sqrt{\pi/2|\kappa|}, \quad
          \varphi_{-} = \arg\mathcal K - \tfrac12\arg\kappa, \quad \varphi_+ = \varphi_- + \pi:

the law :math:`F(d) \propto e^{\mathrm{Re}\,p\,d}\cos(\mathrm{Im}\,p\,d + \varphi)` from
the tail :math:`\psi \sim e^{pr}/\sqrt r`. A pair at rest, :math:`\dot d = 0`, is bound
where :math:`\dot d` falls through zero (:func:`InteractionLaw.bound_distances`); the two
phases alternate, :math:`\pi/\mathrm{Im}\,p` apart.

:meth:`InteractionLaw.overlap_velocity` evaluates the same projection with the partner's
whole radial profile (its :math:`\cos\theta` part by quadrature in :math:`\theta`), not
only the linear tail and not only for :math:`r < d`: the difference measures what the tail
expansion leaves out at a given *d*. What both leave out: the same residual about oscillon 2
projected on oscillon 1's :math:`y`, whose :math:`\psi` part is :math:`O(e^{2\,\mathrm{Re}\,p\,
d})` and whose density part (:math:`y_\rho \sim 1/r`, so :math:`|\nabla y_\rho| \sim 1/d^2`
there) is :math:`O(d^{-3/2})` relative to the law; second order in the tails; and the
delay of the density, which is slaved to the moving pair only on scales shorter than
:math:`\sqrt{\beta t}`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import brentq
from scipy.special import iv, kv

from .modes import mode_linearisation, translation_mode
from .radial import FAR_FIELD, OscillonSolution, RadialProfile, profile_function
from .tails import _tail_columns, predicted_tail_exponent

__all__ = ["PHASES", "InteractionLaw", "interaction_law", "phase_sign"]

#: Relative phase of a pair: ``"like"`` (:math:`\psi_2 = \psi_1`), ``"opposite"``
#: (:math:`\psi_2 = -\psi_1`, the other half of the period-doubled oscillation).
PHASES = ("like", "opposite")


def phase_sign(phase: str) -> int:
    r""":math:`\sigma = +1` for ``"like"``, :math:`-1` for ``"opposite"``."""
    if phase not in PHASES:
        raise ValueError(f"phase must be one of {PHASES}, not {phase!r}")
    return 1 if phase == "like" else -1


@dataclass(frozen=True)
class _Projection:
    """The pieces of the drift formula on the m = 1 regular dofs."""

    J: sp.csr_matrix  # J_1[u_1]
    M: sp.csr_matrix
    MT: np.ndarray  # M times the translation
    y: np.ndarray  # left null vector of J_1
    dJ: sp.csr_matrix  # J_1[u_1] - J_1[0]
    dofs: np.ndarray  # kept indices into [u', v', rho']
    n: int  # dofs per field

    def residual(self, zu: np.ndarray, zv: np.ndarray) -> np.ndarray:
        r""":math:`r = \Delta J z` for a partner whose :math:`\cos\theta` part at the dofs
        is ``zu + i zv``."""
        return self.dJ @ self.embed(zu, zv)

    def embed(self, zu: np.ndarray, zv: np.ndarray) -> np.ndarray:
        return np.concatenate([zu, zv, np.zeros(self.n)])[self.dofs]

    def drift(self, zu: np.ndarray, zv: np.ndarray) -> float:
        r""":math:`\dot X_1 = -y^T r / y^T M T`."""
        return float(-(self.y @ self.residual(zu, zv)) / (self.y @ self.MT))

    def response(self, zu: np.ndarray, zv: np.ndarray) -> np.ndarray:
        r"""The core's steady response :math:`w`: :math:`J_1 w = -r - \dot X_1 MT`,
        :math:`y^TMw = 0` (a bordered solve; solvable because :math:`\dot X_1` is the
        drift)."""
        rhs = np.append(-self.residual(zu, zv) - self.drift(zu, zv) * self.MT, 0.0)
        return self._bordered.solve(rhs)[:-1]

    @cached_property
    def _bordered(self) -> spla.SuperLU:
        A = sp.bmat([[self.J, sp.csr_matrix(self.MT[:, None])],
                     [sp.csr_matrix((self.M.T @ self.y)[None, :]), None]]).tocsc()
        return spla.splu(A)


def _projection(sol: OscillonSolution, density: bool = True) -> _Projection:
    r"""Left null vector, residual operator and normalisation about ``sol``.

    With ``density=False`` the density rows of the residual are dropped: the drift the
    :math:`\psi` equations alone would give (a diagnostic of the density's share).
    """
    if sol.mode != FAR_FIELD:
        raise ValueError("the interaction law needs the far-field solution (mode='far-field'): "
                         "the partner's tail sits on the far-field density")
    space, n = sol.space, sol.space.n
    J, M, dofs = mode_linearisation(sol, 1)
    flat = OscillonSolution(sol.params, space, FAR_FIELD, np.zeros(2 * n), 0.0)
    dJ = (J - mode_linearisation(flat, 1)[0]).tocsr()
    if not density:
        keep = (dofs < 2 * n).astype(float)
        dJ = dJ.multiply(keep[:, None]).tocsr()
    # shift off zero by 1e-8 so that J - sigma M is not exactly singular
    _, Y = spla.eigs(J.T.tocsc(), k=1, M=M.tocsc(), sigma=1e-8)
    return _Projection(J, M, M @ translation_mode(sol), Y[:, 0].real, dJ, dofs, n)


def _tail_amplitudes(sol: OscillonSolution, p: complex) -> tuple[complex, complex]:
    r""":math:`C_u, C_v` of :math:`(u, v) \approx \mathrm{Re}[C K_0(\kappa r)] +
    \mathrm{Re}[D I_0(\kappa r)]` fitted on :math:`R/3 \le r \le 2R/3` (the :math:`I_0`
    term is the wall's reflection; below :math:`R/3` the nonlinear terms are above
    :math:`10^{-3}` of the linear ones), with the columns of :func:`~.tails.tail_fit`: a fit
    :math:`a\,\mathrm{Re}\,k + b\,\mathrm{Im}\,k` of :math:`k = K_0(\kappa r)/K_0(\kappa
    r_0)` is :math:`\mathrm{Re}[(a - ib)k]`, so :math:`C = (a - ib)/K_0(\kappa r_0)`."""
    r = sol.r
    keep = (r >= sol.R / 3) & (r <= 2 * sol.R / 3)
    A = _tail_columns("bessel", p, r[keep])
    out = []
    for comp in (sol.psi.real, sol.psi.imag):
        c, *_ = np.linalg.lstsq(A, comp[keep], rcond=None)
        out.append(complex(c[0], -c[1]) / kv(0, -p * r[keep][0]))
    return out[0], out[1]


def _core_coefficient(r: np.ndarray, f: np.ndarray, odd: bool) -> complex:
    """The leading Taylor coefficient at r = 0 of a smooth even (``f0 + f2 r^2 + ...``:
    returns ``f2``) or odd (``f1 r + f3 r^3 + ...``: returns ``f1``) radial profile, by
    least squares on r < 1.5 (a tenth of the core's width scale, so three terms fit)."""
    keep = r < 1.5
    powers = (1, 3, 5) if odd else (0, 2, 4)
    A = np.stack([r[keep] ** k for k in powers], axis=1)
    coef, *_ = np.linalg.lstsq(A, f[keep], rcond=None)
    return complex(coef[0] if odd else coef[1])


@dataclass(frozen=True)
class InteractionLaw:
    r"""The pair velocity :math:`\dot d = -2\sigma\,\mathrm{Re}[\mathcal K K_1(-pd)]`.

    Attributes
    ----------
    solution
        The radial oscillon (far-field density held).
    p
        Tail exponent (:func:`~.tails.predicted_tail_exponent`).
    tail
        :math:`(C_u, C_v)`: the tail :math:`(u, v) \approx \mathrm{Re}[C K_0(-pr)]`.
    K
        :math:`\mathcal K`: the drift of oscillon 1 is
        :math:`\sigma\,\mathrm{Re}[\mathcal K K_1(-pd)]`.
    density
        Whether the density rows of the residual were kept (the full law).
    """

    solution: OscillonSolution
    p: complex
    tail: tuple[complex, complex]
    K: complex
    density: bool = True
    projection: _Projection | None = field(default=None, repr=False, compare=False)

    def velocity(self, d: np.ndarray | float, phase: str) -> np.ndarray:
        r""":math:`\dot d(d)` for ``phase`` (positive: the pair separates)."""
        z = kv(1, -self.p * np.asarray(d, dtype=float))
        return -2 * phase_sign(phase) * (self.K * z).real

    @property
    def amplitude(self) -> float:
        r""":math:`A = 2|\mathcal K|\sqrt{\pi/2|p|}` of the asymptotic law."""
        return float(2 * abs(self.K) * np.sqrt(np.pi / (2 * abs(self.p))))

    def phi(self, phase: str) -> float:
        r""":math:`\varphi_\sigma` in :math:`(-\pi, \pi]` of the asymptotic law."""
        flip = np.pi if phase_sign(phase) > 0 else 0.0
        phi = np.angle(self.K) - 0.5 * np.angle(-self.p) + flip
        return float(np.angle(np.exp(1j * phi)))

    def asymptotic(self, d: np.ndarray | float, phase: str) -> np.ndarray:
        r""":math:`A e^{\mathrm{Re}\,p\,d} d^{-1/2}\cos(\mathrm{Im}\,p\,d + \varphi_\sigma)`."""
        d = np.asarray(d, dtype=float)
        return (self.amplitude * np.exp(self.p.real * d) / np.sqrt(d)
                * np.cos(self.p.imag * d + self.phi(phase)))

    def rest_distances(self, phase: str, d_min: float = 6.0, d_max: float = 60.0
                       ) -> list[tuple[float, bool]]:
        r"""Zeros of :math:`\dot d` in ``[d_min, d_max]``, each with whether it is bound
        (:math:`\dot d` falls through zero, :math:`d\dot d/dd < 0`: a stable distance)."""
        d = np.linspace(d_min, d_max, int(40 * (d_max - d_min)) + 1)
        v = self.velocity(d, phase)
        out = []
        for i in np.flatnonzero(np.sign(v[:-1]) * np.sign(v[1:]) < 0):
            root = brentq(lambda x: float(self.velocity(x, phase)), d[i], d[i + 1], xtol=1e-10)
            out.append((float(root), bool(v[i] > 0)))
        return out

    def bound_distances(self, phase: str, d_min: float = 6.0, d_max: float = 60.0
                        ) -> list[float]:
        """The stable rest distances of :meth:`rest_distances`."""
        return [d for d, bound in self.rest_distances(phase, d_min, d_max) if bound]

    @cached_property
    def _profile(self) -> RadialProfile:
        """The profile tabulated for fast interpolation (:class:`~.radial.RadialProfile`)."""
        return RadialProfile.of(profile_function(self.solution), self.solution.R)

    def _partner(self, d: float, phase: str, n_theta: int = 256
                 ) -> tuple[np.ndarray, np.ndarray]:
        r"""The :math:`\cos\theta` part :math:`\frac1\pi\int_0^{2\pi}\sigma\psi_2(|x -
        d\hat x|)\cos\theta\,d\theta` of the partner's whole profile at each dof radius, as
        ``(Re, Im)``: the trapezoidal rule on ``n_theta`` points (spectrally accurate for the
        smooth periodic integrand), the profile zero beyond *R* (the flat far field)."""
        r = self.solution.space.basis.doflocs[0]
        theta = 2 * np.pi * np.arange(n_theta) / n_theta
        dist = np.sqrt(r[:, None] ** 2 + d**2 - 2 * d * r[:, None] * np.cos(theta)[None, :])
        psi2, _ = self._profile(dist)
        c = 2 * phase_sign(phase) * (psi2 * np.cos(theta)[None, :]).mean(axis=1)
        return c.real, c.imag

    def overlap_velocity(self, d: float, phase: str) -> float:
        r""":math:`\dot d = -2\dot X_1` with the partner's whole radial profile at distance
        *d*, not only its linear tail for :math:`r < d`: the difference from
        :meth:`velocity` is what the tail expansion leaves out at this *d*."""
        return -2 * self.projection.drift(*self._partner(d, phase))

    def peak_distance(self, d: float, phase: str, relaxed: bool = True) -> float:
        r"""The distance between the :math:`|\psi|` maxima of a pair whose centres are *d*
        apart, to first order in the tails.

        Near oscillon 1 the field is :math:`\psi_1(r) + g(r)\cos\theta` (plus parts
        :math:`\cos m\theta`, :math:`m \ne 1`, which do not move a maximum at this order):
        :math:`g` is the partner's :math:`\cos\theta` part and, if ``relaxed``, the core's
        response to it (:meth:`_Projection.response`). With :math:`g = g_1 r + O(r^3)` and
        :math:`\psi_1 = \psi_0 + \psi_2 r^2 + O(r^4)`, :math:`|\psi|^2` peaks at

        .. math:: x_p = -\frac{\mathrm{Re}(\bar\psi_0 g_1)}{2\,\mathrm{Re}(\bar\psi_0
                  \psi_2)},

        so the maxima are :math:`d - 2x_p` apart. ``relaxed=False`` is the plain
        superposition (a pair as seeded); a measured peak distance compares with it at
        :math:`t = 0` and with the relaxed value once the cores have adjusted.
        """
        proj, sol = self.projection, self.solution
        zu, zv = self._partner(d, phase)
        g = proj.embed(zu, zv)
        if relaxed:
            g = g + proj.response(zu, zv)
        n, full = proj.n, np.zeros(3 * proj.n)
        full[proj.dofs] = g
        r = sol.space.basis.doflocs[0]
        g1 = _core_coefficient(r, full[:n] + 1j * full[n:2 * n], odd=True)
        psi = sol.X[:n] + 1j * sol.X[n:2 * n]
        psi0, psi2 = psi[np.argmin(r)], _core_coefficient(r, psi, odd=False)
        return float(d + (np.conj(psi0) * g1).real / (np.conj(psi0) * psi2).real)


def interaction_law(sol: OscillonSolution, density: bool = True) -> InteractionLaw:
    r""":math:`\mathcal K` of the pair law from the radial solution ``sol``.

    The partner's :math:`\cos\theta` part for :math:`r < d` is
    :math:`\mathrm{Re}[2C I_1(\kappa r)K_1(\kappa d)]` per component; with
    :math:`a = 2C I_1(\kappa r)`, the drift of :math:`\mathrm{Re}[Za]` is
    :math:`\mathrm{Re}\,Z\,f(\mathrm{Re}\,a) - \mathrm{Im}\,Z\,f(\mathrm{Im}\,a)`, so
    :math:`\mathcal K = f(\mathrm{Re}\,a) + i f(\mathrm{Im}\,a)`, :math:`f` the drift
    formula. The expansion is used for every *r* of the radial space: the large-*d* limit.
    """
    proj = _projection(sol, density)
    p = predicted_tail_exponent(sol.params, sol.rho0)
    tail = _tail_amplitudes(sol, p)
    i1 = iv(1, -p * sol.space.basis.doflocs[0])
    a = [2 * c * i1 for c in tail]
    K = complex(proj.drift(a[0].real, a[1].real), proj.drift(a[0].imag, a[1].imag))
    return InteractionLaw(sol, p, tail, K, density, proj)
