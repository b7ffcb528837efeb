"""The run object of a notebook: one read API for a finished ``fg.run``, a folder opened
with ``fg.open_run`` and a run kept in memory.

``.times``, ``.frames``, ``.frame(k)``, ``.field(name)`` (an array over time and node),
``.diagnostics`` (column -> array), ``.case``, ``.mesh``; :class:`RunReading` gives them
to any object with a ``series()`` (the :class:`~fem_granular.runfolder.run.RunRecord` it
reads from), and :func:`as_record` is how a plot or a picture takes any of them.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .formats import Frame
from .names import FIELDS, RunFolderError
from .run import RunFolder, RunRecord


class RunReading:
    """The read API of a run object, on top of ``self.series()`` (a RunRecord)."""

    def series(self) -> RunRecord:
        """The record the reads go to."""
        raise NotImplementedError

    @property
    def times(self) -> tuple[float, ...]:
        """Simulated time of each saved frame."""
        return self.series().times

    @property
    def frames(self) -> Sequence[Frame]:
        """Every saved frame, in time order: those kept in memory, or else each read from
        the run folder when indexed (``frames[-1]``, ``frames[::10]``)."""
        return _Frames(self.series())

    def frame(self, k: int) -> Frame:
        """Saved frame ``k`` (negative counts from the end)."""
        record = self.series()
        if not -len(record) <= k < len(record):
            raise RunFolderError(f"frame {k}: the run has {len(record)} frames, numbered "
                                 f"0..{len(record) - 1} (negative numbers count from the "
                                 "end).")
        return record.frame(k % len(record))

    def field(self, name: str) -> np.ndarray:
        """The nodal field ``name`` (re_psi, im_psi, abs_psi, rho, or psi: complex) of
        every saved frame, as an array of shape (frames, nodes)."""
        if name not in (*FIELDS, "psi"):
            raise RunFolderError(f"field {name!r}: a run saves {', '.join(FIELDS)} (and psi, "
                                 "their complex combination).")
        record = self.series()
        if not len(record):
            raise RunFolderError("the run holds no frames (was it run with "
                                 "keep_frames=False and write=False?)")
        return np.stack([f.psi if name == "psi" else f.fields[name] for f in record.frames()])


class _Frames(Sequence):
    """The frames of a record, read when indexed."""

    def __init__(self, record: RunRecord) -> None:
        self._record = record

    def __len__(self) -> int:
        return len(self._record)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self._record.frame(i) for i in range(len(self))[k]]
        return self._record.frame(range(len(self))[k])


class RunView(RunReading):
    """A run folder (or any RunRecord) as a notebook reads it: ``fg.open_run(folder)``.

    Attributes
    ----------
    path
        The run folder (None in memory).
    """

    def __init__(self, record: RunRecord) -> None:
        self._record = record
        self.path = record.path

    def series(self) -> RunRecord:
        """The record it reads (what render, analysis and plots take)."""
        return self._record

    @property
    def diagnostics(self) -> dict[str, np.ndarray]:
        """Column name -> array over the saved frames (CSV_COLUMNS)."""
        return self._record.diagnostics()

    @property
    def case(self):
        """The case as run."""
        return self._record.case()

    @property
    def mesh(self):
        """The output mesh of the frames (a :class:`~fem_granular.triangulation.Mesh2D`:
        ``points``, ``triangles``, in the order of the fields)."""
        from ..triangulation import check_triangulation

        first = self.frame(0)
        return check_triangulation(first.points, first.triangles, "the frames' mesh",
                                   renumber=False)

    @property
    def status(self) -> str:
        """How the run ended (``status.json``), or ``"in memory"``."""
        if isinstance(self._record, RunFolder):
            return self._record.status().get("status", "unknown")
        return "in memory"

    def __repr__(self) -> str:
        return f"<run {self.path or 'in memory'}: {len(self._record)} frames>"


def open_run(folder: str | Path) -> RunView:
    """Open a run folder as a notebook run object (:class:`RunView`).

    Raises
    ------
    RunFolderError
        As :meth:`~fem_granular.runfolder.run.RunFolder.open`.
    """
    return RunView(RunFolder.open(folder))


def as_record(run: object, what: str) -> RunRecord:
    """The RunRecord of any run object: a run folder's path, an opened folder, a
    ``fg.run`` result, a :class:`RunView` or a record in memory.

    Raises
    ------
    RunFolderError
        ``run`` is none of these (named by its type, never by its repr, which may hold
        megabytes of arrays), or a path that is not a run folder.
    """
    if isinstance(run, RunRecord):
        return run
    if isinstance(run, str | Path):
        return RunFolder.open(run)
    if callable(getattr(run, "series", None)):
        return run.series()
    raise RunFolderError(f"{what}: got a {type(run).__name__}, which is not a run; give a "
                         "run folder's path, the result of fem_granular.run, or "
                         "fem_granular.open_run(folder).")
