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
new temporary name in the destination folder, created with ``O_EXCL | O_NOFOLLOW``,
fsync'ed, renamed over the target (a rename replaces a symlink, never follows it), and the
folder fsync'ed. No path component below the run folder may be a symlink. So a kill, a full
disk or a planted symlink leaves either the old file or the new one, and nothing is ever
written outside the run folder. The only append is the diagnostics row, one ``write`` of a
whole line; a partial last line (a full disk) is dropped when the run is resumed.
"""

from __future__ import annotations

import contextlib
import csv
import errno
import fcntl
import json
import logging
import os
import secrets
import shutil
import socket
import stat
import tempfile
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
        while True:
            tmp = f".{name}.{secrets.token_hex(6)}.tmp"
            try:
                out = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644,
                              dir_fd=fd)
                break
            except FileExistsError:
                continue                    # a planted or stale name: take another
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


def write_with(folder: str | Path, rel: str | PurePath, writer: Callable[[Path], None]) -> Path:
    """Like :func:`write_file`, for a library that writes only to a path of its own choosing
    (meshio): ``writer(path)`` writes into a new private folder (``mkdtemp``, mode 0700)
    beside the target, and the result is renamed into place."""
    folder = Path(folder)
    parts, name = _split(rel)
    fd = _open_dir(folder, parts, create=True)
    try:
        private = Path(os.path.join(folder, *parts)) if parts else folder
        scratch = Path(tempfile.mkdtemp(prefix=f".{name}.", dir=private))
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
        out = os.open(name, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o644,
                      dir_fd=fd)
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
            self._fd = os.open(LOCK, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644, dir_fd=fd)
        except OSError as err:
            if err.errno == errno.ELOOP:
                raise RunFolderError(f"{self.folder / LOCK}: is a symlink; refusing to use "
                                     "this run folder.") from err
            raise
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


def _scratch(p: Path) -> bool:
    """Whether ``p`` is a temporary that a killed writer left: a hidden ``*.tmp`` file of
    :func:`write_file`, or a hidden private folder of :func:`write_with` (never a link)."""
    return (p.name.startswith(".") and p.name != LOCK and not p.is_symlink()
            and (p.is_dir() or (p.is_file() and p.name.endswith(".tmp"))))


def remove_scratch(folder: Path) -> list[Path]:
    """Remove the temporaries a killed writer left in a run folder (call it holding the
    folder's lock: then no other writer's temporaries can be there). Returns them."""
    gone = []
    for d in (Path(folder), Path(folder) / FRAMES, Path(folder) / CHECKPOINTS):
        if d.is_dir() and not d.is_symlink():
            for p in d.iterdir():
                if _scratch(p):
                    if p.is_dir():
                        shutil.rmtree(p)
                    else:
                        p.unlink()
                    gone.append(p)
    return gone


def _removable(folder: Path, extra: tuple[str, ...]) -> list[Path]:
    """The entries of a run folder that a run (or a study, ``extra``) wrote, or a
    RunFolderError naming what else is there."""
    allowed = {*RUN_FILES, *extra}
    found, foreign = [], []
    for entry in sorted(folder.iterdir()):
        name = entry.name
        is_dir = entry.is_dir() and not entry.is_symlink()
        if name == LOCK and not is_dir:
            continue                # held by whoever clears: removing it would free it
        if name in allowed and not is_dir:
            found.append(entry)
        elif name in (FRAMES, CHECKPOINTS) and is_dir:
            for sub in entry.iterdir():
                if _scratch(sub) or (sub.is_file() and not sub.is_symlink()
                                     and sub.suffix in (".vtu", ".h5", ".npz")):
                    found.append(sub)
                else:
                    foreign.append(sub)
            found.append(entry)
        elif _scratch(entry):
            found.append(entry)
        else:
            foreign.append(entry)
    if foreign:
        shown = ", ".join(str(p.relative_to(folder)) for p in foreign[:5])
        more = f" and {len(foreign) - 5} more" if len(foreign) > 5 else ""
        raise RunFolderError(
            f"{folder}: refusing to overwrite: besides a run's own files it holds {shown}"
            f"{more}, which a run did not write. Nothing was removed. Move them away, or "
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
    """Remove what a run wrote into ``folder``, and nothing else.

    Refuses (:class:`RunFolderError`, nothing removed) a folder that :func:`is_run_folder`
    does not recognise, one that holds anything a run did not write (``extra`` names
    further files that may go), the home folder, the root, and folders above the current one.
    """
    for path in _clearable(folder, extra):
        if path.name in (FRAMES, CHECKPOINTS):
            continue                          # emptied entry by entry, removed below
        if _scratch(path) and path.is_dir():
            shutil.rmtree(path)               # a killed writer's private folder (no link)
        else:
            path.unlink()                     # a file, or a link (never followed)
    for sub in (FRAMES, CHECKPOINTS):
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
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as err:
        raise RunFolderError(f"{path}: unreadable run status ({err}).") from err
    if not isinstance(data, dict) or not isinstance(data.get("status"), str):
        raise RunFolderError(f"{path}: not a run status (a JSON object with a 'status').")
    return data


def read_provenance(folder: str | Path) -> list[dict]:
    """The sessions recorded in ``provenance.json`` (``[]`` if it is missing or unreadable:
    provenance informs, it never stops a resume)."""
    try:
        data = json.loads((Path(folder) / PROVENANCE).read_text())
        sessions = data["sessions"]
        return [s for s in sessions if isinstance(s, dict)] if isinstance(sessions, list) else []
    except (OSError, ValueError, TypeError, KeyError):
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
        out = os.open(LOG, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_NOFOLLOW, 0o644,
                      dir_fd=fd)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise RunFolderError(f"{Path(folder) / LOG}: is a symlink; remove it.") from err
        raise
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
    try:
        text = path.read_text()
    except FileNotFoundError:
        return []
    except (OSError, UnicodeDecodeError) as err:
        raise RunFolderError(f"{path}: unreadable ({err}).") from err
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


def _read_h5_frame(path: Path, t: float) -> Frame:
    """An XDMF run's frame: its fields, and the mesh from ``mesh.h5`` of its run folder."""
    import h5py

    mesh = path.parent.parent / MESH_H5
    try:
        with h5py.File(mesh, "r") as m:
            points = np.asarray(m["points"], dtype=float)
            tri = np.asarray(m["triangles"])
        with h5py.File(path, "r") as f:
            fields = {k: np.asarray(f[k], dtype=float) for k in f if f[k].ndim == 1}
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


def read_frame_file(path: str | Path, t: float = float("nan")) -> Frame:
    """Read a frame: a VTU (of a run folder or a lone file, with meshio) or the HDF5 frame
    of an XDMF run folder (with its ``mesh.h5``).

    Raises
    ------
    RunFolderError
        Not a readable frame with triangles and the point fields re_psi, im_psi, rho.
    """
    path = Path(path)
    if path.suffix == ".h5":
        return _read_h5_frame(path, t)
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
    try:
        root = ET.fromstring(path.read_bytes())
        entries = []
        for grid in root.iter("Grid"):
            if grid.get("GridType") != "Uniform":
                continue
            t = float(grid.find("Time").attrib["Value"])
            ref = grid.find("Attribute/DataItem").text.strip()
            entries.append((t, ref.rpartition(":")[0]))
    except (ET.ParseError, KeyError, ValueError, AttributeError, OSError) as err:
        raise RunFolderError(f"{path}: not a valid XDMF index ({err}).") from err
    return _inside(folder, path, entries)


def _inside(folder: Path, index: Path,
            entries: list[tuple[float, str]]) -> list[tuple[float, str]]:
    for _, name in entries:
        p = PurePath(name)
        if p.is_absolute() or ".." in p.parts:
            raise RunFolderError(f"{index}: lists {name!r}, which is outside the run folder.")
    return entries


def read_index(folder: Path) -> list[tuple[float, str]]:
    """The (time, file) of each frame, from ``run.pvd`` or, in an XDMF run, ``run.xdmf``."""
    return read_xdmf(folder) if (Path(folder) / XDMF).is_file() else read_pvd(folder)


def read_pvd(folder: Path) -> list[tuple[float, str]]:
    """The (time, file) entries of ``run.pvd``, unchecked beyond their syntax.

    Raises
    ------
    RunFolderError
        No ``run.pvd``, or one that is not a PVD index.
    """
    pvd = Path(folder) / PVD
    try:
        root = ET.fromstring(pvd.read_bytes())
        entries = [(float(d.attrib["timestep"]), d.attrib["file"]) for d in root.iter("DataSet")]
    except FileNotFoundError:
        raise RunFolderError(f"{folder}: has no {PVD}, so no frame was written (was the run "
                             "stopped before its first frame?).") from None
    except (ET.ParseError, KeyError, ValueError, OSError) as err:
        raise RunFolderError(f"{pvd}: not a valid PVD index ({err}).") from err
    return _inside(folder, pvd, entries)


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
        """Frame ``k`` (its mesh and fields), read with meshio."""
        return read_frame_file(self.files[k], self.times[k])

    def frames(self) -> Iterator[Frame]:
        """Every frame, in time order."""
        return (self.frame(k) for k in range(len(self)))

    def case(self):
        """The case as run (``case.toml``)."""
        from .case import load_case  # the parser pulls in gmsh; only load it when asked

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
        The folder does not exist, is a file, has no ``run.pvd``, or its ``run.pvd`` is not
        valid, lists no frames or lists a missing file.
    """
    folder = checked_path(folder, "run folder")
    hint = "give a folder written by `fem-granular run`, such as runs/oscillon_disk"
    if not folder.exists():
        raise RunFolderError(f"{folder}: no such run folder; {hint}.")
    if not folder.is_dir():
        raise RunFolderError(f"{folder}: is a file, not a run folder; {hint}.")
    if not is_run_folder(folder):
        raise RunFolderError(f"{folder}: not a fem-granular run folder (it has no readable "
                             f"{STATUS}); {hint}.")
    entries = read_index(folder)
    index = folder / (XDMF if (folder / XDMF).is_file() else PVD)
    if not entries:
        raise RunFolderError(f"{index}: lists no frames.")
    for _, name in entries:
        if not (folder / name).is_file():
            raise RunFolderError(f"{index}: lists the frame {name}, which is missing.")
    return RunFolder(folder, tuple(t for t, _ in entries),
                     tuple(folder / name for _, name in entries))


def _frame_slice(n_frames: int, text: str) -> list[int]:
    """The frames of ``"A:B[:STEP]"``, a Python slice of ``range(n_frames)``; A and B must
    lie in the run (-n_frames..n_frames), STEP must not be 0."""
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
    for name, k in (("A", start), ("B", stop)):
        if k is not None and not -n_frames <= k <= n_frames:
            raise FrameSelectionError(f"frames {text!r}: {name} = {k} is outside the run, which "
                                      f"has {_frames(n_frames)}, numbered 0..{n_frames - 1}.")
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
    wrong kind (a folder where a file belongs, or the other way round).

    Raises
    ------
    RunFolderError
        Naming the first such entry found.
    """
    for name in (*RUN_FILES, FRAMES, CHECKPOINTS):
        p = Path(folder) / name
        if p.is_symlink():
            raise RunFolderError(f"{p}: is a symlink; a run reads and writes only real files "
                                 "inside its folder. Remove the link to use this run folder.")
        if p.exists() and p.is_dir() != (name in (FRAMES, CHECKPOINTS)):
            kind = "a folder" if name in (FRAMES, CHECKPOINTS) else "a regular file"
            raise RunFolderError(f"{p}: is not {kind}, which a run writes there; remove or "
                                 "rename it to use this run folder.")
    for sub in (FRAMES, CHECKPOINTS):
        d = Path(folder) / sub
        if d.is_dir():
            for p in d.iterdir():
                if _scratch(p):
                    continue                  # a killed writer's temporary: removed later
                if p.is_symlink():
                    raise RunFolderError(f"{p}: is a symlink; remove it to use this run "
                                         "folder.")
                if not stat.S_ISREG(p.lstat().st_mode):
                    raise RunFolderError(f"{p}: is not a regular file; remove it.")


__all__ = [
    "CSV_COLUMNS", "FIELDS", "Frame", "FrameList", "FrameSelectionError", "FrameStore",
    "RunFolder",
    "RunFolderError", "RunLock",
    "append_line", "check_disk_space", "checked_path", "clear_run_folder", "frame_name",
    "is_run_folder",
    "open_log", "open_run", "prepare_folder", "read_diagnostics", "read_frame_file",
    "read_index", "read_provenance", "read_pvd", "read_xdmf", "remove_scratch",
    "write_provenance",
    "read_rows", "read_status", "run_files_are_real", "select_frames", "write_file", "write_mesh",
    "write_status", "write_with",
]
