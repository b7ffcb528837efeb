"""The run folder: its one writer and its one reader.

A run folder holds::

    status.json        starting / running / completed / interrupted / terminated / blew-up /
                       io-error, with t, step and a message; written first, so every folder a
                       run made can be told from any other (:func:`is_run_folder`)
    .lock              the exclusive lock of the process writing the folder (its pid and host)
    provenance.json    which code made the run and each resume (fem_granular.provenance)
    run.log            the log of every session (INFO and above), UTC times
    case.toml          the case as run (every default filled in)
    mesh.msh           the mesh in the node order of the frames (Gmsh 2.2, "wall" lines tagged)
    frames/frame_NNNNNN.vtu   one VTU file per saved frame: FIELDS as point data, the time as
                       field data ``TimeValue``
    run.pvd            the time series index that ParaView and pyvista open
    diagnostics.csv    one row per saved frame (CSV_COLUMNS)
    checkpoints/       the last two checkpoints (fem_granular.checkpoint)

Every file goes through :func:`write_file` (or :func:`write_with` for a library writer): a
new temporary name in the destination folder (``.fg-tmp-<12 hex>.<name>.tmp``, or the
private folder ``.fg-tmp-<12 hex>.<name>.d``: :func:`is_scratch` knows exactly these and
nothing else), created with ``O_EXCL | O_NOFOLLOW``, fsync'ed, renamed over the target
(a rename replaces a symlink or a hard link, never writes through it), and the folder
fsync'ed. No path component below the run folder may be a symlink. So a kill, a full
disk or a planted symlink leaves either the old file or the new one, and nothing is ever
written outside the run folder. The only append is the diagnostics row, one ``write`` of a
whole line; a partial last line (a full disk) is dropped when the run is resumed. The files
written in place (the lock, the log, that row) are opened by :func:`open_own_file`: only a
regular file with one link, so neither a FIFO nor a hard link to another file is written.

Every file of a run folder is read as untrusted (:mod:`fem_granular.safe_read`): never
through a symlink, only a regular file (not a FIFO or a device), at most its size in
:data:`LIMITS`; a frame or ``mesh.h5`` is checked so before meshio or h5py opens it, and an
index may name only the run's own frames (``frames/frame_NNNNNN``) and mesh.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import json
import logging
import os
import re
import secrets
import shutil
import socket
import stat
import threading
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePath
from xml.sax.saxutils import quoteattr

import meshio
import numpy as np

from .diagnostics import COLUMNS
from .errors import InputError
from .mesh_sizes import MAX_NODES
from .safe_read import UnsafeFileError, check_regular, read_regular, read_regular_text
from .validation import path_problem

STATUS, LOCK, CASE, MESH = "status.json", ".lock", "case.toml", "mesh.msh"
PVD, CSV, FRAMES, CHECKPOINTS = "run.pvd", "diagnostics.csv", "frames", "checkpoints"
PROVENANCE, LOG = "provenance.json", "run.log"
#: The XDMF layout: the mesh once, the fields of each frame in an HDF5 file, one index.
XDMF, MESH_H5 = "run.xdmf", "mesh.h5"
#: The point fields of every frame, in this order.
FIELDS = ("re_psi", "im_psi", "abs_psi", "rho")
#: The diagnostics of a state, then the step that led to it, the steps rejected so far by
#: the adaptive controller, and the wall time since the start of the run.
CSV_COLUMNS = (*COLUMNS, "dt", "rejected", "wall_time")
#: The files a run writes at the top of its folder; with FRAMES and CHECKPOINTS the only
#: things ``--overwrite`` removes.
RUN_FILES = (STATUS, LOCK, CASE, MESH, PVD, CSV, PROVENANCE, LOG, XDMF, MESH_H5)
#: Files a study adds to each of its run folders (fem_granular.parallel).
STUDY_FILES = ("result.json", "error.txt")
#: A frame's file in each output format (``[output] format``).
_FRAME = {"vtu": "frame_{:06d}.vtu", "xdmf": "frame_{:06d}.h5"}
_INT_COLUMNS = ("step", "rejected")
#: The names a run gives the files of FRAMES and CHECKPOINTS (fem_granular.checkpoint).
OWN_NAMES = {FRAMES: re.compile(r"frame_\d{6}\.(?:vtu|h5)"),
             CHECKPOINTS: re.compile(r"ckpt_(\d{9})\.npz")}
#: What the readers write into a run folder by default: ``analyze`` its ANALYSIS_FILES
#: (fem_granular.analysis.write_analysis), ``render``, ``movie``, ``montage`` and ``plot``
#: the IMAGES folder, with IMAGE_NAMES only (fem_granular.render, fem_granular.plots; a
#: movie is written as a hidden ``.FIELD.partial.mp4`` first). ``--overwrite`` removes them
#: as the tool's own, but only as regular files, in a real folder.
ANALYSIS_FILES, IMAGES = ("analysis.json", "analysis.csv"), "images"
_ANY_FIELD = "(?:" + "|".join(FIELDS) + ")"
IMAGE_NAMES = re.compile(rf"{_ANY_FIELD}_\d{{6}}\.png|{_ANY_FIELD}\.mp4|"
                         rf"\.{_ANY_FIELD}\.partial\.mp4|montage_{_ANY_FIELD}\.png|"
                         r"diagnostics\.png")
#: The most frames the readers take from one run folder. The index is rewritten whole at
#: every frame, so a run of more frames spends its time rewriting it; the caps of the files
#: that grow by a line per frame follow from this.
MAX_FRAMES = 100_000
#: The largest size read of each run file, checked before reading it (fem_granular.safe_read),
#: so that a damaged or planted file cannot take all memory.
LIMITS = {
    STATUS: 1 << 20,              # a status, t, step and one message: below a kilobyte
    PROVENANCE: 8 << 20,          # about 1 kB per session: thousands of resumes
    CASE: 1 << 20,                # a case with every default filled in: about 0.5 kB
    CSV: MAX_FRAMES * 512,        # a row of 12 numbers of at most 25 characters per frame
    PVD: MAX_FRAMES * 256,        # one DataSet line (about 100 bytes) per frame
    XDMF: MAX_FRAMES * 4096,      # one Grid (about 1.1 kB) per frame
    MESH_H5: 100 * MAX_NODES,     # 16 bytes of coordinates and 48 of triangles per node
    # a VTU frame: 3 coordinates and 4 fields of 8 bytes and 2 triangles (24 bytes of
    # indices, an offset, a type) per node, base64 adds a third: about 200 bytes per node
    FRAMES: 400 * MAX_NODES,
}
#: The temporaries of write_file (kind "tmp", a file) and write_with (kind "d", a private
#: folder): a prefix no user chooses, 12 random hex digits, the target's name, the kind.
_SCRATCH_PREFIX = ".fg-tmp-"
_SCRATCH = re.compile(r"\.fg-tmp-[0-9a-f]{12}\.(.+)\.(tmp|d)", re.DOTALL)


class RunFolderError(InputError):
    """A path that is not a usable run folder: missing, not one, inconsistent, or locked."""


class FrameSelectionError(InputError):
    """A frame selection (``--frames``, ``--frame``) that names no frame of the run."""


def checked_path(path: str | Path, what: str) -> Path:
    """``path`` as a Path, or a :class:`RunFolderError` naming ``what`` (e.g. "run folder")
    when :func:`path_problem` finds it unusable."""
    problem = path_problem(str(path))
    if problem is not None:
        raise RunFolderError(f"{what} {str(path)!r}: not a usable path: {problem}.")
    return Path(path)


# ------------------------------------------------------------------------------- writing


def _open_dir(folder: Path, parts: tuple[str, ...], create: bool) -> int:
    """A file descriptor of ``folder/parts...``, refusing a symlink at every step below
    ``folder`` (the run folder itself may be reached through a link the user made)."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        for part in parts:
            if part in ("", ".", "..") or "/" in part:
                raise RunFolderError(f"{folder}: refusing the path component {part!r}")
            if create:
                with contextlib.suppress(FileExistsError):
                    os.mkdir(part, 0o755, dir_fd=fd)
            try:
                sub = os.open(part, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW, dir_fd=fd)
            except OSError as err:
                if err.errno in (errno.ELOOP, errno.ENOTDIR):
                    raise RunFolderError(
                        f"{folder / part}: is a symlink or not a folder; a run writes only "
                        "real files inside its own folder. Remove it, or use a new run "
                        "folder.") from err
                raise
            os.close(fd)
            fd = sub
    except BaseException:
        os.close(fd)
        raise
    return fd


def _split(rel: str | PurePath) -> tuple[tuple[str, ...], str]:
    parts = PurePath(rel).parts
    if not parts or PurePath(rel).is_absolute() or ".." in parts:
        raise ValueError(f"not a relative path inside a run folder: {rel!r}")
    return tuple(parts[:-1]), parts[-1]


def _commit(dir_fd: int, tmp: str, name: str) -> None:
    os.replace(tmp, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
    os.fsync(dir_fd)


def write_file(folder: str | Path, rel: str | PurePath, data: bytes | str) -> Path:
    """Write ``data`` to ``folder/rel`` atomically, inside the folder only.

    A fresh temporary name is created with ``O_CREAT | O_EXCL | O_NOFOLLOW`` beside the
    target, written, fsync'ed and renamed over it, then the folder is fsync'ed. Missing
    folders on the way are created; a symlink on the way is refused (:class:`RunFolderError`).

    Raises
    ------
    RunFolderError
        A path component below ``folder`` is a symlink or not a folder.
    OSError
        The write itself failed (full disk, file-size limit, read-only file system); the
        target is left as it was and the temporary file is removed.
    """
    folder = Path(folder)
    parts, name = _split(rel)
    payload = data.encode() if isinstance(data, str) else data
    fd = _open_dir(folder, parts, create=True)
    try:
        tmp, out = _new_scratch(fd, name, "tmp", lambda n: os.open(
            n, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644, dir_fd=fd))
        try:
            view = memoryview(payload)
            while view:
                view = view[os.write(out, view):]
            os.fsync(out)
        except BaseException:
            os.close(out)
            os.unlink(tmp, dir_fd=fd)
            raise
        os.close(out)
        try:
            _commit(fd, tmp, name)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp, dir_fd=fd)
            raise
    finally:
        os.close(fd)
    return folder / rel


def _new_scratch(dir_fd: int, name: str, kind: str, make: Callable[[str], object]):
    """``(scratch name, make(scratch name))`` for a fresh temporary of ``name`` in the
    folder ``dir_fd``; ``make`` creates it exclusively (``O_EXCL``, ``mkdir``), and a name
    that exists already (planted, or stale) is passed over for another."""
    while True:
        tmp = f"{_SCRATCH_PREFIX}{secrets.token_hex(6)}.{name}.{kind}"
        try:
            return tmp, make(tmp)
        except FileExistsError:
            continue


def is_scratch(path: Path) -> bool:
    """Whether ``path`` is a temporary that :func:`write_file` or :func:`write_with` made
    (left behind when the writer was killed mid-file): its exact name pattern, and a real
    file (``.tmp``) or folder (``.d``), never a link. Nothing else is ever removed as one."""
    match = _SCRATCH.fullmatch(path.name)
    if match is None:
        return False
    try:
        mode = path.lstat().st_mode
    except OSError:
        return False
    return stat.S_ISREG(mode) if match.group(2) == "tmp" else stat.S_ISDIR(mode)


def write_with(folder: str | Path, rel: str | PurePath, writer: Callable[[Path], None]) -> Path:
    """Like :func:`write_file`, for a library that writes only to a path of its own choosing
    (meshio): ``writer(path)`` writes into a new private folder (mode 0700) beside the
    target, and the result is renamed into place."""
    folder = Path(folder)
    parts, name = _split(rel)
    fd = _open_dir(folder, parts, create=True)
    try:
        private = Path(os.path.join(folder, *parts)) if parts else folder
        tmp, _ = _new_scratch(fd, name, "d", lambda n: os.mkdir(n, 0o700, dir_fd=fd))
        scratch = private / tmp
        try:
            writer(scratch / name)
            with open(scratch / name, "rb+") as fh:
                os.fsync(fh.fileno())
            _commit(fd, f"{scratch.name}/{name}", name)   # both relative to fd
        finally:
            shutil.rmtree(scratch, ignore_errors=True)
    finally:
        os.close(fd)
    return folder / rel


def append_line(folder: str | Path, rel: str, line: str) -> None:
    """Append one whole line to ``folder/rel`` in one ``write`` (no symlink followed)."""
    parts, name = _split(rel)
    fd = _open_dir(Path(folder), parts, create=False)
    try:
        out = open_own_file(Path(folder, *parts), fd, name, os.O_WRONLY | os.O_APPEND,
                            "table")
        try:
            view = memoryview(line.encode())
            while view:    # after a short write, the next one raises the reason (EFBIG, ...)
                n = os.write(out, view)
                if n == 0:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                view = view[n:]
        except OSError as err:
            err.filename = str(Path(folder) / rel)
            raise
        finally:
            os.close(out)
    finally:
        os.close(fd)


def open_own_file(folder: Path, dir_fd: int, name: str, flags: int, what: str) -> int:
    """A descriptor of the run file ``name`` (in the folder ``dir_fd``) opened, or created,
    to be written in place (the lock, the log, the appended CSV row): refused unless it is
    a regular file with one link, so that a planted symlink, hard link or FIFO is never
    written through, and a FIFO never blocks the open (``O_NONBLOCK``).

    Raises
    ------
    RunFolderError
        ``name`` is a symlink, not a regular file, or has other hard links.
    OSError
        The open itself failed (a read-only or full file system).
    """
    path = Path(folder) / name
    try:
        fd = os.open(name, flags | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC,
                     0o644, dir_fd=dir_fd)
    except OSError as err:
        if err.errno in (errno.ELOOP, errno.ENXIO):   # ENXIO: a FIFO with no reader
            kind = "a symlink" if err.errno == errno.ELOOP else "a FIFO (named pipe)"
            raise RunFolderError(f"{path}: the run's {what} is {kind}; a run writes only "
                                 "its own regular files. Remove it to use this run "
                                 "folder.") from err
        raise
    info = os.fstat(fd)
    problem = ("is not a regular file" if not stat.S_ISREG(info.st_mode) else
               f"has {info.st_nlink} hard links (it is also another file)"
               if info.st_nlink != 1 else None)
    if problem is not None:
        os.close(fd)
        raise RunFolderError(f"{path}: the run's {what} {problem}; a run writes into its "
                             "own files only. Remove it to use this run folder.")
    os.set_blocking(fd, True)
    return fd


# ------------------------------------------------------------------------------- locking


class RunLock:
    """An exclusive ``flock`` on ``folder/.lock`` held while a process writes the folder.

    The lock file records the holder's pid, host and start time, so that a second writer
    is refused with a message naming them. The kernel releases the lock when the process
    ends, however it ends, so a killed run leaves no stale lock. Like an ``RLock`` it may
    be taken again by the thread that holds it (a study's task holds its run folder while
    the run inside it takes the lock too); any other thread or process is refused.
    """

    #: (thread, device, inode) of each folder this process holds -> [descriptor, depth]
    _held: dict[tuple[int, int, int], list[int]] = {}

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        fd = _open_dir(self.folder, (), create=False)
        info = os.fstat(fd)
        self._key = (threading.get_ident(), info.st_dev, info.st_ino)
        if self._key in RunLock._held:
            os.close(fd)
            RunLock._held[self._key][1] += 1
            self._fd = RunLock._held[self._key][0]
            return
        try:
            self._fd = open_own_file(self.folder, fd, LOCK, os.O_RDWR, "lock file")
        except OSError as err:
            raise RunFolderError(
                f"{self.folder}: cannot take the run folder's lock ({self.folder / LOCK}: "
                f"{err.strerror}); a run writes into its folder, so it must be writable: "
                "make it so, or copy the folder somewhere writable and use the copy.") from err
        finally:
            os.close(fd)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(self._fd, 4096, 0).decode(errors="replace").strip()
            os.close(self._fd)
            raise RunFolderError(
                f"{self.folder}: another fem-granular process is writing this run folder "
                f"({holder or 'holder unknown'}); wait for it to finish, or stop it first."
            ) from None
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, (f"pid {os.getpid()} on host {socket.gethostname()} since "
                             f"{time.strftime('%Y-%m-%dT%H:%M:%SZ', time.gmtime())}\n").encode(),
                  0)
        RunLock._held[self._key] = [self._fd, 1]

    def release(self) -> None:
        """Give the lock up (also done when the process ends); a lock taken again by its
        thread is given up when the outermost holder releases it."""
        held = RunLock._held.get(self._key)
        if self._fd < 0 or held is None:
            return
        self._fd = -1
        held[1] -= 1
        if held[1] == 0:
            del RunLock._held[self._key]
            os.close(held[0])


# ------------------------------------------------------------------------ making a folder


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


def is_regular_file(p: Path) -> bool:
    """A regular file (``lstat``: never a link, never followed)."""
    try:
        return stat.S_ISREG(p.lstat().st_mode)
    except OSError:
        return False


def _own_entries(folder: Path, extra: tuple[str, ...]) -> tuple[list[Path], list[Path]]:
    """(what a run, a study (``extra``) or the readers wrote into ``folder``, what else is
    there): the run files, the writer's temporaries (exactly :func:`is_scratch`), FRAMES
    and CHECKPOINTS holding only files of OWN_NAMES, the readers' ANALYSIS_FILES and the
    IMAGES folder of IMAGE_NAMES (regular files only). Folders come after their entries."""
    allowed = {*RUN_FILES, *extra}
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


def read_run_file(folder: str | Path, name: str, what: str, text: bool = True) -> str | bytes:
    """The text (or with ``text=False`` the bytes) of the run file ``folder/name`` (a name
    of :data:`LIMITS`), read through :mod:`fem_granular.safe_read`: a regular file, never
    through a symlink, of at most its limit.

    Raises
    ------
    RunFolderError
        Naming the file and why it is not read (a link, a FIFO, a device, too large, not
        UTF-8, missing).
    """
    read = read_regular_text if text else read_regular
    try:
        return read(Path(folder) / name, what, LIMITS[name])
    except UnsafeFileError as err:
        raise RunFolderError(str(err)) from None


def check_run_file(path: Path, what: str, limit: int, follow: bool = False) -> None:
    """Refuse ``path`` (a run file read by a library by its name: meshio, h5py, the case
    parser) unless it is a regular file, not a symlink (unless ``follow``), of at most
    ``limit`` bytes.

    Raises
    ------
    RunFolderError
        As :func:`read_run_file`.
    """
    try:
        check_regular(path, what, limit, follow)
    except UnsafeFileError as err:
        raise RunFolderError(str(err)) from None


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
    fd = _open_dir(Path(folder), (), create=False)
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


# -------------------------------------------------------------------------------- frames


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


def point_fields(U: np.ndarray, rho: np.ndarray) -> dict[str, np.ndarray]:
    """The nodal FIELDS of interleaved ``U`` (Re psi, Im psi) and ``rho``."""
    u, v = U[0::2].copy(), U[1::2].copy()
    return {"re_psi": u, "im_psi": v, "abs_psi": np.hypot(u, v), "rho": np.array(rho)}


def _row_line(row: dict) -> str:
    return ",".join(str(int(row[k])) if k in _INT_COLUMNS else repr(float(row[k]))
                    for k in CSV_COLUMNS) + "\n"


def _header() -> str:
    return ",".join(CSV_COLUMNS) + "\n"


def _pvd(frames: list[tuple[float, str]]) -> str:
    sets = "\n".join(
        f'    <DataSet timestep="{t!r}" group="" part="0" file={quoteattr(f)}/>'
        for t, f in frames)
    return ('<?xml version="1.0"?>\n'
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
            f"  <Collection>\n{sets}\n  </Collection>\n</VTKFile>\n")


def _write_vtu(path: Path, mesh: meshio.Mesh, t: float) -> None:
    """meshio's VTU, with the time added as field data ``TimeValue`` (the name ParaView
    and pyvista read), which meshio's VTU writer leaves out."""
    meshio.write(path, mesh, file_format="vtu", binary=True, compression="zlib")
    field = (f'<UnstructuredGrid>\n<FieldData>\n<DataArray type="Float64" Name="TimeValue" '
             f'NumberOfTuples="1" format="ascii">{t!r}</DataArray>\n</FieldData>').encode()
    data = path.read_bytes()
    path.write_bytes(data.replace(b"<UnstructuredGrid>", field, 1))


def _write_h5(path: Path, datasets: dict[str, np.ndarray], t: float | None = None) -> None:
    import h5py

    with h5py.File(path, "w") as f:
        for name, values in datasets.items():
            f.create_dataset(name, data=values)
        if t is not None:
            f.attrs["time"] = t


def _xdmf(frames: list[tuple[float, str]], n_points: int, n_triangles: int) -> str:
    """An XDMF 3 temporal collection: every frame shares ``mesh.h5``'s topology and
    geometry (written once) and reads its fields from its own HDF5 file."""
    def item(ref: str, dims: str, kind: str = "Float", prec: int = 8) -> str:
        return (f'<DataItem DataType="{kind}" Dimensions="{dims}" Format="HDF" '
                f'Precision="{prec}">{ref}</DataItem>')

    grids = []
    for t, name in frames:
        attrs = "".join(
            f'<Attribute Name="{field}" AttributeType="Scalar" Center="Node">'
            f"{item(f'{name}:/{field}', str(n_points))}</Attribute>" for field in FIELDS)
        grids.append(
            f'    <Grid Name="frame" GridType="Uniform"><Time Value="{t!r}"/>'
            f'<Topology TopologyType="Triangle" NumberOfElements="{n_triangles}">'
            f"{item(f'{MESH_H5}:/triangles', f'{n_triangles} 3', 'Int')}</Topology>"
            f'<Geometry GeometryType="XY">{item(f"{MESH_H5}:/points", f"{n_points} 2")}'
            f"</Geometry>{attrs}</Grid>")
    body = "\n".join(grids)
    return ('<?xml version="1.0"?>\n<Xdmf Version="3.0">\n<Domain>\n'
            '  <Grid Name="run" GridType="Collection" CollectionType="Temporal">\n'
            f"{body}\n  </Grid>\n</Domain>\n</Xdmf>\n")


class FrameStore:
    """Writes the frames, their index and the diagnostics table of one run folder.

    ``fmt`` is ``[output] format``: ``"vtu"`` (a VTU per frame, mesh included, indexed by
    ``run.pvd``) or ``"xdmf"`` (the mesh once in ``mesh.h5``, an HDF5 file of the fields
    per frame, indexed by ``run.xdmf``). Every file, in both, is written atomically.
    """

    def __init__(self, folder: Path, points: np.ndarray, triangles: np.ndarray,
                 fmt: str = "vtu") -> None:
        self.folder, self.format = Path(folder), fmt
        self._points = np.column_stack([points, np.zeros(len(points))])
        self._triangles = np.asarray(triangles)
        self.frames: list[tuple[float, str]] = []
        if fmt == "xdmf" and not (self.folder / MESH_H5).is_file():
            write_with(self.folder, MESH_H5, lambda p: _write_h5(
                p, {"points": np.asarray(points, dtype=float),
                    "triangles": self._triangles.astype(np.int64)}))

    def write_frame(self, t: float, U: np.ndarray, rho: np.ndarray, row: dict) -> Path:
        """Write a state's frame, add it to the index and append ``row`` to the CSV."""
        name = self.write_fields(len(self.frames), t, U, rho)
        self.frames.append((t, name))
        self._write_index()
        if not (self.folder / CSV).exists():
            write_file(self.folder, CSV, _header())
        append_line(self.folder, CSV, _row_line(row))
        return self.folder / name

    def write_fields(self, k: int, t: float, U: np.ndarray, rho: np.ndarray) -> str:
        """Write frame ``k`` at time ``t`` (a VTU holds it as field data ``TimeValue``, an
        HDF5 frame as the attribute ``time``); return its name."""
        name = frame_name(k, self.format)
        fields = point_fields(U, rho)
        if self.format == "xdmf":
            write_with(self.folder, name, lambda p: _write_h5(p, fields, t))
        else:
            mesh = meshio.Mesh(self._points, [("triangle", self._triangles)],
                               point_data=fields)
            write_with(self.folder, name, lambda p: _write_vtu(p, mesh, t))
        return name

    def _write_index(self) -> None:
        if self.format == "xdmf":
            write_file(self.folder, XDMF, _xdmf(self.frames, len(self._points),
                                                len(self._triangles)))
        else:
            write_file(self.folder, PVD, _pvd(self.frames))

    def rewrite_index(self, rows: list[dict]) -> None:
        """Rewrite the index and ``diagnostics.csv`` to list exactly ``self.frames``/``rows``."""
        self._write_index()
        write_file(self.folder, CSV, _header() + "".join(_row_line(r) for r in rows))


def read_rows(folder: Path, strict: bool = True) -> list[dict]:
    """The rows of ``diagnostics.csv``; a cut last line is dropped unless ``strict``.

    Raises
    ------
    RunFolderError
        The header is not CSV_COLUMNS, or a row other than a cut last one is malformed.
    """
    path = Path(folder) / CSV
    if not os.path.lexists(path):
        return []
    text = read_run_file(folder, CSV, "diagnostics table")
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    elif lines and not strict:
        lines.pop()                          # no newline at the end: a row cut mid-write
    if not lines:
        return []
    if tuple(lines[0].split(",")) != CSV_COLUMNS:
        raise RunFolderError(f"{path}: its header is not the diagnostics columns "
                             f"({', '.join(CSV_COLUMNS)}).")
    rows = []
    for n, line in enumerate(csv.reader(lines[1:]), start=2):
        try:
            if len(line) != len(CSV_COLUMNS):
                raise ValueError(f"{len(line)} values for {len(CSV_COLUMNS)} columns")
            rows.append({k: (int(v) if k in _INT_COLUMNS else float(v))
                         for k, v in zip(CSV_COLUMNS, line, strict=True)})
        except ValueError as err:
            raise RunFolderError(f"{path}, line {n}: not a diagnostics row ({err}).") from err
    return rows


def read_diagnostics(folder: str | Path) -> dict[str, np.ndarray]:
    """The diagnostics table of a run folder as a dict of column arrays."""
    rows = read_rows(Path(folder), strict=False)
    return {k: np.array([r[k] for r in rows], dtype=float) for k in (CSV_COLUMNS if rows else ())}


# ------------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class Frame:
    """One saved frame: the mesh and its nodal fields."""

    t: float
    points: np.ndarray
    triangles: np.ndarray
    fields: dict[str, np.ndarray]

    @property
    def psi(self) -> np.ndarray:
        """Complex psi at the nodes."""
        return self.fields["re_psi"] + 1j * self.fields["im_psi"]

    @property
    def rho(self) -> np.ndarray:
        """The density at the nodes."""
        return self.fields["rho"]


def _finite(path: Path, frame: Frame) -> Frame:
    """``frame``, if its coordinates and fields are finite: a run never writes NaN or inf
    (the blow-up guard stops before such a state is saved), so they mean a damaged file."""
    bad = [k for k, v in (("points", frame.points), *frame.fields.items())
           if not np.all(np.isfinite(v))]
    if bad:
        raise RunFolderError(f"{path}: holds non-finite values (NaN or inf) in "
                             f"{', '.join(bad)}; a run never writes them, so the file is "
                             "damaged.")
    return frame


def _h5_dataset(f, name: str):
    """The dataset ``name`` of an open HDF5 file, if its data are inside the file: an
    external or soft link, an external raw file or a virtual dataset would read another
    file (anything on the machine) as if it were this run's."""
    import h5py

    if not isinstance(f.get(name, getlink=True), h5py.HardLink):
        raise ValueError(f"{name!r} is missing or a link to elsewhere")
    ds = f[name]
    if not isinstance(ds, h5py.Dataset) or ds.is_virtual or ds.external:
        raise ValueError(f"{name!r} is not a dataset stored in the file")
    return ds


def _read_h5_frame(path: Path, t: float, mesh: Path, follow: bool) -> Frame:
    """An XDMF run's frame: its fields, and the mesh from the run folder's ``mesh.h5``."""
    import h5py

    # the index's file names are checked (_inside); these are the files h5py will open
    check_run_file(mesh, "mesh", LIMITS[MESH_H5])
    check_run_file(path, "frame", LIMITS[FRAMES], follow)
    try:
        with h5py.File(mesh, "r") as m:
            points = np.asarray(_h5_dataset(m, "points"), dtype=float)
            tri = np.asarray(_h5_dataset(m, "triangles"))
        with h5py.File(path, "r") as f:
            datasets = {k: _h5_dataset(f, k) for k in f}    # each checked before it is read
            fields = {k: np.asarray(d, dtype=float) for k, d in datasets.items() if d.ndim == 1}
            if np.isnan(t) and "time" in f.attrs:
                t = float(f.attrs["time"])
        bad = [k for k in FIELDS[:2] + ("rho",) if k not in fields
               or fields[k].shape != (len(points),)]
        if (bad or points.ndim != 2 or points.shape[1] != 2 or tri.ndim != 2
                or tri.shape[1] != 3 or not len(tri)):
            raise ValueError(f"missing or mis-sized {', '.join(bad) or 'points or triangles'}")
        if tri.min() < 0 or tri.max() >= len(points):
            raise ValueError("triangle indices out of range")
    except Exception as err:  # h5py raises OSError, KeyError, ...; the message is what matters
        raise RunFolderError(f"{path} (with {mesh.name}): not a readable frame with the "
                             f"fields re_psi, im_psi, rho ({type(err).__name__}: {err}).") from err
    return _finite(path, Frame(t, points, tri, fields))


def read_frame_file(path: str | Path, t: float = float("nan"), *, mesh: Path | None = None,
                    follow: bool = True) -> Frame:
    """Read a frame: a VTU (of a run folder or a lone file, with meshio) or the HDF5 frame
    of an XDMF run folder (with its ``mesh.h5``).

    Parameters
    ----------
    path
        The frame file.
    t
        Its time, if known (else the time stored in it).
    mesh
        The ``mesh.h5`` of an HDF5 frame; default that of the run folder the frame is in
        (``frames/..``).
    follow
        Whether a symlink at ``path`` is followed: a lone file a user names may be a link
        they made; the frames of a run folder never are.

    Raises
    ------
    RunFolderError
        Not a regular file (a FIFO, a device, a link when not ``follow``), too large, or not
        a readable frame with triangles and the point fields re_psi, im_psi, rho.
    """
    path = Path(path)
    if path.suffix == ".h5":
        return _read_h5_frame(path, t, mesh or path.parent.parent / MESH_H5, follow)
    check_run_file(path, "frame", LIMITS[FRAMES], follow)
    try:
        # the VTU reader itself: meshio.read ends the process (sys.exit) on a broken file
        m = meshio.vtu.read(path)
        tri = np.asarray(m.cells_dict["triangle"])
        fields = {k: np.asarray(v, dtype=float) for k, v in m.point_data.items()
                  if np.ndim(v) == 1}
        missing = [k for k in ("re_psi", "im_psi", "rho") if k not in fields]
        if missing or not len(m.points) or tri.ndim != 2 or tri.shape[1] != 3:
            raise ValueError(f"missing {', '.join(missing) or 'points or triangles'}")
        if tri.min() < 0 or tri.max() >= len(m.points):
            raise ValueError("triangle indices out of range")
        if "TimeValue" in m.field_data and np.isnan(t):
            t = float(np.ravel(m.field_data["TimeValue"])[0])
    except Exception as err:  # meshio's readers raise many kinds; the message is what matters
        raise RunFolderError(f"{path}: not a readable frame with triangles and the fields "
                             f"re_psi, im_psi, rho ({type(err).__name__}: {err}).") from err
    return _finite(path, Frame(t, np.asarray(m.points, dtype=float)[:, :2], tri, fields))


def read_xdmf(folder: Path) -> list[tuple[float, str]]:
    """The (time, fields file) entries of ``run.xdmf``, unchecked beyond their syntax.

    Raises
    ------
    RunFolderError
        A ``run.xdmf`` that is not the index a run writes.
    """
    path = Path(folder) / XDMF
    data = read_run_file(folder, XDMF, "XDMF index", text=False)
    try:
        root = ET.fromstring(data)
        entries = []
        for grid in root.iter("Grid"):
            if grid.get("GridType") != "Uniform":
                continue
            t = float(grid.find("Time").attrib["Value"])
            entries.append((t, _fields_file(grid)))
    except (ET.ParseError, KeyError, ValueError, AttributeError) as err:
        raise RunFolderError(f"{path}: not a valid XDMF index ({err}).") from err
    return _inside(folder, path, entries, "xdmf")


def _fields_file(grid: ET.Element) -> str:
    """The one HDF5 file that the fields of an XDMF frame come from; its mesh must be the
    run's own ``mesh.h5`` (a reader takes the mesh from there, whatever the index says)."""
    def files(path: str) -> set[str]:
        return {item.text.strip().rpartition(":")[0] for item in grid.iterfind(path)}

    mesh = files("Topology/DataItem") | files("Geometry/DataItem")
    fields = files("Attribute/DataItem")
    if mesh != {MESH_H5} or len(fields) != 1:
        raise ValueError(f"a frame's mesh must be {MESH_H5} and its fields one file; it names "
                         f"{', '.join(sorted(mesh | fields)) or 'none'}")
    return fields.pop()


def _inside(folder: Path, index: Path, entries: list[tuple[float, str]],
            fmt: str) -> list[tuple[float, str]]:
    """``entries``, if each names a frame as the writer does (``frames/frame_NNNNNN`` and
    the format's suffix), so inside the run folder, and there are at most MAX_FRAMES."""
    for _, name in entries:
        sub, _, file = name.partition("/")
        if not (sub == FRAMES and OWN_NAMES[FRAMES].fullmatch(file)
                and file.endswith(PurePath(_FRAME[fmt]).suffix)):
            raise RunFolderError(f"{index}: lists {name!r}, which is not a frame of this run "
                                 f"folder (a run lists only {frame_name(0, fmt)}, "
                                 f"{frame_name(1, fmt)}, ... inside it).")
    if len(entries) > MAX_FRAMES:
        raise RunFolderError(f"{index}: lists {len(entries)} frames, more than the "
                             f"{MAX_FRAMES} read from one run folder.")
    return entries


def index_name(folder: Path) -> str:
    """The index of a run folder's frames: ``run.xdmf`` if there is one (of any kind: a
    link or a FIFO is then refused by its reader), else ``run.pvd``."""
    return XDMF if os.path.lexists(Path(folder) / XDMF) else PVD


def read_index(folder: Path) -> list[tuple[float, str]]:
    """The (time, file) of each frame, from ``run.pvd`` or, in an XDMF run, ``run.xdmf``."""
    return read_xdmf(folder) if index_name(folder) == XDMF else read_pvd(folder)


def read_pvd(folder: Path) -> list[tuple[float, str]]:
    """The (time, file) entries of ``run.pvd``, unchecked beyond their syntax.

    Raises
    ------
    RunFolderError
        No ``run.pvd``, or one that is not a PVD index.
    """
    pvd = Path(folder) / PVD
    if not os.path.lexists(pvd):
        raise RunFolderError(f"{folder}: has no {PVD}, so no frame was written (was the run "
                             "stopped before its first frame?).")
    data = read_run_file(folder, PVD, "PVD index", text=False)
    try:
        root = ET.fromstring(data)
        entries = [(float(d.attrib["timestep"]), d.attrib["file"]) for d in root.iter("DataSet")]
    except (ET.ParseError, KeyError, ValueError) as err:
        raise RunFolderError(f"{pvd}: not a valid PVD index ({err}).") from err
    return _inside(folder, pvd, entries, "vtu")


@dataclass(frozen=True)
class RunFolder:
    """The saved frames of one run folder, and its other files.

    Attributes
    ----------
    path
        The run folder.
    times
        Simulated time of each frame.
    files
        The VTU file of each frame.
    """

    path: Path
    times: tuple[float, ...]
    files: tuple[Path, ...]

    def __len__(self) -> int:
        return len(self.files)

    def frame(self, k: int) -> Frame:
        """Frame ``k`` (its mesh and fields), read with meshio (an XDMF run's with h5py,
        the mesh from this folder's ``mesh.h5``); never through a symlink."""
        return read_frame_file(self.files[k], self.times[k], mesh=self.path / MESH_H5,
                               follow=False)

    def frames(self) -> Iterator[Frame]:
        """Every frame, in time order."""
        return (self.frame(k) for k in range(len(self)))

    def case(self):
        """The case as run (``case.toml``)."""
        from .case import load_case  # the parser pulls in gmsh; only load it when asked

        check_run_file(self.path / CASE, "case file", LIMITS[CASE])
        return load_case(self.path / CASE)

    def diagnostics(self) -> dict[str, np.ndarray]:
        """The diagnostics table (:func:`read_diagnostics`)."""
        return read_diagnostics(self.path)

    def status(self) -> dict:
        """The content of ``status.json``."""
        return read_status(self.path)


    def label(self, k: int) -> str:
        """How frame ``k`` is named in messages: its file."""
        return self.files[k].name


@dataclass(frozen=True)
class FrameList:
    """Frames kept in memory (``fem_granular.run(..., write=False)``), with the interface
    of :class:`RunFolder` that the readers use (``times``, ``frame(k)``, ``case()``), so that
    the render and analysis functions take an in-memory run as well as a folder.

    Attributes
    ----------
    frames
        The frames, in time order.
    run_case
        The case they were computed from.
    path
        None: nothing was written (pictures need an explicit output path).
    """

    frames: tuple[Frame, ...]
    run_case: object
    path: None = None

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def times(self) -> tuple[float, ...]:
        """Simulated time of each frame."""
        return tuple(f.t for f in self.frames)

    def frame(self, k: int) -> Frame:
        """Frame ``k``."""
        return self.frames[k]

    def case(self):
        """The case of the run."""
        return self.run_case

    def label(self, k: int) -> str:
        """How frame ``k`` is named in messages."""
        return f"frame {k} (in memory)"


def open_run(folder: str | Path) -> RunFolder:
    """Open the frame series of a run folder written by ``fem-granular run``.

    Raises
    ------
    RunFolderError
        The folder does not exist, is a file, has no usable ``status.json`` or ``run.pvd``
        (``run.xdmf``), the index lists no frames, a missing file or one that is not a
        frame of the folder, or ``frames`` is a symlink.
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
    entries = read_index(folder)
    index = folder / index_name(folder)
    _refuse_wrong_kind(folder / FRAMES, True)     # a frames/ link would read another folder
    if not entries:
        raise RunFolderError(f"{index}: lists no frames.")
    for _, name in entries:
        if not os.path.lexists(folder / name):
            raise RunFolderError(f"{index}: lists the frame {name}, which is missing.")
    return RunFolder(folder, tuple(t for t, _ in entries),
                     tuple(folder / name for _, name in entries))


def _frame_slice(n_frames: int, text: str) -> list[int]:
    """The frames of ``"A:B[:STEP]"``, a Python slice of ``range(n_frames)``: A and B are
    clamped to the run as Python clamps them (``0:99`` of 5 frames is all 5), STEP must
    not be 0 (a slice that selects no frame is refused by :func:`select_frames`)."""
    parts = text.split(":")
    if len(parts) > 3:
        raise FrameSelectionError(f"frames {text!r}: a range is A:B or A:B:STEP.")
    try:
        start, stop, step = (int(x) if x.strip() else None for x in parts + [""] * (3 - len(parts)))
    except ValueError:
        raise FrameSelectionError(f"frames {text!r}: A, B and STEP in A:B:STEP must be whole "
                                  "numbers (or left out: ::2, 5:).") from None
    if step == 0:
        raise FrameSelectionError(f"frames {text!r}: STEP must not be 0.")
    return list(range(n_frames))[start:stop:step]


def _frames(n: int) -> str:
    return f"{n} frame" if n == 1 else f"{n} frames"


def select_frames(n_frames: int, frames: str | int | Sequence[int]) -> list[int]:
    """The frame indices a selection means.

    Parameters
    ----------
    n_frames : int
        Number of frames in the run.
    frames : str, int or sequence of int
        ``"all"``, ``"first"``, ``"last"``, a frame index (the number in
        ``frame_NNNNNN.vtu``; negative counts from the end, -1 being the last), the same
        as a string (``"3"``), a range ``"A:B"`` or ``"A:B:STEP"`` (a Python slice: frames
        A, A + STEP, ... before B; any part may be left out, ``"::5"``, ``"10:"``; a
        negative A or B counts from the end, a negative STEP goes backwards), or a sequence
        of indices.

    Returns
    -------
    list of int
        Non-negative frame indices, in the order given.

    Raises
    ------
    FrameSelectionError
        An index out of range, a range with STEP 0 or an end outside the run, an empty
        selection, or a selection that is none of the above.

    Examples
    --------
    >>> select_frames(10, "2:8:3"), select_frames(10, "::4"), select_frames(10, "-2:")
    ([2, 5], [0, 4, 8], [8, 9])
    >>> select_frames(4, "last"), select_frames(4, [0, -1])
    ([3], [0, 3])
    """
    if isinstance(frames, str):
        key = frames.strip().lower()
        if key == "all":
            return list(range(n_frames))
        if key in ("last", "first"):
            return [n_frames - 1 if key == "last" else 0]
        if ":" in key:
            out = _frame_slice(n_frames, key)
            if not out:
                raise FrameSelectionError(f"frames {frames!r}: selects none of the run's "
                                          f"{_frames(n_frames)}.")
            return out
        try:
            frames = int(key)
        except ValueError:
            raise FrameSelectionError(f"frames {frames!r}: give all, first, last, a frame "
                                      f"number (0..{n_frames - 1}, or -1 for the last) or a "
                                      "range A:B[:STEP].") from None
    items = [frames] if isinstance(frames, int | np.integer) else list(frames)
    out = []
    for k in items:
        if isinstance(k, bool) or not isinstance(k, int | np.integer):
            raise FrameSelectionError(f"frames: {k!r} is not a frame number.")
        if not -n_frames <= k < n_frames:
            raise FrameSelectionError(f"frames {k}: the run has {_frames(n_frames)}, numbered "
                                      f"0..{n_frames - 1} (negative numbers count from the "
                                      "end).")
        out.append(int(k) % n_frames)
    if not out:
        raise FrameSelectionError("frames: the selection is empty.")
    return out


def frame_name(k: int, fmt: str = "vtu") -> str:
    """The path of frame ``k`` inside a run folder of output format ``fmt``."""
    return f"{FRAMES}/{_FRAME[fmt].format(k)}"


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
    for name in (*RUN_FILES, FRAMES, CHECKPOINTS):
        _refuse_wrong_kind(folder / name, name in (FRAMES, CHECKPOINTS))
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
                    _refuse_wrong_kind(p, False)


def _refuse_wrong_kind(p: Path, folder: bool) -> None:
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


__all__ = [
    "ANALYSIS_FILES", "CSV_COLUMNS", "FIELDS", "Frame", "FrameList", "FrameSelectionError",
    "FrameStore", "IMAGES", "IMAGE_NAMES", "LIMITS", "MAX_FRAMES", "OWN_NAMES", "RunFolder",
    "RunFolderError", "RunLock", "append_line", "check_disk_space", "check_run_file",
    "checked_path", "clear_run_folder", "frame_name", "index_name", "is_regular_file",
    "is_run_folder", "is_scratch", "open_log", "open_own_file", "open_run", "prepare_folder",
    "read_diagnostics", "read_frame_file", "read_index", "read_provenance", "read_pvd",
    "read_rows", "read_run_file", "read_status", "read_xdmf", "remove_scratch",
    "run_files_are_real", "select_frames", "write_file", "write_mesh", "write_provenance",
    "write_status", "write_with",
]
