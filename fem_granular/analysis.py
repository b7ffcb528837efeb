r"""Pattern analysis of a frame or a run: oscillons, structure factor, pattern class.

Everything is computed from nodal P1 fields on the solver's own mesh; the rules, thresholds
and their reasons are in ``docs/analysis.md``. In short, with :math:`k_c` the critical
wavenumber of the flat state, :math:`\lambda_c = 2\pi/k_c` (the container's largest extent
when :math:`k_c = 0`) and :math:`\phi_u` the phase of the growing linear mode at :math:`k_c`
(:func:`fem_granular.theory.unstable_phase`):

* **oscillons** are nodes *i* with :math:`|\psi_i| \ge \max(0.2, 0.5\max|\psi|)` that beat
  every node within :math:`r_s = 0.8\,\pi/k_c` (ties go to the lower node index); polarity
  :math:`\mathrm{sign}\,\mathrm{Re}(\psi_i e^{-i\phi_u})`; neighbours of an oscillon are the
  others within 1.3 times its nearest-neighbour distance;
* the **structure factor** :math:`S(k)` is the radial mean of :math:`|\hat f(\mathbf k)|^2`,
  :math:`f` being :math:`\mathrm{Re}\,\psi` sampled on a uniform grid over the bounding box
  (0 outside the container), minus its window-weighted mean, times a window that rises as
  :math:`\sin^2` over the quarter of the container's inradius next to the wall;
  :math:`k^*` is its maximum for :math:`k \ge 2\pi/L_{max}`;
* the **ring** :math:`||\mathbf k| - k^*| \le \pi/L_{min}` gives the angular spectrum; up to
  three dominant directions are taken greedily as the sectors of half-width
  :math:`\max(15^\circ, \lambda^*/L_{min})` that hold the most ring power;
* the **patterned fraction** is the area where the local mean of :math:`|\psi|^2` (a
  Gaussian of width :math:`\lambda_c/3`) exceeds half its maximum;
* the **class** is the first rule that holds of flat, uniform, localized or chain (not
  filling the container), (broad band: disordered), rolls (stripe coherence and peak
  fraction), squares, hexagons (sector contrasts), disordered (:func:`classify`).

>>> from fem_granular.analysis import analyze_run, write_analysis     # doctest: +SKIP
>>> summary, rows = analyze_run("runs/oscillon_disk")                  # doctest: +SKIP
>>> summary["classification"], summary["oscillons"]["count"]           # doctest: +SKIP
>>> write_analysis("runs/oscillon_disk", summary, rows)                # doctest: +SKIP
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from matplotlib.tri import Triangulation
from scipy import fft, ndimage
from scipy.interpolate import RegularGridInterpolator
from scipy.spatial import cKDTree

from .destination import Destination, destination
from .errors import InputError
from .model import ModelParams
from .runfolder import (
    RunFolder,
    RunFolderError,
    open_run,
    select_frames,
)
from .shapes import ContainerSpec
from .theory import supercriticality, threshold, unstable_phase

__all__ = [
    "CLASSES",
    "AnalysisError",
    "ROW_KEYS",
    "Directions",
    "GridSampler",
    "Oscillon",
    "Spectrum",
    "active_fraction",
    "analysed_frames",
    "analyze_frame",
    "analyze_run",
    "anisotropy",
    "classify",
    "dominant_directions",
    "find_oscillons",
    "lumped_mass",
    "patterned_fraction",
    "principal_axes",
    "refine_peak",
    "stripe_coherence",
    "structure_factor",
    "write_analysis",
]

#: The flat state psi = 0 within this: |psi|^2 < 1 % keeps the cubic terms negligible.
FLAT_MAX = 0.1
#: Oscillon threshold max(OSCILLON_FLOOR, OSCILLON_RELATIVE * max|psi|).
OSCILLON_FLOOR = 0.2
OSCILLON_RELATIVE = 0.5
#: Separation radius in units of pi/k_c: above the core's half width (5.4 at Fig. 2), below
#: the first tail lobe where an opposite-phase partner binds (12.4 = 1.21 pi/k_c).
SEPARATION = 0.8
#: Neighbours are within this factor of an oscillon's nearest-neighbour distance.
COORDINATION_FACTOR = 1.3
#: The uniform grid has at most this many cells along the container's longer side.
GRID_CELLS = 256
#: Zero-padding factor of the FFT (samples S(k) at half the natural bin 2 pi / L).
PAD = 2
#: The window rises over this fraction of the container's inradius.
TAPER = 0.25
#: Envelope width in units of the reference wavelength: the narrowest that keeps the local
#: mean of ideal hexagons above half its maximum (its minimum is 0.57 of it; 0.40 at 1/4).
ENVELOPE_WIDTH = 1.0 / 3.0
#: A state fills the container when its active or patterned fraction reaches this: filled
#: boxes measure 0.99-1.00 (active), oscillons on flat at most 0.78 (a pair in the paper's
#: 40 x 40 square; the 1 + 4 state 0.63 on a 60 x 60 one; docs/analysis.md).
FILLED = 0.9
#: In a container under MIN_WAVELENGTHS across, up to this many oscillons are a cluster
#: (the paper's largest bound state, 1 + 4), even when their tails fill it; a filled
#: pattern there has about 2 (L / lambda_c)^2, 8 in L = 40, 15-17 measured in the 2 x 1
#: rectangle and the stadium of the shape study.
CLUSTER_MAX = 5
#: A chain: at least this many oscillons, and at least CHAIN_SHARE of them with exactly two
#: neighbours ((n - 2)/n for a chain of n; 0 for the 1 + 3 and 1 + 4 stars).
CHAIN_MIN = 5
CHAIN_SHARE = 0.5
#: Smallest half-width of a direction's sector, degrees.
SECTOR_DEG = 15.0
#: A direction is dominant when its sector holds at least this share of the ring power.
DOMINANT_SHARE = 0.15
#: Rolls: stripe coherence and peak fraction at least these (stripes 0.45-0.57 and
#: 0.44-0.65 in the runs; spots at most 0.32 and 0.25, Gaussian random fields 0.21 peak).
ROLL_COHERENCE = 0.4
ROLL_PEAK = 0.3
#: Squares, hexagons: the contrast of their 2, 3 sectors at least these (ideal patterns with
#: noise 0.95-0.99; random superpositions of 30 directions at most 0.62 and 0.76).
SQUARE_CONTRAST = 0.8
HEXAGON_CONTRAST = 0.85
#: Cellular classes need this many wavelengths 2 pi / k* across the container.
MIN_WAVELENGTHS = 2.0
#: A cellular class needs this share of all spectral power in the ring (narrow band):
#: windowed cosines give 0.68-0.79 on a 60 x 60 square, nodal white noise 0.005.
RING_SHARE = 0.25
#: Allowed error, degrees, on the 90 (squares) and 60 (hexagons) degree angles.
ANGLE_TOL_DEG = 15.0
#: Bins of the angular histogram written out, over [0, 180) degrees.
HISTOGRAM_BINS = 36
#: Radius of the quadratic fit that refines an oscillon's position, in units of the
#: reference wavelength (2.0 at Fig. 2, well inside the core's half-width 5.4, where |psi|
#: is close to a paraboloid), and at least this many median edge lengths (enough nodes for
#: six coefficients).
FIT_RADIUS = 0.1
FIT_EDGES = 2.5
#: Width of the structure tensor's window in reference wavelengths (see stripe_coherence).
COHERENCE_WIDTH = 0.5

#: The values of ``classification`` (:func:`classify`).
CLASSES = ("flat", "uniform", "localized", "chain", "rolls", "squares", "hexagons",
           "disordered")

#: Columns of ``analysis.csv``, one row per analysed frame.
ROW_KEYS = ("frame", "t", "classification", "max_abs_psi", "psi_variation", "n_oscillons",
            "n_positive", "n_negative", "mean_nn_distance", "max_coordination",
            "mean_coordination", "k_star",
            "k_ratio", "ring_share", "n_directions", "top_share", "anisotropy",
            "envelope_anisotropy", "patterned_fraction", "active_fraction", "stripe_coherence",
            "peak_fraction", "mass", "mass_drift")


class AnalysisError(InputError):
    """An output path that the analysis cannot write to."""


# ----------------------------------------------------------------------------- the mesh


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

    @classmethod
    def from_mesh(cls, points: np.ndarray, triangles: np.ndarray) -> GridSampler:
        """Build the grid, its interpolation and its window for a P1 mesh."""
        points = np.asarray(points, dtype=float)[:, :2]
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
                   window, interp, (float(lx), float(ly)))

    def sample(self, f: np.ndarray) -> np.ndarray:
        """The P1 interpolant of the nodal field ``f`` at the cell centres, (ny, nx), 0 outside."""
        return (self.interp @ f).reshape(self.inside.shape)

    def at_nodes(self, grid: np.ndarray) -> np.ndarray:
        """Bilinear interpolation of a grid field back to the nodes (extrapolated at the edge)."""
        spline = RegularGridInterpolator((self.y, self.x), grid, bounds_error=False,
                                         fill_value=None)
        return spline(self.points[:, ::-1])


# ----------------------------------------------------------------------------- oscillons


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
    nn: list[float | None] = [None] * cand.size
    coord = [0] * cand.size
    if cand.size > 1:
        tree = cKDTree(xy)
        d, _ = tree.query(xy, k=2)
        nn = [float(v) for v in d[:, 1]]
        # each ball holds the oscillon itself
        coord = [len(b) - 1 for b in tree.query_ball_point(xy, COORDINATION_FACTOR * d[:, 1])]
    polarity = np.where((psi[cand] * np.exp(-1j * phase)).real >= 0, 1, -1)
    return [Oscillon(float(p[0]), float(p[1]), float(a[c]), int(s), d, n)
            for c, p, s, d, n in zip(cand, xy, polarity, nn, coord, strict=True)]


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


# ----------------------------------------------------------------------------- spectra


@dataclass(frozen=True, eq=False)
class Spectrum:
    r"""The 2D power spectrum of a windowed field and its radial average.

    Attributes
    ----------
    k
        Radial bin centres :math:`j\,\delta k`, :math:`\delta k = 2\pi/(n\,dx)` (n the
        padded FFT size), up to the grid's Nyquist wavenumber :math:`\pi/dx`.
    S
        Radially averaged power, normalised to 1 at :math:`k^*` (zeros for a zero field).
    k_star
        Dominant wavenumber (parabolic refinement of the largest bin at
        :math:`k \ge 2\pi/L_{max}`), or None when the windowed field vanishes.
    k_resolution
        The natural bin width :math:`2\pi/L_{min}` of the container.
    kabs, theta, power
        Flattened :math:`|\mathbf k|`, direction in degrees in [0, 180), :math:`|\hat f|^2`.
    """

    k: np.ndarray
    S: np.ndarray
    k_star: float | None
    k_resolution: float
    kabs: np.ndarray
    theta: np.ndarray
    power: np.ndarray


def structure_factor(sampler: GridSampler, f: np.ndarray) -> Spectrum:
    r"""Structure factor of the nodal real field ``f`` (see :class:`Spectrum`).

    With :math:`g` the grid samples and :math:`w` the window,
    :math:`\hat f = \mathrm{FFT}[w(g - \bar g_w)]`, :math:`\bar g_w = \sum wg/\sum w`
    (removing the weighted mean keeps the window's own spectrum out of the low bins), on a
    square :data:`PAD` times larger than the longer side, so both axes share one
    :math:`\delta k`; :math:`S(k_j)` is the mean of :math:`|\hat f|^2` over
    :math:`|\,|\mathbf k| - k_j| < \delta k/2`.
    """
    g = sampler.sample(f)
    w = sampler.window
    gw = w * (g - np.sum(w * g) / np.sum(w))
    n = fft.next_fast_len(PAD * max(gw.shape))
    power = np.abs(fft.fft2(gw, s=(n, n))) ** 2
    kk = 2 * np.pi * fft.fftfreq(n, sampler.dx)
    kx, ky = np.meshgrid(kk, kk)
    kabs = np.hypot(kx, ky).ravel()
    dk = kk[1]
    j = np.rint(kabs / dk).astype(np.int64)
    n_bins = int(np.pi / sampler.dx / dk) + 1
    keep = j < n_bins
    counts = np.bincount(j[keep], minlength=n_bins)
    S = np.bincount(j[keep], power.ravel()[keep], minlength=n_bins) / np.maximum(counts, 1)
    k = dk * np.arange(n_bins)
    lx, ly = sampler.extent
    search = np.flatnonzero((k >= 2 * np.pi / max(lx, ly)) & (counts > 0))
    k_star = None
    top = search[np.argmax(S[search])] if search.size else 0
    if search.size and S[top] > 0:
        delta = 0.0
        if 0 < top < n_bins - 1:
            s0, s1, s2 = S[top - 1], S[top], S[top + 1]
            curv = s0 - 2 * s1 + s2
            delta = float(np.clip(0.5 * (s0 - s2) / curv, -0.5, 0.5)) if curv < 0 else 0.0
        k_star = float((top + delta) * dk)
        S = S / S[top]
    theta = np.degrees(np.arctan2(ky, kx)).ravel() % 180.0
    return Spectrum(k, S, k_star, 2 * np.pi / min(lx, ly), kabs, theta, power.ravel())


def _angle_between(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Angle in [0, 90] degrees between directions (mod 180) ``a`` and ``b``."""
    d = np.abs(np.asarray(a) - np.asarray(b)) % 180.0
    return np.minimum(d, 180.0 - d)


@dataclass(frozen=True)
class Directions:
    r"""Dominant directions of the ring :math:`|\mathbf k| \approx k^*`.

    Attributes
    ----------
    half_width
        Half-width of each sector, degrees.
    wavelengths
        :math:`k^* L_{min}/2\pi`, the number of wavelengths across the container.
    ring_share
        Share of all spectral power that lies in the ring.
    angles
        Direction of each pick (power-weighted mean in its sector), degrees in [0, 180).
    shares
        Share of the ring power in each pick's sector, in the order picked (decreasing).
    histogram
        Ring power share in :data:`HISTOGRAM_BINS` bins over [0, 180) degrees.
    """

    half_width: float
    wavelengths: float
    ring_share: float
    angles: tuple[float, ...]
    shares: tuple[float, ...]
    histogram: tuple[float, ...]

    @property
    def n_dominant(self) -> int:
        """Number of picks holding at least :data:`DOMINANT_SHARE` of the ring."""
        return sum(s >= DOMINANT_SHARE for s in self.shares)

    def contrast(self, n: int) -> float | None:
        r"""How much the first ``n`` sectors beat an isotropic ring.

        :math:`\kappa_n = (s_1 + \dots + s_n - c_n)/(1 - c_n)` with
        :math:`c_n = 2n\Delta/180`, the share an isotropic ring puts in n sectors of
        half-width :math:`\Delta`: 0 for an isotropic ring, 1 when the sectors hold it all.
        None with fewer than n picks, or when n sectors could cover the whole ring.
        """
        c = 2 * n * self.half_width / 180.0
        if len(self.shares) < n or c >= 1:
            return None
        return (sum(self.shares[:n]) - c) / (1 - c)


def dominant_directions(spec: Spectrum, extent: tuple[float, float]) -> Directions:
    r"""Up to three dominant directions of the ring :math:`||\mathbf k| - k^*| \le \delta/2`.

    :math:`\delta` is :attr:`Spectrum.k_resolution`. The sector half-width is
    :math:`\Delta = \max(15^\circ, \lambda^*/L_{min})` (in radians, the angular resolution
    of the ring, :math:`\lambda^* = 2\pi/k^*`). Greedily, three times, the sector (centres
    every 0.5 degrees) holding the most remaining ring power is picked and its pixels
    removed. A pick's angle is the power-weighted mean direction of its pixels (a
    doubled-angle mean, directions being defined mod 180 degrees).
    """
    if spec.k_star is None:
        return Directions(SECTOR_DEG, 0.0, 0.0, (), (), (0.0,) * HISTOGRAM_BINS)
    ring = np.abs(spec.kabs - spec.k_star) <= 0.5 * spec.k_resolution
    theta, p = spec.theta[ring], spec.power[ring].copy()
    total = p.sum()
    waves = spec.k_star * min(extent) / (2 * np.pi)
    half = max(SECTOR_DEG, math.degrees(1 / waves))
    hist = np.bincount((theta * HISTOGRAM_BINS / 180.0).astype(np.int64) % HISTOGRAM_BINS, p,
                       minlength=HISTOGRAM_BINS) / total
    centres = np.arange(0.0, 180.0, 0.5)
    member = _angle_between(centres[:, None], theta[None, :]) <= half
    angles, shares = [], []
    for _ in range(3):
        sums = member @ p
        best = int(np.argmax(sums))
        if sums[best] <= 0:
            break
        sel = member[best] & (p > 0)
        two = np.radians(2 * theta[sel])
        mean = 0.5 * math.degrees(math.atan2(p[sel] @ np.sin(two), p[sel] @ np.cos(two)))
        angles.append(mean % 180.0)
        shares.append(float(sums[best] / total))
        p[member[best]] = 0.0
    return Directions(half, float(waves), float(total / spec.power.sum()), tuple(angles),
                      tuple(shares), tuple(float(v) for v in hist))


# ----------------------------------------------------------------------------- envelope


def _local_mean_square(sampler: GridSampler, psi: np.ndarray, width: float) -> np.ndarray:
    """The local mean of |psi|^2 at the nodes (see :func:`patterned_fraction`)."""
    chi = sampler.inside.astype(float)
    q = sampler.sample(np.abs(psi) ** 2)
    s = width / sampler.dx
    num = ndimage.gaussian_filter(chi * q, s, mode="constant")
    den = ndimage.gaussian_filter(chi, s, mode="constant")
    return sampler.at_nodes(num / np.maximum(den, 1e-300))


def active_fraction(sampler: GridSampler, psi: np.ndarray, width: float) -> float:
    r"""Area fraction where the local r.m.s. of :math:`\psi` exceeds :data:`FLAT_MAX`.

    The same local mean :math:`E` as :func:`patterned_fraction`, against an absolute level:
    :math:`\sqrt{E} > 0.1`, outside the linear regime of the flat state. Unlike the
    relative rule it does not depend on the strongest spot, so a pattern that fills the
    container around one brighter structure still counts in full; the tails of an oscillon
    (first lobe 0.064 at Fig. 2) stay below it.
    """
    return _active_from(sampler, _local_mean_square(sampler, psi, width))


def _active_from(sampler: GridSampler, E: np.ndarray) -> float:
    return min(1.0, float(sampler.mass @ (E > FLAT_MAX**2) / sampler.mass.sum()))


def stripe_coherence(sampler: GridSampler, f: np.ndarray, width: float) -> float | None:
    r"""How stripe-like a pattern is, whatever its orientation: 1 for rolls, 0 for squares.

    The gradient structure tensor :math:`J = G_\sigma * (\nabla f\, \nabla f^T)` of
    :math:`f = \mathrm{Re}\,\psi` on the grid (``width`` = :math:`\sigma`; centred
    differences, only between cells inside the container), and its coherence weighted by
    the local energy :math:`\mathrm{tr}\,J`:

    .. math:: C = \sum \sqrt{(J_{11} - J_{22})^2 + 4 J_{12}^2} \Big/ \sum (J_{11} + J_{22}).

    For rolls :math:`\nabla f` keeps one direction, so :math:`C = 1`; for squares
    :math:`\cos kx + \cos ky` and for hexagons the local averages of
    :math:`\sin^2 kx - \sin^2 ky` and :math:`\sin kx \sin ky` vanish, so :math:`C = 0`.
    With :math:`\sigma = \lambda/2` their ripples are damped by :math:`e^{-\pi^2}`.
    Curved rolls stay near 1 (the direction turns slowly on the scale :math:`\sigma`),
    which the sector classes of :func:`classify` cannot see. None for a zero field.
    """
    g = sampler.sample(f)
    inside = sampler.inside
    gy, gx = np.gradient(g, sampler.dx)
    # a difference that reaches outside the container is the wall's jump, not the pattern
    ok = inside.copy()
    ok[1:-1, 1:-1] &= (inside[:-2, 1:-1] & inside[2:, 1:-1] & inside[1:-1, :-2]
                       & inside[1:-1, 2:])
    ok[[0, -1], :] = False
    ok[:, [0, -1]] = False
    gx, gy = gx * ok, gy * ok
    s = width / sampler.dx
    j11, j22, j12 = (ndimage.gaussian_filter(a, s, mode="constant")
                     for a in (gx * gx, gy * gy, gx * gy))
    trace = (j11 + j22)[ok].sum()
    if trace <= 0:
        return None
    return float(np.sqrt((j11 - j22) ** 2 + 4 * j12**2)[ok].sum() / trace)


def patterned_fraction(sampler: GridSampler, psi: np.ndarray, width: float) -> float:
    r"""Area fraction where the local mean of :math:`|\psi|^2` exceeds half its maximum.

    The local mean is the normalised Gaussian convolution
    :math:`E = G_\sigma * (\chi|\psi|^2) / G_\sigma * \chi` on the grid (:math:`\chi` the
    container's indicator, so the wall does not pull it down), :math:`\sigma` = ``width``,
    interpolated back to the nodes; the area is integrated with the lumped mass,
    :math:`\sum_i m_i [E_i > \tfrac12 \max E] / \sum_i m_i`.
    """
    return _patterned_from(sampler, _local_mean_square(sampler, psi, width))


def _patterned_from(sampler: GridSampler, E: np.ndarray) -> float:
    if E.max() <= 0:
        return 0.0
    return min(1.0, float(sampler.mass @ (E > 0.5 * E.max()) / sampler.mass.sum()))


# ----------------------------------------------------------------------------- classes


def classify(frame: dict) -> str:
    r"""The pattern class of an :func:`analyze_frame` result: the first rule that holds.

    Only the measures in ``frame`` are used (its ``classification`` is ignored), so a
    written ``analysis.json`` can be classified again. With :math:`A` the active fraction,
    :math:`P` the patterned fraction, :math:`w` the wavelengths :math:`k^* L_{min}/2\pi`
    across the container, :math:`C` the stripe coherence, :math:`p` the peak fraction and
    :math:`\kappa_n` the sector contrasts (thresholds and their reasons in
    ``docs/analysis.md``):

    1. ``flat``: :math:`\max|\psi| < 0.1` (:data:`FLAT_MAX`).
    2. ``uniform``: :math:`\max_i|\psi_i - \langle\psi\rangle| < 0.1`, a homogeneous
       oscillation (the :math:`k_c = 0` branch).
    3. ``chain`` or ``localized`` (oscillons on flat) when the state does not fill the
       container, :math:`\max(A, P) < 0.9` (:data:`FILLED`), or when it is 1 to 5
       oscillons (:data:`CLUSTER_MAX`) in a container too small for a cellular pattern,
       :math:`w < 2`, whose tails fill it; ``chain`` when at least 5 oscillons
       (:data:`CHAIN_MIN`) and at least half of them (:data:`CHAIN_SHARE`) have exactly
       two neighbours.
    4. ``disordered`` when the spectrum cannot show a cellular pattern: the ring holds less
       than 25 % of all spectral power (broad band) or :math:`w < 2`
       (:data:`MIN_WAVELENGTHS`).
    5. ``rolls``: :math:`C \ge 0.4` and :math:`p \ge 0.3` (:data:`ROLL_COHERENCE`,
       :data:`ROLL_PEAK`): stripes, straight or curved (a labyrinth), whatever their
       orientations.
    6. ``squares``: two dominant directions at :math:`90 \pm 15` degrees and
       :math:`\kappa_2 \ge 0.8` (:data:`SQUARE_CONTRAST`).
    7. ``hexagons``: three dominant directions, each pair at :math:`60 \pm 15` degrees, and
       :math:`\kappa_3 \ge 0.85` (:data:`HEXAGON_CONTRAST`).
    8. ``disordered``: a cellular pattern that fills the container with none of these
       orders.

    Parameters
    ----------
    frame
        The dict of :func:`analyze_frame` (or a written ``analysis.json``).

    Returns
    -------
    str
        One of :data:`CLASSES`.
    """
    if frame["max_abs_psi"] < FLAT_MAX:
        return "flat"
    if frame["psi_variation"] < FLAT_MAX:
        return "uniform"
    osc, dirs = frame["oscillons"], frame["directions"]
    small = dirs["wavelengths"] < MIN_WAVELENGTHS
    if (max(frame["active_fraction"], frame["patterned_fraction"]) < FILLED
            or (small and 0 < osc["count"] <= CLUSTER_MAX)):
        return "chain" if _is_chain(osc["items"]) else "localized"
    if dirs["ring_share"] < RING_SHARE or small:
        return "disordered"
    if frame["stripe_coherence"] >= ROLL_COHERENCE and frame["peak_fraction"] >= ROLL_PEAK:
        return "rolls"
    a, n_dominant = dirs["angles_deg"], dirs["n_dominant"]
    kappa = [c or 0.0 for c in dirs["contrast"]]
    if (n_dominant >= 2 and kappa[1] >= SQUARE_CONTRAST
            and _angle_between(a[0], a[1]) >= 90.0 - ANGLE_TOL_DEG):
        return "squares"
    if n_dominant == 3 and kappa[2] >= HEXAGON_CONTRAST and all(
            abs(_angle_between(a[i], a[j]) - 60.0) <= ANGLE_TOL_DEG
            for i, j in ((0, 1), (0, 2), (1, 2))):
        return "hexagons"
    return "disordered"


def _is_chain(items: list[dict]) -> bool:
    """At least CHAIN_MIN oscillons, CHAIN_SHARE of them with exactly two neighbours."""
    return (len(items) >= CHAIN_MIN
            and sum(o["coordination"] == 2 for o in items) >= CHAIN_SHARE * len(items))


# ----------------------------------------------------------------------------- a frame


def _reference_wavelength(params: ModelParams, extent: tuple[float, float]) -> float:
    k_c = threshold(params).k_c
    return 2 * np.pi / k_c if k_c > 0 else max(extent)


def analyze_frame(points: np.ndarray, triangles: np.ndarray, psi: np.ndarray,
                  rho: np.ndarray, container: ContainerSpec, params: ModelParams, *,
                  sampler: GridSampler | None = None) -> dict:
    r"""Oscillons, structure factor, directions, patterned area and class of one state.

    Parameters
    ----------
    points, triangles
        The P1 mesh, (N, 2) and (E, 3).
    psi
        (N,) complex nodal :math:`\psi`.
    rho
        (N,) nodal density.
    container
        The container (named in the result).
    params
        Model parameters: :math:`k_c` sets the separation and envelope scales,
        :math:`\phi_u` the polarity.
    sampler
        The mesh's :class:`GridSampler`, to reuse over many frames (built if None).

    Returns
    -------
    dict
        JSON-ready (None for undefined values); keys in ``docs/analysis.md``.
    """
    s = sampler if sampler is not None else GridSampler.from_mesh(points, triangles)
    psi = np.asarray(psi, dtype=complex)
    k_c = threshold(params).k_c
    phase = unstable_phase(k_c, params)
    lam = _reference_wavelength(params, s.extent)
    a = np.abs(psi)
    psi_max = float(a.max())
    mean = (s.mass @ psi) / s.mass.sum()
    variation = float(np.abs(psi - mean).max())
    level = max(OSCILLON_FLOOR, OSCILLON_RELATIVE * psi_max)
    separation = SEPARATION * lam / 2
    found = find_oscillons(s.points, s.edges, psi, level, separation, phase)
    spec = structure_factor(s, psi.real)
    dirs = dominant_directions(spec, s.extent)
    # one local mean of |psi|^2 serves both area fractions
    E = _local_mean_square(s, psi, ENVELOPE_WIDTH * lam)
    patterned = _patterned_from(s, E)
    peak = min(1.0, float(s.mass @ (a > 0.5 * psi_max) / s.mass.sum())) if psi_max > 0 else 0.0
    nn = [o.nn_distance for o in found if o.nn_distance is not None]
    edge = float(np.median(np.linalg.norm(s.points[s.edges[:, 1]] - s.points[s.edges[:, 0]],
                                          axis=1)))
    fit_radius = max(FIT_RADIUS * lam, FIT_EDGES * edge)
    tree = cKDTree(s.points) if found else None
    items = []
    for o, i in zip(found, _nodes_of(tree, found), strict=True):
        xf, yf = refine_peak(s.points, a, i, fit_radius, tree=tree)
        items.append({**o.__dict__, "x_fit": xf, "y_fit": yf})
    # two points always lie on a line: the ratio of axes needs three
    axes = (principal_axes(np.array([[o["x_fit"], o["y_fit"]] for o in items]))
            if len(items) >= 3 else None)
    env_axes = principal_axes(s.points, s.mass * a**2)
    active = _active_from(s, E)
    coherence = stripe_coherence(s, psi.real, COHERENCE_WIDTH * lam)
    result = {
        "container": container.describe(),
        "n_nodes": int(len(s.points)),
        "max_abs_psi": psi_max,
        "psi_variation": variation,
        "mass": float(s.mass @ rho),
        "patterned_fraction": patterned,
        "active_fraction": active,
        "peak_fraction": peak,
        "stripe_coherence": coherence,
        "k_c": k_c,
        "unstable_phase": phase,
        "oscillons": {
            "threshold": level,
            "separation": separation,
            "count": len(found),
            "n_positive": sum(o.polarity > 0 for o in found),
            "n_negative": sum(o.polarity < 0 for o in found),
            "mean_nn_distance": float(np.mean(nn)) if nn else None,
            "min_nn_distance": float(np.min(nn)) if nn else None,
            "max_coordination": max((o.coordination for o in found), default=0),
            "mean_coordination": (float(np.mean([o.coordination for o in found]))
                                  if len(found) > 1 else None),
            "items": items,
            "axes": list(axes) if axes is not None else None,
            "anisotropy": anisotropy(axes),
        },
        "envelope_axes": list(env_axes) if env_axes is not None else None,
        "envelope_anisotropy": anisotropy(env_axes),
        "spectrum": {
            "k_star": spec.k_star,
            "k_ratio": spec.k_star / k_c if spec.k_star is not None and k_c > 0 else None,
            "k_resolution": spec.k_resolution,
            "k": spec.k.tolist(),
            "S": spec.S.tolist(),
        },
        "directions": {
            "half_width_deg": dirs.half_width,
            "wavelengths": dirs.wavelengths,
            "ring_share": dirs.ring_share,
            "angles_deg": list(dirs.angles),
            "shares": list(dirs.shares),
            "n_dominant": dirs.n_dominant,
            "contrast": [dirs.contrast(n) for n in (1, 2, 3)],
            "histogram": list(dirs.histogram),
        },
    }
    return {"classification": classify(result), **result}


def _row(result: dict) -> dict:
    """The scalars of an :func:`analyze_frame` result that go into a CSV row."""
    osc, spec, dirs = result["oscillons"], result["spectrum"], result["directions"]
    return {
        "classification": result["classification"],
        "max_abs_psi": result["max_abs_psi"],
        "psi_variation": result["psi_variation"],
        "n_oscillons": osc["count"],
        "n_positive": osc["n_positive"],
        "n_negative": osc["n_negative"],
        "mean_nn_distance": osc["mean_nn_distance"],
        "max_coordination": osc["max_coordination"],
        "mean_coordination": osc["mean_coordination"],
        "k_star": spec["k_star"],
        "k_ratio": spec["k_ratio"],
        "ring_share": dirs["ring_share"],
        "n_directions": dirs["n_dominant"],
        "top_share": dirs["shares"][0] if dirs["shares"] else None,
        "anisotropy": osc["anisotropy"],
        "envelope_anisotropy": result["envelope_anisotropy"],
        "patterned_fraction": result["patterned_fraction"],
        "active_fraction": result["active_fraction"],
        "stripe_coherence": result["stripe_coherence"],
        "peak_fraction": result["peak_fraction"],
        "mass": result["mass"],
    }


# ----------------------------------------------------------------------------- a run


def analysed_frames(folder: str | Path | RunFolder, frames: str | int | Sequence[int] = "all"
                    ) -> Iterator[tuple[float, dict, np.ndarray, np.ndarray, GridSampler]]:
    """The selected frames of a run folder with their :func:`analyze_frame` results.

    Parameters
    ----------
    folder
        A run folder, or one opened with :func:`fem_granular.runfolder.open_run`.
    frames
        ``"all"`` (in time order), ``"last"``, ``"first"``, a frame number or a list of them
        (:func:`fem_granular.runfolder.select_frames`).

    Yields
    ------
    (t, result, psi, rho, sampler)
        The frame's time, its analysis, its nodal fields, and the grid sampler (built once
        for the run; ``sampler.mass`` is the lumped mass).
    """
    run = folder if isinstance(folder, RunFolder) else open_run(folder)
    case = run.case()
    sampler = None
    for k in select_frames(len(run), frames):
        fr = run.frame(k)
        if sampler is None:
            sampler = GridSampler.from_mesh(fr.points, fr.triangles)
        elif len(fr.points) != len(sampler.points):
            raise RunFolderError(f"{run.files[k]}: has {len(fr.points)} nodes, the first "
                                 f"frame analysed has {len(sampler.points)}; inconsistent run.")
        yield fr.t, analyze_frame(fr.points, fr.triangles, fr.psi, fr.rho, case.container,
                                  case.model, sampler=sampler), fr.psi, fr.rho, sampler


def analyze_run(folder: str | Path, frames: str | int | Sequence[int] = "all"
                ) -> tuple[dict, list[dict]]:
    """Analyse the frames of a run folder.

    Parameters
    ----------
    folder
        A run folder (``run.pvd``, ``frames/``, ``case.toml``, ``diagnostics.csv``).
    frames
        ``"all"``, ``"last"``, ``"first"``, a frame number or a list of them
        (:func:`fem_granular.render.select_frames`).

    Returns
    -------
    (summary, rows)
        ``summary``: the :func:`analyze_frame` result of the last selected frame, with
        ``folder``, ``frame``, ``t``, ``frames_analysed``, ``gamma_c``,
        ``epsilon``, ``mass_drift`` (that frame's, from ``diagnostics.csv``) and
        ``max_abs_mass_drift`` (over the whole run). ``rows``: one dict per selected frame
        with the keys :data:`ROW_KEYS`.

    Raises
    ------
    fem_granular.errors.InputError
        Not a run folder, a bad frame selection, or an unreadable frame or case.
    """
    folder = Path(folder)
    run = open_run(folder)
    case = run.case()
    ks = select_frames(len(run), frames)
    diag = run.diagnostics()
    times = diag.get("t", np.array([]))
    drift = diag.get("mass_drift", np.array([]))
    rows, result = [], {}
    for k, (t, result, _, _, _) in zip(ks, analysed_frames(run, ks), strict=True):
        match = np.flatnonzero(np.abs(times - t) <= 1e-9 * max(1.0, abs(t)))
        rows.append({"frame": k, "t": t, **_row(result),
                     "mass_drift": float(drift[match[0]]) if match.size else None})
    summary = {"folder": str(folder), "frame": ks[-1], "t": rows[-1]["t"],
               "frames_analysed": len(ks), "gamma_c": threshold(case.model).gamma_c,
               "epsilon": supercriticality(case.model), **result,
               "mass_drift": rows[-1]["mass_drift"],
               "max_abs_mass_drift": float(np.abs(drift).max()) if drift.size else None}
    return summary, rows


def analysis_destinations(folder: str | Path,
                          out: str | Path | None = None) -> tuple[Destination, Destination]:
    """Where :func:`write_analysis` writes, checked (before the analysis, by the CLI): the
    JSON file (``RUN/analysis.json`` by default, or ``out``, which must end in ``.json``)
    and the CSV beside it. Their folder must exist and be writable; earlier files of
    these names are replaced, links and folders there refused.

    Raises
    ------
    AnalysisError, OutputError
        A name that does not end in .json, or an unusable destination.
    """
    path = Path(out) if out is not None else Path(folder) / "analysis.json"
    if path.suffix.lower() != ".json":
        raise AnalysisError(f"{path}: the output must be a .json file (the CSV goes beside "
                            "it with the suffix .csv).")
    what = "-o" if out is not None else "analysis file"
    return (destination(what, path, replace=True),
            destination(what, path.with_suffix(".csv"), replace=True))


def write_analysis(folder: str | Path, summary: dict, rows: list[dict],
                   out: str | Path | None = None) -> tuple[Path, Path]:
    """Write ``analysis.json`` (the summary) and ``analysis.csv`` (the rows), atomically.

    Parameters
    ----------
    folder
        The run folder: the default place of both files.
    summary, rows
        As :func:`analyze_run` returns them.
    out
        A ``.json`` path instead; the CSV goes beside it with the suffix ``.csv``
        (:func:`analysis_destinations`).

    Returns
    -------
    (json_path, csv_path)
    """
    json_dest, csv_dest = analysis_destinations(folder, out)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=ROW_KEYS, lineterminator="\n")
    writer.writeheader()
    writer.writerows({k: "" if r[k] is None else r[k] for k in ROW_KEYS} for r in rows)
    return (json_dest.write(json.dumps(summary, indent=1) + "\n"),
            csv_dest.write(buf.getvalue()))
