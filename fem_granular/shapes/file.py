"""A user's mesh (``.msh``, used as is) or geometry (``.geo``, meshed by gmsh) file."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from ..validation import Table, path_problem, show
from .base import Shape

#: The project's folder of shipped geometry files, searched for relative paths.
PROJECT_MESHES = Path(__file__).resolve().parents[2] / "meshes"
_SUFFIXES = (".msh", ".geo")


class MeshFile(Shape, name="file"):
    """A Gmsh file; its size is known only after meshing, so it has no measures and is
    never scaled. :func:`~fem_granular.shapes.parse_container` makes ``path`` absolute."""

    path: str

    @classmethod
    def read(cls, t: Table, base_dir: Path | None = None) -> MeshFile:
        path = t.data["path"]
        _check_suffix(t, path)
        return cls(path if base_dir is None else _resolve(t, path, base_dir))

    def scaled(self, factor: float) -> MeshFile:
        return self

    def describe(self) -> str:
        return f"file {Path(self.path).name}"

    def area(self) -> None:
        return None

    def extent(self) -> None:
        return None


def _check_suffix(t: Table, value: Any) -> None:
    if not isinstance(value, str) or Path(value).suffix.lower() not in _SUFFIXES:
        t.fail(
            "[container] path must be a string naming a Gmsh mesh (.msh) or geometry (.geo) "
            f"file, got {show(value)}."
        )


def _resolve(t: Table, value: str, base_dir: Path) -> str:
    """Find a mesh or geometry file named in a case file; return its absolute path.

    A relative path is looked up in ``base_dir``, then in the project's ``meshes/``
    folder, then in the current directory.
    """
    problem = path_problem(value)
    if problem is not None:
        t.fail(f"{t.name('path')} = {value!r} is not a usable path: {problem}.")
    # os.path's expanduser leaves '~nosuchuser' as it is (Path's raises RuntimeError)
    given = Path(os.path.expanduser(value))
    if given.is_absolute():
        candidates = [given]
    else:
        # dict: keep the search order, drop repeats (e.g. when the case folder is the cwd)
        folders = dict.fromkeys(d.resolve() for d in (base_dir, PROJECT_MESHES, Path.cwd()))
        candidates = [d / given for d in folders]
    for candidate in candidates:
        if candidate.is_file():
            return str(candidate.resolve())
    places = ", ".join(str(c) for c in candidates)
    t.fail(f"[container] path = {show(value)}: no such file; looked for {places}.")
