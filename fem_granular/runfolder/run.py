"""One run as one object: :class:`RunFolder` (on disk) and :class:`MemoryRun` (in memory),
with the same read protocol (:class:`RunRecord`), and both fed by the time loop through
their :meth:`~RunRecord.tracker`.

A :class:`RunFolder` is created (:meth:`RunFolder.create`: made or cleared, locked, its
status ``starting``), appended to (a frame, the index and a diagnostics row per saved
state), reopened for a resume (:meth:`RunFolder.reopen`: the index and the table rebuilt
from what is on disk) and read (:meth:`RunFolder.open`). The readers (analysis, plots,
rendering) take any :class:`RunRecord`.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from ..controller import TimeTracker
from ..state import State, on_grid
from .folder import (
    prepare_folder,
    read_status,
    refuse_wrong_kind,
    remove_scratch,
    run_files_are_real,
)
from .formats import FORMATS, OWN_NAMES, Entries, Frame, FrameFormat, format_of, point_fields
from .names import CASE, FRAMES, LIMITS, LOCK, MESH, STATUS, RunFolderError, checked_path
from .safe import RunLock, check_run_file
from .table import append_row, read_diagnostics, read_rows, write_rows

#: What a saved state's diagnostics row is made from (fem_granular.simulation).
RowOf = Callable[[State], dict]


class RunRecord:
    """The read protocol of a run, on disk or in memory: ``times``, ``len``,
    ``frame(k)``, ``frames()``, ``last_frame()``, ``diagnostics()``, ``case()``,
    ``label(k)`` and ``path`` (None in memory); and ``append(state, row)``, which the
    time loop calls through :meth:`tracker`."""

    path: Path | None
    times: tuple[float, ...]

    def __len__(self) -> int:
        return len(self.times)

    def frame(self, k: int) -> Frame:
        """Frame ``k`` (0 <= k < len)."""
        raise NotImplementedError

    def append(self, state: State, row: dict) -> None:
        """Record a saved state and its diagnostics row."""
        raise NotImplementedError

    def frames(self) -> Iterator[Frame]:
        """Every frame, in time order."""
        return (self.frame(k) for k in range(len(self)))

    def last_frame(self) -> Frame:
        """The newest frame.

        Raises
        ------
        RunFolderError
            The run has no frame.
        """
        if not len(self):
            raise RunFolderError(f"{self.label(-1)}: the run has no frame yet.")
        return self.frame(len(self) - 1)

    def label(self, k: int) -> str:
        """How frame ``k`` is named in messages."""
        raise NotImplementedError

    def tracker(self, every: float, row_of: RowOf, *, last_step: int = -1) -> TimeTracker:
        """The tracker that appends each state at a multiple of ``every`` (and the last),
        with its diagnostics row ``row_of(state)``, to this run."""
        return TimeTracker(every, lambda s: self.append(s, row_of(s)), last_step=last_step)


class RunFolder(RunRecord):
    """The frames and files of one run folder, to read and (created or reopened) to write.

    Attributes
    ----------
    path
        The run folder.
    format
        Its :class:`~fem_granular.runfolder.formats.FrameFormat`.
    entries
        ``(t, name)`` of each frame its index lists, ``name`` relative to ``path``.
    lock
        The :class:`~fem_granular.runfolder.safe.RunLock` held while writing, else None.
    """

    def __init__(self, path: Path, fmt: FrameFormat, entries: Entries,
                 lock: RunLock | None = None) -> None:
        self.path, self.format, self.entries, self.lock = Path(path), fmt, list(entries), lock
        self._mesh: tuple[np.ndarray, np.ndarray] | None = None
        #: The temporaries of a killed writer that :meth:`locked` removed.
        self.removed: list[Path] = []

    # ------------------------------------------------------------------------ reading

    @property
    def times(self) -> tuple[float, ...]:
        """Simulated time of each frame."""
        return tuple(t for t, _ in self.entries)

    @property
    def files(self) -> tuple[Path, ...]:
        """The file of each frame."""
        return tuple(self.path / name for _, name in self.entries)

    def frame(self, k: int) -> Frame:
        """Frame ``k`` (its mesh and fields), read by the folder's format (a VTU with
        meshio, an XDMF run's with h5py and this folder's ``mesh.h5``); never through a
        symlink."""
        return self.format.read_frame(self.path / self.entries[k][1], self.entries[k][0],
                                      self.path, follow=False)

    def case(self):
        """The case as run (``case.toml``)."""
        from ..case import load_case  # the parser pulls in gmsh; only load it when asked

        check_run_file(self.path / CASE, "case file", LIMITS[CASE])
        return load_case(self.path / CASE)

    def diagnostics(self) -> dict[str, np.ndarray]:
        """The diagnostics table (:func:`~fem_granular.runfolder.table.read_diagnostics`)."""
        return read_diagnostics(self.path)

    def status(self) -> dict:
        """The content of ``status.json``."""
        return read_status(self.path)

    def label(self, k: int) -> str:
        """How frame ``k`` is named in messages: its file."""
        return self.files[k].name if self.entries else str(self.path)

    @classmethod
    def open(cls, folder: str | Path) -> RunFolder:
        """Open the frame series of a run folder written by ``fem-granular run``.

        Raises
        ------
        RunFolderError
            The folder does not exist, is a file, has no usable ``status.json`` or index
            (``run.pvd``, ``run.xdmf``), the index lists no frames, a missing file or one
            that is not a frame of the folder, or ``frames`` is a symlink.
        """
        folder = checked_path(folder, "run folder")
        hint = "give a folder written by `fem-granular run`, such as runs/oscillon_disk"
        if not folder.exists():
            raise RunFolderError(f"{folder}: no such run folder; {hint}.")
        if not folder.is_dir():
            raise RunFolderError(f"{folder}: is a file, not a run folder; {hint}.")
        if "status" not in read_status(folder):    # a status.json that is unusable says why
            raise RunFolderError(f"{folder}: not a fem-granular run folder (it has no "
                                 f"{STATUS}); {hint}.")
        fmt = format_of(folder)
        entries = fmt.read_index(folder)
        index = folder / fmt.index
        refuse_wrong_kind(folder / FRAMES, True)     # a frames/ link would read another folder
        if not entries:
            raise RunFolderError(f"{index}: lists no frames.")
        for _, name in entries:
            if not os.path.lexists(folder / name):
                raise RunFolderError(f"{index}: lists the frame {name}, which is missing.")
        return cls(folder, fmt, entries)

    # ------------------------------------------------------------------------ writing

    @classmethod
    def create(cls, folder: str | Path, overwrite: bool = False) -> RunFolder:
        """A new run folder, made (or, with ``overwrite``, cleared of what a run wrote)
        and locked, its status ``starting``
        (:func:`~fem_granular.runfolder.folder.prepare_folder`). Call :meth:`start` before
        the first :meth:`append`, or :meth:`unmake` to leave no trace."""
        path, lock = prepare_folder(folder, overwrite)
        return cls(path, FORMATS["vtu"], [], lock)

    @classmethod
    def locked(cls, folder: str | Path) -> RunFolder:
        """An existing run folder that can be resumed, locked, its links and files of the
        wrong kind refused and a killed writer's temporaries removed (logged by the
        caller: :attr:`removed`).

        Raises
        ------
        RunFolderError
            Not a run folder with ``status.json``, ``case.toml`` and ``mesh.msh``, one with
            a planted link, or one that another process is writing.
        """
        folder = checked_path(folder, "run folder")
        # read_status says why a status.json that is there is unusable (a link, a FIFO, ...)
        if not folder.is_dir() or "status" not in read_status(folder) or not all(
                os.path.lexists(folder / name) for name in (CASE, MESH)):
            raise RunFolderError(f"{folder}: not a fem-granular run folder that can be "
                                 "resumed (it needs status.json, case.toml and mesh.msh); "
                                 "give the folder a run wrote")
        run_files_are_real(folder)
        out = cls(folder, format_of(folder), [], RunLock(folder))
        try:
            out.removed = remove_scratch(folder)   # we hold the lock: no writer's own
        except BaseException:
            out.release()
            raise
        return out

    def start(self, fmt: str, points: np.ndarray, triangles: np.ndarray) -> None:
        """Write frames of the format ``fmt`` (``[output] format``) on this mesh from now
        on; the format writes what its frames share (``mesh.h5``) if it is not there."""
        self.format, self._mesh = FORMATS[fmt], (np.asarray(points), np.asarray(triangles))
        self.format.write_mesh(self.path, *self._mesh)

    def append(self, state: State, row: dict) -> None:
        """Write a state's frame, add it to the index and append ``row`` to the table."""
        name = self._write_fields(len(self.entries), state)
        self.entries.append((state.t, name))
        self._write_index()
        append_row(self.path, row)

    def _write_fields(self, k: int, state: State) -> str:
        name = self.format.frame_name(k)
        self.format.write_frame(self.path, name, state.t, *self._mesh,
                                point_fields(state.U, state.rho))
        return name

    def _write_index(self) -> None:
        points, triangles = self._mesh
        self.format.write_index(self.path, self.entries, len(points), len(triangles))

    def reopen(self, state: State, n_frames: int, every: float,
               own_row: Callable[[float], dict]) -> list[dict]:
        """Rebuild the index and the table of a resumed run from disk; return the rows.

        Frame ``k`` is ``frames/frame_k`` and row ``k`` of the table. The checkpoint
        (``state``) counts ``n_frames``; later frames and rows (written after it) and a cut
        last row go. If the last counted frame is the checkpoint's own state (a frame on
        the save grid of ``every`` at the checkpoint's time, or a stop frame), a missing
        file or row of it is written again from the state (``own_row(wall_time)``); any
        other missing frame cannot be rebuilt and is refused. A last frame off the save
        grid (a stop frame) is dropped, since the resumed run goes on from that very
        state, which makes the series the same as an uninterrupted one. Call
        :meth:`start` first.

        Raises
        ------
        RunFolderError
            A frame or row before the checkpoint's own is missing or damaged.
        """
        rows = read_rows(self.path, strict=False)[:n_frames]
        last = n_frames - 1
        own = (last == round(state.t / every)) if on_grid(state.t, every) else (
            last == math.floor(state.t / every) + 1)
        missing = [k for k in range(n_frames)
                   if not self.format.looks_whole(self.path / self.format.frame_name(k))]
        lost = [k for k in missing if not (own and k == last)]
        if lost or len(rows) < n_frames - (1 if own else 0):
            names = ", ".join(self.format.frame_name(k) for k in lost[:5])
            what = (f"{names}{' ...' if len(lost) > 5 else ''}"
                    if lost else f"rows {len(rows)}..{n_frames - 1} of diagnostics.csv")
            verb = "is" if len(lost) == 1 else "are"
            raise RunFolderError(
                f"{self.path}: cannot resume: {what} {verb} missing or damaged, and the "
                f"checkpoint (t = {state.t:g}) holds only its own state, not those. Restore "
                "them from a copy, or start the run again.")
        if own and (last in missing or len(rows) < n_frames):
            rows = rows[:last] + [own_row(rows[last - 1]["wall_time"] if last else 0.0)]
            if last in missing:
                self._write_fields(last, state)
        self.entries = [(r["t"], self.format.frame_name(k)) for k, r in enumerate(rows)]
        if rows and not on_grid(rows[-1]["t"], every):
            rows.pop()
            self.entries.pop()
        self._remove_later_frames(len(rows))
        self._write_index()
        write_rows(self.path, rows)
        return rows

    def _remove_later_frames(self, n: int) -> None:
        """Remove the run's frames numbered ``n`` and above: written after the checkpoint,
        they are written again."""
        for stale in (self.path / FRAMES).iterdir():
            if OWN_NAMES[FRAMES].fullmatch(stale.name) and int(stale.stem[6:]) >= n:
                stale.unlink()

    def unmake(self) -> None:
        """Undo :meth:`create` on a folder that holds nothing else yet."""
        self.release()
        for name in (STATUS, LOCK):
            with contextlib.suppress(FileNotFoundError):
                (self.path / name).unlink()
        with contextlib.suppress(OSError):
            self.path.rmdir()          # only if nothing else is there

    def release(self) -> None:
        """Give the folder's lock up (if held)."""
        if self.lock is not None:
            self.lock.release()


class MemoryRun(RunRecord):
    """A run kept in memory (``fem_granular.run(..., write=False)``, or ``keep_frames``):
    the same read protocol as :class:`RunFolder`, so that the render, plot and analysis
    functions take it as well as a folder. Its :meth:`append` keeps the row (and, with
    ``keep``, the frame) and passes the state on to ``folder`` if given.

    Attributes
    ----------
    kept
        The frames kept, in time order.
    rows
        The diagnostics row of every saved state.
    run_case
        The case they were computed from.
    path
        None: nothing was written (pictures need an explicit output path).
    """

    path = None

    def __init__(self, run_case, points: np.ndarray | None = None,
                 triangles: np.ndarray | None = None, *, rows: list[dict] | None = None,
                 keep: bool = True, folder: RunFolder | None = None,
                 frames: tuple[Frame, ...] | list[Frame] = ()) -> None:
        self.run_case, self.points, self.triangles = run_case, points, triangles
        self.rows = [] if rows is None else rows
        self.keep, self.folder, self.kept = keep, folder, list(frames)

    @property
    def times(self) -> tuple[float, ...]:
        """Simulated time of each frame kept."""
        return tuple(f.t for f in self.kept)

    def frame(self, k: int) -> Frame:
        """Frame ``k``."""
        return self.kept[k]

    def case(self):
        """The case of the run."""
        return self.run_case

    def diagnostics(self) -> dict[str, np.ndarray]:
        """Column name -> array over the saved states (as a run folder's table)."""
        return {k: np.array([r[k] for r in self.rows]) for k in (self.rows[0] if self.rows
                                                                 else ())}

    def label(self, k: int) -> str:
        """How frame ``k`` is named in messages."""
        return f"frame {k} (in memory)"

    def append(self, state: State, row: dict) -> None:
        """Record a saved state: on disk first (if writing), then its row and frame."""
        if self.folder is not None:
            self.folder.append(state, row)
        if self.keep:
            self.kept.append(Frame(state.t, self.points, self.triangles,
                                   point_fields(state.U, state.rho)))
        self.rows.append(row)


def open_run(folder: str | Path) -> RunFolder:
    """Open the frame series of a run folder written by ``fem-granular run``
    (:meth:`RunFolder.open`)."""
    return RunFolder.open(folder)
