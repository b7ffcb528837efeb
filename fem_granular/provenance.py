"""Provenance: which code, on which machine, made a run.

Every run folder gets ``provenance.json``: a list ``sessions``, one entry for the run and one
for each resume, each with

* ``kind`` (``run`` or ``resume``), ``started`` and ``ended`` (UTC, ISO 8601), ``status``;
* ``fem_granular`` (the version) and ``git_commit`` (when run from a clone: read from the
  ``.git`` folder beside the package, no command is run);
* ``versions`` of Python, numpy, scipy, scikit-fem, gmsh and meshio;
* ``host``, ``command`` (the command line, ``sys.argv``);
* ``solver``: the factorization, its ordering and the thread count;
* ``noise``, for a noisy run only: ``[noise]`` psi, seed and stream (:mod:`fem_granular.noise`).

A resume is bit-identical to an uninterrupted run only with the same versions (the
arithmetic of the factorization and of numpy's kernels may change between releases):
:func:`differences` names what changed, and resume warns about it.
"""

from __future__ import annotations

import platform
import socket
import sys
import time
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from .version import __version__

#: The distributions whose versions are recorded (import name -> distribution name).
PACKAGES = {"numpy": "numpy", "scipy": "scipy", "skfem": "scikit-fem", "gmsh": "gmsh",
            "meshio": "meshio"}


def utc_now() -> str:
    """The current time, UTC, ISO 8601 to the second."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def git_commit(start: Path | None = None) -> str | None:
    """The commit checked out in the clone holding the package, or None outside a clone.

    Reads ``.git/HEAD`` and the ref it names (loose or in ``packed-refs``); it runs no
    ``git`` command, so it works, and costs nothing, where git is not installed.
    """
    root = (start or Path(__file__).resolve().parents[1]) / ".git"
    try:
        head = (root / "HEAD").read_text().strip()
        if not head.startswith("ref: "):
            return head or None
        ref = head[5:]
        loose = root / ref
        if loose.is_file():
            return loose.read_text().strip()
        for line in (root / "packed-refs").read_text().splitlines():
            sha, _, name = line.partition(" ")
            if name == ref:
                return sha
    except OSError:
        pass
    return None


def versions() -> dict[str, str]:
    """Python's and the recorded packages' versions (``"missing"`` if not installed)."""
    out = {"python": platform.python_version()}
    for name, dist in PACKAGES.items():
        try:
            out[name] = version(dist)
        except PackageNotFoundError:
            out[name] = "missing"
    return out


def session(kind: str, solver: dict[str, object],
            noise: dict[str, object] | None = None) -> dict[str, object]:
    """The provenance entry of a run or a resume starting now (``noise``: its seed)."""
    return {"kind": kind, "started": utc_now(), "ended": None, "status": "running",
            "fem_granular": __version__, "git_commit": git_commit(),
            "versions": versions(), "host": socket.gethostname(),
            "command": list(sys.argv), "solver": solver} | ({"noise": noise} if noise else {})


def differences(before: dict[str, object], now: dict[str, object]) -> list[str]:
    """What differs between two sessions' code: version, commit and package versions."""
    out = []
    for key in ("fem_granular", "git_commit"):
        if before.get(key) != now.get(key):
            out.append(f"{key} {before.get(key)} -> {now.get(key)}")
    old, new = before.get("versions") or {}, now.get("versions") or {}
    out += [f"{k} {old.get(k)} -> {new.get(k)}" for k in sorted(set(old) | set(new))
            if old.get(k) != new.get(k)]
    return out
