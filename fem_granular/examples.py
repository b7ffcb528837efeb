"""The shipped examples: the case files, the study files and the meshes they use.

In a clone they are ``cases/``, ``cases/studies/`` and ``meshes/`` at the top of the
repository; an installed wheel has the same three folders inside the package
(``fem_granular/cases``, ...; ``pyproject.toml`` maps them). The layout is the same in
both, so a relative path in a file (``../../meshes/guitar.geo`` in a study, ``../NAME.toml``
for a study's base case) holds wherever the folders are, and :func:`copy_example` keeps it
in the copy.

>>> from fem_granular.examples import example_names
>>> "oscillon_disk" in example_names() and "studies/shapes" in example_names()
True
"""

from __future__ import annotations

import dataclasses
import os
import textwrap
import tomllib
from collections.abc import Iterator
from pathlib import Path

from .destination import Destination, destination
from .errors import InputError
from .safe_read import read_regular

_HERE = Path(__file__).resolve().parent
#: Suffixes of the files that a case or study file can refer to by a relative path.
_REFERENCED = (".toml", ".geo", ".msh")


def data_root() -> Path:
    """The folder that holds ``cases/`` and ``meshes/``: the package in a wheel, else the
    clone's top folder."""
    return _HERE if (_HERE / "cases").is_dir() else _HERE.parent


def example_names() -> list[str]:
    """Every shipped case and study, as ``NAME`` or ``studies/NAME`` (no ``.toml``)."""
    cases = data_root() / "cases"
    return sorted(p.relative_to(cases).with_suffix("").as_posix() for p in cases.rglob("*.toml"))


def example_path(name: str) -> Path:
    """The shipped file of the case or study ``name`` (``.toml`` optional).

    Raises
    ------
    InputError
        If there is no such example; the message lists the names.
    """
    if name.removesuffix(".toml") not in example_names():
        raise InputError(f"no shipped example {name!r}; the examples are "
                         f"{', '.join(example_names())} (fem-granular cases lists them).")
    return data_root() / "cases" / Path(name).with_suffix(".toml")


def describe(path: Path, width: int = 72) -> str:
    """The first paragraph of the comment that opens a case or study file, shortened."""
    lines = []
    for line in path.read_text(encoding="utf-8").splitlines():
        text = line.strip()
        if not text.startswith("#") or (lines and text == "#"):
            break
        lines.append(text.lstrip("#").strip())
    return textwrap.shorten(" ".join(lines), width, placeholder=" ...")


def references(path: Path) -> Iterator[Path]:
    """The shipped files that ``path`` refers to, and those they refer to, recursively.

    A string value anywhere in the TOML file that ends in ``.toml``, ``.geo`` or ``.msh``
    and names an existing file under :func:`data_root`, relative to ``path``'s folder, is a
    reference.
    """
    root = data_root()
    seen: set[Path] = set()
    todo = [path.resolve()]
    while todo:
        current = todo.pop()
        with open(current, "rb") as f:
            data = tomllib.load(f)
        for value in _strings(data):
            if not value.endswith(_REFERENCED):
                continue
            target = (current.parent / value).resolve()
            if target.is_file() and target.is_relative_to(root) and target not in seen:
                seen.add(target)
                yield target
                if target.suffix == ".toml":
                    todo.append(target)


def _strings(value: object) -> Iterator[str]:
    if isinstance(value, str):
        yield value
    elif isinstance(value, dict):
        for v in value.values():
            yield from _strings(v)
    elif isinstance(value, list):
        for v in value:
            yield from _strings(v)


def copy_example(name: str, dest: str | Path = ".") -> list[Path]:
    """Copy a shipped case or study, with every file it refers to, into ``dest``.

    The files keep their places relative to each other: ``dest/cases/NAME.toml``,
    ``dest/meshes/...``, so ``fem-granular run dest/cases/NAME.toml`` (or ``study``) works
    and, with ``dest = "."``, so do the README's commands. ``name = "all"`` copies every
    example.

    Parameters
    ----------
    name : str
        An entry of :func:`example_names`, or ``"all"``.
    dest : str or Path
        The folder to copy into (created if needed; every file is checked before the
        first is written, and none is written through a link, see
        :func:`fem_granular.destination.destination`).

    Returns
    -------
    list of Path
        The files in ``dest``, the named example's first. A file that is already there
        with the same content is left alone.

    Raises
    ------
    InputError
        For an unknown name, a file in ``dest`` that exists with other content (it is
        never overwritten: nothing is copied), or an unusable destination (a link, FIFO
        or device where a file or folder goes, a folder that is not writable).
    """
    sources = ([example_path(n) for n in example_names()] if name == "all"
                 else [example_path(name)])
    files = list(dict.fromkeys(f for s in sources for f in (s.resolve(), *references(s))))
    root = data_root()
    checked = [_target(dest, f.relative_to(root)) for f in files]   # all before any write
    clashes = [(f, d.path) for f, d in zip(files, checked, strict=True)
               if os.path.lexists(d.path) and not _same(d.path, f.read_bytes())]
    if clashes:
        (f, there), *_ = clashes
        raise InputError(f"{there} exists and differs from the shipped "
                         f"{f.relative_to(root).as_posix()}; remove it or copy into another "
                         "folder (fem-granular cases --copy NAME DEST).")
    for f, d in zip(files, checked, strict=True):
        if not os.path.lexists(d.path):
            dataclasses.replace(d, replace=False).write(f.read_bytes())
    return [d.path for d in checked]


def _target(dest: str | Path, rel: Path) -> Destination:
    """The copy of the shipped ``rel`` in ``dest``, checked: a missing ``dest`` is made, an
    existing one may be a link of the user's, but nothing below it may be one (nor a FIFO
    or a device)."""
    return destination("cases --copy", rel, replace=True, make_folders=True, below=dest)


def _same(path: Path, data: bytes) -> bool:
    """Whether the regular file ``path`` holds ``data`` (read no further than its size)."""
    if os.lstat(path).st_size != len(data):
        return False
    return read_regular(path, "existing file", len(data)) == data
