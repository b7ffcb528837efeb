r"""The circular sector of radius ``radius`` and opening ``angle`` (degrees).

Its apex is at the origin and it is symmetric about the x axis:
:math:`0 < r < R`, :math:`|\theta| < \alpha/2` with :math:`\alpha` the angle in radians,
``0 < angle < 360`` (above 180 the apex is a re-entrant corner).

Its Neumann eigenmodes are, by separation of variables,

.. math:: \phi = J_\nu(kr)\cos\big(\nu(\theta + \alpha/2)\big), \qquad
          \nu = m\pi/\alpha, \qquad J_\nu'(kR) = 0,

the cosine making the flux vanish on both straight sides and the Bessel condition on the
arc; ``mode = (m, j)`` picks :math:`kR` as the *j*-th positive zero of :math:`J_\nu'`
(``m >= 0``, ``j >= 1``; for ``m = 0`` the zero at the origin is not counted, as on the
disk).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq
from scipy.special import jv, jvp

from ..validation import Table
from .base import Shape, fmt

# Scan step for the zeros of J_nu': consecutive zeros are more than 3 apart (pi for large
# x), so a step of 0.1 never steps over two of them.
_ZERO_SCAN = 0.1


class Sector(Shape, name="sector", title="sector R={radius} angle={angle}"):
    """Circular sector of radius ``radius`` and opening ``angle`` degrees (module
    docstring)."""
    lengths = ("radius",)
    modes = ("[m, j] for J_nu(k r) cos(nu (theta + angle/2)) with nu = m pi/angle and k R "
             "the j-th positive zero of J_nu' (m >= 0, j >= 1)")
    mode_lows = (0, 1)

    radius: float
    angle: float

    def check(self, t: Table) -> None:
        if self.angle >= 360:
            t.fail(f"[container] angle must be below 360 degrees (a sector, 0 < angle < 360), "
                   f"got angle = {fmt(self.angle)}.")

    @property
    def alpha(self) -> float:
        """The opening in radians."""
        return math.radians(self.angle)

    def area(self) -> float:
        return 0.5 * self.alpha * self.radius**2

    def perimeter(self) -> float:
        return (2.0 + self.alpha) * self.radius

    def half_width(self) -> tuple[float, str]:
        # the inscribed circle touches both sides and the arc up to a half disk, R/2 beyond
        s = math.sin(0.5 * min(self.alpha, math.pi))
        return self.radius * s / (1.0 + s), "inradius"

    def min_wall_radius(self) -> float:
        return self.radius

    def extent(self) -> float:
        half = 0.5 * self.alpha
        width = self.radius * (1.0 - min(0.0, math.cos(half)))
        height = 2.0 * self.radius * (1.0 if half >= 0.5 * math.pi else math.sin(half))
        return max(width, height)

    def add_geometry(self, geom) -> None:
        # two arcs split at theta = 0, each below pi as gmsh's three-point arcs need
        r, half = self.radius, 0.5 * self.alpha
        apex, mid = geom.add_point([0.0, 0.0]), geom.add_point([r, 0.0])
        low = geom.add_point([r * math.cos(half), -r * math.sin(half)])
        high = geom.add_point([r * math.cos(half), r * math.sin(half)])
        loop = geom.add_curve_loop([
            geom.add_line(apex, low), geom.add_circle_arc(low, apex, mid),
            geom.add_circle_arc(mid, apex, high), geom.add_line(high, apex)])
        geom.add_plane_surface(loop)

    def order(self, m: int) -> float:
        """The Bessel order nu = m pi / alpha of angular index ``m``."""
        return m * 180.0 / self.angle

    def eigenmode_wavenumber(self, mode: tuple[int, int]) -> float:
        m, j = mode
        return bessel_derivative_zero(self.order(m), j) / self.radius

    def eigenmode(self, mode: tuple[int, int], xy: np.ndarray) -> np.ndarray:
        nu, k = self.order(mode[0]), self.eigenmode_wavenumber(mode)
        r, theta = np.hypot(xy[:, 0], xy[:, 1]), np.arctan2(xy[:, 1], xy[:, 0])
        f = jv(nu, k * r) * np.cos(nu * (theta + 0.5 * self.alpha))
        return f / np.max(np.abs(f))


def bessel_derivative_zero(nu: float, j: int) -> float:
    r"""The *j*-th positive zero of :math:`J_\nu'` for real :math:`\nu \ge 0`.

    :math:`J_\nu'` has one sign just right of 0 (positive for :math:`\nu > 0`,
    :math:`-J_1 < 0` for :math:`\nu = 0`, whose zero at 0 is not counted); the zeros are
    bracketed by a scan in steps of 0.1 and refined by Brent's method to 1e-14 relative.
    """
    x, found = 1e-6, 0
    value = jvp(nu, x)
    while True:
        step = x + _ZERO_SCAN
        after = jvp(nu, step)
        if value * after < 0:
            found += 1
            if found == j:
                return float(brentq(lambda s: jvp(nu, s), x, step, xtol=1e-15, rtol=1e-14))
        x, value = step, after

