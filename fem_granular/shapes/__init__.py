"""Container shapes: one module per shape, found and registered on import.

Each module of this package other than ``base`` and ``spec`` defines one subclass of
:class:`~fem_granular.shapes.base.Shape`: its parameters (dataclass fields), their
validation, area, perimeter and the other measures the mesh checks use, its gmsh
geometry and, where they are known in closed form, its exact Neumann eigenmodes. A new
shape is one new module here; it is found by name, so nothing else needs an edit. The
shapes are listed in the order of their module names.

:class:`ContainerSpec` is the validated ``[container]`` table of a case: a shape and its
parameters, read by :func:`parse_container`.
"""

from __future__ import annotations

import importlib
import pkgutil

from .base import REGISTRY, Shape

for _module in sorted(m.name for m in pkgutil.iter_modules(__path__)):
    if _module not in ("base", "spec"):
        importlib.import_module(f"{__name__}.{_module}")

from .polygon import MAX_POLYGON_VERTICES  # noqa: E402
from .spec import SHAPES, ContainerSpec, parse_container  # noqa: E402

__all__ = ["MAX_POLYGON_VERTICES", "REGISTRY", "SHAPES", "ContainerSpec", "Shape",
           "parse_container"]
