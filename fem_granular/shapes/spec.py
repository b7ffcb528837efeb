"""The container of a case: :class:`ContainerSpec` and the ``[container]`` table reader."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from ..validation import Table, show
from .base import REGISTRY, Shape

__all__ = ["SHAPES", "ContainerSpec", "parse_container"]


def _parameter_table() -> dict[str, tuple[str, ...]]:
    return {name: cls.parameters() for name, cls in REGISTRY.items()}


#: Every shape's parameters by the shape's name, e.g. ``SHAPES["disk"] == ("radius",)``.
SHAPES: dict[str, tuple[str, ...]] = _parameter_table()
# Any shape's parameter: an attribute of every ContainerSpec (None where not its own).
_ALL_PARAMETERS = frozenset(p for params in SHAPES.values() for p in params)


def _shape_list() -> str:
    return ", ".join(f"{s} ({', '.join(p)})" for s, p in SHAPES.items())


def _shape_class(t: Table, shape: Any) -> type[Shape]:
    if not isinstance(shape, str) or shape not in REGISTRY:
        t.fail(f"[container] shape = {show(shape)} is not a known shape; allowed shapes are "
               f"{_shape_list()}.")
    return REGISTRY[shape]


def _read(t: Table, shape: Any, params: dict[str, Any], base_dir: Path | None) -> Shape:
    """The shape ``shape`` from exactly its parameters ``params``, validated."""
    cls = _shape_class(t, shape)
    needed = cls.parameters()
    unknown = sorted(set(params) - set(needed))
    if unknown:
        t.fail(f"[container] key(s) {', '.join(unknown)} not allowed for shape {shape!r}, "
               f"which takes exactly {', '.join(needed)}. All shapes: {_shape_list()}.")
    missing = [k for k in needed if k not in params]
    if missing:
        t.fail(f"[container] {', '.join(missing)} missing; shape {shape!r} needs "
               f"{', '.join(needed)}.")
    return cls.read(Table(params, "[container]", t.prefix, t.error), base_dir)


class ContainerSpec:
    """The shape and size of the container, as given by the ``[container]`` table.

    ``ContainerSpec("disk", radius=20)`` validates the parameters through the shape's
    class (:mod:`fem_granular.shapes`) and raises
    :class:`~fem_granular.errors.CaseError` for bad ones; numbers are stored as floats.
    The parameters read as attributes (``spec.radius``); a parameter of another shape
    reads as None. The spec is immutable, hashable and compares by value.

    Parameters
    ----------
    shape : str
        One of the keys of :data:`SHAPES`.
    **params
        Exactly the parameters in ``SHAPES[shape]`` (a None value counts as not given).

    Attributes
    ----------
    shape : str
    geometry : Shape
        The validated shape object: its measures, gmsh geometry and eigenmodes.
    """

    __slots__ = ("geometry", "shape")

    def __init__(self, shape: str, **params: Any) -> None:
        given = {k: v for k, v in params.items() if v is not None}
        geometry = _read(Table(given, "[container]"), shape, given, None)
        object.__setattr__(self, "shape", shape)
        object.__setattr__(self, "geometry", geometry)

    @classmethod
    def of(cls, geometry: Shape) -> ContainerSpec:
        """The spec of an already validated shape object."""
        spec = object.__new__(cls)
        object.__setattr__(spec, "shape", geometry.name)
        object.__setattr__(spec, "geometry", geometry)
        return spec

    def __getattr__(self, name: str) -> Any:
        # only called for names that are not slots: the parameters of the shapes
        if name in _ALL_PARAMETERS and name != "geometry":
            return getattr(self.geometry, name, None)
        raise AttributeError(f"ContainerSpec has no attribute {name!r}")

    def __setattr__(self, name: str, value: Any) -> None:
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, ContainerSpec):
            return NotImplemented
        return self.geometry == other.geometry

    def __hash__(self) -> int:
        return hash(self.geometry)

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in self.geometry.table().items())
        return f"ContainerSpec({self.shape!r}, {params})"

    def __reduce__(self) -> tuple:
        return (ContainerSpec.of, (self.geometry,))

    def area(self) -> float | None:
        """Exact area of the container (None for shape ``"file"``)."""
        return self.geometry.area()

    def describe(self) -> str:
        """Short title such as ``"disk R=20"`` or ``"rectangle 40x30"``."""
        return self.geometry.describe()

    def extent(self) -> float | None:
        """Longest side of the bounding box (None for shape ``"file"``)."""
        return self.geometry.extent()

    def scaled(self, factor: float) -> ContainerSpec:
        """The container scaled by ``factor`` about the origin (a file is returned as is)."""
        return ContainerSpec.of(self.geometry.scaled(factor))

    def to_table(self) -> dict:
        """The ``[container]`` table that :func:`parse_container` turns back into ``self``."""
        return {"shape": self.shape, **self.geometry.table()}


def parse_container(table: dict, base_dir: Path) -> ContainerSpec:
    """Parse the ``[container]`` table of a case file.

    Parameters
    ----------
    table : dict
        The table, e.g. ``{"shape": "disk", "radius": 20}``.
    base_dir : Path
        Folder of the case file. A relative ``path`` (shape ``"file"``) is looked up here,
        then in the project's ``meshes/`` folder, then in the current directory.

    Returns
    -------
    ContainerSpec
        The validated container; a file path is absolute.

    Raises
    ------
    CaseError
        For an unknown shape, unknown or missing keys, values of the wrong type or out of
        range, a polygon that is not simple, or a mesh file that cannot be found.
    """
    t = Table(table, "[container]")
    if "shape" not in t.data:
        t.fail(f"[container] shape is missing; allowed shapes are {_shape_list()}.")
    params = {k: v for k, v in t.data.items() if k != "shape"}
    return ContainerSpec.of(_read(t, t.data["shape"], params, Path(base_dir)))
