"""The base class of container shapes, and the registry its subclasses join.

A shape is a frozen dataclass whose fields are its parameters, in the order the
``[container]`` table lists them. A subclass is declared as
``class Disk(Shape, name="disk", title="disk R={radius}")`` with its parameters as
annotated fields; the declaration makes it a frozen dataclass and registers it
(:data:`REGISTRY`). The package imports every module in its folder, so that adding a
shape is adding one file (``sector.py`` is an example).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar, NoReturn, Self

import numpy as np

from ..errors import CaseError
from ..validation import Table, fmt  # noqa: F401  (fmt: the shapes' number format)

if TYPE_CHECKING:  # the meshing layer imports shapes, not the other way round
    from ..mesh_sizes import MeshOptions

__all__ = ["REGISTRY", "Shape", "fmt"]

#: Every shape class by its name, in the order the modules were imported.
REGISTRY: dict[str, type[Shape]] = {}


@dataclasses.dataclass(frozen=True)
class Shape:
    """One container shape: its parameters, their validation, measures and gmsh geometry.

    Subclasses pass :attr:`name` and :attr:`title` as class keywords, declare their
    parameters as annotated fields (they become frozen dataclass fields), and override
    the measures. Every generated shape is centred at the origin (its module
    docstring says how). The defaults here read every parameter as a finite length
    ``> 0`` and scale every parameter with the container.

    Class attributes
    ----------------
    name : str
        The ``[container] shape`` value.
    title : str
        The title :meth:`describe` gives, a format string of the parameters, each written
        ``%g``: ``"disk R={radius}"``.
    lengths : tuple of str, optional
        The parameters that are lengths, multiplied by :meth:`scaled`; default all.
    may_be_zero : tuple of str
        The parameters that the default :meth:`read` lets be 0 (the others must be > 0).
    modes : str or None
        What ``[initial] mode`` means on this shape, if its Neumann eigenmodes are known
        exactly (then :meth:`eigenmode_wavenumber` and :meth:`eigenmode` give them).
    mode_lows : (int, int)
        The smallest value of each of the two mode indices.
    """

    name: ClassVar[str]
    title: ClassVar[str]
    lengths: ClassVar[tuple[str, ...] | None] = None
    may_be_zero: ClassVar[tuple[str, ...]] = ()
    modes: ClassVar[str | None] = None
    mode_lows: ClassVar[tuple[int, int]] = (0, 0)

    def __init_subclass__(cls, *, name: str, title: str = "", **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.name, cls.title = name, title
        dataclasses.dataclass(frozen=True)(cls)
        REGISTRY[name] = cls

    # --------------------------------------------------------------------- parameters

    @classmethod
    def parameters(cls) -> tuple[str, ...]:
        """The parameter names, in table order."""
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def read(cls, t: Table, base_dir: Path | None = None) -> Self:
        """The shape from a table holding exactly its parameters (``t.label`` names it).

        By default every parameter is a finite number > 0 (>= 0 if in :attr:`may_be_zero`),
        then :meth:`check` sees the whole shape. ``base_dir`` is the case file's folder, for
        shapes that name files.
        """
        shape = cls(**{key: t.real(key, low=0, strict=key not in cls.may_be_zero)
                       for key in cls.parameters()})
        shape.check(t)
        return shape

    def check(self, t: Table) -> None:
        """Refuse (``t.fail``) parameters that are valid one by one but not together."""

    def table(self) -> dict[str, Any]:
        """The parameters as TOML values, in table order."""
        return {key: getattr(self, key) for key in self.parameters()}

    def scaled(self, factor: float) -> Self:
        """The shape scaled about the origin by ``factor`` (areas by ``factor**2``)."""
        lengths = self.parameters() if self.lengths is None else self.lengths
        return dataclasses.replace(self, **{k: getattr(self, k) * factor for k in lengths})

    # --------------------------------------------------------------------- measures

    def describe(self) -> str:
        """Short title such as ``"disk R=20"`` (:attr:`title`)."""
        return self.title.format(**{k: fmt(v) for k, v in self.table().items()})

    def area(self) -> float | None:
        """Exact area (None where it is known only after meshing)."""
        raise NotImplementedError

    def perimeter(self) -> float:
        """Length of the wall (all boundary curves)."""
        raise NotImplementedError

    def half_width(self) -> tuple[float, str]:
        """Half the narrowest width of the container, and how it is defined."""
        raise NotImplementedError

    def min_wall_radius(self) -> float:
        """Smallest radius of curvature of the wall (inf for straight walls)."""
        return math.inf

    def extent(self) -> float | None:
        """Longest side of the bounding box (None where unknown before meshing)."""
        raise NotImplementedError

    # --------------------------------------------------------------------- geometry

    def add_geometry(self, geom: Any) -> None:
        """Add the container surface to the current gmsh model through the
        ``pygmsh.occ.Geometry`` ``geom`` (OpenCASCADE kernel)."""
        raise ValueError(f"shape {self.name!r} has no generated geometry")

    # --------------------------------------------------------------------- meshing
    # What :mod:`fem_granular.meshing` asks of a shape. The defaults are those of a shape
    # generated from :meth:`add_geometry`; a shape read from a file overrides them
    # (``file.py``). gmsh is imported here only when a mesh is made.

    #: Whether gmsh carries the sizes given at the wall's points into the interior
    #: (``Mesh.MeshSizeExtendFromBoundary``): a generated wall carries none, and the many
    #: short edges of a digitised polygon would otherwise set the size of the interior.
    sizes_from_wall: ClassVar[bool] = False
    #: Whether gmsh's elements of order p follow the true wall (``setOrder`` places the
    #: nodes of a wall edge on the exact curve); else they are made straight-sided.
    curved_walls: ClassVar[bool] = True

    def given_mesh(self) -> Path | None:
        """A mesh file to use as it is, without gmsh or the cache (None: mesh the shape)."""
        return None

    def geometry_program(self) -> Any:
        """The checked, flattened geometry file gmsh is to run (a
        :class:`~fem_granular.geo_safety.CheckedGeo`), meshed in an isolated child
        process under a time limit; None for a shape generated from :meth:`add_geometry`."""
        return None

    def add_surfaces(self, geo: Path | None) -> list[tuple[int, int]]:
        """Add the container to the current gmsh model; return its surfaces ``(2, tag)``.
        ``geo`` is the flattened copy of :meth:`geometry_program` that gmsh reads."""
        import gmsh
        import pygmsh

        # pygmsh's Geometry without its context manager: the caller owns gmsh's model
        self.add_geometry(pygmsh.occ.Geometry())
        gmsh.model.occ.synchronize()
        return gmsh.model.getEntities(2)

    def outline(self, opts: MeshOptions, loops: list[list[tuple[int, int]]]) -> tuple[float, float]:
        """Area and wall length before meshing (the wall curves are ``loops``), for the node
        estimates of the mesh of sizes ``opts``; refuse (CaseError) a mesh too large."""
        return self.area(), self.perimeter()

    def node_estimate(self, opts: MeshOptions, loops: list[list[tuple[int, int]]],
                      outline: tuple[float, float]) -> float:
        """Node count expected of the mesh of sizes ``opts``, once the wall is meshed."""
        from ..mesh_sizes import estimate

        return estimate(*outline, opts)

    def covered_area(self, loops: list[list[tuple[int, int]]],
                     wall_edges: np.ndarray) -> tuple[float, float]:
        """The area a correct mesh covers and the allowance for the chords of a curved wall
        (its meshed edges have the lengths ``wall_edges``)."""
        from ..mesh_checks import chord_deficit

        return self.area(), chord_deficit(wall_edges, self.min_wall_radius())

    def source_file(self) -> str | None:
        """The user's file the container comes from, named in mesh errors (None here)."""
        return None

    # --------------------------------------------------------------------- eigenmodes

    def eigenmode_wavenumber(self, mode: tuple[int, int]) -> float:
        """Wavenumber *k* of the Neumann eigenmode ``mode``: ``-Laplacian phi = k^2 phi``."""
        self._no_modes()

    def eigenmode(self, mode: tuple[int, int], xy: np.ndarray) -> np.ndarray:
        """The real eigenfunction of ``mode`` at the points ``xy`` (N, 2), maximum 1 in
        modulus."""
        self._no_modes()

    def _no_modes(self) -> NoReturn:
        known = ", ".join(n for n, c in REGISTRY.items() if c.modes is not None)
        raise CaseError(
            f"[initial] mode: exact eigenmodes exist for the shapes {known}, "
            f"not for the container shape {self.name!r}"
        )
