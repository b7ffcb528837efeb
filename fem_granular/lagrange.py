r"""Lagrange finite elements of order 1-4 on triangles with straight or curved sides.

A :class:`CurvedMesh` is a triangle mesh whose elements are the images of the reference
triangle under a polynomial map of degree ``geo_order`` (isoparametric when it equals the
element order): ``geo_order = 1`` is the straight-sided mesh, higher orders bend the
elements along a curved wall. gmsh makes such meshes (``gmsh.model.mesh.setOrder``), and
:func:`from_gmsh` reads them; scikit-fem evaluates the elements on them through its
isoparametric mapping.

Why the rows of ``triangles`` are sorted
    Elements of order 3 and 4 carry two or three degrees of freedom on each edge, and their
    order along the edge must be the same seen from both triangles that share it.
    scikit-fem's P3 and P4 take that order from the local vertex order, which is consistent
    only when every triangle lists its vertices in increasing global index
    (``MeshTri1(sort_t=True)``). Its quadratic mesh ``MeshTri2`` does not sort (its
    constructor also accepts gmsh's own node layout), so P3 on a ``MeshTri2`` built from a
    gmsh file mixes up the edge dofs of neighbouring triangles: on a disk of radius 20
    (h = 1) its lowest nonzero Neumann eigenvalue came out 0.01055 instead of 0.00848. Here
    the vertices are sorted first and the curved geometry nodes are placed into
    scikit-fem's own dof layout by position (:func:`from_gmsh`), so the orders agree on every
    edge; ``tests/test_lagrange.py`` checks every order against exact eigenvalues.

Sorting the vertices can make a triangle clockwise; scikit-fem integrates with
:math:`|\det J|`, and :func:`sub_triangles` orients the output triangles itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
from scipy.spatial import cKDTree
from skfem import Basis, ElementTriP1, ElementTriP2, ElementTriP3, ElementTriP4, MeshTri1
from skfem.mesh.mesh_2d_2 import Mesh2D2

__all__ = ["CELL_TYPES", "ELEMENTS", "GMSH_NODES", "MAX_ORDER", "CurvedMesh", "from_cells",
           "from_gmsh", "space", "straight", "sub_triangles", "to_cells"]

#: The Lagrange elements by order.
ELEMENTS = {1: ElementTriP1, 2: ElementTriP2, 3: ElementTriP3, 4: ElementTriP4}
MAX_ORDER = max(ELEMENTS)


@cache
def _mesh_class(geo_order: int) -> type:
    """scikit-fem's mesh of triangles mapped by the Lagrange element of ``geo_order`` (its
    own ``MeshTri2`` is this for order 2; there is none for 3 and 4)."""
    return dataclass(repr=False)(type(f"MeshTriGeo{geo_order}", (Mesh2D2, MeshTri1), {
        "__annotations__": {"elem": type, "affine": bool, "sort_t": bool},
        "elem": ELEMENTS[geo_order], "affine": False, "sort_t": False}))


@dataclass(frozen=True, eq=False)
class CurvedMesh:
    """Triangles mapped by polynomials of degree ``geo_order``.

    Attributes
    ----------
    vertices : ndarray, shape (V, 2)
        The corner nodes.
    triangles : ndarray, shape (E, 3)
        Corner indices of each triangle, each row in increasing order (module docstring).
    nodes : ndarray, shape (G, 2)
        Every geometry node (corners first) in scikit-fem's dof order of the element of
        ``geo_order``; equal to ``vertices`` when ``geo_order`` is 1.
    geo_order : int
        Degree of the element maps, 1 to :data:`MAX_ORDER`.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    nodes: np.ndarray
    geo_order: int

    @property
    def points(self) -> np.ndarray:
        """The nodes (every dof of the element of ``geo_order``): what a P1 mesh calls its
        points."""
        return self.nodes

    def skfem(self):
        """The scikit-fem mesh (``MeshTri1`` when straight)."""
        if self.geo_order == 1:
            return MeshTri1(self.vertices.T.copy(), self.triangles.T.copy())
        return _mesh_class(self.geo_order)(np.ascontiguousarray(self.nodes.T),
                                           np.ascontiguousarray(self.triangles.T))


def straight(points: np.ndarray, triangles: np.ndarray, order: int = 1) -> CurvedMesh:
    """The straight-sided :class:`CurvedMesh` of a linear triangle mesh, its nodes those
    of the element of ``order`` (a mesh of polygonal walls loses nothing by it)."""
    t = np.sort(np.asarray(triangles, dtype=np.int64), axis=1)
    p = np.asarray(points, dtype=float)
    return CurvedMesh(p, t, p if order == 1 else _straight_nodes(p, t, order), order)


def _straight_nodes(vertices: np.ndarray, triangles: np.ndarray, geo_order: int) -> np.ndarray:
    """The dof positions of the element of ``geo_order`` on the straight mesh, in
    scikit-fem's dof order."""
    return Basis(MeshTri1(vertices.T.copy(), triangles.T.copy()),
                 ELEMENTS[geo_order]()).doflocs.T


#: gmsh's reference coordinates of the nodes of its triangle of order p, in its node order
#: (corners, then each edge 0-1, 1-2, 2-0 in turn, then the interior), as
#: ``gmsh.model.mesh.getElementProperties`` gives them; meshio keeps that order.
GMSH_NODES = {
    2: ((0, 0), (1, 0), (0, 1), (1 / 2, 0), (1 / 2, 1 / 2), (0, 1 / 2)),
    3: ((0, 0), (1, 0), (0, 1), (1 / 3, 0), (2 / 3, 0), (2 / 3, 1 / 3), (1 / 3, 2 / 3),
        (0, 2 / 3), (0, 1 / 3), (1 / 3, 1 / 3)),
    4: ((0, 0), (1, 0), (0, 1), (1 / 4, 0), (1 / 2, 0), (3 / 4, 0), (3 / 4, 1 / 4),
        (1 / 2, 1 / 2), (1 / 4, 3 / 4), (0, 3 / 4), (0, 1 / 2), (0, 1 / 4), (1 / 4, 1 / 4),
        (1 / 2, 1 / 4), (1 / 4, 1 / 2)),
}
#: meshio's (and Gmsh's) name of the triangle of order p.
CELL_TYPES = {1: "triangle", 2: "triangle6", 3: "triangle10", 4: "triangle15"}


def _flat(xy: np.ndarray, conn: np.ndarray, order: int) -> np.ndarray:
    """Where each node of ``conn`` (gmsh's node order) would sit on the straight triangle
    of its corners: (E, n_local, 2)."""
    local = np.asarray(GMSH_NODES[order])
    v0, v1, v2 = (xy[conn[:, k]][:, None, :] for k in range(3))
    return v0 + local[None, :, :1] * (v1 - v0) + local[None, :, 1:] * (v2 - v0)


def from_cells(xy: np.ndarray, conn: np.ndarray, order: int) -> CurvedMesh:
    """The :class:`CurvedMesh` of triangles of ``order`` given as nodes ``xy`` (M, 2) and
    connectivity ``conn`` (E, n_local) in gmsh's node order (:data:`GMSH_NODES`).

    Each high-order node is matched to a dof of scikit-fem's layout by where it would sit
    on the straight triangle of its corners: the nodes shared by two triangles coincide,
    so the match is one to one, and the curved position is the given one.

    Raises
    ------
    ValueError
        If the nodes do not match the layout (a mesh that is not conforming).
    """
    conn = np.asarray(conn, dtype=np.int64)
    corners = np.unique(conn[:, :3])
    renumber = np.full(len(xy), -1, dtype=np.int64)
    renumber[corners] = np.arange(len(corners))
    vertices = np.ascontiguousarray(xy[corners], dtype=float)
    triangles = np.sort(renumber[conn[:, :3]], axis=1)
    if order == 1:
        return CurvedMesh(vertices, triangles, vertices, 1)
    target = _straight_nodes(vertices, triangles, order)
    dist, at = cKDTree(_flat(xy, conn, order).reshape(-1, 2)).query(target)
    scale = float(np.ptp(vertices, axis=0).max())
    if dist.max() > 1e-9 * scale:
        raise ValueError("the high-order nodes do not match the element layout "
                         f"(a node {dist.max():.3g} away)")
    return CurvedMesh(vertices, triangles, np.ascontiguousarray(xy[conn.ravel()[at]]), order)


def to_cells(mesh: CurvedMesh) -> np.ndarray:
    """The connectivity of ``mesh`` in gmsh's node order, into ``mesh.nodes``: the inverse
    of :func:`from_cells` (``from_cells(mesh.nodes, to_cells(mesh), p)`` is ``mesh``)."""
    p = mesh.geo_order
    if p == 1:
        return mesh.triangles.copy()
    straight_nodes = _straight_nodes(mesh.vertices, mesh.triangles, p)
    flat = _flat(straight_nodes, mesh.triangles, p)      # corners are nodes 0..V-1
    _, at = cKDTree(straight_nodes).query(flat.reshape(-1, 2))
    return at.reshape(len(mesh.triangles), -1)


def from_gmsh(order: int) -> CurvedMesh:
    """The triangles of the current gmsh model, meshed and raised to ``order``
    (``gmsh.model.mesh.setOrder(order)`` already called), as a :class:`CurvedMesh`
    (:func:`from_cells`).

    Raises
    ------
    ValueError
        If the model has no triangles of that order or they do not match the layout.
    """
    import gmsh  # the caller holds an initialised gmsh

    tags, coords, _ = gmsh.model.mesh.getNodes()
    xy = coords.reshape(-1, 3)[:, :2]
    index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    index[tags.astype(np.int64)] = np.arange(len(tags))
    _, enodes = gmsh.model.mesh.getElementsByType(gmsh.model.mesh.getElementType("triangle",
                                                                                 order))
    if len(enodes) == 0:
        raise ValueError(f"the gmsh model has no triangles of order {order}")
    n_local = (order + 1) * (order + 2) // 2
    return from_cells(xy, index[enodes.astype(np.int64)].reshape(-1, n_local), order)


def space(mesh: CurvedMesh, order: int, intorder: int | None = None) -> Basis:
    r"""The scikit-fem basis of the Lagrange element of ``order`` on ``mesh``.

    ``intorder`` defaults to :math:`2p`: exact for the mass matrix of straight elements
    (degree :math:`2p`). The explicit terms have degree up to :math:`4p`; on the Fig. 2
    oscillon (P3, h = 2, disk of radius 20, t = 20) the :math:`|\psi|` at the centre moved
    by 1.3e-8 relative between :math:`2p` and :math:`2p + 2` (4e-7 at :math:`2p - 1`), far
    below the discretisation error, while :math:`2p` has 25 % fewer points to evaluate.
    """
    if order not in ELEMENTS:
        raise ValueError(f"element order {order}: allowed are {sorted(ELEMENTS)}")
    return Basis(mesh.skfem(), ELEMENTS[order](),
                 intorder=2 * order if intorder is None else intorder)


def _lattice(order: int) -> np.ndarray:
    """For each lattice point (i, j), i + j <= p, of the reference triangle, the local
    dof of the order-p element sitting there: an array of shape (p + 1, p + 1), -1 above
    the diagonal."""
    locs = ELEMENTS[order].doflocs
    ij = np.rint(locs * order).astype(np.int64)
    table = np.full((order + 1, order + 1), -1, dtype=np.int64)
    table[ij[:, 0], ij[:, 1]] = np.arange(len(locs))
    return table


def sub_triangles(basis: Basis) -> np.ndarray:
    r"""Each element of order p split into :math:`p^2` triangles whose corners are its
    dofs (the Lagrange lattice), counterclockwise in the physical plane.

    A field of the space is then exact at every corner of the output triangulation and
    linear in between: the exact values, drawn on a mesh p times finer, which is what the
    frames (VTU) hold, so that every reader of P1 fields reads them.

    Returns
    -------
    ndarray, shape (E p^2, 3), int64
        Dof indices.
    """
    p = basis.elem.maxdeg
    table = _lattice(p)
    local = []
    for i in range(p):
        for j in range(p - i):
            local.append((table[i, j], table[i + 1, j], table[i, j + 1]))
            if i + j < p - 1:
                local.append((table[i + 1, j], table[i + 1, j + 1], table[i, j + 1]))
    local = np.asarray(local, dtype=np.int64)
    dofs = basis.element_dofs.T                          # (E, n_local)
    tri = dofs[:, local].reshape(-1, 3)
    xy = basis.doflocs.T
    a, b, c = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
    cw = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) < 0
    tri[cw] = tri[cw][:, [0, 2, 1]]
    return tri
