r"""Peaks of :math:`|\psi|` on the mesh: oscillons, their sub-node positions, neighbours and
principal axes."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

#: Oscillon threshold max(OSCILLON_FLOOR, OSCILLON_RELATIVE * max|psi|).
OSCILLON_FLOOR = 0.2
OSCILLON_RELATIVE = 0.5
#: Separation radius in units of pi/k_c: above the core's half width (5.4 at Fig. 2), below
#: the first tail lobe where an opposite-phase partner binds (12.4 = 1.21 pi/k_c).
SEPARATION = 0.8
#: Neighbours are within this factor of an oscillon's nearest-neighbour distance.
COORDINATION_FACTOR = 1.3
#: Radius of the quadratic fit that refines an oscillon's position, in units of the
#: reference wavelength (2.0 at Fig. 2, well inside the core's half-width 5.4, where |psi|
#: is close to a paraboloid), and at least this many median edge lengths (enough nodes for
#: six coefficients).
FIT_RADIUS = 0.1
FIT_EDGES = 2.5


@dataclass(frozen=True)
class Oscillon:
    r"""One detected oscillon.

    Attributes
    ----------
    x, y
        Position: the node of the local maximum of :math:`|\psi|` (within a mesh size).
    amplitude
        :math:`|\psi|` there.
    polarity
        +1 or -1: the sign of :math:`\mathrm{Re}(\psi e^{-i\phi_u})`.
    nn_distance
        Distance to the nearest other oscillon (None if it is alone).
    coordination
        Number of other oscillons within :data:`COORDINATION_FACTOR` times ``nn_distance``.
    """

    x: float
    y: float
    amplitude: float
    polarity: int
    nn_distance: float | None
    coordination: int


def _rank(a: np.ndarray) -> np.ndarray:
    """Rank of each node in the order (|psi| ascending, then index descending): a higher rank
    beats a lower one, so equal values go to the lower index and the order is total."""
    order = np.lexsort((-np.arange(a.size), a))
    rank = np.empty(a.size, dtype=np.int64)
    rank[order] = np.arange(a.size)
    return rank


def find_oscillons(points: np.ndarray, edges: np.ndarray, psi: np.ndarray, level: float,
                   separation: float, phase: float) -> list[Oscillon]:
    r"""Local maxima of :math:`|\psi|` on the mesh, with polarity and neighbours.

    Node *i* is an oscillon when :math:`|\psi_i| \ge` ``level`` and it beats every node
    *j* with :math:`|x_j - x_i| \le` ``separation``: :math:`|\psi_i| > |\psi_j|`, or equal
    and :math:`i < j`. That order is total, so two oscillons are always more than
    ``separation`` apart. Candidates are first cut to the maxima over mesh edges.

    Parameters
    ----------
    points
        (N, 2) node coordinates.
    edges
        (M, 2) mesh edges.
    psi
        (N,) complex nodal :math:`\psi`.
    level
        Smallest amplitude of an oscillon.
    separation
        Radius of the neighbourhood a maximum must dominate.
    phase
        :math:`\phi_u`; the polarity is :math:`\mathrm{sign}\,\mathrm{Re}(\psi e^{-i\phi_u})`.

    Returns
    -------
    list of Oscillon
        By decreasing amplitude.
    """
    a = np.abs(psi)
    rank = _rank(a)
    top = a >= level
    lose = np.where(rank[edges[:, 0]] < rank[edges[:, 1]], edges[:, 0], edges[:, 1])
    top[lose] = False
    cand = np.flatnonzero(top)
    if cand.size:
        balls = cKDTree(points).query_ball_point(points[cand], separation)
        cand = np.array([c for c, ball in zip(cand, balls, strict=True)
                         if rank[c] == rank[ball].max()], dtype=np.int64)
    cand = cand[np.argsort(-a[cand], kind="stable")]
    xy = points[cand]
    nn, coord = neighbours(xy)
    polarity = np.where((psi[cand] * np.exp(-1j * phase)).real >= 0, 1, -1)
    return [Oscillon(float(p[0]), float(p[1]), float(a[c]), int(s), d, n)
            for c, p, s, d, n in zip(cand, xy, polarity, nn, coord, strict=True)]


def neighbours(xy: np.ndarray) -> tuple[list[float | None], list[int]]:
    """Each point's nearest-neighbour distance and coordination.

    Parameters
    ----------
    xy
        (n, 2) positions.

    Returns
    -------
    (nn_distance, coordination)
        The distance to the nearest other point (None when alone), and the number of others
        within :data:`COORDINATION_FACTOR` times it.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(xy) < 2:
        return [None] * len(xy), [0] * len(xy)
    tree = cKDTree(xy)
    d, _ = tree.query(xy, k=2)
    # each ball holds the point itself
    coord = [len(b) - 1 for b in tree.query_ball_point(xy, COORDINATION_FACTOR * d[:, 1])]
    return [float(v) for v in d[:, 1]], coord


def _nodes_of(tree: cKDTree | None, found: list[Oscillon]) -> list[int]:
    """The node index of each oscillon (its position is a node)."""
    if tree is None or not found:
        return []
    _, idx = tree.query([(o.x, o.y) for o in found])
    return [int(i) for i in np.atleast_1d(idx)]


def refine_peak(points: np.ndarray, values: np.ndarray, node: int, radius: float, *,
                tree: cKDTree | None = None) -> tuple[float, float]:
    r"""Sub-mesh position of a maximum: the vertex of a least-squares paraboloid.

    ``values`` at the nodes within ``radius`` of ``node`` are fitted with
    :math:`c_0 + c_1 x + c_2 y + c_3 x^2 + c_4 xy + c_5 y^2` (coordinates relative to the
    node); the vertex is returned when the fitted Hessian is negative definite and the vertex
    lies within ``radius``, else the node itself. A node is within a mesh size of the true
    maximum; the vertex of a smooth peak is much closer (``tests/test_analysis.py``), which
    is what tracking the distance of a bound pair needs.

    Parameters
    ----------
    points
        (N, 2) node coordinates.
    values
        (N,) nodal values (e.g. :math:`|\psi|`).
    node
        Index of the nodal maximum.
    radius
        Fit radius.
    tree
        A ``cKDTree`` of ``points``, to reuse (built if None).

    Returns
    -------
    (x, y)
    """
    x0, y0 = points[node]
    tree = tree if tree is not None else cKDTree(points)
    near = tree.query_ball_point((x0, y0), radius) if radius > 0 else []
    if len(near) < 6:
        return float(x0), float(y0)
    dx, dy = points[near, 0] - x0, points[near, 1] - y0
    V = np.column_stack([np.ones_like(dx), dx, dy, dx * dx, dx * dy, dy * dy])
    c, *_ = np.linalg.lstsq(V, values[near], rcond=None)
    H = np.array([[2 * c[3], c[4]], [c[4], 2 * c[5]]])
    if not np.all(np.linalg.eigvalsh(H) < 0):
        return float(x0), float(y0)
    off = np.linalg.solve(H, -c[1:3])
    if math.hypot(*off) > radius:
        return float(x0), float(y0)
    return float(x0 + off[0]), float(y0 + off[1])


def principal_axes(xy: np.ndarray, weights: np.ndarray | None = None
                   ) -> tuple[float, float, float] | None:
    """Principal axes of a (weighted) set of points: its standard deviations along them.

    Parameters
    ----------
    xy
        (n, 2) positions.
    weights
        (n,) nonnegative weights (equal if None).

    Returns
    -------
    (major, minor, angle_deg) or None
        Square roots of the eigenvalues of the weighted covariance, largest first, and the
        major axis's angle from the x axis in [0, 180). None for fewer than two points or
        zero total weight.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    w = np.ones(len(xy)) if weights is None else np.asarray(weights, dtype=float)
    if len(xy) < 2 or w.sum() <= 0:
        return None
    c = (w @ xy) / w.sum()
    d = xy - c
    C = (d * w[:, None]).T @ d / w.sum()
    lam, vec = np.linalg.eigh(C)
    angle = math.degrees(math.atan2(vec[1, 1], vec[0, 1])) % 180.0
    return (float(math.sqrt(max(lam[1], 0.0))), float(math.sqrt(max(lam[0], 0.0))), angle)


def anisotropy(axes: tuple[float, float, float] | None) -> float | None:
    """Ratio major/minor of :func:`principal_axes`: 1 isotropic, large for a chain.

    None when the axes are undefined or the minor one vanishes (collinear points).
    """
    if axes is None or axes[1] <= 1e-9 * max(axes[0], 1e-300):
        return None
    return axes[0] / axes[1]
