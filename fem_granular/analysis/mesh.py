"""The mesh side of the analysis: the lumped mass, the edges, the uniform grid sampled
from the P1 fields and, at element orders 2-4, the elements (:class:`GridSampler`), built
once per mesh."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from matplotlib.tri import Triangulation
from scipy import ndimage
from scipy.interpolate import RegularGridInterpolator

from .elements import lattice_elements

#: The uniform grid has at most this many cells along the container's longer side.
GRID_CELLS = 256
#: The window rises over this fraction of the container's inradius.
TAPER = 0.25


def lumped_mass(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    r"""Lumped P1 mass :math:`m_i = \sum_{T \ni i} |T|/3`, the quadrature of the solver."""
    p0, p1, p2 = (points[triangles[:, j]] for j in range(3))
    d1, d2 = p1 - p0, p2 - p0
    area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    return np.bincount(triangles.ravel(), np.repeat(area / 3.0, 3), minlength=len(points))


def _edges(triangles: np.ndarray) -> np.ndarray:
    e = np.sort(triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    return np.unique(e, axis=0)


@dataclass(frozen=True, eq=False)
class GridSampler:
    r"""A mesh, its lumped mass, and a uniform grid over its bounding box, built once.

    The grid has square cells of side ``dx`` = max(median edge length, longer side /
    :data:`GRID_CELLS`), sampled at the cell centres; ``interp`` is the sparse P1
    interpolation from the nodes to the centres (barycentric weights in the mesh's own
    triangles, a zero row outside the container, so holes stay holes), and ``window`` the
    taper :math:`w = \sin^2(\tfrac{\pi}{2}\min(d/d_t, 1))`, :math:`d` the distance to the
    wall and :math:`d_t` = :data:`TAPER` times the largest :math:`d` (the inradius).

    Attributes
    ----------
    points, triangles
        The mesh, (N, 2) and (E, 3).
    mass
        Lumped nodal mass (N,).
    edges
        Unique mesh edges (M, 2), for mesh-local maxima.
    x, y
        Cell-centre coordinates, (nx,) and (ny,).
    dx
        Cell side.
    inside
        (ny, nx) bool, the centre lies in a triangle.
    window
        (ny, nx) taper, 0 outside.
    interp
        (ny * nx, N) sparse interpolation matrix.
    extent
        (Lx, Ly) of the bounding box.
    order
        The element order of the fields (1: P1 on ``triangles``).
    elements
        At orders 2-4 the dofs of each element (:func:`~.elements.lattice_elements`, the
        mesh being its lattice), for the finite-element peak; None at order 1.
    """

    points: np.ndarray
    triangles: np.ndarray
    mass: np.ndarray
    edges: np.ndarray
    x: np.ndarray
    y: np.ndarray
    dx: float
    inside: np.ndarray
    window: np.ndarray
    interp: sp.csr_matrix
    extent: tuple[float, float]
    order: int = 1
    elements: np.ndarray | None = None

    @classmethod
    def from_mesh(cls, points: np.ndarray, triangles: np.ndarray, order: int = 1
                  ) -> GridSampler:
        """Build the grid, its interpolation and its window for a P1 mesh, or for the
        element lattice of an order-2-4 space (``order``; its P1 reading of the fields)."""
        # contiguous whatever the input (a frame's (N, 3) points): a strided copy would sum
        # in another order, and the same mesh must give the same bits
        points = np.ascontiguousarray(np.asarray(points, dtype=float)[:, :2])
        triangles = np.asarray(triangles, dtype=np.int64)
        edges = _edges(triangles)
        lo, hi = points.min(axis=0), points.max(axis=0)
        lx, ly = hi - lo
        h = float(np.median(np.linalg.norm(points[edges[:, 1]] - points[edges[:, 0]], axis=1)))
        dx = max(h, max(lx, ly) / GRID_CELLS)
        nx, ny = (math.ceil(length / dx) for length in (lx, ly))
        # cell centres, the grid centred on the box
        x = lo[0] + (lx - nx * dx) / 2 + dx * (np.arange(nx) + 0.5)
        y = lo[1] + (ly - ny * dx) / 2 + dx * (np.arange(ny) + 0.5)
        qx, qy = (a.ravel() for a in np.meshgrid(x, y))
        tri = Triangulation(points[:, 0], points[:, 1], triangles)
        found = tri.get_trifinder()(qx, qy)
        rows = np.flatnonzero(found >= 0)
        t = triangles[found[rows]]
        p0, p1, p2 = (points[t[:, j]] for j in range(3))
        d1, d2 = p1 - p0, p2 - p0
        det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        rx, ry = qx[rows] - p0[:, 0], qy[rows] - p0[:, 1]
        l1 = (rx * d2[:, 1] - ry * d2[:, 0]) / det
        l2 = (d1[:, 0] * ry - d1[:, 1] * rx) / det
        weights = np.column_stack([1.0 - l1 - l2, l1, l2])
        interp = sp.csr_matrix((weights.ravel(), (np.repeat(rows, 3), t.ravel())),
                               shape=(qx.size, len(points)))
        inside = (found >= 0).reshape(ny, nx)
        # distance to the wall: the nearest outside cell centre (one ring of padding), less
        # the half cell between a wall and the first centre inside it
        edt = ndimage.distance_transform_edt(np.pad(inside, 1))[1:-1, 1:-1]
        dist = np.where(inside, np.maximum(edt - 0.5, 0.0) * dx, 0.0)
        taper = TAPER * dist.max()
        window = np.where(inside, np.sin(0.5 * np.pi * np.minimum(dist / taper, 1.0)) ** 2, 0.0)
        return cls(points, triangles, lumped_mass(points, triangles), edges, x, y, dx, inside,
                   window, interp, (float(lx), float(ly)), order,
                   lattice_elements(triangles, order) if order > 1 else None)

    def sample(self, f: np.ndarray) -> np.ndarray:
        """The P1 interpolant of the nodal field ``f`` at the cell centres, (ny, nx), 0 outside."""
        return (self.interp @ f).reshape(self.inside.shape)

    def at_nodes(self, grid: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of a grid field back to the nodes (extrapolated at the edge)."""
        spline = RegularGridInterpolator((self.y, self.x), grid, bounds_error=False,
                                         fill_value=None)
        return spline(self.points[:, ::-1])
