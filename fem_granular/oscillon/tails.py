r"""The oscillating tail of a radial oscillon: the linear prediction and the fit.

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import iv, kv

from ..model import ModelParams, threshold
from .radial import OscillonSolution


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
