"""A user's mesh (``.msh``, used as is) or geometry (``.geo``, meshed by gmsh) file.

The whole of what a file container means to the mesher is here: a ``.msh`` is used as it
is; a ``.geo`` is read and checked (:mod:`fem_granular.geo_safety`) before gmsh sees it,
meshed in an isolated child process, sized from its outline before any 2D meshing
(:meth:`MeshFile.outline`, :meth:`MeshFile.node_estimate`) and checked against the polygon
of its own meshed wall (:meth:`MeshFile.covered_area`). Its elements of order 2-4 are
straight-sided.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import MeshError
from ..validation import Table, path_problem, show
from .base import Shape

if TYPE_CHECKING:
    from ..geo_safety import CheckedGeo
    from ..mesh_sizes import MeshOptions
    from .spec import ContainerSpec

#: The project's folder of shipped geometry files, searched for relative paths.
PROJECT_MESHES = Path(__file__).resolve().parents[2] / "meshes"
_SUFFIXES = (".msh", ".geo")

#: Most edges on the wall of a .geo mesh (the containers of the studies have < 1e4; a
#: tenth of :data:`~fem_granular.mesh_sizes.MAX_NODES`): no element is made smaller than
#: the wall length over this, which bounds the 1D mesh made to estimate the 2D one (5e5
#: edges: 1.5 s, 150 MB).
MAX_WALL_EDGES = 500_000


class MeshFile(Shape, name="file"):
    """A Gmsh file; its size is known only after meshing, so it has no measures and is
    never scaled. :func:`~fem_granular.shapes.parse_container` makes ``path`` absolute."""

    path: str

    sizes_from_wall = True    # the lc of the file's points size the interior
    curved_walls = False      # its elements of order p are straight-sided

    @classmethod
    def read(cls, t: Table, base_dir: Path | None = None) -> MeshFile:
        path = t.data["path"]
        _check_suffix(t, path)
        return cls(path if base_dir is None else _resolve(t, path, base_dir))

    def scaled(self, factor: float) -> MeshFile:
        return self

    def describe(self) -> str:
        return f"file {Path(self.path).name}"

    def area(self) -> None:
        return None

    def extent(self) -> None:
        return None

    # --------------------------------------------------------------------- meshing

    def source_file(self) -> str:
        return self.path

    def given_mesh(self) -> Path | None:
        source = self._existing()
        return source if source.suffix.lower() == ".msh" else None

    def geometry_program(self) -> CheckedGeo:
        from ..geo_safety import check_geo

        return check_geo(self._existing())

    def _existing(self) -> Path:
        source = Path(self.path)
        if not source.is_file():
            raise MeshError(f"Mesh file {source} does not exist (any more).")
        return source

    def add_surfaces(self, geo: Path | None) -> list[tuple[int, int]]:
        """Read the checked, flattened copy ``geo`` of the file into the current model."""
        import gmsh

        name = Path(self.path).name
        gmsh.merge(str(geo))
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

    def outline(self, opts: MeshOptions,
                loops: list[list[tuple[int, int]]]) -> tuple[float, float]:
        """Area and wall length of the geometry, before meshing; refuse it if too large.

        Every element size is at most ``h`` (``Mesh.MeshSizeMax``), so a mesh of the
        outline's area has at least about the nodes of
        :func:`~fem_granular.mesh_sizes.estimate`: beyond
        :data:`~fem_granular.mesh_sizes.MAX_NODES` the file is refused before gmsh
        allocates anything. No element is made smaller than the wall length /
        :data:`MAX_WALL_EDGES`, which bounds the 1D mesh that :meth:`node_estimate` makes.
        """
        import gmsh

        from ..mesh_checks import enclosed_area
        from ..mesh_sizes import estimate, refuse_too_many

        area, perimeter = enclosed_area(loops, meshed=False)
        basis = f" (its outline encloses {area:.6g} with a wall of {perimeter:.6g})"
        refuse_too_many(estimate(area, perimeter, opts), self._spec(), opts, basis)
        gmsh.option.setNumber("Mesh.MeshSizeMin", perimeter / MAX_WALL_EDGES)
        return area, perimeter

    def node_estimate(self, opts: MeshOptions, loops: list[list[tuple[int, int]]],
                      outline: tuple[float, float]) -> float:
        r"""Node count of the mesh, from the 1D mesh of its wall; refuse it if too large.

        Without refinements, the sizes in a .geo file (``lc`` of its points) reach the
        interior from the wall (``Mesh.MeshSizeExtendFromBoundary``), so the interior is
        meshed at about the wall's edge length: the estimate uses the mean wall edge,
        capped by ``h``. That is exact for uniform sizes and rough (a factor of a few)
        where the sizes in the file vary strongly; its job is to stop the gross cases (a
        tiny ``lc`` or ``h``) before 2D meshing. With refinements the size fields alone
        set the sizes.
        """
        from ..mesh_checks import curve_segments
        from ..mesh_sizes import MeshOptions, estimate, refuse_too_many, sci

        area, perimeter = outline
        segments = curve_segments(sorted({t for loop in loops for t, _ in loop}))
        ell = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
        ell = ell[ell > 0]
        floor = perimeter / MAX_WALL_EDGES
        if ell.size and ell.min() < 1.5 * floor:  # gmsh stopped at Mesh.MeshSizeMin
            raise MeshError(
                f"Geometry file {Path(self.path).name} (or the [mesh] refinements) asks for "
                f"elements smaller than {floor:.2g} on its wall, its length {perimeter:.6g} "
                f"over {sci(MAX_WALL_EDGES)}; this tool makes no elements that small (the "
                "containers of the studies have fewer than 1e4 wall edges) and refuses the "
                "file before 2D meshing. Use larger sizes (lc) in the file."
            )
        sizes, basis = opts, ""
        if opts.refine_wall is None and opts.refine_point is None:
            typical = float(ell.mean()) if ell.size else opts.h
            if typical < opts.h:
                sizes = MeshOptions(h=typical)
                basis = (f" (the sizes given in the file make its wall edges {typical:.3g} "
                         "long on average, and gmsh carries them into the interior)")
        nodes = estimate(area, perimeter, sizes)
        refuse_too_many(nodes, self._spec(), opts, basis)
        return nodes

    def covered_area(self, loops: list[list[tuple[int, int]]],
                     wall_edges: np.ndarray) -> tuple[float, float]:
        """The polygon of the 1D wall mesh, which a correct triangulation tiles exactly."""
        from ..mesh_checks import enclosed_area

        return enclosed_area(loops, meshed=True)[0], 0.0

    def _spec(self) -> ContainerSpec:
        """This shape as a container, as the [mesh] messages name it."""
        from .spec import ContainerSpec

        return ContainerSpec.of(self)


def _check_suffix(t: Table, value: Any) -> None:
    if not isinstance(value, str) or Path(value).suffix.lower() not in _SUFFIXES:
        t.fail(
            "[container] path must be a string naming a Gmsh mesh (.msh) or geometry (.geo) "
            f"file, got {show(value)}."
        )


def _resolve(t: Table, value: str, base_dir: Path) -> str:
    """Find a mesh or geometry file named in a case file; return its absolute path.

    A relative path is looked up in ``base_dir``, then in the project's ``meshes/``
    folder, then in the current directory.
    """
    problem = path_problem(value)
    if problem is not None:
        t.fail(f"{t.name('path')} = {value!r} is not a usable path: {problem}.")
    # os.path's expanduser leaves '~nosuchuser' as it is (Path's raises RuntimeError)
    given = Path(os.path.expanduser(value))
    if given.is_absolute():
        candidates = [given]
    else:
        # dict: keep the search order, drop repeats (e.g. when the case folder is the cwd)
        folders = dict.fromkeys(d.resolve() for d in (base_dir, PROJECT_MESHES, Path.cwd()))
        candidates = [d / given for d in folders]
    for candidate in candidates:
        if candidate.is_file():
            return str(candidate.resolve())
    places = ", ".join(str(c) for c in candidates)
    t.fail(f"[container] path = {show(value)}: no such file; looked for {places}.")
