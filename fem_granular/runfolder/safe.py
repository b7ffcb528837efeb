"""The atomic-write primitives, the in-place writes, the safe reads and the lock: the one
way anything of the package writes a file (run folders, the mesh cache, pictures, movies,
study tables).

Every file goes through :func:`write_file` (or :func:`write_with` for a library writer): a
new temporary name in the destination folder (``.fg-tmp-<12 hex>.<name>.tmp``, or the
private folder ``.fg-tmp-<12 hex>.<name>.d``: :func:`is_scratch` knows exactly these and
nothing else), created with ``O_EXCL | O_NOFOLLOW``, fsync'ed, renamed over the target
(a rename replaces a symlink or a hard link, never writes through it), and the folder
fsync'ed. No path component below the destination folder may be a symlink. So a kill, a
full disk or a planted symlink leaves either the old file or the new one, and nothing is
ever written outside the folder. The files written in place (the lock, the log, the
diagnostics row) are opened by :func:`open_own_file`: only a regular file with one link,
so neither a FIFO nor a hard link to another file is written.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import secrets
import shutil
import socket
import stat
import threading
import time
from collections.abc import Callable
from pathlib import Path, PurePath

from ..safe_read import UnsafeFileError, check_regular, read_regular, read_regular_text
from .names import LIMITS, LOCK, RunFolderError

#: The temporaries of write_file (kind "tmp", a file) and write_with (kind "d", a private
#: folder): a prefix no user chooses, 12 random hex digits, the target's name, the kind.
_SCRATCH_PREFIX = ".fg-tmp-"
_SCRATCH = re.compile(r"\.fg-tmp-[0-9a-f]{12}\.(.+)\.(tmp|d)", re.DOTALL)

def open_dir(folder: Path, parts: tuple[str, ...], create: bool) -> int:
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
    fd = open_dir(folder, parts, create=True)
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
    fd = open_dir(folder, parts, create=True)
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
    fd = open_dir(Path(folder), parts, create=False)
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
        fd = open_dir(self.folder, (), create=False)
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


def is_regular_file(p: Path) -> bool:
    """A regular file (``lstat``: never a link, never followed)."""
    try:
        return stat.S_ISREG(p.lstat().st_mode)
    except OSError:
        return False


def read_run_file(folder: str | Path, name: str, what: str, text: bool = True,
                  limit: int | None = None) -> str | bytes:
    """The text (or with ``text=False`` the bytes) of the run file ``folder/name``, read
    through :mod:`fem_granular.safe_read`: a regular file, never through a symlink, of at
    most ``limit`` bytes (default its limit in :data:`~fem_granular.runfolder.names.LIMITS`).

    Raises
    ------
    RunFolderError
        Naming the file and why it is not read (a link, a FIFO, a device, too large, not
        UTF-8, missing).
    """
    read = read_regular_text if text else read_regular
    try:
        return read(Path(folder) / name, what, LIMITS[name] if limit is None else limit)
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

