r"""The finite-element peak of :math:`|\psi_h|` at element orders 2-4.

A frame of order p holds the dofs and each element drawn as :math:`p^2` triangles of its
Lagrange lattice (:func:`fem_granular.lagrange.sub_triangles`), so the largest nodal value
is only a lower bound of the field's peak: on the Fig. 2 oscillon the peak of the element
polynomial lies 2e-4 to 1.3e-3 above it. :func:`lattice_elements` recovers each element's
dofs from those triangles, and :func:`fe_peak` maximises :math:`|\psi_h|^2` on each
element's polynomial in reference coordinates (the map to the physical, possibly curved,
element is a bijection, so the peak's value does not need it):

1. every element is sampled on the lattice of order :data:`SAMPLING` p (which holds its
   dofs, so the result is never below the nodal maximum);
2. from the best sample of each of the :data:`CANDIDATES` best elements, projected Newton
   steps on the polynomial (degree 2p), each kept only if it climbs, converge to the
   element's maximum (quadratically inside it; a maximum on an edge is the neighbour's
   too, or the wall's, where the projected steps still climb).

At order 1 the field is linear on each triangle and its peak is nodal, exactly.
"""

from __future__ import annotations

from functools import cache
from math import perm

import numpy as np

#: Elements are sampled on the lattice of this many times the element order.
SAMPLING = 3
#: Newton steps are started in this many elements, those of the largest samples.
CANDIDATES = 8
#: At most this many Newton steps, each halved at most this many times until it climbs.
NEWTON_STEPS = 12
HALVINGS = 12


@cache
def _lattice(p: int) -> tuple[tuple[int, int], ...]:
    """The lattice points (i, j), i + j <= p, in the order of :func:`lattice_elements`'
    columns."""
    return tuple((i, j) for i in range(p + 1) for j in range(p + 1 - i))


@cache
def _sub(p: int) -> tuple[tuple[tuple[int, int], ...], ...]:
    """The sub-triangles of the reference lattice as corner lattice points, in the order
    and corner order :func:`fem_granular.lagrange.sub_triangles` writes them before it
    turns the clockwise ones (which swaps the last two corners)."""
    out = []
    for i in range(p):
        for j in range(p - i):
            out.append(((i, j), (i + 1, j), (i, j + 1)))
            if i + j < p - 1:
                out.append(((i + 1, j), (i + 1, j + 1), (i, j + 1)))
    return tuple(out)


def lattice_elements(triangles: np.ndarray, order: int) -> np.ndarray:
    r"""Each element's dofs, recovered from its :math:`p^2` lattice triangles.

    Parameters
    ----------
    triangles
        (E p^2, 3) the output triangulation of an order-p space, each element's triangles
        consecutive (as :func:`fem_granular.lagrange.sub_triangles` makes them).
    order
        The element order p, 2 to 4.

    Returns
    -------
    ndarray, shape (E, (p + 1)(p + 2)/2)
        Column k holds the dof at the reference point ``_lattice(p)[k] / p``. An element
        whose physical orientation is reversed comes out mirrored (i and j swapped), which
        is the same polynomial on the same reference triangle.

    Raises
    ------
    ValueError
        If the triangles are not such a lattice.
    """
    p, tri = order, np.asarray(triangles, dtype=np.int64)
    sub, lat = _sub(p), _lattice(p)
    if len(tri) % (p * p):
        raise ValueError(f"{len(tri)} triangles are not the lattices of elements of order {p}")
    rows = tri.reshape(-1, p * p, 3)
    col = {ij: k for k, ij in enumerate(lat)}
    dofs = np.full((len(rows), len(lat)), -1, dtype=np.int64)
    # the first corner of every sub-triangle is never swapped
    for s, corners in enumerate(sub):
        dofs[:, col[corners[0]]] = rows[:, s, 0]
    # the rest of the far edge i + j = p from the last triangle of each row i, the swap
    # read off the first one: its second corner is (1, 0) unless the element was turned
    swap = rows[:, 0, 1] != dofs[:, col[(1, 0)]]
    for s, (a, b, c) in enumerate(sub):
        if sum(a) == p - 1 and b == (a[0] + 1, a[1]):     # the row's last, upright one
            dofs[:, col[b]] = np.where(swap, rows[:, s, 2], rows[:, s, 1])
            dofs[:, col[c]] = np.where(swap, rows[:, s, 1], rows[:, s, 2])
    expect = dofs[:, [col[ij] for corners in sub for ij in corners]].reshape(rows.shape)
    if not np.array_equal(np.sort(expect, axis=2), np.sort(rows, axis=2)):
        raise ValueError(f"the triangles are not the lattices of elements of order {p}")
    return dofs


@cache
def _monomials(p: int) -> tuple[tuple[int, int], ...]:
    return tuple((a, b) for a in range(p + 1) for b in range(p + 1 - a))


@cache
def _to_monomials(p: int) -> np.ndarray:
    r"""The matrix taking the lattice values of a polynomial of degree p to its
    coefficients of :math:`\xi^a\eta^b` (:func:`_monomials`)."""
    xy = np.array(_lattice(p), dtype=float) / p
    return np.linalg.inv(_values(p, xy))


def _values(p: int, xy: np.ndarray) -> np.ndarray:
    """(n, n_mon) the monomials at the points xy (n, 2)."""
    return np.column_stack([xy[:, 0] ** a * xy[:, 1] ** b for a, b in _monomials(p)])


def _derivatives(p: int, x: float, y: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The monomials' value, gradient (2, n_mon) and Hessian (2, 2, n_mon) at (x, y)."""
    def d(k: int, m: int) -> np.ndarray:
        # the k-th derivative in x and the m-th in y of every monomial
        return np.array([perm(a, k) * perm(b, m) * x ** max(a - k, 0) * y ** max(b - m, 0)
                         for a, b in _monomials(p)])

    hxy = d(1, 1)
    return d(0, 0), np.array([d(1, 0), d(0, 1)]), np.array([[d(2, 0), hxy], [hxy, d(0, 2)]])


def _project(x: float, y: float) -> tuple[float, float]:
    """The point of the reference triangle nearest to (x, y)."""
    if x >= 0.0 and y >= 0.0 and x + y <= 1.0:
        return x, y
    t = min(max(0.5 * (x - y + 1.0), 0.0), 1.0)
    sides = ((min(max(x, 0.0), 1.0), 0.0), (0.0, min(max(y, 0.0), 1.0)), (t, 1.0 - t))
    return min(sides, key=lambda q: (q[0] - x) ** 2 + (q[1] - y) ** 2)


def _climb(p: int, c: np.ndarray, x: float, y: float) -> float:
    r"""The maximum of :math:`|P|^2`, P the complex polynomial of coefficients c, reached by
    projected Newton steps from (x, y)."""
    f, _, _ = _derivatives(p, x, y)
    best = abs(f @ c) ** 2
    for _ in range(NEWTON_STEPS):
        f, g, H = _derivatives(p, x, y)
        u, gu, Hu = f @ c, g @ c, H @ c
        grad = 2 * (u.conjugate() * gu).real
        hess = 2 * ((np.outer(gu, gu.conjugate())).real + (u.conjugate() * Hu).real)
        if np.all(np.linalg.eigvalsh(hess) < 0):
            step = -np.linalg.solve(hess, grad)
        else:   # not concave here: climb along the gradient, a step of the element's size
            step = grad / max(np.linalg.norm(grad), 1e-300)
        for _ in range(HALVINGS):
            nx, ny = _project(x + step[0], y + step[1])
            value = abs(_values(p, np.array([[nx, ny]]))[0] @ c) ** 2
            if value > best:
                break
            step = step / 2
        else:
            break
        x, y, best = nx, ny, value
    return best


def fe_peak(psi: np.ndarray, elements: np.ndarray, order: int) -> float:
    r"""The largest :math:`|\psi_h|` of the finite-element field (module docstring).

    Parameters
    ----------
    psi
        (N,) complex dof values.
    elements
        (E, n_local) as :func:`lattice_elements` returns them.
    order
        The element order p, 2 to 4.

    Returns
    -------
    float
        At least the largest nodal :math:`|\psi|`.
    """
    p = order
    coef = np.asarray(psi, dtype=complex)[elements] @ _to_monomials(p).T
    samples = np.array(_lattice(SAMPLING * p), dtype=float) / (SAMPLING * p)
    q = np.abs(coef @ _values(p, samples).T) ** 2            # (E, S)
    best = q.argmax(axis=1)
    top = q[np.arange(len(q)), best]
    peak = float(top.max(initial=0.0))
    for e in np.argsort(-top)[:CANDIDATES]:
        x, y = samples[best[e]]
        peak = max(peak, _climb(p, coef[e], float(x), float(y)))
    return float(np.sqrt(peak))
