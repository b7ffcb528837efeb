"""Meshing a container with gmsh, and the cache of generated meshes.

Every container is meshed by one code path, :func:`_run_gmsh`, which asks the shape
(:class:`~fem_granular.shapes.base.Shape`, its meshing section) for what differs: its
surfaces (a generated shape's :meth:`~fem_granular.shapes.base.Shape.add_geometry`,
OpenCASCADE kernel, or a ``.geo`` file's, read by gmsh in an isolated child process,
:mod:`fem_granular.gmsh_child`, after :mod:`fem_granular.geo_safety` has checked it), its
outline and node estimate, and the area its mesh must cover. gmsh makes linear triangles,
raised to the element order of ``[mesh] order`` (``setOrder``: the nodes of a wall edge on
the exact curve) before the file is written. Every mesh is checked against its container as
it was written, reloaded from the file (:mod:`fem_granular.mesh_checks`: the corner
triangles, and at orders 2-4 where the other nodes lie), then sealed with a digest of its
bytes and kept on disk under a key of its inputs, so a repeated run never calls gmsh; a
cached file whose seal does not match is refused and made again. :func:`build_mesh`
returns the loaded, checked mesh.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import gmsh
import meshio
import numpy as np
from scipy.spatial import cKDTree

from fem_granular import mesh_checks
from fem_granular.errors import CaseError, InputError, MeshError
from fem_granular.geo_safety import CheckedGeo
from fem_granular.gmsh_child import (
    GEO_TIME_ENV,
    GEO_TIME_LIMIT,
    MAX_GEO_TIME_LIMIT,
    geo_time_limit,
    private_folder,
    run_isolated,
    write_geo,
)
from fem_granular.lagrange import CELL_TYPES, CurvedMesh, straight
from fem_granular.mesh_sizes import MeshOptions, check_resolution, estimate, transition
from fem_granular.runfolder.safe import write_with
from fem_granular.safe_read import UnsafeFileError, read_regular
from fem_granular.shapes import ContainerSpec
from fem_granular.shapes.base import fmt
from fem_granular.shapes.file import MAX_WALL_EDGES, PROJECT_MESHES
from fem_granular.triangulation import MAX_MESH_BYTES, Mesh2D, load_curved_mesh, load_mesh

__all__ = ["CACHE_ENV", "GEO_TIME_ENV", "GEO_TIME_LIMIT", "MAX_GEO_TIME_LIMIT", "MAX_WALL_EDGES",
           "MESH_FORMAT_VERSION", "MeshCacheError", "build_mesh", "default_cache_dir",
           "generate_mesh", "geo_time_limit"]

#: Bump when the way meshes are generated changes, so that stale cache entries are ignored.
#: (2: meshes are checked after gmsh returns; 3: checked as written, .geo keyed by its
#: flattened text; 4: sealed with a digest, and curved meshes of order 2-4 cached too.)
MESH_FORMAT_VERSION = 4

#: Environment variable that overrides the default mesh cache folder.
CACHE_ENV = "FEM_GRANULAR_MESH_CACHE"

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
        The container. A shape's given mesh (a ``.msh`` file) is returned as is (``opts``
        and the cache are not used); a ``.geo`` is meshed by gmsh with
        ``Mesh.MeshSizeMax = h`` and the refinements of ``opts``, with the ``wall`` being
        every boundary curve.
    opts : MeshOptions
        Element sizes and the element order the mesh is raised to.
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
    given = spec.geometry.given_mesh()
    if given is not None:
        return given
    geo = spec.geometry.geometry_program()  # read and checked once, here
    limit = None if geo is None else geo_time_limit()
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
            run_isolated(spec, opts, geo, path, limit)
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
    """Build the geometry of ``spec``, mesh it with ``opts``, raise it to ``opts.order`` and
    write ``out`` (.msh), checked as written and sealed (:func:`_seal`).

    For a shape with a geometry program (a ``.geo``), ``geo`` is the checked, flattened copy
    that gmsh reads (default: check and flatten it into a private folder, for tests in this
    process). The mesh is checked as written: ``out`` is read back.
    """
    shape = spec.geometry
    if geo is None and (program := shape.geometry_program()) is not None:
        with private_folder() as work:
            return _run_gmsh(spec, opts, out, write_geo(program, work))
    with _gmsh_model(spec.shape):
        try:
            surfaces = shape.add_surfaces(geo)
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
            gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", int(shape.sizes_from_wall))
            # the surfaces written to the file: those of the 2D physical groups
            meshed = [(2, int(t)) for dim, group in gmsh.model.getPhysicalGroups(2)
                      for t in gmsh.model.getEntitiesForPhysicalGroup(dim, group)]
            loops = mesh_checks.boundary_loops(meshed)
            outline = shape.outline(opts, loops)
            _add_size_fields(opts, wall)
            gmsh.model.mesh.generate(1)
            expected = shape.node_estimate(opts, loops, outline)
            gmsh.model.mesh.generate(2)
            walls = mesh_checks.curve_segments(wall)  # the straight wall edges: before setOrder
            covered = shape.covered_area(loops, np.linalg.norm(walls[:, 1] - walls[:, 0], axis=1))
            if opts.order > 1:
                gmsh.model.mesh.setOrder(opts.order)
            nodes_at_h = estimate(*outline, MeshOptions(h=opts.h))
            for key, value in _WRITE_OPTIONS.items():
                gmsh.option.setNumber(key, value)
            gmsh.write(str(out))
            written = _written_mesh(out, opts.order)
            _check_generated(spec, opts, written[:2], walls, covered, (nodes_at_h, expected))
            if opts.order > 1:
                mesh_checks.check_high_order(*written, opts.order, name=_title(spec, opts))
        except (CaseError, MeshError):
            raise
        except Exception as exc:  # gmsh reports every failure as a bare Exception
            raise MeshError(f"gmsh could not mesh {_title(spec, opts)}: {exc}") from exc
    _seal(out)


def _title(spec: ContainerSpec, opts: MeshOptions) -> str:
    """The mesh as messages name it: ``"disk R=20 with h = 1"`` (and its order if not 1)."""
    order = f" at order {opts.order}" if opts.order > 1 else ""
    return f"{spec.describe()} with h = {fmt(opts.h)}{order}"


def _written_mesh(out: Path, order: int) -> tuple[np.ndarray, np.ndarray, list]:
    """The .msh file as gmsh wrote it: the nodes (N, 2), the triangles of ``order`` (E, n)
    in gmsh's node order (corners first), and the wall's edges of that order as
    ``(cells, curve tags)`` blocks; the nodes are only those the triangles use."""
    mesh = meshio.gmsh.read(str(out))  # (meshio.read would try other formats first)
    cell = CELL_TYPES[order]
    blocks = [c.data for c in mesh.cells if c.type == cell]
    n_local = (order + 1) * (order + 2) // 2
    nodes = np.concatenate(blocks) if blocks else np.zeros((0, n_local), dtype=np.int64)
    used, cells = np.unique(nodes, return_inverse=True)
    renumber = np.full(len(mesh.points), -1, dtype=np.int64)
    renumber[used] = np.arange(len(used))
    line = "line" if order == 1 else f"line{order + 1}"
    walls = [(renumber[c.data], np.asarray(tags))
             for c, tags in zip(mesh.cells, mesh.cell_data.get("gmsh:geometrical", []),
                                strict=False) if c.type == line]
    return mesh.points[used, :2], cells.reshape(-1, n_local), walls


def _check_generated(spec: ContainerSpec, opts: MeshOptions,
                     written: tuple[np.ndarray, np.ndarray], walls: np.ndarray,
                     covered: tuple[float, float], estimates: tuple[float, float]) -> None:
    """Refuse a written mesh whose corner triangles do not cover the container at the sizes
    of ``opts``.

    ``covered`` is the area to cover and its allowance, from the shape
    (:meth:`~fem_granular.shapes.base.Shape.covered_area`: the analytic area within the
    chord deficit of the ``walls`` edges for generated shapes, the polygon of its 1D wall
    mesh for a .geo file), with a 1e-9 relative allowance more for rounding. ``estimates``
    are the node counts at the uniform size h and with the refinements.
    """
    nodes, cells = written
    used, triangles = np.unique(cells[:, :3], return_inverse=True)
    points = nodes[used]
    area, tol = covered
    mesh_checks.check_mesh(
        points, triangles.reshape(-1, 3), name=_title(spec, opts), area=area,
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


def build_mesh(spec: ContainerSpec, opts: MeshOptions,
               cache_dir: Path | None = None) -> Mesh2D | CurvedMesh:
    """Generate (or fetch from the cache) and load the mesh of a container.

    Parameters
    ----------
    spec : ContainerSpec
    opts : MeshOptions
        Sizes and the element order: at order 1 the linear mesh, at orders 2-4 gmsh's
        curved mesh of that order (straight-sided elements for a shape whose walls gmsh
        does not curve, :attr:`~fem_granular.shapes.base.Shape.curved_walls`: the
        cached linear mesh, raised).
    cache_dir : Path, optional
        See :func:`generate_mesh`.

    Returns
    -------
    Mesh2D or CurvedMesh
        The checked, RCM-renumbered :class:`~fem_granular.triangulation.Mesh2D` at order
        1, else the :class:`~fem_granular.lagrange.CurvedMesh`.

    Raises
    ------
    CaseError, MeshError, MeshCacheError
        As :func:`generate_mesh`, or if the mesh file fails the checks of
        :func:`~fem_granular.triangulation.load_mesh`.
    """
    if opts.order > 1 and not spec.geometry.curved_walls:
        p1 = build_mesh(spec, dataclasses.replace(opts, order=1), cache_dir)
        return straight(p1.points, p1.triangles, opts.order)
    path = generate_mesh(spec, opts, cache_dir)
    if spec.geometry.given_mesh() is None and not _intact(path):
        # a cached file that is not as it was written: refused, made again in its place
        with _cache_errors(path.parent, cache_dir is None):
            path.unlink(missing_ok=True)
        path = generate_mesh(spec, opts, cache_dir)
    try:
        return load_mesh(path) if opts.order == 1 else load_curved_mesh(path, opts.order)
    except MeshError as exc:
        source = spec.geometry.source_file()
        if source is not None and Path(source) != path:
            raise MeshError(f"{exc} (The mesh was generated from {source}.)") from exc
        raise


#: The section :func:`_seal` appends to a .msh file; gmsh and meshio skip sections they do
#: not know.
_SEAL = b"$FemGranularSeal"


def _seal(out: Path) -> None:
    """Append the sha256 of the checked file's bytes, as a last section of ``out``."""
    digest = hashlib.sha256(out.read_bytes()).hexdigest()
    with out.open("ab") as f:
        f.write(b"%s\nsha256 %s\n$EndFemGranularSeal\n" % (_SEAL, digest.encode()))


def _intact(path: Path) -> bool:
    """Whether the cached file ``path`` ends in the seal of its own bytes (:func:`_seal`):
    False for a file cut short, changed, or written by anything but :func:`_run_gmsh`."""
    try:
        data = read_regular(path, "cached mesh", MAX_MESH_BYTES)
    except UnsafeFileError:
        return False
    body, found, seal = data.rpartition(_SEAL + b"\n")
    digest = hashlib.sha256(body).hexdigest().encode()
    return bool(found) and seal == b"sha256 %s\n$EndFemGranularSeal\n" % digest
