"""The disk of radius ``radius`` centred at the origin."""

from __future__ import annotations

import math

import numpy as np
from scipy.special import jnp_zeros, jv

from .base import Shape


class Disk(Shape, name="disk", title="disk R={radius}"):
    r"""Disk :math:`r < R`.

    Its Neumann eigenmodes are :math:`J_m(kr)\cos(m\theta)` with :math:`kR` the *j*-th
    positive zero of :math:`J_m'` (``mode = (m, j)``, *j* >= 1).
    """
    modes = ("[m, j] for J_m(k r) cos(m theta) with k R the j-th positive zero of J_m' "
             "(m >= 0, j >= 1)")
    mode_lows = (0, 1)

    radius: float

    def area(self) -> float:
        return math.pi * self.radius**2

    def perimeter(self) -> float:
        return 2.0 * math.pi * self.radius

    def half_width(self) -> tuple[float, str]:
        return self.radius, "radius"

    def min_wall_radius(self) -> float:
        return self.radius

    def extent(self) -> float:
        return 2.0 * self.radius

    def add_geometry(self, geom) -> None:
        geom.add_disk([0.0, 0.0], self.radius)

    def eigenmode_wavenumber(self, mode: tuple[int, int]) -> float:
        m, j = mode
        return float(jnp_zeros(m, j)[-1] / self.radius)

    def eigenmode(self, mode: tuple[int, int], xy: np.ndarray) -> np.ndarray:
        m, _ = mode
        k = self.eigenmode_wavenumber(mode)
        r, theta = np.hypot(xy[:, 0], xy[:, 1]), np.arctan2(xy[:, 1], xy[:, 0])
        f = jv(m, k * r) * np.cos(m * theta)
        return f / np.max(np.abs(f))
