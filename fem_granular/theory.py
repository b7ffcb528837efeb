r"""Linear theory of the flat state :math:`\psi = 0,\ \rho = \rho_0`.

For a perturbation :math:`(u, v) \propto e^{i k\cdot x}` of the flat state the linearised
Tsimring-Aranson equations reduce to the 2x2 system

.. math::

    \frac{d}{dt}\begin{pmatrix}u\\ v\end{pmatrix} =
    \begin{pmatrix}\gamma - a & -c\\ c & -\gamma - a\end{pmatrix}
    \begin{pmatrix}u\\ v\end{pmatrix},
    \qquad a = 1 + \rho_0 + k^2,\quad c = \omega - b k^2,

the symbol :func:`fem_granular.model.psi_symbol` with the loss :math:`\rho_0`, with
eigenvalues :math:`\lambda_\pm(k) = -a \pm \sqrt{\gamma^2 - c^2}` (complex when
:math:`\gamma^2 < c^2`). The flat state first loses stability where
:math:`\min_k (a^2 + c^2) = \gamma^2`:

* if :math:`\omega b > 1 + \rho_0`: :math:`k_c^2 = (\omega b - 1 - \rho_0)/(1 + b^2)`,
  :math:`\gamma_c^2 = (\omega + b(1 + \rho_0))^2/(1 + b^2)`;
* otherwise :math:`k_c = 0` and :math:`\gamma_c^2 = (1 + \rho_0)^2 + \omega^2`. (The paper
  prints :math:`1 + \rho + \omega^2`; the square is missing there.)

(:func:`threshold` and :func:`supercriticality` live in :mod:`fem_granular.model`, which owns
the model; they are re-exported here with the rest of the linear theory.)

The density does not enter the linear problem beyond the constant :math:`\rho_0`: a
perturbation of :math:`\rho` obeys pure diffusion, decaying at rate :math:`\beta k^2`.
The derivation, and why :math:`\varepsilon` is the growth rate at :math:`k_c` to first order
in :math:`\gamma - \gamma_c`: ``docs/model.md``, sections 4-5.
"""

from __future__ import annotations

import numpy as np

from .model import ModelParams, Threshold, psi_symbol, supercriticality, threshold

__all__ = [
    "Threshold",
    "growth_rate",
    "growth_rates",
    "max_growth_rate",
    "neutral_gamma",
    "summary",
    "supercriticality",
    "threshold",
    "unstable_phase",
]


def _a_c(k: np.ndarray | float, p: ModelParams, rho0: float) -> tuple[np.ndarray, np.ndarray]:
    """``a`` and ``c`` of the symbol ``[[gamma - a, -c], [c, -gamma - a]]`` at ``k``."""
    L = psi_symbol(p, k, loss=rho0)
    return -0.5 * (L[..., 0, 0] + L[..., 1, 1]), L[..., 1, 0]


def growth_rates(
    k: np.ndarray | float, p: ModelParams, rho0: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    r"""Eigenvalues :math:`\lambda_+(k), \lambda_-(k)` of the flat state, complex in general.

    Parameters
    ----------
    k
        Wavenumber(s) :math:`|k|`.
    p
        Model parameters.
    rho0
        Density of the flat state; defaults to the mean density :math:`\mu`.

    Returns
    -------
    (lambda_plus, lambda_minus)
        :math:`-a \pm \sqrt{\gamma^2 - c^2}` as complex arrays; the real part is the growth rate.
    """
    rho0 = p.mu if rho0 is None else rho0
    a, c = _a_c(k, p, rho0)
    root = np.sqrt(np.asarray(p.gamma**2 - c**2, dtype=complex))
    return -a + root, -a - root


def growth_rate(k: np.ndarray | float, p: ModelParams, rho0: float | None = None) -> np.ndarray:
    r"""Largest real growth rate :math:`\mathrm{Re}\,\lambda_+(k)`."""
    return growth_rates(k, p, rho0)[0].real


def neutral_gamma(k: np.ndarray | float, p: ModelParams, rho0: float | None = None) -> np.ndarray:
    r"""Drive :math:`\gamma_0(k) = \sqrt{a^2 + c^2}` at which the mode :math:`k` is neutral."""
    rho0 = p.mu if rho0 is None else rho0
    a, c = _a_c(k, p, rho0)
    return np.sqrt(a**2 + c**2)


def unstable_phase(k: float, p: ModelParams, rho0: float | None = None) -> float:
    r"""Phase :math:`\phi` of the growing eigenvector :math:`(u, v) \propto (\cos\phi, \sin\phi)`.

    From :math:`(\gamma - a - \lambda_+) u = c v` with real :math:`\lambda_+`:
    :math:`\tan\phi = (\gamma - \sqrt{\gamma^2 - c^2})/c`. Where :math:`\gamma^2 < c^2` the
    eigenvector is complex (the mode oscillates); the phase of its real part at
    :math:`t = 0` is returned, which is still a sensible seed.
    """
    rho0 = p.mu if rho0 is None else rho0
    _, c = _a_c(k, p, rho0)
    c = float(c)
    if c == 0.0:
        return 0.0
    ev = (p.gamma - np.sqrt(complex(p.gamma**2 - c**2))) / c
    return float(np.arctan2(ev.real, 1.0))


def max_growth_rate(p: ModelParams, rho0: float | None = None, k_max: float = 10.0) -> float:
    r""":math:`\max_k \mathrm{Re}\,\lambda_+(k)` over :math:`0 \le k \le k_{max}` (a fine grid
    refined around its best point; :math:`\lambda_+ \to -k^2` beyond a few units of k)."""
    k = np.linspace(0.0, k_max, 4001)
    i = int(np.argmax(growth_rate(k, p, rho0)))
    k = np.linspace(k[max(i - 1, 0)], k[min(i + 1, k.size - 1)], 2001)
    return float(np.max(growth_rate(k, p, rho0)))


def summary(p: ModelParams) -> dict[str, float | str]:
    """The linear-theory numbers of a parameter set, for printing or a table."""
    th = threshold(p)
    return {
        "branch": th.branch,
        "k_c": th.k_c,
        "wavelength": 2 * np.pi / th.k_c if th.k_c > 0 else float("inf"),
        "gamma_c": th.gamma_c,
        "gamma": p.gamma,
        "epsilon": supercriticality(p),
        "lambda_plus(k_c)": float(growth_rate(th.k_c, p)),
        "eta": p.eta,
        "mu*eta": p.mu * p.eta,
    }
