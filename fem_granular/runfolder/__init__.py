"""The run folder: its one writer and its one reader.

A run folder holds::

    status.json        starting / running / completed / interrupted / terminated / blew-up /
                       io-error, with t, step and a message; written first, so every folder a
                       run made can be told from any other (is_run_folder)
    .lock              the exclusive lock of the process writing the folder (its pid and host)
    provenance.json    which code made the run and each resume (fem_granular.provenance)
    run.log            the log of every session (INFO and above), UTC times
    case.toml          the case as run (every default filled in)
    mesh.msh           the mesh in the node order of the frames (Gmsh 2.2, "wall" lines tagged)
    frames/frame_NNNNNN.vtu   one VTU file per saved frame: FIELDS as point data, the time as
                       field data ``TimeValue`` (another ``[output] format``: its own frames)
    run.pvd            the time series index that ParaView and pyvista open (run.xdmf, ...)
    diagnostics.csv    one row per saved frame (CSV_COLUMNS)
    checkpoints/       the last two checkpoints (fem_granular.checkpoint)

The package, by role (each module imports only those above it):

* :mod:`~.names`: the file names, the size limits, the error types;
* :mod:`~.safe`: the atomic writes (``write_file``, ``write_with``), the in-place writes
  (``append_line``, ``open_own_file``), the checked reads and the lock (``RunLock``),
  which everything that writes uses;
* :mod:`~.formats`: the frame formats (``FrameFormat``, the registry ``FORMATS``: VTU and
  XDMF; a new format is one class);
* :mod:`~.table`: the diagnostics table;
* :mod:`~.folder`: making, clearing and checking a folder; status, provenance, log, mesh;
* :mod:`~.run`: one run as one object, ``RunFolder`` (create, append, reopen for a resume,
  read) and ``MemoryRun``, the same read protocol in memory (``RunRecord``);
* :mod:`~.view`: the notebook's run object (``fg.open_run``, ``RunView``, and the read
  API a ``fg.run`` result shares, ``RunReading``) and ``as_record``, how plots take any
  run;
* :mod:`~.selection`: the grammar of ``--frames``.

Importing any of its modules runs this file, which loads only the file primitives
(names, safe, formats, selection: what the case parser and the mesh cache use) and gives
the rest (folder, table, run, view) on first use (:mod:`fem_granular.lazy`): the case
parser reads the formats' registry, and ``RunFolder.case()`` reads ``case.toml`` with the
case parser, so loading the reader here would make a cycle.

Every file of a run folder is read as untrusted (:mod:`fem_granular.safe_read`): never
through a symlink, only a regular file (not a FIFO or a device), at most its size in
:data:`LIMITS` (or its format's); a frame or ``mesh.h5`` is checked so before meshio or
h5py opens it, and an index may name only the run's own frames (``frames/frame_NNNNNN``)
and mesh.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..lazy import lazy_names
from .formats import (
    FORMATS,
    MESH_H5,
    OWN_NAMES,
    PVD,
    XDMF,
    Frame,
    FrameFormat,
    format_of,
    frame_format,
    frame_name,
    point_fields,
    read_frame_file,
    register,
)
from .names import (
    ANALYSIS_FILES,
    CASE,
    CHECKPOINTS,
    CSV,
    FIELDS,
    FRAMES,
    IMAGE_NAMES,
    IMAGES,
    LIMITS,
    LOCK,
    LOG,
    MAX_FRAMES,
    MESH,
    PROVENANCE,
    STATUS,
    STUDY_FILES,
    FrameSelectionError,
    RunFolderError,
    checked_path,
)
from .safe import (
    RunLock,
    append_line,
    check_run_file,
    is_regular_file,
    is_scratch,
    open_own_file,
    read_run_file,
    write_file,
    write_with,
)
from .selection import select_frames

if TYPE_CHECKING:
    from .folder import (
        check_disk_space,
        clear_run_folder,
        is_run_folder,
        open_log,
        prepare_folder,
        read_provenance,
        read_status,
        remove_scratch,
        run_files,
        run_files_are_real,
        write_mesh,
        write_provenance,
        write_status,
    )
    from .run import MemoryRun, RunFolder, RunRecord, open_run
    from .table import CSV_COLUMNS, read_diagnostics, read_rows

#: The storage layer's names -> their modules, imported on first use (see above).
_HOMES = {
    "check_disk_space": "folder", "clear_run_folder": "folder", "is_run_folder": "folder",
    "open_log": "folder", "prepare_folder": "folder", "read_provenance": "folder",
    "read_status": "folder", "remove_scratch": "folder", "run_files": "folder",
    "run_files_are_real": "folder", "write_mesh": "folder", "write_provenance": "folder",
    "write_status": "folder", "MemoryRun": "run", "RunFolder": "run", "RunRecord": "run",
    "open_run": "run", "CSV_COLUMNS": "table", "read_diagnostics": "table",
    "read_rows": "table", "folder": "folder", "table": "table", "run": "run",
    "view": "view",
}


def read_pvd(folder) -> list[tuple[float, str]]:
    """The (time, file) entries of ``run.pvd`` (a VTU run's index)."""
    return FORMATS["vtu"].read_index(folder)


def read_index(folder) -> list[tuple[float, str]]:
    """The (time, file) of each frame, from the index of the folder's format."""
    return format_of(folder).read_index(folder)


__all__ = [
    "ANALYSIS_FILES", "CASE", "CHECKPOINTS", "CSV", "CSV_COLUMNS", "FIELDS", "FORMATS",
    "FRAMES", "Frame", "FrameFormat", "FrameSelectionError", "IMAGES", "IMAGE_NAMES",
    "LIMITS", "LOCK", "LOG", "MAX_FRAMES", "MESH", "MESH_H5", "MemoryRun", "OWN_NAMES",
    "PROVENANCE", "PVD", "RunFolder", "RunFolderError", "RunLock", "RunRecord", "STATUS",
    "STUDY_FILES", "XDMF", "append_line", "check_disk_space", "check_run_file",
    "checked_path", "clear_run_folder", "format_of", "frame_format", "frame_name",
    "is_regular_file", "is_run_folder", "is_scratch", "open_log", "open_own_file",
    "open_run", "point_fields", "prepare_folder", "read_diagnostics", "read_frame_file",
    "read_index", "read_provenance", "read_pvd", "read_rows", "read_run_file",
    "read_status", "register", "remove_scratch", "run_files", "run_files_are_real",
    "select_frames", "write_file", "write_mesh", "write_provenance", "write_status",
    "write_with",
]


__getattr__, __dir__ = lazy_names(__name__, _HOMES, __all__)
