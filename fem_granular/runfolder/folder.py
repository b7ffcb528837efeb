"""Making, clearing and checking a run folder, and its small files: the status, the
provenance, the log and the mesh.

A run folder gets ``status.json`` first (:func:`prepare_folder`), so every folder a run
made can be told from any other (:func:`is_run_folder`); ``--overwrite`` removes only
what the tool wrote (:func:`clear_run_folder`); before a run writes into an existing
folder, :func:`run_files_are_real` refuses links and files of the wrong kind.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import shutil
import stat
import time
from pathlib import Path

import meshio
import numpy as np

from .formats import FORMATS, OWN_NAMES
from .names import (
    ANALYSIS_FILES,
    CHECKPOINTS,
    CORE_FILES,
    FRAMES,
    IMAGE_NAMES,
    IMAGES,
    LOCK,
    LOG,
    MESH,
    PROVENANCE,
    STATUS,
    RunFolderError,
    checked_path,
)
from .safe import (
    RunLock,
    is_regular_file,
    is_scratch,
    open_dir,
    open_own_file,
    read_run_file,
    write_file,
    write_with,
)


def run_files() -> tuple[str, ...]:
    """The files a run writes at the top of its folder, in any registered format; with
    FRAMES and CHECKPOINTS the only things ``--overwrite`` removes."""
    return CORE_FILES + tuple(name for f in FORMATS.values() for name in (f.index, *f.files))


def is_run_folder(folder: str | Path) -> bool:
    """Whether ``folder`` is a folder that a run made: a real folder holding a
    ``status.json`` that reads as a run status."""
    try:
        return "status" in read_status(folder)
    except RunFolderError:
        return False


def remove_scratch(folder: Path) -> list[Path]:
    """Remove the temporaries a killed writer left in a run folder (call it holding the
    folder's lock: then no other writer's temporaries can be there). Returns them."""
    gone = []
    for d in (Path(folder), Path(folder) / FRAMES, Path(folder) / CHECKPOINTS):
        if d.is_dir() and not d.is_symlink():
            for p in d.iterdir():
                if is_scratch(p):
                    if p.is_dir():
                        shutil.rmtree(p)
                    else:
                        p.unlink()
                    gone.append(p)
    return gone


def _own_entries(folder: Path, extra: tuple[str, ...]) -> tuple[list[Path], list[Path]]:
    """(what a run, a study (``extra``) or the readers wrote into ``folder``, what else is
    there): the run files, the writer's temporaries (exactly :func:`is_scratch`), FRAMES
    and CHECKPOINTS holding only files of OWN_NAMES, the readers' ANALYSIS_FILES and the
    IMAGES folder of IMAGE_NAMES (regular files only). Folders come after their entries."""
    allowed = {*run_files(), *extra}
    found, foreign = [], []
    for entry in sorted(folder.iterdir()):
        name = entry.name
        is_dir = entry.is_dir() and not entry.is_symlink()
        if name == LOCK and not is_dir:
            continue                # held by whoever clears: removing it would free it
        if (name in allowed and not is_dir) or is_scratch(entry) or (
                name in ANALYSIS_FILES and is_regular_file(entry)):
            found.append(entry)
        elif name in (FRAMES, CHECKPOINTS, IMAGES) and is_dir:
            own = OWN_NAMES.get(name, IMAGE_NAMES)
            for sub in sorted(entry.iterdir()):
                mine = is_scratch(sub) or (own.fullmatch(sub.name) and is_regular_file(sub))
                (found if mine else foreign).append(sub)
            found.append(entry)
        else:
            foreign.append(entry)
    return found, foreign


def _removable(folder: Path, extra: tuple[str, ...]) -> list[Path]:
    """The entries of a run folder that the tool wrote (:func:`_own_entries`), or a
    RunFolderError naming what else is there."""
    found, foreign = _own_entries(folder, extra)
    if foreign:
        shown = ", ".join(str(p.relative_to(folder)) for p in foreign[:5])
        more = f" and {len(foreign) - 5} more" if len(foreign) > 5 else ""
        raise RunFolderError(
            f"{folder}: refusing to overwrite: besides the tool's own files it holds {shown}"
            f"{more}, which it did not write. Nothing was removed. Move them away, or "
            "choose another run folder.")
    return found


def _protected(folder: Path) -> str | None:
    here = folder.resolve()
    if here == Path(here.anchor):
        return "the root of the file system"
    if here == Path.home().resolve():
        return "your home folder"
    if here in Path.cwd().resolve().parents:
        return "a folder above the current one"
    return None


def _clearable(folder: Path, extra: tuple[str, ...]) -> list[Path]:
    """What :func:`clear_run_folder` would remove, or the RunFolderError it raises."""
    why = _protected(folder)
    if why is not None:
        raise RunFolderError(f"{folder}: refusing to overwrite {why}. Nothing was removed; "
                             "choose a run folder of its own.")
    if not is_run_folder(folder):
        raise RunFolderError(
            f"{folder}: refusing to overwrite a folder that is not a fem-granular run folder "
            f"(it has no readable {STATUS}). Nothing was removed; choose another folder.")
    return _removable(folder, extra)


def clear_run_folder(folder: Path, extra: tuple[str, ...] = ()) -> None:
    """Remove what the tool wrote into ``folder`` (a run, ``analyze``, ``render``: see
    :func:`_own_entries`), and nothing else.

    Refuses (:class:`RunFolderError`, nothing removed) a folder that :func:`is_run_folder`
    does not recognise, one that holds anything the tool did not write (``extra`` names
    further files that may go), the home folder, the root, and folders above the current one.
    """
    for path in _clearable(folder, extra):
        if path.parent == folder and path.name in (FRAMES, CHECKPOINTS, IMAGES):
            continue                          # emptied entry by entry, removed below
        if is_scratch(path) and path.is_dir():
            shutil.rmtree(path)               # a killed writer's private folder (no link)
        else:
            path.unlink()                     # a file, or a link (never followed)
    for sub in (FRAMES, CHECKPOINTS, IMAGES):
        with contextlib.suppress(FileNotFoundError):
            (folder / sub).rmdir()


def prepare_folder(folder: str | Path, overwrite: bool = False) -> tuple[Path, RunLock]:
    """Create (or, with ``overwrite``, clear) a run folder and lock it.

    An existing non-empty folder is an error unless ``overwrite``, and then only what a run
    wrote is removed (:func:`clear_run_folder`). The folder gets ``status.json`` at once
    (``"starting"``), so that it is recognised as a run folder from then on.

    Returns
    -------
    (folder, lock)
        The folder and the :class:`RunLock` held on it.
    """
    folder = checked_path(folder, "output folder")
    if folder.is_symlink() and not folder.is_dir() or folder.exists() and not folder.is_dir():
        raise RunFolderError(f"{folder}: the output path exists and is not a folder; "
                             "choose another [output] folder (or -o)")
    if folder.is_dir() and any(p.name != LOCK for p in folder.iterdir()):
        if not overwrite:
            raise RunFolderError(
                f"{folder}: the output folder exists and holds earlier results; pass "
                "--overwrite (overwrite=True) to replace them, or set [output] folder to a "
                "new path")
        _clearable(folder, ())      # refuse before the lock file is made: leave no trace
    try:
        folder.mkdir(parents=True, exist_ok=True)
        lock = RunLock(folder)
    except OSError as err:
        raise RunFolderError(
            f"{folder}: cannot create or write the output folder ({err.strerror})") from err
    try:
        if any(p.name != LOCK for p in folder.iterdir()):
            clear_run_folder(folder)
        write_status(folder, status="starting")
    except BaseException:
        lock.release()
        raise
    return folder, lock


def check_disk_space(folder: Path, n_frames: int, n_nodes: int, n_triangles: int,
                     history_levels: int = 1) -> None:
    """Refuse to start when the frames and checkpoints would not fit on the disk.

    The estimate is uncompressed (frames are zlib-compressed, so it errs on the safe
    side): per frame 3 coordinates and 4 fields of 8 bytes per node and 3 int64 indices
    plus an offset and a type per triangle; per checkpoint the state (3 doubles per node)
    and each of the scheme's ``history_levels`` (fields and explicit terms, 6 per node).
    """
    frame = 8 * 7 * n_nodes + 33 * n_triangles
    checkpoint = 8 * (3 + 6 * history_levels) * n_nodes
    need = n_frames * frame + 2 * checkpoint + (1 << 20)
    free = shutil.disk_usage(folder).free
    if need > free:
        raise RunFolderError(
            f"{folder}: not enough disk space: the run writes about {need / 1e6:.1f} MB "
            f"({n_frames} frames of {frame / 1e6:.2f} MB) and {free / 1e6:.1f} MB are free. "
            "Free space, choose another [output] folder, or save fewer frames "
            "([output] save_every)."
        )


# -------------------------------------------------------------------------------- status


def write_status(folder: str | Path, **fields: object) -> None:
    """Record the run's status (running, completed, ...) in ``status.json``, atomically."""
    write_file(folder, STATUS, json.dumps(fields, indent=1) + "\n")


def read_status(folder: str | Path) -> dict:
    """The content of ``status.json``: ``{}`` if there is none.

    Raises
    ------
    RunFolderError
        ``folder`` is not a folder, or its ``status.json`` is unreadable or not a JSON
        object with a string ``status``.
    """
    folder = checked_path(folder, "run folder")
    if not folder.is_dir():
        raise RunFolderError(f"{folder}: no such run folder")
    path = folder / STATUS
    if not os.path.lexists(path):
        return {}
    try:
        data = json.loads(read_run_file(folder, STATUS, "run status"))
    except ValueError as err:
        raise RunFolderError(f"{path}: unreadable run status ({err}).") from err
    if not isinstance(data, dict) or not isinstance(data.get("status"), str):
        raise RunFolderError(f"{path}: not a run status (a JSON object with a 'status').")
    return data


def read_provenance(folder: str | Path) -> list[dict]:
    """The sessions recorded in ``provenance.json`` (``[]`` if it is missing or unreadable:
    provenance informs, it never stops a resume)."""
    try:
        data = json.loads(read_run_file(folder, PROVENANCE, "provenance"))
        sessions = data["sessions"]
        return [s for s in sessions if isinstance(s, dict)] if isinstance(sessions, list) else []
    except (RunFolderError, ValueError, TypeError, KeyError):
        return []


def write_provenance(folder: str | Path, sessions: list[dict]) -> None:
    """Write ``provenance.json`` (atomically)."""
    write_file(folder, PROVENANCE, json.dumps({"sessions": sessions}, indent=1) + "\n")


class _RunLog(logging.StreamHandler):
    """The ``run.log`` handler: a line that cannot be written (a full disk) is dropped
    rather than printed as a traceback; ``status.json`` is the record that counts."""

    def handleError(self, record: logging.LogRecord) -> None:  # noqa: N802 (logging's name)
        pass


def open_log(folder: str | Path) -> logging.Handler:
    """A logging handler appending to ``folder/run.log`` (no symlink followed), INFO and
    above, one line per record with its UTC time and level."""
    fd = open_dir(Path(folder), (), create=False)
    try:
        out = open_own_file(Path(folder), fd, LOG, os.O_WRONLY | os.O_APPEND, "log")
    finally:
        os.close(fd)
    handler = _RunLog(os.fdopen(out, "a", encoding="utf-8"))
    fmt = logging.Formatter("%(asctime)s %(levelname)s %(message)s", "%Y-%m-%dT%H:%M:%SZ")
    fmt.converter = time.gmtime
    handler.setFormatter(fmt)
    handler.setLevel(logging.INFO)
    return handler


# ----------------------------------------------------------------------- mesh and checks


def write_mesh(folder: Path, mesh) -> None:
    """Write ``mesh.msh`` (the solver's node order) as Gmsh 2.2 with tagged walls."""
    pts = np.column_stack([mesh.points, np.zeros(len(mesh.points))])
    cells = [("triangle", mesh.triangles), ("line", mesh.boundary_edges)]
    # physical tag 1 = "domain", 2 = "wall"; one geometrical entity each
    physical = [np.full(len(c), tag, dtype=np.int32)
                for (_, c), tag in zip(cells, (1, 2), strict=True)]
    data = {"gmsh:physical": physical, "gmsh:geometrical": physical}
    m = meshio.Mesh(pts, cells, cell_data=data,
                    field_data={"domain": np.array([1, 2]), "wall": np.array([2, 1])})
    # binary: exact coordinates, so a resumed run rebuilds identical matrices
    write_with(folder, MESH, lambda p: meshio.write(p, m, file_format="gmsh22", binary=True))


def run_files_are_real(folder: Path) -> None:
    """Refuse a run folder in which a run's own file or folder is a symlink, or is of the
    wrong kind (a FIFO, a device or a folder where a file belongs, a file where a folder
    does), or where a file the run writes in place (the lock, the log) has other hard
    links. In FRAMES and CHECKPOINTS only the names a run gives (OWN_NAMES) are checked:
    anything else there is neither read nor written.

    Raises
    ------
    RunFolderError
        Naming the first such entry found.
    """
    folder = Path(folder)
    for name in (*run_files(), FRAMES, CHECKPOINTS):
        refuse_wrong_kind(folder / name, name in (FRAMES, CHECKPOINTS))
    for name in (LOCK, LOG):      # written in place (open_own_file): refuse before starting
        with contextlib.suppress(FileNotFoundError):
            if (links := (folder / name).lstat().st_nlink) != 1:
                raise RunFolderError(f"{folder / name}: has {links} hard links (it is also "
                                     "another file), and a run writes into it; remove it "
                                     "to use this run folder.")
    for sub in (FRAMES, CHECKPOINTS):
        d = folder / sub
        if d.is_dir():
            for p in d.iterdir():
                if OWN_NAMES[sub].fullmatch(p.name):
                    refuse_wrong_kind(p, False)


def refuse_wrong_kind(p: Path, folder: bool) -> None:
    """Refuse ``p`` if it is a symlink, or not a folder (``folder``) or not a regular file;
    a missing ``p`` passes (the run writes it)."""
    try:
        mode = p.lstat().st_mode
    except FileNotFoundError:
        return
    if stat.S_ISLNK(mode):
        raise RunFolderError(f"{p}: is a symlink; a run reads and writes only real files "
                             "inside its folder. Remove the link to use this run folder.")
    if not (stat.S_ISDIR(mode) if folder else stat.S_ISREG(mode)):
        kind = "a folder" if folder else "a regular file"
        raise RunFolderError(f"{p}: is not {kind}, which a run writes there; remove or "
                             "rename it to use this run folder.")

