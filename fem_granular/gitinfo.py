"""The git state of a clone: its commit, and whether its tracked files differ from it.

This module imports nothing of fem-granular, so that the build (``setup.py``) loads it by
its path to stamp a wheel with the commit it was built from
(:data:`BUILD_STAMP`, read by :mod:`fem_granular.provenance`).

* :func:`commit` reads ``.git`` (a folder, or a worktree's ``gitdir:`` file) and runs no
  command, so it works, and costs nothing, where git is not installed.
* :func:`tree_state` asks ``git diff HEAD`` whether the tracked files differ from the
  commit and hashes that diff: two runs with the same commit and the same hash ran the
  same code. Untracked files are not part of it. It runs git with external diff drivers,
  text conversion and the file-system monitor off, and gives ``None`` where git is missing
  or fails.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
from pathlib import Path

#: The file, inside the installed package, in which a build records its clone's state.
BUILD_STAMP = "_build.json"
#: Seconds ``git diff`` may take before the state is recorded as unknown.
GIT_TIMEOUT = 20.0


def git_dir(root: Path) -> Path | None:
    """The git folder of the clone at ``root``: ``root/.git``, or the folder that a
    worktree's ``.git`` file names (``gitdir: PATH``); None outside a clone."""
    dot = root / ".git"
    try:
        if dot.is_dir():
            return dot
        text = dot.read_text().strip()
    except (OSError, UnicodeDecodeError):
        return None
    if not text.startswith("gitdir: "):
        return None
    found = Path(text[8:])
    return found if found.is_absolute() else root / found


def _common_dir(gd: Path) -> Path:
    """Where a worktree's branches live (``commondir``); the git folder itself otherwise."""
    try:
        return gd / (gd / "commondir").read_text().strip()
    except (OSError, UnicodeDecodeError):
        return gd


def commit(root: Path) -> str | None:
    """The commit checked out in the clone at ``root`` (None outside a clone).

    Reads ``HEAD`` and the ref it names, loose or in ``packed-refs``, in a worktree from
    the repository's common folder.
    """
    gd = git_dir(root)
    if gd is None:
        return None
    try:
        head = (gd / "HEAD").read_text().strip()
        if not head.startswith("ref: "):
            return head or None
        ref = head[5:]
        common = _common_dir(gd)
        for folder in (gd, common):
            if (folder / ref).is_file():
                return (folder / ref).read_text().strip()
        for line in (common / "packed-refs").read_text().splitlines():
            sha, _, name = line.partition(" ")
            if name == ref:
                return sha
    except (OSError, UnicodeDecodeError):
        pass
    return None


def _git_env() -> dict[str, str]:
    """This environment without the ``GIT_*`` variables that point git elsewhere."""
    return {k: v for k, v in os.environ.items() if not k.startswith("GIT_")}


def tree_state(root: Path) -> tuple[bool | None, str | None]:
    """``(dirty, diff_sha256)`` of the clone at ``root``: whether its tracked files differ
    from the commit, and the sha256 of ``git diff HEAD --binary`` (None, None where it is
    not a clone, git is not installed or fails)."""
    exe = shutil.which("git")
    if exe is None or git_dir(root) is None:
        return None, None
    try:
        done = subprocess.run(
            [exe, "-C", str(root), "-c", "core.fsmonitor=false", "-c", "core.quotePath=true",
             "diff", "HEAD", "--binary", "--no-ext-diff", "--no-textconv", "--no-color"],
            capture_output=True, timeout=GIT_TIMEOUT, env=_git_env(), stdin=subprocess.DEVNULL)
    except (OSError, subprocess.SubprocessError):
        return None, None
    if done.returncode != 0:
        return None, None
    return bool(done.stdout), hashlib.sha256(done.stdout).hexdigest()
