"""The structure factor S(k) of a frame and the dominant directions of its ring."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import fft

from .mesh import GridSampler

#: Zero-padding factor of the FFT (samples S(k) at half the natural bin 2 pi / L).
PAD = 2
#: Smallest half-width of a direction's sector, degrees.
SECTOR_DEG = 15.0
#: A direction is dominant when its sector holds at least this share of the ring power.
DOMINANT_SHARE = 0.15
#: Bins of the angular histogram written out, over [0, 180) degrees.
HISTOGRAM_BINS = 36


@dataclass(frozen=True, eq=False)
class Spectrum:
    r"""The 2D power spectrum of a windowed field and its radial average.

    Attributes
    ----------
    k
        Radial bin centres :math:`j\,\delta k`, :math:`\delta k = 2\pi/(n\,dx)` (n the
        padded FFT size), up to the grid's Nyquist wavenumber :math:`\pi/dx`.
    S
        Radially averaged power, normalised to 1 at :math:`k^*` (zeros for a zero field).
    k_star
        Dominant wavenumber (parabolic refinement of the largest bin at
        :math:`k \ge 2\pi/L_{max}`), or None when the windowed field vanishes.
    k_resolution
        The natural bin width :math:`2\pi/L_{min}` of the container.
    kabs, theta, power
        Flattened :math:`|\mathbf k|`, direction in degrees in [0, 180), :math:`|\hat f|^2`.
    """

    k: np.ndarray
    S: np.ndarray
    k_star: float | None
    k_resolution: float
    kabs: np.ndarray
    theta: np.ndarray
    power: np.ndarray


def structure_factor(sampler: GridSampler, f: np.ndarray) -> Spectrum:
    r"""Structure factor of the nodal real field ``f`` (see :class:`Spectrum`).

    With :math:`g` the grid samples and :math:`w` the window,
    :math:`\hat f = \mathrm{FFT}[w(g - \bar g_w)]`, :math:`\bar g_w = \sum wg/\sum w`
    (removing the weighted mean keeps the window's own spectrum out of the low bins), on a
    square :data:`PAD` times larger than the longer side, so both axes share one
    :math:`\delta k`; :math:`S(k_j)` is the mean of :math:`|\hat f|^2` over
    :math:`|\,|\mathbf k| - k_j| < \delta k/2`.
    """
    g = sampler.sample(f)
    w = sampler.window
    gw = w * (g - np.sum(w * g) / np.sum(w))
    n = fft.next_fast_len(PAD * max(gw.shape))
    power = np.abs(fft.fft2(gw, s=(n, n))) ** 2
    kk = 2 * np.pi * fft.fftfreq(n, sampler.dx)
    kx, ky = np.meshgrid(kk, kk)
    kabs = np.hypot(kx, ky).ravel()
    dk = kk[1]
    j = np.rint(kabs / dk).astype(np.int64)
    n_bins = int(np.pi / sampler.dx / dk) + 1
    keep = j < n_bins
    counts = np.bincount(j[keep], minlength=n_bins)
    S = np.bincount(j[keep], power.ravel()[keep], minlength=n_bins) / np.maximum(counts, 1)
    k = dk * np.arange(n_bins)
    lx, ly = sampler.extent
    search = np.flatnonzero((k >= 2 * np.pi / max(lx, ly)) & (counts > 0))
    k_star = None
    top = search[np.argmax(S[search])] if search.size else 0
    if search.size and S[top] > 0:
        delta = 0.0
        if 0 < top < n_bins - 1:
            s0, s1, s2 = S[top - 1], S[top], S[top + 1]
            curv = s0 - 2 * s1 + s2
            delta = float(np.clip(0.5 * (s0 - s2) / curv, -0.5, 0.5)) if curv < 0 else 0.0
        k_star = float((top + delta) * dk)
        S = S / S[top]
    theta = np.degrees(np.arctan2(ky, kx)).ravel() % 180.0
    return Spectrum(k, S, k_star, 2 * np.pi / min(lx, ly), kabs, theta, power.ravel())


def _angle_between(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Angle in [0, 90] degrees between directions (mod 180) ``a`` and ``b``."""
    d = np.abs(np.asarray(a) - np.asarray(b)) % 180.0
    return np.minimum(d, 180.0 - d)


@dataclass(frozen=True)
class Directions:
    r"""Dominant directions of the ring :math:`|\mathbf k| \approx k^*`.

    Attributes
    ----------
    half_width
        Half-width of each sector, degrees.
    wavelengths
        :math:`k^* L_{min}/2\pi`, the number of wavelengths across the container.
    ring_share
        Share of all spectral power that lies in the ring.
    angles
        Direction of each pick (power-weighted mean in its sector), degrees in [0, 180).
    shares
        Share of the ring power in each pick's sector, in the order picked (decreasing).
    histogram
        Ring power share in :data:`HISTOGRAM_BINS` bins over [0, 180) degrees.
    """

    half_width: float
    wavelengths: float
    ring_share: float
    angles: tuple[float, ...]
    shares: tuple[float, ...]
    histogram: tuple[float, ...]

    @property
    def n_dominant(self) -> int:
        """Number of picks holding at least :data:`DOMINANT_SHARE` of the ring."""
        return sum(s >= DOMINANT_SHARE for s in self.shares)

    def contrast(self, n: int) -> float | None:
        r"""How much the first ``n`` sectors beat an isotropic ring.

        :math:`\kappa_n = (s_1 + \dots + s_n - c_n)/(1 - c_n)` with
        :math:`c_n = 2n\Delta/180`, the share an isotropic ring puts in n sectors of
        half-width :math:`\Delta`: 0 for an isotropic ring, 1 when the sectors hold it all.
        None with fewer than n picks, or when n sectors could cover the whole ring.
        """
        c = 2 * n * self.half_width / 180.0
        if len(self.shares) < n or c >= 1:
            return None
        return (sum(self.shares[:n]) - c) / (1 - c)


def dominant_directions(spec: Spectrum, extent: tuple[float, float]) -> Directions:
    r"""Up to three dominant directions of the ring :math:`||\mathbf k| - k^*| \le \delta/2`.

    :math:`\delta` is :attr:`Spectrum.k_resolution`. The sector half-width is
    :math:`\Delta = \max(15^\circ, \lambda^*/L_{min})` (in radians, the angular resolution
    of the ring, :math:`\lambda^* = 2\pi/k^*`). Greedily, three times, the sector (centres
    every 0.5 degrees) holding the most remaining ring power is picked and its pixels
    removed. A pick's angle is the power-weighted mean direction of its pixels (a
    doubled-angle mean, directions being defined mod 180 degrees).
    """
    if spec.k_star is None:
        return Directions(SECTOR_DEG, 0.0, 0.0, (), (), (0.0,) * HISTOGRAM_BINS)
    ring = np.abs(spec.kabs - spec.k_star) <= 0.5 * spec.k_resolution
    theta, p = spec.theta[ring], spec.power[ring].copy()
    total = p.sum()
    waves = spec.k_star * min(extent) / (2 * np.pi)
    half = max(SECTOR_DEG, math.degrees(1 / waves))
    hist = np.bincount((theta * HISTOGRAM_BINS / 180.0).astype(np.int64) % HISTOGRAM_BINS, p,
                       minlength=HISTOGRAM_BINS) / total
    centres = np.arange(0.0, 180.0, 0.5)
    member = _angle_between(centres[:, None], theta[None, :]) <= half
    angles, shares = [], []
    for _ in range(3):
        sums = member @ p
        best = int(np.argmax(sums))
        if sums[best] <= 0:
            break
        sel = member[best] & (p > 0)
        two = np.radians(2 * theta[sel])
        mean = 0.5 * math.degrees(math.atan2(p[sel] @ np.sin(two), p[sel] @ np.cos(two)))
        angles.append(mean % 180.0)
        shares.append(float(sums[best] / total))
        p[member[best]] = 0.0
    return Directions(half, float(waves), float(total / spec.power.sum()), tuple(angles),
                      tuple(shares), tuple(float(v) for v in hist))
