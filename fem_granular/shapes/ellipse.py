"""The ellipse (x/rx)^2 + (y/ry)^2 < 1."""

from __future__ import annotations

import math

from .base import Shape


class Ellipse(Shape, name="ellipse", title="ellipse rx={rx} ry={ry}"):
    """Ellipse of semi-axes ``rx`` (along x) and ``ry`` (along y), centred at the origin."""

    rx: float
    ry: float

    def area(self) -> float:
        return math.pi * self.rx * self.ry

    def perimeter(self) -> float:
        # Ramanujan's second approximation: relative error below 4e-4 for any aspect ratio
        a, b = self.rx, self.ry
        q = ((a - b) / (a + b)) ** 2
        return math.pi * (a + b) * (1.0 + 3.0 * q / (10.0 + math.sqrt(4.0 - 3.0 * q)))

    def half_width(self) -> tuple[float, str]:
        return min(self.rx, self.ry), "shorter semi-axis"

    def min_wall_radius(self) -> float:
        # at the ends of the major axis: b^2 / a
        return min(self.rx, self.ry) ** 2 / max(self.rx, self.ry)

    def extent(self) -> float:
        return 2.0 * max(self.rx, self.ry)

    def add_geometry(self, geom) -> None:
        # OCC wants the first semi-axis along x to be the larger one
        if self.rx >= self.ry:
            geom.add_disk([0.0, 0.0], self.rx, self.ry)
        else:
            disk = geom.add_disk([0.0, 0.0], self.ry, self.rx)
            geom.rotate(disk, (0.0, 0.0, 0.0), 0.5 * math.pi, (0.0, 0.0, 1.0))
