"""The optional parts of fem-granular (pip extras) and the refusal when one is missing.

The core (``pip install fem-granular``) runs, resumes, analyses and plots; two extras add
the rest (``pyproject.toml`` lists them, ``all`` has both):

* ``render``: pictures, movies and montages (pyvista and VTK, imageio, imageio-ffmpeg);
* ``study``: studies on Dask (dask.distributed, bokeh for its dashboard, pyarrow for the
  Parquet table), with ``render`` for the study's montages.

A module that needs an extra imports it inside :func:`needs`, which turns the
``ModuleNotFoundError`` of a package of that extra into a :class:`MissingExtra`: an
:class:`~fem_granular.errors.InputError`, so the command line prints its one paragraph and
exits with status 2. :func:`require` checks ahead, for work that needs an extra only at its
end (a study's montages).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from importlib.util import find_spec

from .errors import InputError

#: The top-level modules that each extra provides (their import names).
EXTRAS: dict[str, tuple[str, ...]] = {
    "render": ("pyvista", "vtk", "vtkmodules", "imageio", "imageio_ffmpeg"),
    "study": ("dask", "distributed", "bokeh", "pyarrow"),
}


class MissingExtra(InputError, ImportError):
    """A feature needs an extra that is not installed; the message says how to install it.

    It is an :class:`ImportError` too, so that ``try: import fem_granular.render`` /
    ``except ImportError`` in a notebook catches it, as for any missing package."""

    def __init__(self, extra: str, what: str, module: str) -> None:
        super().__init__(
            f"{what} needs the {extra!r} extra, which is not installed here (no module named "
            f"{module!r}). Install it with: python3 -m pip install 'fem-granular[{extra}]' "
            f"(in a clone: python3 -m pip install -e '.[{extra}]'; the extra 'all' has "
            f"every optional part).")
        self.extra, self.module = extra, module


@contextmanager
def needs(extra: str, what: str) -> Iterator[None]:
    """Import inside this block the packages of ``extra`` that ``what`` needs.

    Parameters
    ----------
    extra : str
        A key of :data:`EXTRAS`.
    what : str
        The feature, for the message, e.g. ``"fem-granular render (fem_granular.render)"``.

    Raises
    ------
    MissingExtra
        If a module of ``extra`` cannot be found. Any other import error, including a
        missing module that belongs to no extra of ours, passes unchanged.
    """
    try:
        yield
    except ModuleNotFoundError as err:
        top = (err.name or "").partition(".")[0]
        if top not in EXTRAS[extra]:
            raise
        raise MissingExtra(extra, what, top) from err


def require(extra: str, what: str) -> None:
    """Refuse now if a module of ``extra`` is missing, rather than when ``what`` needs it.

    Raises
    ------
    MissingExtra
        For the first module of :data:`EXTRAS` ``[extra]`` that cannot be found.
    """
    for module in EXTRAS[extra]:
        if find_spec(module) is None:
            raise MissingExtra(extra, what, module)
