"""The stadium: the rectangle [-lx/2, lx/2] x [-radius, radius] with semicircular caps of
``radius`` on its left and right ends."""

from __future__ import annotations

import math

from .base import Shape


class Stadium(Shape, name="stadium", title="stadium L={lx} R={radius}"):
    """Stadium of straight length ``lx >= 0`` (0 gives a disk) and cap radius ``radius``."""
    may_be_zero = ("lx",)

    lx: float
    radius: float

    def area(self) -> float:
        return 2.0 * self.radius * self.lx + math.pi * self.radius**2

    def perimeter(self) -> float:
        return 2.0 * self.lx + 2.0 * math.pi * self.radius

    def half_width(self) -> tuple[float, str]:
        return self.radius, "radius"

    def min_wall_radius(self) -> float:
        return self.radius

    def extent(self) -> float:
        return self.lx + 2.0 * self.radius

    def add_geometry(self, geom) -> None:
        r, half = self.radius, 0.5 * self.lx
        if self.lx == 0:
            geom.add_disk([0.0, 0.0], r)
        else:
            body = geom.add_rectangle([-half, -r, 0.0], self.lx, 2.0 * r)
            caps = [geom.add_disk([-half, 0.0], r), geom.add_disk([half, 0.0], r)]
            geom.boolean_union([body, *caps])
