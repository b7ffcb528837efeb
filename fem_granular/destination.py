"""Where a command writes a result: checked before the work starts, written atomically.

Every output a user names (``-o``, ``--table``, ``--write``, ``cases --copy DEST``) goes
through :func:`destination` before the command computes anything, so that an unusable path
costs seconds, not the hours of a run: the folder must exist (or, with ``make_folders``, its
nearest existing folder, the missing ones being made only when the result is written) and
be writable; the name must not be a folder, a FIFO, a device or a symlink; an existing file
is refused unless the command replaces its own outputs (``replace``); and the name must be
text, since it is printed and recorded. The write itself is
:func:`fem_granular.runfolder.safe.write_file` or :func:`~fem_granular.runfolder.safe.write_with`: a
fresh temporary renamed over the target, so a rename replaces a symlink planted meanwhile
and never writes through it. A destination that must stay new is committed with a hard
link, which, like ``O_EXCL``, fails if the name appeared during the work; the data are
then kept beside it under a new name.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import stat
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path, PurePath

from .errors import InputError
from .runfolder.safe import write_file, write_with
from .validation import path_problem

__all__ = ["Destination", "OutputError", "destination"]


class OutputError(InputError):
    """An output path that cannot take the result: no such folder, not writable, a folder,
    a link, a device, or an existing file that is not replaced."""


def _kind(mode: int) -> str | None:
    """What a non-regular file is, or None for a regular file."""
    for test, name in ((stat.S_ISDIR, "a folder"), (stat.S_ISLNK, "a symlink"),
                       (stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a device"),
                       (stat.S_ISBLK, "a device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return None


def _lstat(path: Path) -> os.stat_result | None:
    try:
        return os.lstat(path)
    except FileNotFoundError:
        return None


@dataclass(frozen=True)
class Destination:
    """A checked output: ``folder`` exists (the user may reach it through a link of theirs);
    ``rel`` below it has no links, and its missing folders are made when it is written.

    Attributes
    ----------
    what : str
        How messages name it (``"-o"``, ``"--table"``).
    folder : Path
        The existing folder.
    rel : PurePath
        The file, relative to ``folder``.
    replace : bool
        Whether an existing file of that name is replaced.
    """

    what: str
    folder: Path
    rel: PurePath
    replace: bool

    @property
    def path(self) -> Path:
        """The file's path, as the user gave it."""
        return self.folder / self.rel

    def _failed(self, err: OSError) -> OutputError:
        return OutputError(f"{self.what} {self.path}: cannot be written ({err.strerror or err}); "
                           "nothing was written there. Choose another output.")

    def write(self, data: bytes | str) -> Path:
        """Write ``data`` atomically; a destination that is not replaced stays new."""
        try:
            if self.replace:
                return write_file(self.folder, self.rel, data)
            return self._write_new(data)
        except OSError as err:
            raise self._failed(err) from err

    def write_with(self, writer: Callable[[Path], None]) -> Path:
        """Let ``writer(path)`` (a plotting or movie library) write a private file that is
        then renamed into place (:func:`~fem_granular.runfolder.safe.write_with`)."""
        if not self.replace:
            raise ValueError("write_with replaces; use write() for a file that stays new")
        try:
            return write_with(self.folder, self.rel, writer)
        except OSError as err:
            raise self._failed(err) from err

    def _write_new(self, data: bytes | str) -> Path:
        """Write beside the target, then hard-link it in: ``link`` fails if the name
        exists, so a file made there meanwhile is kept, and so are the data."""
        name = PurePath(self.rel.name)
        kept = self.rel.with_name(f"{name.stem}.new-{secrets.token_hex(4)}{name.suffix}")
        write_file(self.folder, kept, data)
        try:
            os.link(self.folder / kept, self.path, follow_symlinks=False)
        except FileExistsError:
            raise OutputError(f"{self.what} {self.path}: appeared while the work ran and is "
                              f"not overwritten; the new data are in {self.folder / kept}."
                              ) from None
        with contextlib.suppress(OSError):
            os.unlink(self.folder / kept)
        return self.path


def _unusable(what: str, path: Path, why: str) -> OutputError:
    return OutputError(f"{what} {path}: {why}; nothing was written. Choose another output.")


def _existing_folder(what: str, path: Path, folder: Path) -> None:
    try:
        info = os.stat(folder)
    except FileNotFoundError:
        dangling = _lstat(folder) is not None
        raise _unusable(what, path, f"the folder {folder} "
                        + ("is a symlink to nothing" if dangling else
                           "does not exist (create it first)")) from None
    if not stat.S_ISDIR(info.st_mode):
        raise _unusable(what, path, f"{folder} is not a folder")


def _base(what: str, path: Path, make_folders: bool) -> tuple[Path, PurePath]:
    """The existing folder of ``path`` and the rest below it."""
    folder, rel = path.parent, PurePath(path.name)
    while make_folders and _lstat(folder) is None and folder != folder.parent:
        folder, rel = folder.parent, PurePath(folder.name) / rel
    _existing_folder(what, path, folder)
    return folder, rel


def _walk(what: str, folder: Path, rel: PurePath) -> Path:
    """Check the folders of ``rel`` below ``folder``: real folders or missing, never links;
    return the deepest that exists."""
    deepest = folder
    for part in rel.parts[:-1]:
        info = _lstat(deepest / part)
        if info is None:
            break
        if not stat.S_ISDIR(info.st_mode):
            raise _unusable(what, folder / rel, f"{deepest / part} is "
                            f"{_kind(info.st_mode) or 'a file'}, where a folder belongs "
                            "(a command never writes through a link)")
        deepest = deepest / part
    return deepest


def destination(what: str, path: str | Path, *, replace: bool, make_folders: bool = False,
                below: str | Path | None = None) -> Destination:
    """Check an output before the work that fills it starts.

    Parameters
    ----------
    what : str
        The option (``"-o"``, ``"--table"``, ``"--write"``), for the message.
    path : str or Path
        The file to write; with ``below``, relative to that folder.
    replace : bool
        Whether an existing regular file is replaced (a command that rewrites its own
        outputs, e.g. a figure); otherwise it is refused, and the write never replaces one.
    make_folders : bool
        Whether missing folders above the file may be made (when it is written); otherwise
        its folder must exist.
    below : str or Path, optional
        A folder the user named (``cases --copy NAME DEST``), which may be a link of
        theirs: ``path`` below it may hold no link. It must exist, unless
        ``make_folders``.

    Returns
    -------
    Destination

    Raises
    ------
    OutputError
        The path cannot name a file or be shown as text, its folder is missing, not a
        folder or not writable, a folder on the way is a link, or the name is a folder,
        a link, a FIFO, a device, or an existing file that is not to be replaced.
    """
    shown = Path(below, path) if below is not None else Path(path)
    problem = path_problem(str(shown), recorded=True)
    if problem is not None:
        raise OutputError(f"{what} {str(shown)!r}: not a usable path: {problem}.")
    if below is not None and make_folders and _lstat(Path(below)) is None:
        path, below = shown, None               # all of it is made
    if below is not None:
        folder, rel = Path(below), PurePath(path)
        _existing_folder(what, shown, folder)
    else:
        folder, rel = _base(what, Path(path), make_folders)
    if not rel.name or rel.name in (".", "..") or ".." in rel.parts:
        raise _unusable(what, shown, "names a folder; give a file name")
    deepest = _walk(what, folder, rel)
    if not os.access(deepest, os.W_OK | os.X_OK):
        raise _unusable(what, shown, f"the folder {deepest} is not writable")
    info = _lstat(folder / rel) if deepest == (folder / rel).parent else None
    if info is not None:
        kind = _kind(info.st_mode)
        if kind is not None:
            raise _unusable(what, shown, f"is {kind}, not a file; a command writes only "
                            "regular files and never through a link")
        if not replace:
            raise _unusable(what, shown, "exists, and this output is never overwritten")
    return Destination(what, folder, rel, replace)
