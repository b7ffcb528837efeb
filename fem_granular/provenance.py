"""Provenance: which code, on which machine, from which inputs, made a run.

Every run folder gets ``provenance.json``: a list ``sessions``, one entry for the run and one
for each resume, each with

* ``kind`` (``run`` or ``resume``), ``started`` and ``ended`` (UTC, ISO 8601), ``status``;
* ``fem_granular`` (the version) and the code's git state: ``git_commit``, ``git_dirty``
  (the tracked files differ from that commit), ``git_diff_sha256`` (the sha256 of
  ``git diff HEAD --binary``: equal hashes, equal changes) and ``git_source``: ``"clone"``
  when read from the clone holding the package, ``"build"`` when stamped into a wheel at
  build time (:data:`~fem_granular.gitinfo.BUILD_STAMP`), None when neither is known;
* ``versions`` of Python, numpy, scipy, scikit-fem, gmsh and meshio, and ``blas``: the
  BLAS/LAPACK libraries loaded (threadpoolctl: library, version, threads, CPU kernel);
* ``platform`` (operating system, machine, CPU model, cores and those this process may
  use), ``host``, ``cwd`` (the working directory) and ``command`` (``sys.argv``);
* ``inputs``: the sha256 of the run folder's ``case.toml`` and ``mesh.msh`` (what ran),
  and the path and sha256 of the case file and of a ``file`` container's mesh or
  geometry as they were when the session started (None where there is none or it cannot
  be read: provenance informs, it never stops a run);
* ``study``: for a run of a study, the study's ``name``, its ``id`` (a hash of the plan:
  every run's case, the same on ``--resume``) and the ``run`` (the task's label);
* ``solver``: the factorization, its ordering and the thread count;
* ``noise``, for a noisy run only: ``[noise]`` psi, seed and stream (:mod:`fem_granular.noise`).

A resume is bit-identical to an uninterrupted run only with the same code and versions
(the arithmetic of the factorization and of numpy's kernels may change between releases):
:func:`differences` names what changed, and resume warns about it.
"""

from __future__ import annotations

import contextlib
import contextvars
import hashlib
import json
import os
import platform
import socket
import sys
import time
from collections.abc import Iterator
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import gitinfo
from .safe_read import UnsafeFileError, read_regular
from .version import __version__

if TYPE_CHECKING:
    from .case import Case

#: The distributions whose versions are recorded (import name -> distribution name).
PACKAGES = {"numpy": "numpy", "scipy": "scipy", "skfem": "scikit-fem", "gmsh": "gmsh",
            "meshio": "meshio"}
#: Largest input file hashed (a mesh of 5e6 nodes is well below): a larger one is not read.
HASH_LIMIT = 2 << 30
#: The study task running in this context (:func:`study_task`), recorded by :func:`session`.
_TASK: contextvars.ContextVar[dict[str, str] | None] = contextvars.ContextVar(
    "fem_granular_study_task", default=None)


def utc_now() -> str:
    """The current time, UTC, ISO 8601 to the second."""
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def _clone_root() -> Path:
    return Path(__file__).resolve().parents[1]


def git_commit(start: Path | None = None) -> str | None:
    """The commit checked out in the clone holding the package (or at ``start``), or None
    outside a clone (:func:`fem_granular.gitinfo.commit`: no command is run)."""
    return gitinfo.commit(start or _clone_root())


def _build_stamp() -> dict[str, Any]:
    """What the build recorded in the installed package (``{}`` if nothing)."""
    try:
        data = json.loads((Path(__file__).parent / gitinfo.BUILD_STAMP).read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def code_state() -> dict[str, Any]:
    """``git_commit``, ``git_dirty``, ``git_diff_sha256`` and ``git_source`` of the code
    that runs: from the clone holding the package, else from the build's stamp."""
    root = _clone_root()
    found = gitinfo.commit(root)
    if found is not None:
        dirty, diff = gitinfo.tree_state(root)
        return {"git_commit": found, "git_dirty": dirty, "git_diff_sha256": diff,
                "git_source": "clone"}
    stamp = _build_stamp()
    if isinstance(stamp.get("git_commit"), str):
        return {"git_commit": stamp["git_commit"], "git_dirty": stamp.get("git_dirty"),
                "git_diff_sha256": stamp.get("git_diff_sha256"), "git_source": "build"}
    return {"git_commit": None, "git_dirty": None, "git_diff_sha256": None,
            "git_source": None}


def versions() -> dict[str, str]:
    """Python's and the recorded packages' versions (``"missing"`` if not installed)."""
    out = {"python": platform.python_version()}
    for name, dist in PACKAGES.items():
        try:
            out[name] = version(dist)
        except PackageNotFoundError:
            out[name] = "missing"
    return out


def blas() -> list[dict[str, Any]]:
    """The BLAS/LAPACK (and OpenMP) libraries loaded, as threadpoolctl sees them: API,
    library, version, threads, threading layer, CPU kernel and file."""
    import numpy  # noqa: F401  (loads numpy's BLAS)
    import scipy.linalg  # noqa: F401  (and scipy's)
    from threadpoolctl import threadpool_info

    keys = ("user_api", "internal_api", "version", "num_threads", "threading_layer",
            "architecture", "filepath")
    return [{k: info.get(k) for k in keys} for info in threadpool_info()]


def _cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else :func:`platform.processor`)."""
    with contextlib.suppress(OSError, UnicodeDecodeError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("model name", "Model", "cpu model"):
                return value.strip()
    return platform.processor()


def machine() -> dict[str, Any]:
    """The operating system, machine, CPU model, cores, and the cores this process may use
    (its CPU affinity, which a batch job or a container narrows)."""
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {"system": platform.system(), "release": platform.release(),
            "platform": platform.platform(), "machine": platform.machine(),
            "python": f"{platform.python_implementation()} {sys.version.split()[0]}",
            "cpu": _cpu_model(), "cpu_count": os.cpu_count(), "cpus_usable": usable}


def sha256_file(path: str | Path, follow: bool = True) -> str | None:
    """The sha256 of a regular file of at most :data:`HASH_LIMIT` bytes (read through
    :mod:`fem_granular.safe_read`), or None if it is missing, not a regular file, too
    large or unreadable."""
    try:
        return hashlib.sha256(read_regular(path, "input file", HASH_LIMIT, follow)).hexdigest()
    except UnsafeFileError:
        return None


def _source(path: str | None) -> dict[str, str | None] | None:
    return None if path is None else {"path": str(path), "sha256": sha256_file(path)}


def inputs(folder: Path | None, case: Case | None) -> dict[str, Any]:
    """The hashes of what a session runs: the run folder's ``case.toml`` and ``mesh.msh``
    (never through a link), the case file and a ``file`` container's mesh or geometry."""
    out: dict[str, Any] = {}
    if folder is not None:
        for key, name in (("case_sha256", "case.toml"), ("mesh_sha256", "mesh.msh")):
            out[key] = sha256_file(folder / name, follow=False)
    if case is not None:
        out["case_file"] = _source(case.source)
        out["mesh_file"] = _source(case.container.geometry.source_file())
    return out


def _cwd() -> str | None:
    try:
        return os.getcwd()
    except OSError:          # the working directory was removed
        return None


@contextlib.contextmanager
def study_task(name: str, study_id: str, run: str) -> Iterator[None]:
    """Record the runs made in this block as the task ``run`` of the study ``name``
    (``study_id``: :func:`study_id`)."""
    token = _TASK.set({"name": name, "id": study_id, "run": run})
    try:
        yield
    finally:
        _TASK.reset(token)


def study_id(fingerprints: dict[str, str]) -> str:
    """A study's id: the first 16 hex digits of the sha256 of its plan (each run's name and
    the fingerprint of its case), so a resumed study keeps its id and a changed one does
    not."""
    text = json.dumps(fingerprints, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def session(kind: str, solver: dict[str, object], folder: str | Path | None = None,
            case: Case | None = None) -> dict[str, object]:
    """The provenance entry of a run or a resume starting now, of ``case`` in ``folder``
    (either may be None: their hashes are then left out)."""
    return {"kind": kind, "started": utc_now(), "ended": None, "status": "running",
            "fem_granular": __version__, **code_state(), "versions": versions(),
            "blas": blas(), "platform": machine(), "host": socket.gethostname(),
            "cwd": _cwd(), "command": list(sys.argv),
            "inputs": inputs(None if folder is None else Path(folder), case),
            "study": _TASK.get(), "solver": solver} | _noise(case)


def _noise(case: Case | None) -> dict[str, object]:
    """The ``noise`` entry of a noisy run's session (its seed and stream), else nothing."""
    return {"noise": case.noise.record()} if case is not None and case.noise.on else {}


def differences(before: dict[str, object], now: dict[str, object]) -> list[str]:
    """What differs between two sessions' code: version, commit, uncommitted changes and
    package versions."""
    out = []
    for key in ("fem_granular", "git_commit", "git_diff_sha256"):
        # a key an older version did not record is not a difference
        if key in before and before.get(key) != now.get(key):
            out.append(f"{key} {before.get(key)} -> {now.get(key)}")
    old, new = before.get("versions") or {}, now.get("versions") or {}
    out += [f"{k} {old.get(k)} -> {new.get(k)}" for k in sorted(set(old) | set(new))
            if old.get(k) != new.get(k)]
    return out
