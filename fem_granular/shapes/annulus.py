"""The annulus r_inner < r < r_outer centred at the origin."""

from __future__ import annotations

import math

from ..validation import Table
from .base import Shape, fmt


class Annulus(Shape, name="annulus", title="annulus R={r_inner}..{r_outer}"):
    """Ring between the circles of radii ``0 < r_inner < r_outer``."""

    r_inner: float
    r_outer: float

    def check(self, t: Table) -> None:
        if not self.r_inner < self.r_outer:
            t.fail(
                "[container] r_inner must be smaller than r_outer (0 < r_inner < r_outer), "
                f"got r_inner = {fmt(self.r_inner)} and r_outer = {fmt(self.r_outer)}."
            )

    def area(self) -> float:
        return math.pi * (self.r_outer**2 - self.r_inner**2)

    def perimeter(self) -> float:
        return 2.0 * math.pi * (self.r_inner + self.r_outer)

    def half_width(self) -> tuple[float, str]:
        return 0.5 * (self.r_outer - self.r_inner), "half the ring width"

    def min_wall_radius(self) -> float:
        return self.r_inner

    def extent(self) -> float:
        return 2.0 * self.r_outer

    def add_geometry(self, geom) -> None:
        outer = geom.add_disk([0.0, 0.0], self.r_outer)
        geom.boolean_difference(outer, geom.add_disk([0.0, 0.0], self.r_inner))
