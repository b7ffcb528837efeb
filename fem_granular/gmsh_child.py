"""The child process that meshes a user's ``.geo`` file, isolated from the parent.

A ``.geo`` file is a program: ``For i In {1:1e9}`` keeps gmsh's parser busy and no option
of gmsh bounds it, so it is meshed in a process that can be killed (:func:`run_isolated`).
The child is started with ``python -I`` (no current folder, user site or ``PYTHON*``
variables on its path), in a private temporary folder that is also its working folder,
with an environment of ``PATH`` alone; it imports the fem_granular of the parent by its
folder, computed in the parent. gmsh in the child reads only the flattened, checked text
copied into that folder. The child asks Linux to kill it when its parent dies
(``PR_SET_PDEATHSIG``), and the parent kills it when it is stopped by SIGTERM or SIGINT
while waiting, or when the time limit is reached. gmsh has no option that disables its
``SystemCall``, so behind the checks of :mod:`~fem_granular.geo_safety` the child installs
a seccomp filter on Linux (x86-64 and ARM64) under which ``execve`` fails: no program can
start from it (:func:`_forbid_exec`). What the child runs is
:func:`fem_granular.meshing._run_gmsh`, handed to :func:`child_main` by the child's code.
"""

from __future__ import annotations

import ctypes
import errno
import math
import os
import pickle
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fem_granular.errors import CaseError, MeshError

if TYPE_CHECKING:
    from fem_granular.geo_safety import CheckedGeo
    from fem_granular.mesh_sizes import MeshOptions
    from fem_granular.shapes import ContainerSpec

__all__ = ["GEO_TIME_ENV", "GEO_TIME_LIMIT", "MAX_GEO_TIME_LIMIT", "geo_time_limit",
           "private_folder", "run_isolated", "write_geo"]

#: Seconds gmsh may take on a user's .geo file (parse, mesh, check and write), and the
#: environment variable that changes it. Measured: a .geo disk of 8e5 nodes (R = 120,
#: h = 0.25) took 378 s here at load 5; an hour bounds a looping file and leaves room
#: for the 5e6 nodes of MAX_NODES.
GEO_TIME_LIMIT = 3600.0
GEO_TIME_ENV = "FEM_GRANULAR_GEO_TIME_LIMIT"
#: Largest limit accepted (30 days): a timeout far beyond it overflows the wait.
MAX_GEO_TIME_LIMIT = 30 * 86400.0

#: The folder that holds this fem_granular package, computed here rather than taken from
#: the environment: the meshing child imports the same code, from a source checkout too.
_PACKAGE_PARENT = str(Path(__file__).resolve().parents[1])
#: What the child runs: this package first on its path, checked to be the one imported.
_CHILD_CODE = f"""\
import sys
sys.path.insert(0, {_PACKAGE_PARENT!r})
import fem_granular
if fem_granular.__file__ != {str(Path(__file__).resolve().with_name("__init__.py"))!r}:
    sys.exit(f"the gmsh child imported {{fem_granular.__file__}}, not the parent's fem_granular")
from fem_granular.gmsh_child import child_main
from fem_granular.meshing import _run_gmsh
child_main(_run_gmsh)
"""


def geo_time_limit() -> float:
    """Seconds gmsh may take on a user's ``.geo``: ``$FEM_GRANULAR_GEO_TIME_LIMIT``, else
    :data:`GEO_TIME_LIMIT`.

    Raises
    ------
    CaseError
        If the variable is set to anything but a positive number of seconds of at most
        :data:`MAX_GEO_TIME_LIMIT`.
    """
    text = os.environ.get(GEO_TIME_ENV)
    if text is None:
        return GEO_TIME_LIMIT
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0 < value <= MAX_GEO_TIME_LIMIT:
        raise CaseError(f"${GEO_TIME_ENV} = {text!r}: give the seconds gmsh may take on a "
                        f".geo file as a positive number of at most {MAX_GEO_TIME_LIMIT:g} "
                        f"(default {GEO_TIME_LIMIT:g}).")
    return value


@contextmanager
def private_folder() -> Iterator[Path]:
    """A new folder only this user can enter (``tempfile.mkdtemp``), removed afterwards."""
    try:
        work = Path(tempfile.mkdtemp(prefix="fem-granular-gmsh-"))
    except OSError as err:
        raise MeshError(f"No private temporary folder for gmsh could be made in "
                        f"{tempfile.gettempdir()} ({err.strerror}); set $TMPDIR to a "
                        "writable folder.") from err
    try:
        yield work
    finally:
        shutil.rmtree(work, ignore_errors=True)


def write_geo(geo: CheckedGeo, folder: Path) -> Path:
    """Write the checked, flattened text into ``folder``; the file gmsh is to read."""
    path = folder / "container.geo"
    path.write_bytes(geo.text.encode("latin-1"))
    return path


def run_isolated(spec: ContainerSpec, opts: MeshOptions, geo: CheckedGeo, out: Path,
                 limit: float) -> None:
    """:func:`~fem_granular.meshing._run_gmsh` on ``geo`` in a child Python process, killed
    after ``limit`` s.

    A ``.geo`` file is a program: ``For i In {1:1e9}`` keeps gmsh's parser busy and
    no option of gmsh bounds it, so the file is meshed in a process that can be killed.
    The child runs ``python -I`` in a private folder (its working folder, holding the
    flattened ``.geo``) with ``PATH`` as its only environment variable, and imports the
    fem_granular of :data:`_PACKAGE_PARENT`. It gets ``(spec, opts, geo, out, result)``
    pickled on stdin (from this process, not from the file) and writes its outcome,
    ``None`` or the ``(kind, message)`` of a CaseError or MeshError, pickled into the
    private folder. A plain subprocess rather than multiprocessing, so that it works
    inside daemonic worker processes (Dask) too.
    """
    with private_folder() as work:
        result = work / "result.pickle"
        payload = (spec, opts, str(write_geo(geo, work)), str(out), str(result))
        argv = [sys.executable, "-I", "-c", _CHILD_CODE, str(os.getpid())]
        try:
            returncode, stderr = _wait_child(argv, pickle.dumps(payload), work, limit)
        except subprocess.TimeoutExpired as exc:
            raise MeshError(
                f"gmsh did not finish {spec.describe()} within {limit:g} s and was stopped: "
                f"the file may loop (For ... In {{1:1e9}}) or mesh far too finely. Set "
                f"${GEO_TIME_ENV} to allow more time."
            ) from exc
        if not result.is_file():
            tail = stderr.decode(errors="replace").strip().splitlines()[-1:]
            raise MeshError(f"gmsh stopped without a result on {spec.describe()} (exit code "
                            f"{returncode}{': ' + tail[0] if tail else ''}).")
        outcome = pickle.loads(result.read_bytes())
    if outcome is not None:
        kind, message = outcome
        raise (CaseError if kind == "CaseError" else MeshError)(message)


def _wait_child(argv: list[str], payload: bytes, cwd: Path, limit: float) -> tuple[int, bytes]:
    """Run ``argv`` in ``cwd`` with ``payload`` on stdin; its exit code and stderr.

    The child is killed if the wait ends in any way but its exit: the time limit
    (``TimeoutExpired`` is raised), an exception, or SIGTERM or SIGINT to this process
    (:func:`_kill_on_signal`).
    """
    try:
        proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, cwd=cwd, env={"PATH": os.defpath})
    except OSError as err:
        raise MeshError(f"The gmsh child process could not be started ({err.strerror}).") from err
    with proc, _kill_on_signal(proc):
        try:
            _, stderr = proc.communicate(payload, timeout=limit)
        except BaseException:
            proc.kill()
            proc.wait()
            raise
    return proc.returncode, stderr


@contextmanager
def _kill_on_signal(proc: subprocess.Popen) -> Iterator[None]:
    """While in the block, SIGTERM and SIGINT first kill ``proc``, then act as before.

    A handler of the caller (the CLI's, raising KeyboardInterrupt) is called; where the
    default action would end the process, SystemExit(128 + signal) ends it instead, so that
    the temporary files are removed on the way out. Signals are handled in the main thread
    only; elsewhere (a Dask worker's thread) and for SIGKILL, the child's parent-death
    signal ends it (:func:`_die_with_parent`).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGTERM, signal.SIGINT)}
    before = {sig: h for sig, h in before.items() if h not in (signal.SIG_IGN, None)}

    def stop(signum: int, frame: Any) -> None:
        proc.kill()
        signal.signal(signum, before[signum])
        if callable(before[signum]):
            before[signum](signum, frame)
        else:
            raise SystemExit(128 + signum)

    for sig in before:
        signal.signal(sig, stop)
    try:
        yield
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)


_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>


def _die_with_parent(parent: int) -> None:
    """Have Linux SIGKILL this process when its parent ends, and end now if it has already.

    A parent killed during meshing (SIGKILL, a Dask worker stopped by its nanny) would
    otherwise leave gmsh running without a time limit. The signal follows the death of the
    parent's thread that started the child, which waits for the child until it ends. On
    other systems only the check is made.
    """
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)


# seccomp: the audit architecture and the numbers of execve and execveat, per machine
_EXEC_SYSCALLS = {"x86_64": (0xC000003E, (59, 322)), "aarch64": (0xC00000B7, (221, 281))}
_X32_BIT = 0x40000000  # x86_64's x32 ABI: the same calls with this bit set


def _forbid_exec() -> bool:
    """Make every later ``execve`` of this process fail with EPERM (Linux seccomp filter).

    The second wall behind :mod:`~fem_granular.geo_safety`: gmsh has no option that turns
    its ``SystemCall`` off, and the meshing child never starts a program, so a command that
    slipped through the check still could not run. Returns whether the filter is in place
    (not on other systems or machines, or where seccomp is unavailable).
    """
    arch = _EXEC_SYSCALLS.get(os.uname().machine) if sys.platform.startswith("linux") else None
    if arch is None:
        return False
    audit, calls = arch

    def op(code: int, k: int, jt: int = 0, jf: int = 0) -> tuple[int, int, int, int]:
        return code, jt, jf, k

    ld, jeq, jge, ret = 0x20, 0x15, 0x35, 0x06  # BPF_LD|W|ABS, BPF_JMP|JEQ|K, JGE, BPF_RET
    allow, deny, kill = 0x7FFF0000, 0x00050000 | errno.EPERM, 0x80000000
    program = [op(ld, 4), op(jeq, audit, 1, 0), op(ret, kill),  # another ABI: end
               op(ld, 0), op(jge, _X32_BIT, len(calls) + 1, 0),
               *(op(jeq, nr, len(calls) - i, 0) for i, nr in enumerate(calls)),
               op(ret, allow), op(ret, deny)]

    class Filter(ctypes.Structure):
        _fields_ = [("code", ctypes.c_ushort), ("jt", ctypes.c_ubyte), ("jf", ctypes.c_ubyte),
                    ("k", ctypes.c_uint)]

    class Program(ctypes.Structure):
        _fields_ = [("len", ctypes.c_ushort), ("filter", ctypes.POINTER(Filter))]

    filters = (Filter * len(program))(*(Filter(*f) for f in program))
    libc = ctypes.CDLL(None, use_errno=True)
    no_new_privs, set_seccomp, mode_filter = 38, 22, 2  # from <linux/prctl.h>, <linux/seccomp.h>
    return (libc.prctl(no_new_privs, 1, 0, 0, 0) == 0 and libc.prctl(
        set_seccomp, mode_filter, ctypes.byref(Program(len(program), filters)), 0, 0) == 0)


def child_main(run_gmsh: Callable[..., None]) -> None:
    """The child of :func:`run_isolated`: ``run_gmsh`` on the pickled arguments from
    stdin; ``sys.argv[1]`` is the parent's pid."""
    _die_with_parent(int(sys.argv[1]))
    _forbid_exec()
    spec, opts, geo, out, result = pickle.loads(sys.stdin.buffer.read())
    try:
        run_gmsh(spec, opts, Path(out), Path(geo))
        outcome = None
    except (CaseError, MeshError) as exc:
        outcome = (type(exc).__name__, str(exc))
    Path(result).write_bytes(pickle.dumps(outcome))
