"""Polygons: the vertices as given, and the check that they bound a simple polygon."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..validation import Table, real, show
from .base import Shape

__all__ = ["MAX_POLYGON_VERTICES", "Polygon", "first_meeting_edges", "orient",
           "segments_meet", "shoelace"]

#: Most vertices of a polygon container (an outline needs no more than the mesh has wall
#: edges, about perimeter / h; the test outlines have up to 400). This bounds the
#: simplicity check: 0.08 s for a 5,000-vertex outline, 4 s for a 5,000-vertex star whose
#: spikes all overlap, the worst kind (measured at load 11 on 2 cores; the O(n^2) check
#: it replaces took 12 s and 54 s for 5,000 and 10,000 outline vertices).
MAX_POLYGON_VERTICES = 5_000
#: Edge pairs tested at once by the simplicity check (bounds its memory to ~100 MB).
PAIR_BATCH = 1_000_000

_FIELD = "[container] vertices"
_EXAMPLE = "[[0, 0], [4, 0], [0, 3]]"


class Polygon(Shape, name="polygon"):
    """Polygon with ``vertices`` in order along the boundary, either orientation; at least
    three, no self-intersection. A last vertex repeating the first is dropped."""

    vertices: tuple[tuple[float, float], ...]

    @classmethod
    def read(cls, t: Table, base_dir: Path | None = None) -> Polygon:
        return cls(vertices=_vertices(t, t.data["vertices"]))

    def table(self) -> dict[str, Any]:
        return {"vertices": [list(v) for v in self.vertices]}

    def scaled(self, factor: float) -> Polygon:
        return Polygon(tuple((x * factor, y * factor) for x, y in self.vertices))

    def describe(self) -> str:
        return f"polygon with {len(self.vertices)} vertices"

    def area(self) -> float:
        return abs(shoelace(np.asarray(self.vertices)))

    def perimeter(self) -> float:
        v = np.asarray(self.vertices)
        return float(np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1).sum())

    def half_width(self) -> tuple[float, str]:
        # 2 A / P is the inradius of regular polygons and a fair width for the others
        return 2.0 * self.area() / self.perimeter(), "2 x area / perimeter"

    def extent(self) -> float:
        return float(np.ptp(np.asarray(self.vertices), axis=0).max())

    def add_geometry(self, geom) -> None:
        geom.add_polygon([list(v) for v in self.vertices])


def _vertices(t: Table, value: Any) -> tuple[tuple[float, float], ...]:
    """Validate polygon vertices and return them as a tuple of float pairs."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, str) or not isinstance(value, list | tuple):
        t.fail(f"{_FIELD} must be a list of [x, y] pairs like {_EXAMPLE}, got {show(value)}.")
    if len(value) > MAX_POLYGON_VERTICES + 1:  # (+1: a closing vertex repeating the first)
        t.fail(
            f"{_FIELD} lists {len(value)} vertices, more than the {MAX_POLYGON_VERTICES} "
            "accepted; an outline needs no more vertices than the mesh has wall edges "
            "(about perimeter / h). Resample the outline more coarsely."
        )
    out = []
    for k, pair in enumerate(value):
        if isinstance(pair, str) or not isinstance(pair, list | tuple) or len(pair) != 2:
            t.fail(
                f"{_FIELD}: entry #{k + 1} must be an [x, y] pair of numbers, got {show(pair)} "
                f"(expected a list like {_EXAMPLE})."
            )
        out.append(tuple(real(f"{_FIELD} #{k + 1}", c, prefix=t.prefix, error=t.error)
                         for c in pair))
    # A closing vertex equal to the first is a common way to write a closed outline.
    if len(out) > 1 and out[0] == out[-1]:
        out.pop()
    if len(out) < 3:
        t.fail(f"{_FIELD} must list at least 3 distinct vertices, got {len(out)}.")
    _check_simple(t, np.asarray(out, dtype=float))
    return tuple(out)


def shoelace(v: np.ndarray) -> float:
    """Signed area of the closed polygon with vertices ``v`` (positive if counterclockwise)."""
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Twice the signed area of triangles (a, b, c); arrays broadcast over the first axis."""
    return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
        c[..., 0] - a[..., 0]
    )


def _in_box(s0: np.ndarray, s1: np.ndarray, p: np.ndarray, slack: float) -> np.ndarray:
    """Whether p lies in the bounding box of segment s0-s1 (for p collinear with it)."""
    lo, hi = np.minimum(s0, s1) - slack, np.maximum(s0, s1) + slack
    return np.all((p >= lo) & (p <= hi), axis=-1)


def _check_simple(t: Table, v: np.ndarray) -> None:
    """Fail unless ``v`` is a simple polygon with non-zero area."""
    n = len(v)
    scale = float(np.ptp(v, axis=0).max())
    eps = 1e-12 * scale**2  # orientation tests below this are "collinear"
    a, b = v, np.roll(v, -1, axis=0)
    lengths = np.linalg.norm(b - a, axis=1)
    if np.any(lengths <= 1e-12 * scale):
        k = int(np.argmax(lengths <= 1e-12 * scale))
        t.fail(
            f"{_FIELD}: vertices #{k + 1} and #{(k + 1) % n + 1} (counting from 1) coincide; "
            "a polygon needs distinct consecutive vertices."
        )
    # v[0] != v[1] here, so all vertices are collinear iff they lie on the line v[0]-v[1]
    if np.all(np.abs(orient(v[0], v[1], v)) <= eps):
        t.fail(
            f"{_FIELD} enclose zero area (all vertices on one line); a polygon needs at "
            "least three vertices that are not collinear."
        )
    # Adjacent edges can only meet elsewhere than their shared vertex by doubling back.
    nxt = np.roll(b, -1, axis=0)
    back = (np.abs(orient(a, b, nxt)) <= eps) & (np.sum((b - a) * (nxt - b), axis=1) < 0)
    if np.any(back):
        k = int(np.argmax(back))
        t.fail(
            f"{_FIELD} do not form a simple polygon: the boundary doubles back on itself at "
            f"vertex #{(k + 1) % n + 1} (counting from 1). List the vertices in order along "
            "the boundary, without crossings."
        )
    hit = first_meeting_edges(a, b, eps, 1e-12 * scale)
    if hit is not None:
        i, k = hit
        t.fail(
            f"{_FIELD} do not form a simple polygon: the edge from vertex #{i + 1} to "
            f"#{(i + 1) % n + 1} meets the edge from vertex #{k + 1} to #{(k + 1) % n + 1} "
            "(counting from 1). List the vertices in order along the boundary, without "
            "crossings or touching edges."
        )


def segments_meet(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray,
                  eps: float, slack: float) -> np.ndarray:
    """Whether segments p1-p2 and q1-q2 (arrays of them, shape (m, 2)) cross or touch.

    A proper crossing has the ends of each segment strictly on both sides of the other's
    line; touching (an end on the other segment) and collinear overlap are found by an
    end that is collinear (orientation within ``eps``) and inside the other's box
    (within ``slack``).
    """
    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    d1, d2, d3, d4 = (np.where(np.abs(d) <= eps, 0.0, d) for d in (d1, d2, d3, d4))
    hit = (d1 * d2 < 0) & (d3 * d4 < 0)
    hit |= (d1 == 0) & _in_box(q1, q2, p1, slack)
    hit |= (d2 == 0) & _in_box(q1, q2, p2, slack)
    hit |= (d3 == 0) & _in_box(p1, p2, q1, slack)
    hit |= (d4 == 0) & _in_box(p1, p2, q2, slack)
    return hit


def first_meeting_edges(a: np.ndarray, b: np.ndarray, eps: float,
                        slack: float) -> tuple[int, int] | None:
    """The first pair (i, k), i < k, of non-adjacent polygon edges a-b that meet, or None.

    A sweep over the edges sorted by their extent along one axis: only edges whose
    extents overlap (within ``slack``) can meet, and those pairs are found by a binary
    search in the sorted starts; they are tested in vectorised batches of
    :data:`PAIR_BATCH` pairs with :func:`segments_meet`. The work is O(n log n + m) for m
    overlapping pairs; the axis with fewer pairs is swept, which makes m about
    (crossings of a line with the boundary) x n for outlines, e.g. 2 n for a convex
    polygon. "First" is in the order of a double loop over i then k, so the message names
    the same pair as the O(n^2) check this replaces.
    """
    n = len(a)
    best = None
    lows, highs = np.minimum(a, b) - slack, np.maximum(a, b) + slack
    sweeps = []
    for axis in (0, 1):
        order = np.argsort(lows[:, axis], kind="stable")
        ends = np.searchsorted(lows[order, axis], highs[order, axis], side="right")
        counts = np.maximum(ends - np.arange(n) - 1, 0)
        sweeps.append((int(counts.sum()), axis, order, counts))
    _, axis, order, counts = min(sweeps, key=lambda sweep: sweep[0])
    # the swept extents overlap by construction; the other axis must overlap too
    other_low, other_high = lows[:, 1 - axis], highs[:, 1 - axis]
    starts = np.concatenate([[0], np.cumsum(counts)])
    position = 0
    while position < n:
        stop = int(np.searchsorted(starts, starts[position] + PAIR_BATCH, side="right"))
        stop = min(max(stop - 1, position + 1), n)
        rows = np.arange(position, stop)
        first = np.repeat(rows, counts[rows])
        offset = np.arange(first.size) - np.repeat(starts[rows] - starts[position], counts[rows])
        i, k = order[first], order[first + 1 + offset]
        keep = (other_low[i] <= other_high[k]) & (other_low[k] <= other_high[i])
        i, k = i[keep], k[keep]
        i, k = np.minimum(i, k), np.maximum(i, k)
        keep = (k - i > 1) & ~((i == 0) & (k == n - 1))  # adjacent edges share a vertex
        i, k = i[keep], k[keep]
        hit = segments_meet(a[i], b[i], a[k], b[k], eps, slack)
        if np.any(hit):
            key = int(np.min(i[hit] * n + k[hit]))
            best = key if best is None else min(best, key)
        position = stop
    return None if best is None else divmod(best, n)
