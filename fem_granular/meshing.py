"""Meshing a container with gmsh, and the cache of generated meshes.

Generated containers are built through their shape's geometry
(:meth:`~fem_granular.shapes.base.Shape.add_geometry`, OpenCASCADE kernel) and meshed by
gmsh into linear triangles; a ``.geo`` file is checked and flattened
(:mod:`fem_granular.geo_safety`) and meshed in an isolated child process. Every mesh is
checked against its container as it was written, reloaded from the file
(:mod:`fem_granular.mesh_checks`), and kept on disk under a content hash, so a repeated
run never calls gmsh. :func:`build_mesh` returns the loaded, checked
:class:`~fem_granular.triangulation.Mesh2D`.

The child that meshes a ``.geo`` (:func:`_run_gmsh_isolated`) is started with ``python
-I`` (no current folder, user site or ``PYTHON*`` variables on its path), in a private
temporary folder that is also its working folder, with an environment of ``PATH`` alone;
it imports the fem_granular of the parent by its folder, computed in the parent. gmsh in
the child reads only the flattened, checked text copied into that folder. The child asks
Linux to kill it when its parent dies (``PR_SET_PDEATHSIG``), and the parent kills it when
it is stopped by SIGTERM or SIGINT while waiting, or when the time limit is reached.
gmsh has no option that disables its ``SystemCall``, so behind the checks of
:mod:`~fem_granular.geo_safety` the child installs a seccomp filter on Linux (x86-64 and
ARM64) under which ``execve`` fails: no program can start from it (:func:`_forbid_exec`).
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import json
import math
import os
import pickle
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gmsh
import meshio
import numpy as np
import pygmsh
from scipy.spatial import cKDTree

from fem_granular import mesh_checks
from fem_granular.errors import CaseError, InputError, MeshError
from fem_granular.geo_safety import CheckedGeo, check_geo
from fem_granular.mesh_sizes import (
    MAX_NODES,
    MeshOptions,
    check_resolution,
    estimate,
    estimated_nodes,
    refuse_too_many,
    sci,
    transition,
)
from fem_granular.runfolder.safe import write_with
from fem_granular.shapes import ContainerSpec
from fem_granular.shapes.base import fmt
from fem_granular.shapes.file import PROJECT_MESHES
from fem_granular.triangulation import Mesh2D, load_mesh

__all__ = ["CACHE_ENV", "GEO_TIME_ENV", "GEO_TIME_LIMIT", "MAX_GEO_TIME_LIMIT", "MAX_WALL_EDGES",
           "MESH_FORMAT_VERSION", "MeshCacheError", "add_geometry", "build_mesh",
           "default_cache_dir", "generate_mesh", "geo_time_limit"]

#: Bump when the way meshes are generated changes, so that stale cache entries are ignored.
#: (2: meshes are checked after gmsh returns; 3: checked as written, .geo keyed by its
#: flattened text.)
MESH_FORMAT_VERSION = 3

#: Most edges on the wall of a .geo mesh (the containers of the studies have < 1e4): no
#: element is made smaller than the wall length over this, which bounds the 1D mesh made
#: to estimate the 2D one (5e5 edges: 1.5 s, 150 MB).
MAX_WALL_EDGES = MAX_NODES // 10

#: Environment variable that overrides the default mesh cache folder.
CACHE_ENV = "FEM_GRANULAR_MESH_CACHE"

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
from fem_granular.meshing import _gmsh_child
_gmsh_child()
"""

# gmsh keeps global state and is not thread-safe: one model at a time per process.
_GMSH_LOCK = threading.Lock()


class MeshCacheError(InputError):
    """A mesh cache folder (from the environment or the default) that cannot be used."""


def default_cache_dir() -> Path:
    """Folder where generated meshes are cached.

    ``$FEM_GRANULAR_MESH_CACHE`` if set; else ``meshes/cache`` in a source checkout; else
    ``$XDG_CACHE_HOME/fem-granular/meshes`` if that is an absolute path (the XDG rule),
    else ``$HOME/.cache/fem-granular/meshes``.

    Raises
    ------
    MeshCacheError
        If the default is needed and ``$HOME`` is not an absolute path.
    """
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(os.path.expanduser(env))  # Path's expanduser fails on '~nosuchuser'
    if PROJECT_MESHES.is_dir():
        return PROJECT_MESHES / "cache"
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    if os.path.isabs(xdg):
        return Path(xdg) / "fem-granular" / "meshes"
    home = os.environ.get("HOME")
    if home is None:
        home = os.path.expanduser("~")  # the password database's
    if not os.path.isabs(home):  # expanduser would make HOME = "" the root folder
        raise MeshCacheError(
            f"The mesh cache folder defaults to $HOME/.cache/fem-granular/meshes, but $HOME = "
            f"{home!r} is not an absolute path (nor is $XDG_CACHE_HOME); set $HOME, "
            f"$XDG_CACHE_HOME or ${CACHE_ENV} to an absolute folder."
        )
    return Path(home) / ".cache" / "fem-granular" / "meshes"


def _cache_key(spec: ContainerSpec, opts: MeshOptions, geo: CheckedGeo | None) -> str:
    payload: dict[str, Any] = {
        "container": spec.to_table(),
        "mesh": opts.to_table(),
        "gmsh": gmsh.__version__,
        "format": MESH_FORMAT_VERSION,
    }
    if geo is not None:
        # the text gmsh reads: the .geo with its checked Includes in place
        payload["geo_sha256"] = hashlib.sha256(geo.text.encode("latin-1")).hexdigest()
    canonical = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def generate_mesh(spec: ContainerSpec, opts: MeshOptions, cache_dir: Path | None = None) -> Path:
    """Mesh the container (or find it in the cache) and return the ``.msh`` file.

    Parameters
    ----------
    spec : ContainerSpec
        The container. For shape ``"file"``, a ``.msh`` is returned as is (``opts`` and the
        cache are not used) and a ``.geo`` is meshed by gmsh with ``Mesh.MeshSizeMax = h``
        and the refinements of ``opts``, with the ``wall`` being every boundary curve.
    opts : MeshOptions
        Element sizes.
    cache_dir : Path, optional
        Where to keep generated meshes; default :func:`default_cache_dir`.

    Returns
    -------
    Path
        ``<cache_dir>/<shape>-<hash16>.msh``, keyed by the spec, the options, the gmsh
        version and :data:`MESH_FORMAT_VERSION` (and the ``.geo`` file's content). A cached
        file is returned without calling gmsh.

    Raises
    ------
    CaseError
        If ``h`` does not fit the container (see :func:`check_resolution`).
    MeshError
        If the mesh or geometry file is missing, unsafe, or gmsh cannot mesh it.
    MeshCacheError
        If the cache folder cannot be made, read or written.
    """
    geo = limit = None
    if spec.shape == "file":
        source = Path(spec.path)
        if not source.is_file():
            raise MeshError(f"Mesh file {source} does not exist (any more).")
        if source.suffix.lower() == ".msh":
            return source
        geo, limit = check_geo(source), geo_time_limit()  # read and checked once, here
    check_resolution(spec, opts)
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    target = folder / f"{spec.shape}-{_cache_key(spec, opts, geo)}.msh"
    default = cache_dir is None
    with _cache_errors(folder, default):
        if target.is_file():
            return target
        folder.mkdir(parents=True, exist_ok=True)

    def mesh_to(path: Path) -> None:
        if geo is not None:
            _run_gmsh_isolated(spec, opts, geo, path, limit)
        else:
            _run_gmsh(spec, opts, path)

    # gmsh writes under a temporary name in the same folder, renamed atomically into
    # place, so that a parallel run never reads a half-written file
    with _cache_errors(folder, default):
        return write_with(folder, target.name, mesh_to)


@contextmanager
def _cache_errors(folder: Path, default: bool) -> Iterator[None]:
    """Turn an OSError on the cache ``folder`` into a :class:`MeshCacheError`."""
    try:
        yield
    except OSError as err:
        origin = (f"${CACHE_ENV}" if os.environ.get(CACHE_ENV) else "the default") if default \
            else "the folder given"
        raise MeshCacheError(
            f"The mesh cache folder {str(folder)!r} ({origin}) cannot be used: "
            f"{err.strerror or err}. Set ${CACHE_ENV} to a folder this user can create and "
            "write; a mesh is kept there under a content hash."
        ) from err


# Options set for every meshing run, after a .geo file is read (sizes are set per run on
# top of these): linear triangles on every surface, unpartitioned.
_GMSH_OPTIONS: dict[str, float] = {
    "Mesh.ElementOrder": 1,
    "Mesh.Algorithm": 6,  # Frontal-Delaunay: well-shaped triangles
    "Mesh.MeshSizeMax": 1e22,
    "Mesh.MeshSizeMin": 0,
    "Mesh.MeshSizeFromPoints": 1,
    "Mesh.MeshSizeExtendFromBoundary": 1,
    "Mesh.MeshSizeFromCurvature": 0,
    "Mesh.RecombineAll": 0,
    "Mesh.SubdivisionAlgorithm": 0,
    "Mesh.NbPartitions": 0,
    "Mesh.MeshOnlyVisible": 0,
    "Mesh.MeshOnlyEmpty": 0,
    "Mesh.MaxNumThreads1D": 0,
    "Mesh.MaxNumThreads2D": 0,
}

# Options that change what gmsh.write puts in the file (a .geo may set any Mesh.* option),
# set right before writing; the file is then reloaded and checked as written.
_WRITE_OPTIONS: dict[str, float] = {
    "Mesh.ScalingFactor": 1,
    "Mesh.Format": 1,  # .msh
    "Mesh.MshFileVersion": 4.1,
    "Mesh.Binary": 1,
    "Mesh.SaveAll": 0,
    "Mesh.SaveElementTagType": 1,
    "Mesh.SaveParametric": 0,
    "Mesh.SaveTopology": 0,
    "Mesh.SaveGroupsOfNodes": 0,
    "Mesh.SaveGroupsOfElements": 1,
    "Mesh.SaveWithoutOrphans": 0,
    "Mesh.PartitionSplitMeshFiles": 0,
    "Mesh.FirstNodeTag": 1,
    "Mesh.FirstElementTag": 1,
}


@contextmanager
def _gmsh_model(name: str) -> Iterator[None]:
    """A fresh gmsh model, silenced; gmsh is initialised and finalised around it if needed.

    If the caller already has gmsh running, it is reused: our model is removed afterwards
    and the options we touch are restored.
    """
    with _GMSH_LOCK:
        owner = not gmsh.isInitialized()
        if owner:
            # no user config files (the cache key must describe the mesh); no SIGINT
            # handler, which would fail outside the main thread and kill the process on ^C
            gmsh.initialize(readConfigFiles=False, interruptible=False)
            previous_model = None
        else:
            previous_model = gmsh.model.getCurrent()
        saved = {k: gmsh.option.getNumber(k) for k in {**_GMSH_OPTIONS, **_WRITE_OPTIONS}}
        saved["General.Terminal"] = gmsh.option.getNumber("General.Terminal")
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add(name)
        try:
            yield
        finally:
            gmsh.model.remove()
            if owner:
                gmsh.finalize()
            else:
                for key, value in saved.items():
                    gmsh.option.setNumber(key, value)
                if previous_model in gmsh.model.list():
                    gmsh.model.setCurrent(previous_model)


def _run_gmsh(spec: ContainerSpec, opts: MeshOptions, out: Path, geo: Path | None = None) -> None:
    """Build the geometry of ``spec``, mesh it with ``opts`` and write ``out`` (.msh).

    For a ``.geo`` container, ``geo`` is the checked, flattened copy that gmsh reads
    (default: check and flatten ``spec.path`` into a private folder, for tests in this
    process). The mesh is checked as written: ``out`` is read back.
    """
    if spec.shape == "file" and geo is None:
        with _private_folder() as work:
            return _run_gmsh(spec, opts, out, _write_geo(check_geo(Path(spec.path)), work))
    with _gmsh_model(spec.shape):
        try:
            if spec.shape == "file":
                surfaces = _merge_geo(geo, Path(spec.path).name)
            else:
                add_geometry(spec)
                gmsh.model.occ.synchronize()
                surfaces = gmsh.model.getEntities(2)
            wall = sorted(
                {
                    abs(tag)
                    for _, tag in gmsh.model.getBoundary(surfaces, combined=True, oriented=False)
                }
            )
            # A .geo file may define its own physical groups; those are kept.
            if not gmsh.model.getPhysicalGroups(2):
                gmsh.model.addPhysicalGroup(2, [t for _, t in surfaces], name="domain")
            if wall and not gmsh.model.getPhysicalGroups(1):
                gmsh.model.addPhysicalGroup(1, wall, name="wall")
            for key, value in _GMSH_OPTIONS.items():
                gmsh.option.setNumber(key, value)
            gmsh.option.setNumber("Mesh.MeshSizeMax", opts.h)
            if spec.shape != "file":
                # Generated walls carry no sizes of their own; without this, the many short
                # edges of a digitised polygon would set the size of the whole interior.
                gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
            # the surfaces written to the file: those of the 2D physical groups
            meshed = [(2, int(t)) for dim, group in gmsh.model.getPhysicalGroups(2)
                      for t in gmsh.model.getEntitiesForPhysicalGroup(dim, group)]
            loops = mesh_checks.boundary_loops(meshed)
            outline = None
            if spec.shape == "file":
                outline = _geo_outline(spec, opts, loops)
            _add_size_fields(opts, wall)
            gmsh.model.mesh.generate(1)
            if outline is None:
                area, perimeter = spec.area(), spec.geometry.perimeter()
                expected = estimated_nodes(spec, opts)
            else:
                area, perimeter = outline
                expected = _geo_estimate(spec, opts, loops, outline)
            gmsh.model.mesh.generate(2)
            nodes_at_h = estimate(area, perimeter, MeshOptions(h=opts.h))
            for key, value in _WRITE_OPTIONS.items():
                gmsh.option.setNumber(key, value)
            gmsh.write(str(out))
            _check_generated(spec, opts, _written_triangulation(out), loops, wall,
                             (nodes_at_h, expected))
        except (CaseError, MeshError):
            raise
        except Exception as exc:  # gmsh reports every failure as a bare Exception
            raise MeshError(
                f"gmsh could not mesh {spec.describe()} with h = {fmt(opts.h)}: {exc}"
            ) from exc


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
def _private_folder() -> Iterator[Path]:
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


def _write_geo(geo: CheckedGeo, folder: Path) -> Path:
    """Write the checked, flattened text into ``folder``; the file gmsh is to read."""
    path = folder / "container.geo"
    path.write_bytes(geo.text.encode("latin-1"))
    return path


def _run_gmsh_isolated(spec: ContainerSpec, opts: MeshOptions, geo: CheckedGeo, out: Path,
                       limit: float) -> None:
    """:func:`_run_gmsh` on ``geo`` in a child Python process, killed after ``limit`` s.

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
    with _private_folder() as work:
        result = work / "result.pickle"
        payload = (spec, opts, str(_write_geo(geo, work)), str(out), str(result))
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


def _gmsh_child() -> None:
    """The child of :func:`_run_gmsh_isolated`; ``sys.argv[1]`` is the parent's pid."""
    _die_with_parent(int(sys.argv[1]))
    _forbid_exec()
    spec, opts, geo, out, result = pickle.loads(sys.stdin.buffer.read())
    try:
        _run_gmsh(spec, opts, Path(out), Path(geo))
        outcome = None
    except (CaseError, MeshError) as exc:
        outcome = (type(exc).__name__, str(exc))
    Path(result).write_bytes(pickle.dumps(outcome))


def _geo_outline(spec: ContainerSpec, opts: MeshOptions,
                 loops: list[list[tuple[int, int]]]) -> tuple[float, float]:
    """Area and wall length of a .geo geometry, before meshing; refuse it if too large.

    Every element size is at most ``h`` (``Mesh.MeshSizeMax``), so a mesh of the outline's
    area has at least about :func:`estimated_nodes` of it: beyond :data:`MAX_NODES` the
    file is refused before gmsh allocates anything. No element is made smaller than the
    wall length / :data:`MAX_WALL_EDGES`, which bounds the 1D mesh that
    :func:`_geo_estimate` makes.
    """
    area, perimeter = mesh_checks.enclosed_area(loops, meshed=False)
    basis = f" (its outline encloses {area:.6g} with a wall of {perimeter:.6g})"
    refuse_too_many(estimate(area, perimeter, opts), spec, opts, basis)
    gmsh.option.setNumber("Mesh.MeshSizeMin", perimeter / MAX_WALL_EDGES)
    return area, perimeter


def _geo_estimate(spec: ContainerSpec, opts: MeshOptions, loops: list[list[tuple[int, int]]],
                  outline: tuple[float, float]) -> float:
    r"""Node count of a .geo mesh, from the 1D mesh of its wall; refuse it if too large.

    Without refinements, the sizes in a .geo file (``lc`` of its points) reach the interior
    from the wall (``Mesh.MeshSizeExtendFromBoundary``), so the interior is meshed at about
    the wall's edge length: the estimate uses the mean wall edge, capped by ``h``. That is
    exact for uniform sizes and rough (a factor of a few) where the sizes in the file vary
    strongly; its job is to stop the gross cases (a tiny ``lc`` or ``h``) before 2D
    meshing. With refinements the size fields alone set the sizes.
    """
    area, perimeter = outline
    segments = mesh_checks.curve_segments(sorted({t for loop in loops for t, _ in loop}))
    ell = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
    ell = ell[ell > 0]
    floor = perimeter / MAX_WALL_EDGES
    if ell.size and ell.min() < 1.5 * floor:  # gmsh stopped at Mesh.MeshSizeMin
        raise MeshError(
            f"Geometry file {Path(spec.path).name} (or the [mesh] refinements) asks for "
            f"elements smaller than {floor:.2g} on its wall, its length {perimeter:.6g} over "
            f"{sci(MAX_WALL_EDGES)}; this tool makes no elements that small (the containers of "
            "the studies have fewer than 1e4 wall edges) and refuses the file before 2D "
            "meshing. Use larger sizes (lc) in the file."
        )
    sizes, basis = opts, ""
    if opts.refine_wall is None and opts.refine_point is None:
        typical = float(ell.mean()) if ell.size else opts.h
        if typical < opts.h:
            sizes = MeshOptions(h=typical)
            basis = (f" (the sizes given in the file make its wall edges {typical:.3g} long on "
                     "average, and gmsh carries them into the interior)")
    nodes = estimate(area, perimeter, sizes)
    refuse_too_many(nodes, spec, opts, basis)
    return nodes


def _written_triangulation(out: Path) -> tuple[np.ndarray, np.ndarray]:
    """The nodes (N, 2) and linear triangles (E, 3) of the .msh file as gmsh wrote it (only
    the nodes the triangles use)."""
    mesh = meshio.gmsh.read(str(out))  # (meshio.read would try other formats first)
    blocks = [c.data for c in mesh.cells if c.type == "triangle"]
    nodes = np.concatenate(blocks) if blocks else np.zeros((0, 3), dtype=np.int64)
    used, triangles = np.unique(nodes, return_inverse=True)
    return mesh.points[used, :2], triangles.reshape(-1, 3)


def _check_generated(spec: ContainerSpec, opts: MeshOptions,
                     written: tuple[np.ndarray, np.ndarray],
                     loops: list[list[tuple[int, int]]], wall: list[int],
                     estimates: tuple[float, float]) -> None:
    """Refuse a written mesh that does not cover the container at the sizes of ``opts``.

    The area to cover is the analytic one for generated shapes, within the chord deficit
    of the wall edges (:func:`~fem_granular.mesh_checks.chord_deficit`; zero for straight
    walls), and for a .geo file the polygon of its 1D wall mesh, which a correct
    triangulation tiles exactly. Both have a 1e-9 relative allowance for rounding.
    ``estimates`` are the node counts at the uniform size h and with the refinements.
    """
    points, triangles = written
    walls = mesh_checks.curve_segments(wall)
    if spec.shape == "file":
        area, _ = mesh_checks.enclosed_area(loops, meshed=True)
        tol = 0.0
    else:
        area = spec.area()
        tol = mesh_checks.chord_deficit(
            np.linalg.norm(walls[:, 1] - walls[:, 0], axis=1), spec.geometry.min_wall_radius())
    mesh_checks.check_mesh(
        points, triangles, name=f"{spec.describe()} with h = {fmt(opts.h)}", area=area,
        area_tol=tol + 1e-9 * area, nodes_at_h=estimates[0], estimate=estimates[1],
        wall_nodes=len(walls),
        sizes=_target_sizes(points, opts, walls.reshape(-1, 2)),
    )


def _target_sizes(points: np.ndarray, opts: MeshOptions, wall: np.ndarray) -> np.ndarray:
    """The element size that :func:`_add_size_fields` asks for at ``points``.

    ``h``, lowered by each refinement to its fine size within its reach and growing back
    linearly over :func:`_transition` (gmsh's Threshold field). The distance to the wall is
    that to the nearest ``wall`` node, at most half a wall edge more than the true one.
    """
    sizes = np.full(len(points), opts.h)

    def ramp(distance: np.ndarray, h_fine: float, reach: float) -> np.ndarray:
        grow = np.clip((distance - reach) / transition(opts.h, h_fine), 0.0, 1.0)
        return h_fine + (opts.h - h_fine) * grow

    if opts.refine_wall is not None and len(wall):
        distance, _ = cKDTree(wall).query(points)
        sizes = np.minimum(sizes, ramp(distance, *opts.refine_wall))
    if opts.refine_point is not None:
        x, y, h_point, radius = opts.refine_point
        sizes = np.minimum(sizes, ramp(np.hypot(points[:, 0] - x, points[:, 1] - y),
                                       h_point, radius))
    return sizes


def _merge_geo(path: Path, name: str) -> list[tuple[int, int]]:
    """Read the checked, flattened .geo ``path`` of the user's file ``name`` into the
    current model; return its surfaces."""
    gmsh.merge(str(path))
    if gmsh.model.getEntities(3):
        raise MeshError(
            f"Geometry file {name} defines volumes; the solver needs a plane 2D "
            "geometry (points, curves and plane surfaces only)."
        )
    surfaces = gmsh.model.getEntities(2)
    if not surfaces:
        raise MeshError(
            f"Geometry file {name} has no surface to mesh; it must define at least one "
            "Plane Surface (or an OpenCASCADE surface such as Disk or Rectangle)."
        )
    # (a surface that is not plane is caught by load_mesh on the meshed nodes)
    return surfaces


def add_geometry(spec: ContainerSpec) -> None:
    """Add the container surface to the current gmsh model (OpenCASCADE kernel)."""
    # Used without its context manager: _gmsh_model owns initialisation and the model.
    spec.geometry.add_geometry(pygmsh.occ.Geometry())


def _curve_length(tag: int) -> float:
    """Length of a model curve, from its parametrisation (works for both gmsh kernels)."""
    xy = mesh_checks.curve_points(tag)
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def _add_size_fields(opts: MeshOptions, wall: list[int]) -> None:
    """Set a background size field for the refinements in ``opts`` (none if there are none)."""
    field = gmsh.model.mesh.field
    thresholds = []

    def threshold(distance: int, h_fine: float, reach: float) -> int:
        tag = field.add("Threshold")
        field.setNumber(tag, "InField", distance)
        field.setNumber(tag, "SizeMin", h_fine)
        field.setNumber(tag, "SizeMax", opts.h)
        field.setNumber(tag, "DistMin", reach)
        field.setNumber(tag, "DistMax", reach + transition(opts.h, h_fine))
        return tag

    if opts.refine_wall is not None and wall:
        h_wall, width = opts.refine_wall
        distance = field.add("Distance")
        field.setNumbers(distance, "CurvesList", wall)
        # sample each curve every h_wall / 4 so the distance is accurate at the scale h_wall
        longest = max(_curve_length(tag) for tag in wall)
        field.setNumber(distance, "Sampling", min(math.ceil(4.0 * longest / h_wall), 100_000))
        thresholds.append(threshold(distance, h_wall, width))
    if opts.refine_point is not None:
        x, y, h_point, radius = opts.refine_point
        # an analytic distance avoids adding a stray geometric point to the model
        distance = field.add("MathEval")
        field.setString(distance, "F", f"Sqrt((x - ({x!r}))^2 + (y - ({y!r}))^2)")
        thresholds.append(threshold(distance, h_point, radius))
    if not thresholds:
        return
    background = field.add("Min")
    field.setNumbers(background, "FieldsList", thresholds)
    field.setAsBackgroundMesh(background)
    # sizes come from the field alone; otherwise coarse boundary sizes leak inwards
    for key in ("MeshSizeFromPoints", "MeshSizeExtendFromBoundary", "MeshSizeFromCurvature"):
        gmsh.option.setNumber(f"Mesh.{key}", 0)


def build_mesh(spec: ContainerSpec, opts: MeshOptions, cache_dir: Path | None = None) -> Mesh2D:
    """Generate (or fetch from the cache) and load the mesh of a container.

    Parameters
    ----------
    spec : ContainerSpec
    opts : MeshOptions
    cache_dir : Path, optional
        See :func:`generate_mesh`.

    Returns
    -------
    Mesh2D
        The checked, RCM-renumbered mesh.
    """
    path = generate_mesh(spec, opts, cache_dir)
    try:
        return load_mesh(path)
    except MeshError as exc:
        if path.suffix == ".msh" and spec.shape == "file" and Path(spec.path) != path:
            raise MeshError(f"{exc} (The mesh was generated from {spec.path}.)") from exc
        raise
