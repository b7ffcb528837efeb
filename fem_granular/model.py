r"""The Tsimring-Aranson model itself: its parameters, its linear part, its slaved density.

The model (``docs/model.md``), with :math:`\psi = u + iv` and :math:`q = |\psi|^2`, is

.. math::

    \partial_t\psi = \gamma\bar\psi - (1 - i\omega)\psi + (1 + ib)\nabla^2\psi
                     - (q + \rho)\psi, \qquad
    \partial_t\rho = \alpha\nabla\cdot(\rho\nabla q) + \beta\nabla^2\rho .

This module owns what every solver shares:

* :class:`ModelParams`, the parameters;
* :func:`psi_linear_blocks` and :func:`psi_symbol`, the linear :math:`\psi` operator, the ONE
  definition that the 2D IMEX operator (:mod:`fem_granular.pde`), the radial problem
  (:mod:`fem_granular.oscillon`) and the Fourier symbol of the linear theory
  (:mod:`fem_granular.theory`) are built from;
* :func:`boltzmann_density`, the density :math:`\rho_0 e^{-\eta q}` of zero flux;
* :func:`threshold` and :func:`supercriticality`, the onset :math:`(k_c, \gamma_c)` and the
  paper's :math:`\varepsilon`.

It imports nothing of the package, so a solver that needs the model does not load the case
parser (and with it gmsh).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "ModelParams",
    "Threshold",
    "boltzmann_density",
    "psi_linear_blocks",
    "psi_symbol",
    "supercriticality",
    "threshold",
]


@dataclass(frozen=True)
class ModelParams:
    """Parameters of the Tsimring-Aranson equations (see ``docs/model.md``).

    Attributes
    ----------
    gamma : float
        Drive amplitude, >= 0.
    omega : float
        Frequency detuning.
    b : float
        Dispersion.
    alpha : float
        Drift strength, >= 0.
    beta : float
        Granular diffusion, > 0.
    mu : float
        Mean density over the container, >= 0.
    given_eta : bool
        True when the case file gave ``eta`` rather than ``beta``; only used to write the
        case back the way the user wrote it.
    """

    gamma: float
    omega: float
    b: float
    alpha: float
    beta: float
    mu: float
    given_eta: bool = False

    @property
    def eta(self) -> float:
        """Ratio ``alpha / beta`` that sets the equilibrium density ``exp(-eta |psi|^2)``."""
        return self.alpha / self.beta


def psi_linear_blocks(p: ModelParams, loss: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    r"""The linear :math:`\psi` operator on :math:`(u, v)` as a polynomial in :math:`k^2`.

    The linear part of :math:`\partial_t\psi` is :math:`\gamma\bar\psi - (1 + \ell -
    i\omega)\psi + (1 + ib)\nabla^2\psi`; on :math:`(u, v)` and a Fourier mode
    :math:`e^{ik\cdot x}` (:math:`\nabla^2 \to -k^2`) it is the real 2x2 matrix
    :math:`L(k) = B_0 + k^2 B_2` with

    .. math::

        B_0 = \begin{pmatrix}\gamma - 1 - \ell & -\omega\\ \omega & -\gamma - 1 - \ell
              \end{pmatrix}, \qquad
        B_2 = \begin{pmatrix}-1 & b\\ -b & -1\end{pmatrix}.

    A Galerkin discretisation replaces :math:`1` by the mass matrix *M* and :math:`k^2` by
    the stiffness matrix *K*: :math:`M\otimes B_0 + K\otimes B_2`.

    Parameters
    ----------
    p
        Model parameters.
    loss
        A uniform extra damping :math:`\ell`: the flat density :math:`\rho_0` in the linear
        theory, the implicit shift *s* of the IMEX schemes, 0 where the density is part of
        the nonlinear terms.

    Returns
    -------
    (B0, B2)
        The two 2x2 coefficient matrices.
    """
    B0 = np.array([[p.gamma - 1.0 - loss, -p.omega], [p.omega, -p.gamma - 1.0 - loss]])
    B2 = np.array([[-1.0, p.b], [-p.b, -1.0]])
    return B0, B2


def psi_symbol(p: ModelParams, k: np.ndarray | float, loss: float = 0.0) -> np.ndarray:
    r"""The Fourier symbol :math:`L(k) = B_0 + k^2 B_2` of :func:`psi_linear_blocks`.

    Returns
    -------
    numpy.ndarray
        Shape ``np.shape(k) + (2, 2)``: one real 2x2 matrix per wavenumber.

    Examples
    --------
    >>> p = ModelParams(gamma=1.8, omega=1.0, b=2.0, alpha=1.0, beta=0.5, mu=0.5)
    >>> psi_symbol(p, 1.0).tolist()
    [[-0.19999999999999996, 1.0], [-1.0, -3.8]]
    """
    B0, B2 = psi_linear_blocks(p, loss)
    k2 = np.asarray(k, dtype=float)[..., None, None] ** 2
    return B0 + k2 * B2


def boltzmann_density(q: np.ndarray | float, eta: float, rho0: float = 1.0) -> np.ndarray:
    r"""The density of zero flux, :math:`\rho = \rho_0 e^{-\eta q}`, :math:`q = |\psi|^2`.

    :math:`\alpha\rho\nabla q + \beta\nabla\rho = 0` with :math:`\eta = \alpha/\beta`; with
    the default :math:`\rho_0 = 1` it is the Boltzmann factor alone.
    """
    return rho0 * np.exp(-eta * q)


@dataclass(frozen=True)
class Threshold:
    """Onset of the parametric instability of the flat state.

    Attributes
    ----------
    k_c
        Critical wavenumber (0 for a uniform instability).
    gamma_c
        Critical drive.
    branch
        ``"finite-k"`` when :math:`\\omega b > 1 + \\rho_0`, else ``"uniform"``.
    """

    k_c: float
    gamma_c: float
    branch: str


def threshold(p: ModelParams, rho0: float | None = None) -> Threshold:
    r"""Critical wavenumber and drive :math:`(k_c, \gamma_c)` of the flat state
    (:mod:`fem_granular.theory`), :math:`\rho_0` defaulting to the mean density :math:`\mu`.

    * :math:`\omega b > 1 + \rho_0`: :math:`k_c^2 = (\omega b - 1 - \rho_0)/(1 + b^2)`,
      :math:`\gamma_c = |\omega + b(1 + \rho_0)|/\sqrt{1 + b^2}`;
    * otherwise :math:`k_c = 0`, :math:`\gamma_c^2 = (1 + \rho_0)^2 + \omega^2`.
    """
    rho0 = p.mu if rho0 is None else rho0
    if p.omega * p.b > 1.0 + rho0:
        k_c2 = (p.omega * p.b - 1.0 - rho0) / (1.0 + p.b**2)
        g_c = abs(p.omega + p.b * (1.0 + rho0)) / np.sqrt(1.0 + p.b**2)
        return Threshold(float(np.sqrt(k_c2)), float(g_c), "finite-k")
    return Threshold(0.0, float(np.hypot(1.0 + rho0, p.omega)), "uniform")


def supercriticality(p: ModelParams, rho0: float | None = None) -> float:
    r"""The paper's :math:`\varepsilon = \gamma_c(\gamma - \gamma_c)/(1 + \mu + k_c^2)`."""
    rho0 = p.mu if rho0 is None else rho0
    th = threshold(p, rho0)
    return th.gamma_c * (p.gamma - th.gamma_c) / (1.0 + rho0 + th.k_c**2)
