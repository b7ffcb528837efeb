"""Reading an untrusted input file: one regular file, never through a link, bounded in size.

Every file a user (or someone else) can hand the tool, a case, a run folder's
``status.json``, ``run.log`` or ``diagnostics.csv``, a ``.geo``, is read through
:func:`read_regular`. It opens the path with ``O_NOFOLLOW | O_NONBLOCK`` (a symlink at the
last component is refused, a FIFO does not block the open), checks with ``fstat`` on the
open descriptor that it is a regular file (not a FIFO, device, socket or folder), refuses it
beyond ``limit`` bytes before reading, and reads at most ``limit + 1`` bytes, so a file that
grows while it is read is refused too. The check and the read use the same descriptor:
nothing can be swapped in between.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path

from fem_granular.errors import InputError

__all__ = ["UnsafeFileError", "check_regular", "read_regular", "read_regular_text"]


class UnsafeFileError(InputError):
    """An input path that is a link, not a regular file, too large, or unreadable."""


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def _open_checked(path: Path, what: str, limit: int, follow: bool) -> int:
    """A descriptor of ``path`` open for reading, once ``fstat`` on it has shown a regular
    file of at most ``limit`` bytes (the checks of :func:`read_regular`)."""
    flags = os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC | (0 if follow else os.O_NOFOLLOW)
    try:
        fd = os.open(path, flags)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise UnsafeFileError(f"{what} {path}: is a symlink, which is not followed here; "
                                  "replace it with the file itself.") from err
        raise UnsafeFileError(f"{what} {path}: cannot be opened ({err.strerror}).") from err
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise UnsafeFileError(f"{what} {path}: is {_kind(info.st_mode)}, not a regular "
                                  "file; only regular files are read.")
        if info.st_size > limit:
            raise UnsafeFileError(f"{what} {path}: has {info.st_size} bytes, more than the "
                                  f"{limit} read for such a file.")
    except BaseException:
        os.close(fd)
        raise
    return fd


def check_regular(path: str | Path, what: str, limit: int, follow: bool = False) -> None:
    """Refuse ``path`` as :func:`read_regular` would, without reading it: for a file that a
    library (meshio, h5py) then opens by its name. Between this check and the library's
    open the file could still be swapped; it keeps out a planted link, FIFO or device and a
    file too large, not a race.

    Raises
    ------
    UnsafeFileError
        As :func:`read_regular`.
    """
    os.close(_open_checked(Path(path), what, limit, follow))


def read_regular(path: str | Path, what: str, limit: int, follow: bool = False) -> bytes:
    """The bytes of ``path``, if it is a regular file of at most ``limit`` bytes.

    Parameters
    ----------
    path : str or Path
        The file.
    what : str
        What the file is, for the message ("case file", "run status").
    limit : int
        Largest size read, in bytes.
    follow : bool
        Whether a symlink at the last component is followed (a case file the user names
        on the command line may be a link they made; files inside a run folder never are).

    Returns
    -------
    bytes

    Raises
    ------
    UnsafeFileError
        If the path is missing, a symlink (unless ``follow``), a FIFO, device, socket or
        folder, larger than ``limit`` bytes, or cannot be read; the message names the file
        and what was wrong.
    """
    path = Path(path)
    fd = _open_checked(path, what, limit, follow)
    try:
        os.set_blocking(fd, True)
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as err:
        raise UnsafeFileError(f"{what} {path}: cannot be read ({err.strerror}).") from err
    finally:
        os.close(fd)
    if size > limit:
        raise UnsafeFileError(f"{what} {path}: grew beyond the {limit} bytes read for such a "
                              "file while it was read.")
    return b"".join(chunks)


def read_regular_text(path: str | Path, what: str, limit: int, follow: bool = False) -> str:
    """:func:`read_regular` decoded as UTF-8; a file that is not UTF-8 is an
    :class:`UnsafeFileError` naming the byte offset."""
    data = read_regular(path, what, limit, follow)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise UnsafeFileError(f"{what} {path}: is not UTF-8 text (byte {err.start}).") from err
