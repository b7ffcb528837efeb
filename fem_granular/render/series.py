"""The frames of a run as pyvista grids, and the colour scale of a field.

:class:`FrameSeries` (made by :func:`open_series` from a run folder or a run in memory)
reads the frames through :mod:`fem_granular.runfolder`; :func:`color_limits` and
:data:`COLORMAPS` are the colour conventions every picture shares (see
:mod:`fem_granular.render`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyvista as pv

from ..errors import InputError
from ..runfolder import Frame, RunFolder, RunFolderError, RunRecord, open_run

#: Default matplotlib colour map of each field; other point arrays get DEFAULT_COLORMAP.
#: ``gray_r`` maps the minimum to white and the maximum to black (the paper's gray code).
COLORMAPS: dict[str, str] = {"re_psi": "gray_r", "im_psi": "gray_r", "abs_psi": "magma_r",
                             "rho": "cividis"}
DEFAULT_COLORMAP = "viridis"
#: Fields whose colour limits are symmetric about zero (diverging).
SYMMETRIC: frozenset[str] = frozenset({"re_psi", "im_psi"})
#: Fields whose colour limits start at zero.
FROM_ZERO: frozenset[str] = frozenset({"abs_psi"})


class UnknownField(InputError):
    """The field asked for is not a point array of the frames."""


@dataclass(frozen=True)
class FrameSeries:
    """The frames of one run folder as pyvista grids, for drawing.

    A thin view over :class:`fem_granular.runfolder.RunFolder`, which lists and reads the
    frames (with meshio); this only turns a frame into an ``UnstructuredGrid``.

    Attributes
    ----------
    run : RunFolder
        The run folder.
    fields : tuple of str
        The point arrays of the frames (those of the first frame).
    n_points : int
        Number of mesh nodes (the same in every frame).
    """

    run: RunFolder
    fields: tuple[str, ...]
    n_points: int

    @property
    def folder(self) -> Path:
        """The run folder."""
        return self.run.path

    @property
    def times(self) -> tuple[float, ...]:
        """Simulated time of each frame."""
        return self.run.times

    def __len__(self) -> int:
        return len(self.run)

    def grid(self, k: int) -> pv.UnstructuredGrid:
        """The mesh and all fields of frame ``k`` as a pyvista grid."""
        frame = self.run.frame(k)
        if len(frame.points) != self.n_points:
            raise RunFolderError(
                f"{self.folder}: frame {k} ({self.run.label(k)}) has {len(frame.points)} "
                f"nodes, frame 0 has {self.n_points}; the run folder is inconsistent.")
        return _grid(frame)

    def values(self, k: int, field: str) -> np.ndarray:
        """The nodal values of ``field`` in frame ``k``."""
        frame = self.run.frame(k)
        if field not in frame.fields:
            raise RunFolderError(f"{self.folder}: frame {k} ({self.run.label(k)}) has no "
                                 f"point field {field!r}.")
        return frame.fields[field]

    def title(self) -> str:
        """The container of the run, e.g. ``"disk R=20"``, from its ``case.toml``.

        Falls back to the folder's name when the case cannot be read.
        """
        try:
            return self.run.case().container.describe()
        except InputError:
            return self.folder.name if self.folder else "run"


def _grid(frame: Frame) -> pv.UnstructuredGrid:
    points = np.column_stack([frame.points, np.zeros(len(frame.points))])
    grid = pv.UnstructuredGrid({pv.CellType.TRIANGLE: frame.triangles}, points)
    for name, values in frame.fields.items():
        grid.point_data[name] = values
    return grid


def open_series(run_folder: str | Path | RunRecord) -> FrameSeries:
    """The :class:`FrameSeries` of a run folder (see :func:`fem_granular.runfolder.open_run`),
    an opened one, or a run kept in memory (a :class:`~fem_granular.simulation.Run` of
    ``write=False``, or its ``series()``).

    Raises
    ------
    RunFolderError
        Not a run folder with frames, or an unreadable first frame.
    """
    if hasattr(run_folder, "series"):          # a Run: its frames, in memory or on disk
        run_folder = run_folder.series()
    run = run_folder if isinstance(run_folder, RunRecord) else open_run(run_folder)
    if not len(run):
        raise RunFolderError("the run holds no frames to draw (was it run with "
                             "keep_frames=False?)")
    first = run.frame(0)
    return FrameSeries(run, tuple(first.fields), len(first.points))


def _check_field(series: FrameSeries, field: str) -> None:
    if field not in series.fields:
        raise UnknownField(f"unknown field {field!r}: the frames of {series.folder} hold "
                           f"{', '.join(series.fields)} (choose one with --field).")


def color_limits(field: str, arrays: Sequence[np.ndarray]) -> tuple[float, float]:
    """Colour limits of ``field`` shared by all ``arrays`` (one per frame or per run).

    ``re_psi`` and ``im_psi`` get ``(-m, m)`` with m the largest absolute value,
    ``abs_psi`` ``(0, max)``, any other field ``(min, max)``. A constant field gets limits
    widened around its value (by 1 if it is 0, else by half its magnitude) so that it maps to
    the middle of the colour map.

    Returns
    -------
    tuple of float
        ``(low, high)`` with ``low < high``.
    """
    lo = float(min(np.min(a) for a in arrays))
    hi = float(max(np.max(a) for a in arrays))
    if field in SYMMETRIC:
        m = max(abs(lo), abs(hi))
        lo, hi = -m, m
    elif field in FROM_ZERO:
        lo = 0.0
    if not hi > lo:
        pad = 0.5 * abs(lo) if lo else 1.0
        lo, hi = lo - pad, hi + pad
    return lo, hi


def _colormap(field: str, cmap: str | None) -> str:
    return cmap or COLORMAPS.get(field, DEFAULT_COLORMAP)
