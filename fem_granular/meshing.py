"""Meshing a container with gmsh, and the cache of generated meshes.

Generated containers are built through their shape's geometry
(:meth:`~fem_granular.shapes.base.Shape.add_geometry`, OpenCASCADE kernel) and meshed by
gmsh into linear triangles; a ``.geo`` file is checked (:mod:`fem_granular.geo_safety`)
and merged. Every mesh is checked against its container before it is written
(:mod:`fem_granular.mesh_checks`), and kept on disk under a content hash, so a repeated
run never calls gmsh. :func:`build_mesh` returns the loaded, checked
:class:`~fem_granular.triangulation.Mesh2D`.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import pickle
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gmsh
import numpy as np
import pygmsh
from scipy.spatial import cKDTree

from fem_granular import mesh_checks
from fem_granular.errors import CaseError, MeshError
from fem_granular.geo_safety import check_geo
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
from fem_granular.shapes import ContainerSpec
from fem_granular.shapes.base import fmt
from fem_granular.shapes.file import PROJECT_MESHES
from fem_granular.triangulation import Mesh2D, load_mesh

__all__ = ["CACHE_ENV", "GEO_TIME_ENV", "GEO_TIME_LIMIT", "MAX_WALL_EDGES", "MESH_FORMAT_VERSION",
           "add_geometry", "build_mesh", "default_cache_dir", "generate_mesh", "geo_time_limit"]

#: Bump when the way meshes are generated changes, so that stale cache entries are ignored.
#: (2: meshes are checked after gmsh returns; older cache entries were not.)
MESH_FORMAT_VERSION = 2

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

# gmsh keeps global state and is not thread-safe: one model at a time per process.
_GMSH_LOCK = threading.Lock()


def default_cache_dir() -> Path:
    """Folder where generated meshes are cached.

    ``$FEM_GRANULAR_MESH_CACHE`` if set; else ``meshes/cache`` in a source checkout; else
    ``$XDG_CACHE_HOME/fem-granular/meshes`` (default ``~/.cache/fem-granular/meshes``).
    """
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    if PROJECT_MESHES.is_dir():
        return PROJECT_MESHES / "cache"
    xdg = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(xdg) / "fem-granular" / "meshes"


def _cache_key(spec: ContainerSpec, opts: MeshOptions) -> str:
    payload: dict[str, Any] = {
        "container": spec.to_table(),
        "mesh": opts.to_table(),
        "gmsh": gmsh.__version__,
        "format": MESH_FORMAT_VERSION,
    }
    if spec.shape == "file":
        # every file gmsh will read (the .geo and its Includes), checked before gmsh runs
        payload["geo_sha256"] = [hashlib.sha256(f.read_bytes()).hexdigest()
                                 for f in check_geo(Path(spec.path))]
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
        If the mesh or geometry file is missing or gmsh cannot mesh it.
    """
    if spec.shape == "file":
        source = Path(spec.path)
        if not source.is_file():
            raise MeshError(f"Mesh file {source} does not exist (any more).")
        if source.suffix.lower() == ".msh":
            return source
    check_resolution(spec, opts)
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    target = folder / f"{spec.shape}-{_cache_key(spec, opts)}.msh"
    if target.is_file():
        return target
    folder.mkdir(parents=True, exist_ok=True)
    # Write under a temporary name in the same folder, then rename atomically, so that a
    # parallel run never reads a half-written file.
    fd, tmp_name = tempfile.mkstemp(dir=folder, prefix=f".{target.stem}-", suffix=".msh")
    os.close(fd)
    try:
        if spec.shape == "file":
            _run_gmsh_isolated(spec, opts, Path(tmp_name))
        else:
            _run_gmsh(spec, opts, Path(tmp_name))
        os.chmod(tmp_name, 0o644)  # mkstemp makes it private; the cache may be shared
        os.replace(tmp_name, target)
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return target


# Options set for every meshing run (sizes are set per run on top of these).
_GMSH_OPTIONS: dict[str, float] = {
    "Mesh.ElementOrder": 1,
    "Mesh.Algorithm": 6,  # Frontal-Delaunay: well-shaped triangles
    "Mesh.MeshSizeMax": 1e22,
    "Mesh.MeshSizeMin": 0,
    "Mesh.MeshSizeFromPoints": 1,
    "Mesh.MeshSizeExtendFromBoundary": 1,
    "Mesh.MeshSizeFromCurvature": 0,
    "Mesh.MshFileVersion": 4.1,
    "Mesh.Binary": 1,
    "Mesh.SaveAll": 0,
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
        saved = {k: gmsh.option.getNumber(k) for k in _GMSH_OPTIONS}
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


def _run_gmsh(spec: ContainerSpec, opts: MeshOptions, out: Path) -> None:
    """Build the geometry of ``spec``, mesh it with ``opts`` and write ``out`` (.msh)."""
    with _gmsh_model(spec.shape):
        try:
            if spec.shape == "file":
                surfaces = _merge_geo(Path(spec.path))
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
            _check_generated(spec, opts, meshed, loops, wall, (nodes_at_h, expected))
            gmsh.write(str(out))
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
        If the variable is set to anything but a positive number of seconds.
    """
    text = os.environ.get(GEO_TIME_ENV)
    if text is None:
        return GEO_TIME_LIMIT
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (value > 0 and math.isfinite(value)):
        raise CaseError(f"${GEO_TIME_ENV} = {text!r}: give the seconds gmsh may take on a "
                        f".geo file as a positive number (default {GEO_TIME_LIMIT:g}).")
    return value


def _run_gmsh_isolated(spec: ContainerSpec, opts: MeshOptions, out: Path) -> None:
    """:func:`_run_gmsh` in a child Python process, killed after :func:`geo_time_limit`.

    A ``.geo`` file is a program: ``For i In {1:1e9}`` keeps gmsh's parser busy and
    no option of gmsh bounds it, so the file is meshed in a process that can be killed.
    The child gets ``(spec, opts, out)`` pickled on stdin (from this process, not from the
    file) and writes its outcome, ``None`` or the ``(kind, message)`` of a CaseError or
    MeshError, pickled into ``out + ".result"``. A plain subprocess rather than
    multiprocessing, so that it works inside daemonic worker processes (Dask) too.
    """
    limit = geo_time_limit()
    result = out.with_name(out.name + ".result")
    code = "from fem_granular.meshing import _gmsh_child; _gmsh_child()"
    try:
        proc = subprocess.run([sys.executable, "-c", code],
                              input=pickle.dumps((spec, opts, str(out), str(result))),
                              capture_output=True, timeout=limit, check=False)
        if not result.is_file():
            tail = proc.stderr.decode(errors="replace").strip().splitlines()[-1:]
            raise MeshError(f"gmsh stopped without a result on {spec.describe()} (exit code "
                            f"{proc.returncode}{': ' + tail[0] if tail else ''}).")
        outcome = pickle.loads(result.read_bytes())
    except subprocess.TimeoutExpired as exc:
        raise MeshError(
            f"gmsh did not finish {spec.describe()} within {limit:g} s and was stopped: the "
            f"file may loop (For ... In {{1:1e9}}) or mesh far too finely. Set "
            f"${GEO_TIME_ENV} to allow more time."
        ) from exc
    finally:
        result.unlink(missing_ok=True)
    if outcome is not None:
        kind, message = outcome
        raise (CaseError if kind == "CaseError" else MeshError)(message)


def _gmsh_child() -> None:
    """The child of :func:`_run_gmsh_isolated`."""
    spec, opts, out, result = pickle.loads(sys.stdin.buffer.read())
    try:
        _run_gmsh(spec, opts, Path(out))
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


def _check_generated(spec: ContainerSpec, opts: MeshOptions, meshed: list[tuple[int, int]],
                     loops: list[list[tuple[int, int]]], wall: list[int],
                     estimates: tuple[float, float]) -> None:
    """Refuse a gmsh mesh that does not cover the container at the sizes of ``opts``.

    The area to cover is the analytic one for generated shapes, within the chord deficit
    of the wall edges (:func:`~fem_granular.mesh_checks.chord_deficit`; zero for straight
    walls), and for a .geo file the polygon of its 1D wall mesh, which a correct
    triangulation tiles exactly. Both have a 1e-9 relative allowance for rounding.
    ``estimates`` are the node counts at the uniform size h and with the refinements.
    """
    points, triangles = mesh_checks.triangulation(meshed)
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


def _merge_geo(path: Path) -> list[tuple[int, int]]:
    """Check a user's .geo file, read it into the current model; return its surfaces."""
    check_geo(path)  # refuses commands that run programs or touch files: before gmsh reads it
    gmsh.merge(str(path))
    if gmsh.model.getEntities(3):
        raise MeshError(
            f"Geometry file {path.name} defines volumes; the solver needs a plane 2D "
            "geometry (points, curves and plane surfaces only)."
        )
    surfaces = gmsh.model.getEntities(2)
    if not surfaces:
        raise MeshError(
            f"Geometry file {path.name} has no surface to mesh; it must define at least one "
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
