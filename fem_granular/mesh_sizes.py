"""Element sizes: the ``[mesh]`` table, node estimates and the resolution check.

:class:`MeshOptions` holds the sizes of the ``[mesh]`` table (``h`` and the optional
refinements along the wall and around a point). :func:`estimated_nodes` counts the nodes
a mesh of a container will have, before gmsh runs, and :func:`check_resolution` refuses
sizes that do not fit the container or would not fit in memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from fem_granular.errors import CaseError
from fem_granular.lagrange import MAX_ORDER
from fem_granular.validation import MISSING, Table, fmt, integer, real

if TYPE_CHECKING:       # the shapes' meshing hooks import this module: no import back
    from fem_granular.shapes import ContainerSpec

__all__ = ["GRADING", "MAX_NODES", "MeshOptions", "check_resolution", "estimate",
           "estimated_nodes", "parse_mesh_options", "refuse_too_many", "sci", "transition"]

#: Largest mesh (estimated node count) that :func:`check_resolution` lets through.
MAX_NODES = 5_000_000

# Nodes per unit area of a mesh of near-equilateral triangles with edge h: 2 / (sqrt(3) h^2).
_NODES_PER_H2 = 2.0 / math.sqrt(3.0)
#: The refined size grows back to h with this slope (size per distance); gentle grading
#: keeps the triangles well shaped in the transition zone.
GRADING = 0.3


def sci(x: float) -> str:
    """Two significant digits, as 1.5e7 rather than 1.5e+07."""
    return f"{x:.2g}".replace("e+0", "e").replace("e+", "e")


@dataclass(frozen=True)
class MeshOptions:
    """Element sizes for meshing, as given by the ``[mesh]`` table.

    Parameters
    ----------
    h : float
        Target element edge length (> 0).
    refine_wall : (float, float), optional
        ``(h_wall, width)``: edge length ``h_wall <= h`` within ``width`` of the wall,
        growing smoothly back to ``h`` beyond.
    refine_point : (float, float, float, float), optional
        ``(x, y, h_point, radius)``: edge length ``h_point <= h`` within ``radius`` of the
        point (x, y), growing smoothly back to ``h`` beyond.
    order : int
        Order of the Lagrange elements, 1 (P1, the default) to :data:`MAX_ORDER`; the
        elements of order 2 and above follow curved walls (gmsh's high-order geometry).
    """

    h: float
    refine_wall: tuple[float, float] | None = None
    refine_point: tuple[float, float, float, float] | None = None
    order: int = 1

    def __post_init__(self) -> None:
        h = real("[mesh] h", self.h, low=0, strict=True)
        object.__setattr__(self, "h", h)
        order = integer("[mesh] order", self.order, low=1)
        if order > MAX_ORDER:
            raise CaseError(f"[mesh] order = {order}: the elements offered are of order 1 "
                            f"to {MAX_ORDER} (1 = P1 triangles, the default).")
        object.__setattr__(self, "order", order)
        if self.refine_wall is not None:
            if len(self.refine_wall) != 2:
                raise CaseError(
                    "[mesh] refine_wall must be (h, width), like {h = 0.2, width = 2.0}; got "
                    f"{self.refine_wall!r}."
                )
            hw = self._refined_size("refine_wall", self.refine_wall[0])
            width = real("[mesh] refine_wall.width", self.refine_wall[1], low=0, strict=True)
            object.__setattr__(self, "refine_wall", (hw, width))
        if self.refine_point is not None:
            if len(self.refine_point) != 4:
                raise CaseError(
                    "[mesh] refine_point must be (x, y, h, radius), like {x = 0.0, y = 0.0, "
                    f"h = 0.2, radius = 3.0}}; got {self.refine_point!r}."
                )
            x, y, hp, radius = self.refine_point
            point = (
                real("[mesh] refine_point.x", x),
                real("[mesh] refine_point.y", y),
                self._refined_size("refine_point", hp),
                real("[mesh] refine_point.radius", radius, low=0, strict=True),
            )
            object.__setattr__(self, "refine_point", point)

    def _refined_size(self, table: str, value: Any) -> float:
        size = real(f"[mesh] {table}.h", value, low=0, strict=True)
        if size > self.h:
            raise CaseError(
                f"[mesh] {table}.h = {fmt(size)} is larger than [mesh] h = {fmt(self.h)}; a "
                f"refinement must use a size 0 < {table}.h <= h."
            )
        return size

    def to_table(self) -> dict:
        """The ``[mesh]`` table that :func:`parse_mesh_options` turns back into ``self``."""
        table: dict[str, Any] = {"h": self.h}
        if self.refine_wall is not None:
            table["refine_wall"] = dict(zip(("h", "width"), self.refine_wall, strict=True))
        if self.refine_point is not None:
            keys = ("x", "y", "h", "radius")
            table["refine_point"] = dict(zip(keys, self.refine_point, strict=True))
        if self.order != 1:        # P1 tables (and their cache keys, fingerprints) unchanged
            table["order"] = self.order
        return table


def parse_mesh_options(table: dict) -> MeshOptions:
    """Parse the ``[mesh]`` table of a case file.

    Parameters
    ----------
    table : dict
        E.g. ``{"h": 0.5, "refine_wall": {"h": 0.2, "width": 2.0}}``.

    Returns
    -------
    MeshOptions

    Raises
    ------
    CaseError
        For unknown or missing keys and sizes that are not finite and positive, or refined
        sizes larger than ``h``.
    """
    t = Table(table, "[mesh]")
    allowed = ("h", "refine_wall", "refine_point", "order")
    unknown = sorted(set(t.data) - set(allowed))
    if unknown:
        t.fail(
            f"[mesh] key(s) {', '.join(unknown)} not allowed; [mesh] takes h (required), "
            "refine_wall = {h = ..., width = ...}, refine_point = {x = ..., y = ..., "
            f"h = ..., radius = ...}} and order (1 to {MAX_ORDER}, default 1)."
        )
    if "h" not in t.data:
        t.fail("[mesh] h is missing; give the target element size, e.g. h = 0.5.")
    wall = _refinement(t, "refine_wall", ("h", "width"))
    point = _refinement(t, "refine_point", ("x", "y", "h", "radius"))
    return MeshOptions(h=t.data["h"], refine_wall=wall, refine_point=point,
                       order=t.data.get("order", 1))


def _refinement(t: Table, key: str, keys: tuple[str, ...]) -> tuple | None:
    """The raw values of a refinement table (checked by :class:`MeshOptions`), or None."""
    if key not in t.data:
        return None
    sub = Table(t.data[key], t.name(key), t.prefix)
    sub.check_keys(keys)
    return tuple(sub.get(k, MISSING, "a finite number") for k in keys)


def transition(h: float, h_fine: float) -> float:
    """Distance over which a refined size ``h_fine`` grows back to ``h``."""
    # never zero: gmsh's Threshold field needs DistMax > DistMin even when h_fine == h
    return max((h - h_fine) / GRADING, 1e-3 * h)


def estimated_nodes(spec: ContainerSpec, opts: MeshOptions) -> float | None:
    """Rough node count of the mesh of ``spec`` with ``opts``.

    Parameters
    ----------
    spec : ContainerSpec
    opts : MeshOptions

    Returns
    -------
    float or None
        About ``2 / sqrt(3)`` nodes per ``h**2`` of area, with the refined band along the
        wall and the refined disc around the point counted at their finer sizes; None for
        shape ``"file"``, whose area is unknown before meshing.
    """
    area = spec.area()
    if area is None:
        return None
    return estimate(area, spec.geometry.perimeter(), opts)


def estimate(area: float, perimeter: float, opts: MeshOptions) -> float:
    """:func:`estimated_nodes` of a container of this area and wall length."""
    n = _per_h2(area, opts.h)
    if opts.refine_wall is not None:
        hw, width = opts.refine_wall
        band = min(perimeter * (width + 0.5 * transition(opts.h, hw)), area)
        n += _per_h2(band, hw)
    if opts.refine_point is not None:
        _, _, hp, radius = opts.refine_point
        disc = min(math.pi * (radius + 0.5 * transition(opts.h, hp)) ** 2, area)
        n += _per_h2(disc, hp)
    return _NODES_PER_H2 * n


def _per_h2(area: float, h: float) -> float:
    # h**2 underflows to 0 for h below ~1e-154: that is infinitely many nodes, not an error
    return area / h**2 if h**2 > 0 else math.inf


def check_resolution(spec: ContainerSpec, opts: MeshOptions) -> None:
    """Refuse element sizes that do not fit the container.

    Parameters
    ----------
    spec : ContainerSpec
    opts : MeshOptions

    Raises
    ------
    CaseError
        If ``h`` exceeds the container's half-width (so there would be hardly an element
        across it), or if the mesh would have more than :data:`MAX_NODES` nodes (the
        nodes of its elements: about ``order**2`` per vertex). A shape whose area is
        known only after meshing (a file) is not checked.
    """
    try:
        if spec.area() is None:
            return
    except OverflowError:      # sizes near the float range: the node check below refuses
        pass
    width, what = spec.geometry.half_width()
    if opts.h > width:
        raise CaseError(
            f"[mesh] h = {fmt(opts.h)} is larger than the container ({spec.describe()}, "
            f"{what} {fmt(width)}); the mesh would have hardly an element across it. Use "
            f"h <= {fmt(width)}, typically a tenth of that or less."
        )
    try:
        # elements of order p have about p^2 nodes per vertex: the unknowns are what count
        nodes = estimated_nodes(spec, opts) * opts.order**2
    except OverflowError:      # sizes near the float range: certainly too many nodes
        nodes = math.inf
    refuse_too_many(nodes, spec, opts)


def refuse_too_many(nodes: float, spec: ContainerSpec, opts: MeshOptions,
                     basis: str = "") -> None:
    """Raise CaseError if ``nodes`` (an estimate, found from ``basis``) exceeds MAX_NODES."""
    if nodes > MAX_NODES:
        sizes = f"h = {fmt(opts.h)}"
        if opts.refine_wall is not None:
            sizes += ", refine_wall = {{h = {:g}, width = {:g}}}".format(*opts.refine_wall)
        if opts.refine_point is not None:
            sizes += ", refine_point = {{x = {:g}, y = {:g}, h = {:g}, radius = {:g}}}".format(
                *opts.refine_point
            )
        raise CaseError(
            f"[mesh] h: the sizes {sizes} would give about {sci(nodes)} nodes for the "
            f"container {spec.describe()}{basis}, more than the limit of {sci(MAX_NODES)}; "
            "such a run would not fit in memory. Use a larger h or smaller refined regions."
        )
