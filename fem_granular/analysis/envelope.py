"""The envelope of a frame: the local mean of |psi|^2, the active and patterned fractions,
and the stripe coherence."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from .mesh import GridSampler

#: The flat state psi = 0 within this: |psi|^2 < 1 % keeps the cubic terms negligible.
FLAT_MAX = 0.1
#: Envelope width in units of the reference wavelength: the narrowest that keeps the local
#: mean of ideal hexagons above half its maximum (its minimum is 0.57 of it; 0.40 at 1/4).
ENVELOPE_WIDTH = 1.0 / 3.0
#: Width of the structure tensor's window in reference wavelengths (see stripe_coherence).
COHERENCE_WIDTH = 0.5


def _local_mean_square(sampler: GridSampler, psi: np.ndarray, width: float) -> np.ndarray:
    """The local mean of |psi|^2 at the nodes (see :func:`patterned_fraction`)."""
    chi = sampler.inside.astype(float)
    q = sampler.sample(np.abs(psi) ** 2)
    s = width / sampler.dx
    num = ndimage.gaussian_filter(chi * q, s, mode="constant")
    den = ndimage.gaussian_filter(chi, s, mode="constant")
    return sampler.at_nodes(num / np.maximum(den, 1e-300))


def active_fraction(sampler: GridSampler, psi: np.ndarray, width: float) -> float:
    r"""Area fraction where the local r.m.s. of :math:`\psi` exceeds :data:`FLAT_MAX`.

    The same local mean :math:`E` as :func:`patterned_fraction`, against an absolute level:
    :math:`\sqrt{E} > 0.1`, outside the linear regime of the flat state. Unlike the
    relative rule it does not depend on the strongest spot, so a pattern that fills the
    container around one brighter structure still counts in full; the tails of an oscillon
    (first lobe 0.064 at Fig. 2) stay below it.
    """
    return _active_from(sampler, _local_mean_square(sampler, psi, width))


def _active_from(sampler: GridSampler, E: np.ndarray) -> float:
    return min(1.0, float(sampler.mass @ (E > FLAT_MAX**2) / sampler.mass.sum()))


def stripe_coherence(sampler: GridSampler, f: np.ndarray, width: float) -> float | None:
    r"""How stripe-like a pattern is, whatever its orientation: 1 for rolls, 0 for squares.

    The gradient structure tensor :math:`J = G_\sigma * (\nabla f\, \nabla f^T)` of
    :math:`f = \mathrm{Re}\,\psi` on the grid (``width`` = :math:`\sigma`; centred
    differences, only between cells inside the container), and its coherence weighted by
    the local energy :math:`\mathrm{tr}\,J`:

    .. math:: C = \sum \sqrt{(J_{11} - J_{22})^2 + 4 J_{12}^2} \Big/ \sum (J_{11} + J_{22}).

    For rolls :math:`\nabla f` keeps one direction, so :math:`C = 1`; for squares
    :math:`\cos kx + \cos ky` and for hexagons the local averages of
    :math:`\sin^2 kx - \sin^2 ky` and :math:`\sin kx \sin ky` vanish, so :math:`C = 0`.
    With :math:`\sigma = \lambda/2` their ripples are damped by :math:`e^{-\pi^2}`.
    Curved rolls stay near 1 (the direction turns slowly on the scale :math:`\sigma`),
    which the sector classes of :func:`classify` cannot see. None for a zero field.
    """
    g = sampler.sample(f)
    inside = sampler.inside
    gy, gx = np.gradient(g, sampler.dx)
    # a difference that reaches outside the container is the wall's jump, not the pattern
    ok = inside.copy()
    ok[1:-1, 1:-1] &= (inside[:-2, 1:-1] & inside[2:, 1:-1] & inside[1:-1, :-2]
                       & inside[1:-1, 2:])
    ok[[0, -1], :] = False
    ok[:, [0, -1]] = False
    gx, gy = gx * ok, gy * ok
    s = width / sampler.dx
    j11, j22, j12 = (ndimage.gaussian_filter(a, s, mode="constant")
                     for a in (gx * gx, gy * gy, gx * gy))
    trace = (j11 + j22)[ok].sum()
    if trace <= 0:
        return None
    return float(np.sqrt((j11 - j22) ** 2 + 4 * j12**2)[ok].sum() / trace)


def patterned_fraction(sampler: GridSampler, psi: np.ndarray, width: float) -> float:
    r"""Area fraction where the local mean of :math:`|\psi|^2` exceeds half its maximum.

    The local mean is the normalised Gaussian convolution
    :math:`E = G_\sigma * (\chi|\psi|^2) / G_\sigma * \chi` on the grid (:math:`\chi` the
    container's indicator, so the wall does not pull it down), :math:`\sigma` = ``width``,
    interpolated back to the nodes; the area is integrated with the lumped mass,
    :math:`\sum_i m_i [E_i > \tfrac12 \max E] / \sum_i m_i`.
    """
    return _patterned_from(sampler, _local_mean_square(sampler, psi, width))


def _patterned_from(sampler: GridSampler, E: np.ndarray) -> float:
    if E.max() <= 0:
        return 0.0
    return min(1.0, float(sampler.mass @ (E > 0.5 * E.max()) / sampler.mass.sum()))
