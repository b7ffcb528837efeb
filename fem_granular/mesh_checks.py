"""Checks that a mesh gmsh has just generated covers the container at the size asked for.

gmsh can return a mesh that is a valid triangulation but a wrong mesh, without an error: on
the disk of radius 20 at h = 0.02 (3.6e6 nodes expected), gmsh 4.15's Frontal-Delaunay
returned the 7,144 wall nodes triangulated straight across the disk, with edges up to 34
long, in 2.6 s. :func:`check_mesh` refuses such a result with a
:class:`~fem_granular.errors.MeshError` by three tests:

1. **Area.** The triangles must cover the area they should, to the tolerance the caller
   derives (see :func:`chord_deficit` for curved walls).
2. **Node count.** The number of nodes must lie within a factor :data:`NODE_FACTOR` of the
   estimate made before meshing.
3. **Edge length.** No edge may be longer than :data:`EDGE_FACTOR` times the target size at
   its ends.

A mesh raised to order 2-4 is checked the same way on its corner triangles, and
:func:`check_high_order` checks where its other nodes lie: at the lattice points of the
order on straight elements, on the wall curve on wall edges.

The other functions read what the checks need from the current gmsh model: the
triangulation, the area enclosed by the boundary curves (from their parametrisations, before
meshing) and the area enclosed by the 1D mesh of those curves (after meshing).
"""

from __future__ import annotations

import gmsh
import numpy as np

from fem_granular.errors import MeshError
from fem_granular.lagrange import GMSH_NODES

__all__ = [
    "EDGE_FACTOR",
    "LATTICE_TOL",
    "NODE_FACTOR",
    "WALL_TOL",
    "boundary_loops",
    "check_high_order",
    "check_mesh",
    "chord_deficit",
    "curve_points",
    "curve_segments",
    "enclosed_area",
    "mesh_nodes",
    "segments_area_and_length",
    "triangulation",
]

#: Allowed ratio between the node count and its estimates (see :func:`check_mesh`). On 60
#: meshes (10 shapes, h = 1 to 0.25, refined bands and points) gmsh's count was 1.01 to 4.4
#: times the uniform-h estimate and at most 1.29 times the estimate plus the wall nodes;
#: the failure above has 0.002 of the uniform-h estimate.
NODE_FACTOR = 3.0

#: Allowed ratio between an edge's length and the target size at its ends. gmsh's longest
#: edges were 1.47 times the target (grading zones included) on those 60 meshes; the
#: failure above has 1,700.
EDGE_FACTOR = 2.5

#: How far, relative to the mesh's extent, a node of order 2-4 may lie from its lattice point
#: (the point of the order's lattice under the affine map of its triangle's corners) on a
#: straight edge or element: gmsh's were within 4e-15 on a disk, an annulus and a stadium at
#: orders 2-4, round-off of the corner coordinates; a node left off a curved wall edge is
#: off by its sagitta, about 1e-3 of the extent at h = R / 10.
LATTICE_TOL = 1e-9
#: How far, relative to the mesh's extent, a node of a wall edge may lie from the wall
#: curve (gmsh's closest point on it): 7e-14 on a disk of radius 10, 1.7e-8 absolute on the
#: stadium's caps (OpenCASCADE's projection), so 60 times that; a node left on the chord
#: (a straight wall edge on a curved wall) is 1e4 times farther.
WALL_TOL = 1e-7

_SAMPLES = 2001  # points sampled on each curve's parametrisation


def curve_points(tag: int, samples: int = _SAMPLES) -> np.ndarray:
    """Points ``(samples, 2)`` along a model curve, in the direction of its parametrisation."""
    lo, hi = gmsh.model.getParametrizationBounds(1, tag)
    u = np.linspace(lo[0], hi[0], samples)
    return np.reshape(gmsh.model.getValue(1, tag, u), (-1, 3))[:, :2]


def boundary_loops(surfaces: list[tuple[int, int]]) -> list[list[tuple[int, int]]]:
    """For each surface, its boundary curves as ``(tag, sign)``, oriented around the surface."""
    loops = []
    for surface in surfaces:
        curves = gmsh.model.getBoundary([surface], combined=False, oriented=True)
        loops.append([(abs(tag), 1 if tag > 0 else -1) for _, tag in curves])
    return loops


def segments_area_and_length(pieces: list[tuple[np.ndarray, int]]) -> tuple[float, float]:
    r"""Area enclosed by oriented line segments, and their total length.

    Parameters
    ----------
    pieces : list of (ndarray (S, 2, 2), int)
        Segments (start and end points) with the sign of their orientation around one
        surface: the pieces of a surface's closed boundary loops.

    Returns
    -------
    area, length : float
        :math:`|\tfrac12 \sum_{\text{pieces}} s \sum_k (x_a y_b - x_b y_a)_k|` (Green's
        theorem for the closed loops made of the segments: the shoelace formula) and
        :math:`\sum_k |b_k - a_k|`.
    """
    twice, length = 0.0, 0.0
    for seg, sign in pieces:
        a, b = seg[:, 0], seg[:, 1]
        twice += sign * float(np.sum(a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]))
        length += float(np.linalg.norm(b - a, axis=1).sum())
    return 0.5 * abs(twice), length


def enclosed_area(loops: list[list[tuple[int, int]]], meshed: bool) -> tuple[float, float]:
    """Area enclosed by the surfaces' boundaries and the length of those boundaries.

    With ``meshed`` False, from the curves' parametrisations (accurate to about
    ``(L / 2000)^2 / R`` per unit length for a curve of length L and radius R); with
    ``meshed`` True, from the 1D mesh of the curves (the polygon that the triangles of a
    correct 2D mesh tile exactly). A curve shared by two surfaces counts in both.
    """
    nodes = mesh_nodes() if meshed else None
    area, length = 0.0, 0.0
    for loop in loops:
        pieces = []
        for tag, sign in loop:
            if meshed:
                pieces.append((curve_segments([tag], nodes), sign))
            else:
                p = curve_points(tag)
                pieces.append((np.stack([p[:-1], p[1:]], axis=1), sign))
        a, ell = segments_area_and_length(pieces)
        area, length = area + a, length + ell
    return area, length


def curve_segments(tags: list[int], nodes: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> np.ndarray:
    """The 1D mesh edges ``(S, 2, 2)`` of the curves ``tags``, each along its curve.

    ``nodes`` is :func:`mesh_nodes`, if the caller has it already.
    """
    index, coords = nodes if nodes is not None else mesh_nodes()
    blocks = [np.asarray(gmsh.model.mesh.getElementsByType(1, tag)[1], dtype=np.int64)
              for tag in tags]
    flat = np.concatenate(blocks) if blocks else np.zeros(0, dtype=np.int64)
    return coords[index[flat]].reshape(-1, 2, 2)


def mesh_nodes() -> tuple[np.ndarray, np.ndarray]:
    """All mesh nodes of the model: an index array from gmsh tag to row, and the rows (N, 2)."""
    tags, coords, _ = gmsh.model.mesh.getNodes()
    tags = np.asarray(tags, dtype=np.int64)
    index = np.full(int(tags.max()) + 1 if tags.size else 1, -1, dtype=np.int64)
    index[tags] = np.arange(tags.size)
    return index, np.reshape(coords, (-1, 3))[:, :2]


def triangulation(surfaces: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray]:
    """The linear triangles of ``surfaces`` and the nodes they use: points (N, 2), (E, 3)."""
    index, coords = mesh_nodes()
    blocks = [np.asarray(gmsh.model.mesh.getElementsByType(2, tag)[1], dtype=np.int64)
              for _, tag in surfaces]
    nodes = np.concatenate(blocks) if blocks else np.zeros(0, dtype=np.int64)
    used, triangles = np.unique(index[nodes], return_inverse=True)
    return coords[used], triangles.reshape(-1, 3)


def chord_deficit(edge_lengths: np.ndarray, r_min: float) -> float:
    r"""Upper bound on the area between curved walls and their mesh edges.

    A chord of length :math:`c` across an arc of radius :math:`R` cuts off a segment of
    area :math:`R^2(\theta - \sin\theta)/2 = c^3 / (12 R)\,(1 + O(c^2/R^2))` with
    :math:`c = 2R\sin(\theta/2)`; the factor 1.5 covers the higher-order term up to
    :math:`c = 1.5 R` (where the ratio is 1.25). Summed over the wall edges this is
    :math:`O(L h^2 / R)`, i.e. a relative area error :math:`O(h^2 / R^2)`.
    """
    return 1.5 * float(np.sum(edge_lengths**3)) / (12.0 * r_min)


def check_mesh(points: np.ndarray, triangles: np.ndarray, *, name: str, area: float,
               area_tol: float, nodes_at_h: float, estimate: float, wall_nodes: int,
               sizes: np.ndarray) -> None:
    """Refuse a mesh that does not cover ``area``, has the wrong size, or over-long edges.

    Parameters
    ----------
    points : ndarray (N, 2)
        The nodes of the triangles (every node used).
    triangles : ndarray (E, 3)
        Node indices.
    name : str
        What was meshed, for the message (e.g. ``"disk R=20 with h = 0.02"``).
    area, area_tol : float
        The area the triangles must cover, and the tolerance on it.
    nodes_at_h : float
        The node count estimated for the area at the uniform size h, without refinements:
        the fewest a correct mesh has, as refinements only add nodes.
    estimate : float
        The node count estimated before meshing, refinements included (see
        :func:`~fem_granular.mesh_sizes.estimated_nodes`).
    wall_nodes : int
        The number of nodes of the 1D wall mesh. They are added to the upper limit: on
        coarse meshes they are most of the nodes (a 4 x 3 rectangle at h = 1 gets 28 wall
        edges of 0.5 from gmsh and 54 nodes, against 13.9 estimated).
    sizes : ndarray (N,)
        The target edge length at each node.

    Raises
    ------
    MeshError
        If ``|sum of triangle areas - area| > area_tol``, if the node count is below
        ``nodes_at_h / NODE_FACTOR`` or above ``NODE_FACTOR * (estimate + wall_nodes)``,
        or if an edge is longer than :data:`EDGE_FACTOR` times the larger target size at
        its two ends.
    """
    hint = ("This is a failure of gmsh, not of the case file; it happens at very large node "
            "counts. Use a larger h (or split the study into smaller containers).")
    n = len(points)
    if not nodes_at_h / NODE_FACTOR <= n <= NODE_FACTOR * (estimate + wall_nodes):
        raise MeshError(
            f"gmsh returned a mesh of {name} with {n} nodes, but about {estimate:.3g} were "
            f"expected (from {nodes_at_h / NODE_FACTOR:.3g} to "
            f"{NODE_FACTOR * (estimate + wall_nodes):.3g} are accepted); the mesh is refused. "
            + hint
        )
    p = points[triangles]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    covered = 0.5 * float(np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]).sum())
    if abs(covered - area) > area_tol:
        raise MeshError(
            f"gmsh returned a mesh of {name} whose triangles cover an area of {covered:.6g}, "
            f"but the container's area is {area:.6g} (tolerance {area_tol:.2g}): parts of "
            "the container are missing or covered twice; the mesh is refused. " + hint
        )
    worst, where = 0.0, None
    for a, b in ((0, 1), (1, 2), (2, 0)):
        ia, ib = triangles[:, a], triangles[:, b]
        ratio = np.linalg.norm(p[:, b] - p[:, a], axis=1) / np.maximum(sizes[ia], sizes[ib])
        k = int(np.argmax(ratio))
        if ratio[k] > worst:
            worst, where = float(ratio[k]), (points[ia[k]], points[ib[k]])
    if worst > EDGE_FACTOR:
        (xa, ya), (xb, yb) = where
        raise MeshError(
            f"gmsh returned a mesh of {name} with an edge {worst:.3g} times longer than the "
            f"target size there (from ({xa:.4g}, {ya:.4g}) to ({xb:.4g}, {yb:.4g}); at most "
            f"{EDGE_FACTOR:g} times is accepted): the mesh does not resolve the container at "
            "the size asked for and is refused. " + hint
        )


def check_high_order(nodes: np.ndarray, cells: np.ndarray, walls: list, order: int, *,
                     name: str) -> None:
    """Refuse triangles of ``order`` (2-4) whose extra nodes are not where the order puts
    them, on the current gmsh model (its wall curves).

    * A node of a wall edge must lie on the wall curve of that edge, within
      :data:`WALL_TOL` of the mesh's extent.
    * Every other node of an edge, and every node of an element with no wall edge, must
      lie at its lattice point of the corners, within :data:`LATTICE_TOL`.
    * The interior nodes of an element with a wall edge (orders 3, 4), which gmsh moves
      with the curved edge, no farther from their lattice points than the element's wall
      nodes are from theirs (and :data:`LATTICE_TOL`).

    Parameters
    ----------
    nodes : ndarray (N, 2)
    cells : ndarray (E, n)
        The triangles of ``order`` in gmsh's node order
        (:data:`~fem_granular.lagrange.GMSH_NODES`: corners, edges 0-1, 1-2, 2-0, interior).
    walls : list of (ndarray (W, order + 1), ndarray (W,))
        The wall's edges of ``order`` (node indices) and the curve tag of each.
    order : int
    name : str
        What was meshed, for the message.

    Raises
    ------
    MeshError
        If a node is not where it should be.
    """
    local = np.asarray(GMSH_NODES[order])
    weights = np.column_stack([1.0 - local.sum(axis=1), local])
    lattice = np.einsum("nk,ekd->end", weights, nodes[cells[:, :3]])
    off = np.linalg.norm(nodes[cells] - lattice, axis=2)
    scale = float(np.ptp(nodes, axis=0).max())
    on_wall = np.zeros(len(nodes), dtype=bool)
    distance = np.zeros(len(nodes))
    for lines, tags in walls:
        on_wall[lines.ravel()] = True
        for tag in np.unique(tags):
            at = np.unique(lines[tags == tag].ravel())
            xyz = np.column_stack([nodes[at], np.zeros(len(at))]).ravel()
            closest = np.reshape(gmsh.model.getClosestPoint(1, int(tag), xyz)[0], (-1, 3))
            distance[at] = np.linalg.norm(closest[:, :2] - nodes[at], axis=1)
    worst = float(distance.max(initial=0.0))
    if worst > WALL_TOL * scale:
        k = int(np.argmax(distance))
        raise MeshError(
            f"gmsh returned a mesh of {name} with a node of a wall edge at ({nodes[k, 0]:.6g}, "
            f"{nodes[k, 1]:.6g}), {worst:.3g} from the wall (at most {WALL_TOL:g} of the "
            f"extent {scale:.6g} is accepted); the curved mesh is refused.")
    wall_node = on_wall[cells]
    allowed = np.full(off.shape, LATTICE_TOL * scale)
    interior = 3 * order    # the first interior node, after the corners and edges
    curved = np.max(np.where(wall_node, off, 0.0), axis=1)
    allowed[:, interior:] += curved[:, None]
    allowed[wall_node] = np.inf          # those are held to the wall instead
    excess = off - allowed
    if excess.max() > 0:
        e, i = np.unravel_index(int(np.argmax(excess)), excess.shape)
        raise MeshError(
            f"gmsh returned a mesh of {name} with node {i} of a triangle of order {order} "
            f"at ({nodes[cells[e, i], 0]:.6g}, {nodes[cells[e, i], 1]:.6g}), {off[e, i]:.3g} "
            f"from where the order's lattice puts it (at most {allowed[e, i]:.3g} is "
            "accepted); the curved mesh is refused.")
