"""Triangle meshes: :class:`Mesh2D`, reading Gmsh files, and the checks that make a mesh
usable.

:func:`load_mesh` reads any Gmsh ``.msh`` file and checks it before the solver sees it:
2D, linear triangles only, no degenerate or inverted elements, one connected piece
(:func:`check_triangulation`); the nodes are then renumbered by reverse Cuthill-McKee.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import meshio
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, reverse_cuthill_mckee

from fem_granular.errors import MeshError
from fem_granular.lagrange import CELL_TYPES, CurvedMesh, from_cells, to_cells
from fem_granular.mesh_sizes import MAX_NODES
from fem_granular.shapes.polygon import orient

__all__ = ["MAX_MESH_BYTES", "Mesh2D", "check_triangulation", "curved_meshio",
           "corner_mesh", "load_curved_mesh", "load_mesh", "refined"]

#: The largest ``.msh`` file :func:`load_mesh` reads: a Gmsh mesh takes 100 (binary) to 150
#: (ASCII) bytes per node, so a larger file holds more than :data:`MAX_NODES` nodes; refusing
#: it before meshio reads it keeps an untrusted file from exhausting memory.
MAX_MESH_BYTES = 200 * MAX_NODES


@dataclass(frozen=True, eq=False)
class Mesh2D:
    """A checked 2D mesh of linear triangles.

    Attributes
    ----------
    points : ndarray, shape (N, 2), float64
        Node coordinates; every node belongs to a triangle.
    triangles : ndarray, shape (E, 3), int64
        Node indices of each triangle, counterclockwise (positive area).
    boundary_edges : ndarray, shape (B, 2), int64
        Edges that belong to exactly one triangle (the container wall), each ordered as in
        its triangle, i.e. with the domain on the left.
    """

    points: np.ndarray
    triangles: np.ndarray
    boundary_edges: np.ndarray


_VOLUME_CELLS = ("tetra", "hexahedron", "wedge", "pyramid")
_QUADRATIC_TRIANGLES = ("triangle6", "triangle7")


def _signed_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p0, p1, p2 = (points[triangles[:, k]] for k in range(3))
    return 0.5 * orient(p0, p1, p2)


def load_mesh(path: Path, renumber: bool = True) -> Mesh2D:
    """Read a Gmsh ``.msh`` file and check that the solver can use it.

    Parameters
    ----------
    path : Path
        A Gmsh mesh file (any version meshio reads: 2.2, 4.0, 4.1, ASCII or binary).
    renumber : bool, default True
        Reorder the nodes by reverse Cuthill-McKee, which makes sparse LU factorisations
        of FEM matrices much faster.

    Returns
    -------
    Mesh2D
        Unused nodes dropped, triangles counterclockwise (a uniformly clockwise mesh is
        reoriented), the boundary edges computed from the triangles.

    Raises
    ------
    MeshError
        If the file cannot be read, is not a 2D mesh, has no triangles or non-linear ones,
        has degenerate or inverted (mixed-orientation) triangles, edges shared by more than
        two triangles, or more than one connected piece.
    """
    mesh = _read_gmsh(Path(path))
    name = Path(path).name
    types = sorted({block.type for block in mesh.cells})
    volume = [t for t in types if t.startswith(_VOLUME_CELLS)]
    if volume:
        raise MeshError(
            f"Mesh file {name} is not a 2D mesh: it contains volume cells ({', '.join(volume)}). "
            "Mesh only the plane surface (gmsh -2)."
        )
    quadratic = [t for t in types if t in _QUADRATIC_TRIANGLES]
    if quadratic:
        raise MeshError(
            f"Mesh file {name} has quadratic triangles ({', '.join(quadratic)}); only linear "
            "(3-node) triangles are read from a mesh file. For curved elements set [mesh] "
            "order with a generated container: the solver raises the mesh itself."
        )
    other_2d = [
        t
        for t in types
        if t.startswith(("quad", "polygon")) or (t.startswith("triangle") and t != "triangle")
    ]
    if other_2d:
        raise MeshError(
            f"Mesh file {name} contains {', '.join(other_2d)} cells; only linear triangles "
            "are supported."
        )
    blocks = [block.data for block in mesh.cells if block.type == "triangle"]
    if not blocks:
        found = ", ".join(types) if types else "no cells at all"
        raise MeshError(
            f"Mesh file {name} has no triangle cells (found: {found}); the solver needs a "
            "2D triangle mesh (gmsh -2)."
        )
    triangles = np.concatenate(blocks).astype(np.int64)
    points = np.asarray(mesh.points, dtype=np.float64)
    if len(points) > MAX_NODES:
        raise MeshError(f"Mesh file {name} has {len(points):.3e} nodes, more than the limit of "
                        f"{MAX_NODES:.0e} (docs/performance.md: 1e6 nodes take 5.6 GiB).")
    if triangles.min() < 0 or triangles.max() >= len(points):
        raise MeshError(f"Mesh file {name} has triangles that refer to missing nodes.")

    return check_triangulation(points, triangles, name, renumber)



def _read_gmsh(path: Path) -> meshio.Mesh:
    """Read a Gmsh file with meshio, refusing it first if it is larger than
    :data:`MAX_MESH_BYTES` (a :class:`MeshError` for any failure)."""
    name = path.name
    try:
        size = path.stat().st_size
    except FileNotFoundError as exc:
        raise MeshError(f"Mesh file {path} does not exist.") from exc
    except OSError as exc:
        raise MeshError(f"Mesh file {path} cannot be read: {exc.strerror}.") from exc
    if size > MAX_MESH_BYTES:
        raise MeshError(
            f"Mesh file {name} is {size / 2**20:.0f} MiB, more than the limit of "
            f"{MAX_MESH_BYTES / 2**20:.0f} MiB: it would hold more than the solver's "
            f"{MAX_NODES:.0e} nodes (a Gmsh mesh takes 100-150 bytes per node). It is not read."
        )
    try:
        # meshio.read would first try the ANSYS reader on .msh (printing its failure) and
        # call sys.exit on unreadable files; the Gmsh reader raises instead.
        mesh = meshio.gmsh.read(path)
    except Exception as exc:  # meshio fails with many exception types on bad input
        raise MeshError(
            f"Mesh file {name} cannot be read as a Gmsh .msh file (truncated or not a mesh?): "
            f"{type(exc).__name__}: {exc}"
        ) from exc

    return mesh

def check_triangulation(points: np.ndarray, triangles: np.ndarray, name: str = "mesh",
                        renumber: bool = True) -> Mesh2D:
    """Check node and triangle arrays and make them a :class:`Mesh2D`.

    Drops unused nodes, refuses 3D, degenerate, inverted, non-manifold or disconnected
    meshes with a :class:`~fem_granular.errors.MeshError` naming ``name``, orients the
    triangles counterclockwise, finds the wall edges and, with ``renumber``, orders the
    nodes by reverse Cuthill-McKee (a small bandwidth makes the sparse LU 10-40x faster).
    """
    triangles = np.asarray(triangles)
    # Keep only nodes used by triangles (e.g. a geometric centre point) and reindex.
    used, triangles = np.unique(triangles, return_inverse=True)
    triangles = triangles.reshape(-1, 3).astype(np.int64)
    points = points[used]
    if points.shape[1] == 3:
        extent = float(np.ptp(points[:, :2], axis=0).max())
        if np.ptp(points[:, 2]) > 1e-10 * max(extent, 1e-300):
            raise MeshError(
                f"Mesh {name} is not a 2D mesh: its nodes span z = {points[:, 2].min():g} "
                f"to {points[:, 2].max():g}. The mesh must lie in a plane z = const."
            )
    points = np.ascontiguousarray(points[:, :2])

    areas = _signed_areas(points, triangles)
    edges = np.stack([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]], axis=1)
    mean_edge = np.linalg.norm(points[edges[..., 1]] - points[edges[..., 0]], axis=2).mean(axis=1)
    degenerate = np.abs(areas) <= 1e-12 * mean_edge**2
    if np.any(degenerate):
        raise MeshError(
            f"Mesh {name} has {int(degenerate.sum())} degenerate triangle(s) (zero area: "
            "collinear or repeated nodes) out of "
            f"{len(triangles)}; re-mesh the geometry."
        )
    clockwise = areas < 0
    if clockwise.all():
        triangles = triangles[:, [0, 2, 1]]
        edges = np.stack([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]], axis=1)
    elif clockwise.any():
        raise MeshError(
            f"Mesh {name} has inverted elements: {int(clockwise.sum())} of "
            f"{len(triangles)} triangles are clockwise and the rest counterclockwise. A "
            "valid mesh has all triangles in one orientation."
        )

    # Boundary edges: edges that belong to exactly one triangle.
    edges = edges.reshape(-1, 2)
    _, inverse, counts = np.unique(
        np.sort(edges, axis=1), axis=0, return_inverse=True, return_counts=True
    )
    multiplicity = counts[inverse.ravel()]
    if np.any(multiplicity > 2):
        raise MeshError(
            f"Mesh {name} has {int((counts > 2).sum())} edge(s) shared by more than two "
            "triangles (overlapping or duplicated elements)."
        )
    boundary = edges[multiplicity == 1]

    n = len(points)
    rows = edges.ravel()
    cols = edges[:, ::-1].ravel()
    adjacency = sp.coo_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n, n))
    adjacency = adjacency.tocsr()
    pieces, labels = connected_components(adjacency, directed=False)
    if pieces > 1:
        sizes = np.bincount(labels)
        raise MeshError(
            f"Mesh {name} consists of {pieces} disconnected pieces (with "
            f"{', '.join(str(s) for s in sorted(sizes, reverse=True))} nodes); the container "
            "must be one connected domain."
        )

    if renumber:
        perm = reverse_cuthill_mckee(adjacency, symmetric_mode=True).astype(np.int64)
        new_index = np.empty(n, dtype=np.int64)
        new_index[perm] = np.arange(n, dtype=np.int64)
        points = points[perm]
        triangles = new_index[triangles]
        boundary = new_index[boundary]
        # triangles in node order too: the element-gradient products of the drift then read
        # nearby entries (3x faster explicit terms at 1e6 nodes, measured)
        triangles = triangles[np.argsort(triangles.min(axis=1), kind="stable")]

    return Mesh2D(
        points=np.ascontiguousarray(points, dtype=np.float64),
        triangles=np.ascontiguousarray(triangles, dtype=np.int64),
        boundary_edges=np.ascontiguousarray(boundary, dtype=np.int64),
    )


def refined(mesh: Mesh2D) -> Mesh2D:
    """Uniform refinement (every triangle split in four), RCM-renumbered.

    The refined mesh covers exactly the same polygon, so a sequence of refinements is the
    nested family that convergence studies need.
    """
    from skfem import MeshTri  # scikit-fem's refinement; only a convergence study needs it

    fine = MeshTri(np.ascontiguousarray(mesh.points.T),
                   np.ascontiguousarray(mesh.triangles.T)).refined()
    points, triangles = fine.p.T, fine.t.T.copy()
    # scikit-fem does not keep the orientation of the children: make them all positive
    cw = _signed_areas(points, triangles) < 0
    triangles[cw] = triangles[cw][:, [0, 2, 1]]
    return check_triangulation(points, triangles, "refined mesh")


def load_curved_mesh(path: Path, order: int) -> CurvedMesh:
    """Read a Gmsh file of triangles of ``order`` (``triangle6``, ``triangle10``,
    ``triangle15``: what the solver writes as a run's ``mesh.msh`` at that order) as a
    :class:`~fem_granular.lagrange.CurvedMesh`.

    The corner triangles pass the checks of :func:`check_triangulation`
    (:func:`corner_mesh`).

    Raises
    ------
    MeshError
        If the file cannot be read, holds no triangles of that order, or they fail the
        checks or do not fit together.
    """
    name, cell = Path(path).name, CELL_TYPES[order]
    mesh = _read_gmsh(Path(path))
    blocks = [block.data for block in mesh.cells if block.type == cell]
    if not blocks:
        found = ", ".join(sorted({block.type for block in mesh.cells})) or "no cells at all"
        raise MeshError(f"Mesh file {name} has no {cell} cells (the triangles of order "
                        f"{order}; found: {found}).")
    conn = np.concatenate(blocks).astype(np.int64)
    points = np.asarray(mesh.points, dtype=np.float64)
    if len(points) > MAX_NODES or conn.min() < 0 or conn.max() >= len(points):
        raise MeshError(f"Mesh file {name} has more than {MAX_NODES:.0e} nodes or cells "
                        "that refer to missing nodes.")
    try:
        curved = from_cells(np.ascontiguousarray(points[:, :2]), conn, order)
    except ValueError as exc:
        raise MeshError(f"Mesh file {name}: {exc}.") from exc
    corner_mesh(curved, name)
    return curved


def corner_mesh(mesh: CurvedMesh, name: str = "mesh") -> Mesh2D:
    """The straight triangles of the corners of ``mesh``, checked by
    :func:`check_triangulation` in the corners' own numbering (its ``boundary_edges`` are
    the wall in corner indices). The rows of ``mesh.triangles`` are sorted, so each is
    first turned counterclockwise."""
    t = mesh.triangles.copy()
    cw = _signed_areas(mesh.vertices, t) < 0
    t[cw] = t[cw][:, [0, 2, 1]]
    return check_triangulation(mesh.vertices, t, name, renumber=False)


def curved_meshio(mesh: CurvedMesh, boundary_edges: np.ndarray) -> meshio.Mesh:
    """``mesh`` as a meshio mesh of triangles of its order (gmsh's node order) over its
    nodes, with the wall ``boundary_edges`` (pairs of corner indices) as tagged lines:
    what :func:`load_curved_mesh` reads back exactly (with a binary format)."""
    pts = np.column_stack([mesh.nodes, np.zeros(len(mesh.nodes))])
    cells = [(CELL_TYPES[mesh.geo_order], to_cells(mesh)), ("line", boundary_edges)]
    physical = [np.full(len(c), tag, dtype=np.int32)
                for (_, c), tag in zip(cells, (1, 2), strict=True)]
    return meshio.Mesh(pts, cells, cell_data={"gmsh:physical": physical,
                                              "gmsh:geometrical": physical},
                       field_data={"domain": np.array([1, 2]), "wall": np.array([2, 1])})
