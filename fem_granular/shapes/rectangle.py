"""The rectangle [-lx/2, lx/2] x [-ly/2, ly/2]."""

from __future__ import annotations

import numpy as np

from .base import Shape


class Rectangle(Shape, name="rectangle", title="rectangle {lx}x{ly}"):
    r"""Rectangle of sides ``lx`` by ``ly``.

    Its Neumann eigenmodes are :math:`\cos(m\pi x'/L_x)\cos(n\pi y'/L_y)` with
    :math:`x' = x + L_x/2`, :math:`y' = y + L_y/2` and
    :math:`k^2 = (m\pi/L_x)^2 + (n\pi/L_y)^2` (``mode = (m, n)``, both >= 0).
    """
    modes = "[m, n] for cos(m pi x/lx) cos(n pi y/ly) (m, n >= 0)"

    lx: float
    ly: float

    def area(self) -> float:
        return self.lx * self.ly

    def perimeter(self) -> float:
        return 2.0 * (self.lx + self.ly)

    def half_width(self) -> tuple[float, str]:
        return 0.5 * min(self.lx, self.ly), "half the shorter side"

    def extent(self) -> float:
        return max(self.lx, self.ly)

    def add_geometry(self, geom) -> None:
        geom.add_rectangle([-0.5 * self.lx, -0.5 * self.ly, 0.0], self.lx, self.ly)

    def eigenmode_wavenumber(self, mode: tuple[int, int]) -> float:
        m, n = mode
        return float(np.hypot(m * np.pi / self.lx, n * np.pi / self.ly))

    def eigenmode(self, mode: tuple[int, int], xy: np.ndarray) -> np.ndarray:
        m, n = mode
        return np.cos(m * np.pi * (xy[:, 0] / self.lx + 0.5)) * np.cos(
            n * np.pi * (xy[:, 1] / self.ly + 0.5)
        )
