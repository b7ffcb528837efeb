"""A package's names imported on first use (PEP 562), one implementation for every package
that defers its imports: the package root (so that ``import fem_granular`` and the command
line start without numpy or gmsh) and ``fem_granular.runfolder`` (so that its file
primitives load without the run folder's reader).

A package declares ``_HOMES``, a literal dict of each lazy name to the module (relative to
the package) where it is defined, and sets
``__getattr__, __dir__ = lazy_names(__name__, _HOMES, __all__)``. A name that is its home's
own name is that module. ``tests/test_architecture.py`` reads ``_HOMES`` to count
``from package import name`` as an import of the name's module.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Iterable


def lazy_names(package: str, homes: dict[str, str], public: Iterable[str]
               ) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """The module ``__getattr__`` and ``__dir__`` of ``package`` that import each name of
    ``homes`` from its module on first use and keep it in the package (later look-ups skip
    ``__getattr__``); ``public``: the package's ``__all__``."""
    public = tuple(public)

    def __getattr__(name: str) -> object:
        if name not in homes:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        home = importlib.import_module(f".{homes[name]}", package)
        value = home if name == homes[name] else getattr(home, name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return sorted({*vars(sys.modules[package]), *public})

    return __getattr__, __dir__
