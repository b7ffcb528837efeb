"""Container geometries, their triangle meshes, and the checks that make a mesh usable.

A container is described by the ``[container]`` table of a case file and parsed into a
:class:`ContainerSpec`; the ``[mesh]`` table becomes :class:`MeshOptions`. Generated
containers are built with pygmsh (OpenCASCADE kernel) and meshed by gmsh into linear
triangles; meshes are cached on disk under a content hash, so a repeated run never calls
gmsh. :func:`load_mesh` reads any Gmsh ``.msh`` file and checks it before the solver sees
it: 2D, linear triangles only, no degenerate or inverted elements, one connected piece.

All generated containers are centred at the origin:

- disk, annulus and ellipse: centre (0, 0);
- rectangle: [-lx/2, lx/2] x [-ly/2, ly/2];
- stadium: the rectangle [-lx/2, lx/2] x [-radius, radius] with semicircular caps of
  ``radius`` on its left and right ends;
- polygon: the vertices as given.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gmsh
import meshio
import numpy as np
import pygmsh
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, reverse_cuthill_mckee
from scipy.spatial import cKDTree

from fem_granular import mesh_checks
from fem_granular.errors import CaseError, MeshError
from fem_granular.geo_safety import check_geo

__all__ = [
    "CACHE_ENV",
    "MAX_NODES",
    "MAX_POLYGON_VERTICES",
    "MAX_WALL_EDGES",
    "MESH_FORMAT_VERSION",
    "SHAPES",
    "ContainerSpec",
    "Mesh2D",
    "MeshOptions",
    "build_mesh",
    "check_triangulation",
    "check_resolution",
    "default_cache_dir",
    "estimated_nodes",
    "generate_mesh",
    "load_mesh",
    "parse_container",
    "parse_mesh_options",
    "refined",
]

SHAPES: dict[str, tuple[str, ...]] = {
    "disk": ("radius",),
    "rectangle": ("lx", "ly"),
    "ellipse": ("rx", "ry"),
    "annulus": ("r_inner", "r_outer"),
    "polygon": ("vertices",),
    "stadium": ("lx", "radius"),
    "file": ("path",),
}

#: Bump when the way meshes are generated changes, so that stale cache entries are ignored.
#: (2: meshes are checked after gmsh returns; older cache entries were not.)
MESH_FORMAT_VERSION = 2

#: Largest mesh (estimated node count) that :func:`check_resolution` lets through.
MAX_NODES = 5_000_000

#: Most edges on the wall of a .geo mesh (the containers of the studies have < 1e4): no
#: element is made smaller than the wall length over this, which bounds the 1D mesh made
#: to estimate the 2D one (5e5 edges: 1.5 s, 150 MB).
MAX_WALL_EDGES = MAX_NODES // 10

#: Environment variable that overrides the default mesh cache folder.
CACHE_ENV = "FEM_GRANULAR_MESH_CACHE"

_PARAMS = ("radius", "lx", "ly", "rx", "ry", "r_inner", "r_outer", "vertices", "path")
_MESH_SUFFIXES = (".msh", ".geo")
_PROJECT_MESHES = Path(__file__).resolve().parents[1] / "meshes"

# Nodes per unit area of a mesh of near-equilateral triangles with edge h: 2 / (sqrt(3) h^2).
_NODES_PER_H2 = 2.0 / math.sqrt(3.0)
# The refined size grows back to h with this slope (size per distance); gentle grading keeps
# the triangles well shaped in the transition zone.
_GRADING = 0.3

# gmsh keeps global state and is not thread-safe: one model at a time per process.
_GMSH_LOCK = threading.Lock()


# --------------------------------------------------------------------------------------
# Value checks shared by the dataclasses and the TOML parsers
# --------------------------------------------------------------------------------------


def _show(value: Any) -> str:
    """Render a value the way it would look in a TOML file."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float):
        return f"{value:g}"
    return repr(value)


def _number(field: str, value: Any, *, minimum: float | None = 0.0, strict: bool = True) -> float:
    """Return ``value`` as a float, or raise CaseError naming ``field``.

    ``minimum=None`` allows any finite number; otherwise the value must be ``> minimum``
    (``strict``) or ``>= minimum``.
    """
    # bool is an int subclass, but `radius = true` is a typo, not the number 1
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        kind = "a boolean" if isinstance(value, bool) else type(value).__name__
        raise CaseError(f"{field} must be a number, got {_show(value)} ({kind}).")
    try:
        x = float(value)
    except OverflowError as exc:  # TOML integers are unbounded
        raise CaseError(
            f"{field} must be a finite number, got an integer of {len(str(abs(value)))} digits, "
            "too large for a floating-point number."
        ) from exc
    if minimum is None:
        if not math.isfinite(x):
            raise CaseError(f"{field} must be a finite number, got {_show(x)}.")
        return x
    relation = ">" if strict else ">="
    ok = math.isfinite(x) and (x > minimum if strict else x >= minimum)
    if not ok:
        raise CaseError(f"{field} must be a finite number {relation} {minimum:g}, got {_show(x)}.")
    return x


def _fmt(x: float) -> str:
    return f"{x:g}"


def _sci(x: float) -> str:
    """Two significant digits, as 1.5e7 rather than 1.5e+07."""
    return f"{x:.2g}".replace("e+0", "e").replace("e+", "e")


def _table(field: str, value: Any, keys: tuple[str, ...], example: str) -> dict:
    """Check that ``value`` is a table with exactly ``keys``."""
    if not isinstance(value, dict):
        raise CaseError(f"{field} must be a table like {example}, got {_show(value)}.")
    unknown = sorted(set(value) - set(keys))
    if unknown:
        raise CaseError(
            f"{field} has unknown key(s) {', '.join(unknown)}; allowed keys are "
            f"{', '.join(keys)} (for example {field.split()[-1]} = {example})."
        )
    missing = [k for k in keys if k not in value]
    if missing:
        raise CaseError(
            f"{field} is missing {', '.join(missing)}; it needs all of {', '.join(keys)} "
            f"(for example {field.split()[-1]} = {example})."
        )
    return value


# --------------------------------------------------------------------------------------
# Polygon geometry
# --------------------------------------------------------------------------------------


def _shoelace(v: np.ndarray) -> float:
    """Signed area of the closed polygon with vertices ``v`` (positive if counterclockwise)."""
    x, y = v[:, 0], v[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def _orient(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Twice the signed area of triangles (a, b, c); arrays broadcast over the first axis."""
    return (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
        c[..., 0] - a[..., 0]
    )


#: Most vertices of a polygon container (an outline needs no more than the mesh has wall
#: edges, about perimeter / h; the test outlines have up to 400). This bounds the
#: simplicity check: 0.08 s for a 5,000-vertex outline, 4 s for a 5,000-vertex star whose
#: spikes all overlap, the worst kind (measured at load 11 on 2 cores; the O(n^2) check
#: it replaces took 12 s and 54 s for 5,000 and 10,000 outline vertices).
MAX_POLYGON_VERTICES = 5_000
# Edge pairs tested at once by the simplicity check (bounds its memory to ~100 MB).
_PAIR_BATCH = 1_000_000


def _in_box(s0: np.ndarray, s1: np.ndarray, p: np.ndarray, slack: float) -> np.ndarray:
    """Whether p lies in the bounding box of segment s0-s1 (for p collinear with it)."""
    lo, hi = np.minimum(s0, s1) - slack, np.maximum(s0, s1) + slack
    return np.all((p >= lo) & (p <= hi), axis=-1)


def _check_simple_polygon(v: np.ndarray) -> None:
    """Raise CaseError unless ``v`` is a simple polygon with non-zero area."""
    field = "[container] vertices"
    n = len(v)
    scale = float(np.ptp(v, axis=0).max())
    eps = 1e-12 * scale**2  # orientation tests below this are "collinear"
    a, b = v, np.roll(v, -1, axis=0)
    lengths = np.linalg.norm(b - a, axis=1)
    if np.any(lengths <= 1e-12 * scale):
        k = int(np.argmax(lengths <= 1e-12 * scale))
        raise CaseError(
            f"{field}: vertices #{k + 1} and #{(k + 1) % n + 1} (counting from 1) coincide; "
            "a polygon needs distinct consecutive vertices."
        )
    # v[0] != v[1] here, so all vertices are collinear iff they lie on the line v[0]-v[1]
    if np.all(np.abs(_orient(v[0], v[1], v)) <= eps):
        raise CaseError(
            f"{field} enclose zero area (all vertices on one line); a polygon needs at "
            "least three vertices that are not collinear."
        )
    # Adjacent edges can only meet elsewhere than their shared vertex by doubling back.
    nxt = np.roll(b, -1, axis=0)
    back = (np.abs(_orient(a, b, nxt)) <= eps) & (np.sum((b - a) * (nxt - b), axis=1) < 0)
    if np.any(back):
        k = int(np.argmax(back))
        raise CaseError(
            f"{field} do not form a simple polygon: the boundary doubles back on itself at "
            f"vertex #{(k + 1) % n + 1} (counting from 1). List the vertices in order along "
            "the boundary, without crossings."
        )
    hit = _first_meeting_edges(a, b, eps, 1e-12 * scale)
    if hit is not None:
        i, k = hit
        raise CaseError(
            f"{field} do not form a simple polygon: the edge from vertex #{i + 1} to "
            f"#{(i + 1) % n + 1} meets the edge from vertex #{k + 1} to #{(k + 1) % n + 1} "
            "(counting from 1). List the vertices in order along the boundary, without "
            "crossings or touching edges."
        )


def _segments_meet(p1: np.ndarray, p2: np.ndarray, q1: np.ndarray, q2: np.ndarray,
                   eps: float, slack: float) -> np.ndarray:
    """Whether segments p1-p2 and q1-q2 (arrays of them, shape (m, 2)) cross or touch.

    A proper crossing has the ends of each segment strictly on both sides of the other's
    line; touching (an end on the other segment) and collinear overlap are found by an
    end that is collinear (orientation within ``eps``) and inside the other's box
    (within ``slack``).
    """
    d1, d2 = _orient(q1, q2, p1), _orient(q1, q2, p2)
    d3, d4 = _orient(p1, p2, q1), _orient(p1, p2, q2)
    d1, d2, d3, d4 = (np.where(np.abs(d) <= eps, 0.0, d) for d in (d1, d2, d3, d4))
    hit = (d1 * d2 < 0) & (d3 * d4 < 0)
    hit |= (d1 == 0) & _in_box(q1, q2, p1, slack)
    hit |= (d2 == 0) & _in_box(q1, q2, p2, slack)
    hit |= (d3 == 0) & _in_box(p1, p2, q1, slack)
    hit |= (d4 == 0) & _in_box(p1, p2, q2, slack)
    return hit


def _first_meeting_edges(a: np.ndarray, b: np.ndarray, eps: float,
                         slack: float) -> tuple[int, int] | None:
    """The first pair (i, k), i < k, of non-adjacent polygon edges a-b that meet, or None.

    A sweep over the edges sorted by their extent along one axis: only edges whose
    extents overlap (within ``slack``) can meet, and those pairs are found by a binary
    search in the sorted starts; they are tested in vectorised batches with
    :func:`_segments_meet`. The work is O(n log n + m) for m overlapping pairs; the axis
    with fewer pairs is swept, which makes m about (crossings of a line with the
    boundary) x n for outlines, e.g. 2 n for a convex polygon. "First" is in the order of
    a double loop over i then k, so the message names the same pair as the
    O(n^2) check this replaces.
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
    # batches of about _PAIR_BATCH pairs keep the memory small for any polygon
    position = 0
    while position < n:
        stop = int(np.searchsorted(starts, starts[position] + _PAIR_BATCH, side="right"))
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
        hit = _segments_meet(a[i], b[i], a[k], b[k], eps, slack)
        if np.any(hit):
            key = int(np.min(i[hit] * n + k[hit]))
            best = key if best is None else min(best, key)
        position = stop
    return None if best is None else divmod(best, n)


# --------------------------------------------------------------------------------------
# Case-file data
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ContainerSpec:
    """The shape and size of the container, as given by the ``[container]`` table.

    Exactly the parameters named in ``SHAPES[shape]`` are set; all others are None.
    Construction validates the values and raises :class:`~fem_granular.errors.CaseError`
    for bad ones; numbers are stored as floats.

    Parameters
    ----------
    shape : str
        One of the keys of :data:`SHAPES`.
    radius : float, optional
        Disk radius; stadium end-cap radius (half the stadium height).
    lx, ly : float, optional
        Rectangle width and height; ``lx`` is also the length of the stadium's straight
        part (``>= 0``; 0 gives a disk).
    rx, ry : float, optional
        Ellipse semi-axes along x and y.
    r_inner, r_outer : float, optional
        Annulus radii, ``0 < r_inner < r_outer``.
    vertices : tuple of (float, float), optional
        Polygon vertices in order along the boundary, either orientation; at least three,
        no self-intersection. A last vertex repeating the first is dropped.
    path : str, optional
        A ``.msh`` or ``.geo`` file; :func:`parse_container` makes it absolute.
    """

    shape: str
    radius: float | None = None
    lx: float | None = None
    ly: float | None = None
    rx: float | None = None
    ry: float | None = None
    r_inner: float | None = None
    r_outer: float | None = None
    vertices: tuple[tuple[float, float], ...] | None = None
    path: str | None = None

    def __post_init__(self) -> None:
        _check_shape(self.shape)
        needed = SHAPES[self.shape]
        for name in _PARAMS:
            value = getattr(self, name)
            if name in needed and value is None:
                raise CaseError(
                    f"[container] {name} is missing; shape {self.shape!r} needs "
                    f"{', '.join(needed)}."
                )
            if name not in needed and value is not None:
                raise CaseError(
                    f"[container] {name} is not a parameter of shape {self.shape!r}, which "
                    f"takes exactly {', '.join(needed)}."
                )
        for name in needed:
            if name in ("vertices", "path"):
                continue
            stadium_length = self.shape == "stadium" and name == "lx"
            value = _number(f"[container] {name}", getattr(self, name), strict=not stadium_length)
            object.__setattr__(self, name, value)
        if self.shape == "annulus" and not self.r_inner < self.r_outer:
            raise CaseError(
                "[container] r_inner must be smaller than r_outer (0 < r_inner < r_outer), got "
                f"r_inner = {_fmt(self.r_inner)} and r_outer = {_fmt(self.r_outer)}."
            )
        if self.shape == "polygon":
            object.__setattr__(self, "vertices", _vertices(self.vertices))
        if self.shape == "file":
            _check_mesh_suffix(self.path)

    def area(self) -> float | None:
        """Analytic area of the container (None for shape ``"file"``)."""
        match self.shape:
            case "disk":
                return math.pi * self.radius**2
            case "rectangle":
                return self.lx * self.ly
            case "ellipse":
                return math.pi * self.rx * self.ry
            case "annulus":
                return math.pi * (self.r_outer**2 - self.r_inner**2)
            case "polygon":
                return abs(_shoelace(np.asarray(self.vertices)))
            case "stadium":
                return 2.0 * self.radius * self.lx + math.pi * self.radius**2
        return None

    def describe(self) -> str:
        """Short title such as ``"disk R=20"`` or ``"rectangle 40x30"``."""
        match self.shape:
            case "disk":
                return f"disk R={_fmt(self.radius)}"
            case "rectangle":
                return f"rectangle {_fmt(self.lx)}x{_fmt(self.ly)}"
            case "ellipse":
                return f"ellipse rx={_fmt(self.rx)} ry={_fmt(self.ry)}"
            case "annulus":
                return f"annulus R={_fmt(self.r_inner)}..{_fmt(self.r_outer)}"
            case "polygon":
                return f"polygon with {len(self.vertices)} vertices"
            case "stadium":
                return f"stadium L={_fmt(self.lx)} R={_fmt(self.radius)}"
        return f"file {Path(self.path).name}"

    def to_table(self) -> dict:
        """The ``[container]`` table that :func:`parse_container` turns back into ``self``."""
        table: dict[str, Any] = {"shape": self.shape}
        for name in SHAPES[self.shape]:
            value = getattr(self, name)
            table[name] = [list(v) for v in value] if name == "vertices" else value
        return table


def _shape_list() -> str:
    return ", ".join(f"{s} ({', '.join(p)})" for s, p in SHAPES.items())


def _check_shape(shape: Any) -> str:
    if not isinstance(shape, str) or shape not in SHAPES:
        raise CaseError(
            f"[container] shape = {_show(shape)} is not a known shape; allowed shapes are "
            f"{_shape_list()}."
        )
    return shape


def _vertices(value: Any) -> tuple[tuple[float, float], ...]:
    """Validate polygon vertices and return them as a tuple of float pairs."""
    field = "[container] vertices"
    example = "[[0, 0], [4, 0], [0, 3]]"
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, str) or not isinstance(value, list | tuple):
        raise CaseError(
            f"{field} must be a list of [x, y] pairs like {example}, got {_show(value)}."
        )
    if len(value) > MAX_POLYGON_VERTICES + 1:  # (+1: a closing vertex repeating the first)
        raise CaseError(
            f"{field} lists {len(value)} vertices, more than the {MAX_POLYGON_VERTICES} "
            "accepted; an outline needs no more vertices than the mesh has wall edges "
            "(about perimeter / h). Resample the outline more coarsely."
        )
    out = []
    for k, pair in enumerate(value):
        if isinstance(pair, str) or not isinstance(pair, list | tuple) or len(pair) != 2:
            raise CaseError(
                f"{field}: entry #{k + 1} must be an [x, y] pair of numbers, got {_show(pair)} "
                f"(expected a list like {example})."
            )
        out.append(tuple(_number(f"{field} #{k + 1}", c, minimum=None) for c in pair))
    # A closing vertex equal to the first is a common way to write a closed outline.
    if len(out) > 1 and out[0] == out[-1]:
        out.pop()
    if len(out) < 3:
        raise CaseError(f"{field} must list at least 3 distinct vertices, got {len(out)}.")
    _check_simple_polygon(np.asarray(out, dtype=float))
    return tuple(out)


@dataclass(frozen=True)
class MeshOptions:
    """Element sizes for meshing, as given by the ``[mesh]`` table.

    Parameters
    ----------
    h : float
        Target element edge length (> 0).
    refine_wall : (float, float), optional
        ``(h_wall, width)``: edge length ``h_wall <= h`` within ``width`` of the wall,
        growing smoothly back to ``h`` beyond.
    refine_point : (float, float, float, float), optional
        ``(x, y, h_point, radius)``: edge length ``h_point <= h`` within ``radius`` of the
        point (x, y), growing smoothly back to ``h`` beyond.
    """

    h: float
    refine_wall: tuple[float, float] | None = None
    refine_point: tuple[float, float, float, float] | None = None

    def __post_init__(self) -> None:
        h = _number("[mesh] h", self.h)
        object.__setattr__(self, "h", h)
        if self.refine_wall is not None:
            if len(self.refine_wall) != 2:
                raise CaseError(
                    "[mesh] refine_wall must be (h, width), like {h = 0.2, width = 2.0}; got "
                    f"{self.refine_wall!r}."
                )
            hw = self._refined_size("refine_wall", self.refine_wall[0])
            width = _number("[mesh] refine_wall.width", self.refine_wall[1])
            object.__setattr__(self, "refine_wall", (hw, width))
        if self.refine_point is not None:
            if len(self.refine_point) != 4:
                raise CaseError(
                    "[mesh] refine_point must be (x, y, h, radius), like {x = 0.0, y = 0.0, "
                    f"h = 0.2, radius = 3.0}}; got {self.refine_point!r}."
                )
            x, y, hp, radius = self.refine_point
            point = (
                _number("[mesh] refine_point.x", x, minimum=None),
                _number("[mesh] refine_point.y", y, minimum=None),
                self._refined_size("refine_point", hp),
                _number("[mesh] refine_point.radius", radius),
            )
            object.__setattr__(self, "refine_point", point)

    def _refined_size(self, table: str, value: Any) -> float:
        size = _number(f"[mesh] {table}.h", value)
        if size > self.h:
            raise CaseError(
                f"[mesh] {table}.h = {_fmt(size)} is larger than [mesh] h = {_fmt(self.h)}; a "
                f"refinement must use a size 0 < {table}.h <= h."
            )
        return size

    def to_table(self) -> dict:
        """The ``[mesh]`` table that :func:`parse_mesh_options` turns back into ``self``."""
        table: dict[str, Any] = {"h": self.h}
        if self.refine_wall is not None:
            table["refine_wall"] = dict(zip(("h", "width"), self.refine_wall, strict=True))
        if self.refine_point is not None:
            keys = ("x", "y", "h", "radius")
            table["refine_point"] = dict(zip(keys, self.refine_point, strict=True))
        return table


def parse_container(table: dict, base_dir: Path) -> ContainerSpec:
    """Parse the ``[container]`` table of a case file.

    Parameters
    ----------
    table : dict
        The table, e.g. ``{"shape": "disk", "radius": 20}``.
    base_dir : Path
        Folder of the case file. A relative ``path`` (shape ``"file"``) is looked up here,
        then in the project's ``meshes/`` folder, then in the current directory.

    Returns
    -------
    ContainerSpec
        The validated container; a file path is absolute.

    Raises
    ------
    CaseError
        For an unknown shape, unknown or missing keys, values of the wrong type or out of
        range, a polygon that is not simple, or a mesh file that cannot be found.
    """
    if not isinstance(table, dict):
        raise CaseError(f"[container] must be a table, got {_show(table)}.")
    if "shape" not in table:
        raise CaseError(f"[container] shape is missing; allowed shapes are {_shape_list()}.")
    shape = _check_shape(table["shape"])
    needed = SHAPES[shape]
    unknown = sorted(set(table) - {"shape", *needed})
    if unknown:
        raise CaseError(
            f"[container] key(s) {', '.join(unknown)} not allowed for shape {shape!r}, which "
            f"takes exactly {', '.join(needed)}. All shapes: {_shape_list()}."
        )
    missing = [k for k in needed if k not in table]
    if missing:
        raise CaseError(
            f"[container] {', '.join(missing)} missing; shape {shape!r} needs {', '.join(needed)}."
        )
    params = {k: table[k] for k in needed}
    if shape == "file":
        params["path"] = _resolve_mesh_file(params["path"], Path(base_dir))
    return ContainerSpec(shape=shape, **params)


def _check_mesh_suffix(value: Any) -> None:
    if not isinstance(value, str) or Path(value).suffix.lower() not in _MESH_SUFFIXES:
        raise CaseError(
            "[container] path must be a string naming a Gmsh mesh (.msh) or geometry (.geo) "
            f"file, got {_show(value)}."
        )


def _resolve_mesh_file(value: Any, base_dir: Path) -> str:
    """Find a mesh or geometry file named in a case file; return its absolute path."""
    _check_mesh_suffix(value)
    given = Path(value).expanduser()
    if given.is_absolute():
        candidates = [given]
    else:
        # dict: keep the search order, drop repeats (e.g. when the case folder is the cwd)
        folders = dict.fromkeys(d.resolve() for d in (base_dir, _PROJECT_MESHES, Path.cwd()))
        candidates = [d / given for d in folders]
    for candidate in candidates:
        if candidate.is_file():
            return str(candidate.resolve())
    places = ", ".join(str(c) for c in candidates)
    raise CaseError(f"[container] path = {_show(value)}: no such file; looked for {places}.")


def parse_mesh_options(table: dict) -> MeshOptions:
    """Parse the ``[mesh]`` table of a case file.

    Parameters
    ----------
    table : dict
        E.g. ``{"h": 0.5, "refine_wall": {"h": 0.2, "width": 2.0}}``.

    Returns
    -------
    MeshOptions

    Raises
    ------
    CaseError
        For unknown or missing keys and sizes that are not finite and positive, or refined
        sizes larger than ``h``.
    """
    if not isinstance(table, dict):
        raise CaseError(f"[mesh] must be a table like {{h = 0.5}}, got {_show(table)}.")
    allowed = ("h", "refine_wall", "refine_point")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise CaseError(
            f"[mesh] key(s) {', '.join(unknown)} not allowed; [mesh] takes h (required), "
            "refine_wall = {h = ..., width = ...} and refine_point = {x = ..., y = ..., "
            "h = ..., radius = ...}."
        )
    if "h" not in table:
        raise CaseError("[mesh] h is missing; give the target element size, e.g. h = 0.5.")
    wall = point = None
    if "refine_wall" in table:
        t = _table(
            "[mesh] refine_wall", table["refine_wall"], ("h", "width"), "{h = 0.2, width = 2.0}"
        )
        wall = (t["h"], t["width"])
    if "refine_point" in table:
        t = _table(
            "[mesh] refine_point",
            table["refine_point"],
            ("x", "y", "h", "radius"),
            "{x = 0.0, y = 0.0, h = 0.2, radius = 3.0}",
        )
        point = (t["x"], t["y"], t["h"], t["radius"])
    return MeshOptions(h=table["h"], refine_wall=wall, refine_point=point)


# --------------------------------------------------------------------------------------
# Resolution checks
# --------------------------------------------------------------------------------------


def _perimeter(spec: ContainerSpec) -> float:
    """Length of the container wall (all boundary curves)."""
    match spec.shape:
        case "disk":
            return 2.0 * math.pi * spec.radius
        case "rectangle":
            return 2.0 * (spec.lx + spec.ly)
        case "ellipse":
            # Ramanujan's second approximation: relative error below 4e-4 for any aspect ratio
            a, b = spec.rx, spec.ry
            q = ((a - b) / (a + b)) ** 2
            return math.pi * (a + b) * (1.0 + 3.0 * q / (10.0 + math.sqrt(4.0 - 3.0 * q)))
        case "annulus":
            return 2.0 * math.pi * (spec.r_inner + spec.r_outer)
        case "polygon":
            v = np.asarray(spec.vertices)
            return float(np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1).sum())
        case "stadium":
            return 2.0 * spec.lx + 2.0 * math.pi * spec.radius
    raise ValueError(f"no perimeter for shape {spec.shape!r}")


def _half_width(spec: ContainerSpec) -> tuple[float, str]:
    """Half the narrowest width of the container, and how it is defined."""
    match spec.shape:
        case "disk" | "stadium":
            return spec.radius, "radius"
        case "rectangle":
            return 0.5 * min(spec.lx, spec.ly), "half the shorter side"
        case "ellipse":
            return min(spec.rx, spec.ry), "shorter semi-axis"
        case "annulus":
            return 0.5 * (spec.r_outer - spec.r_inner), "half the ring width"
        case "polygon":
            # 2 A / P is the inradius of regular polygons and a fair width for the others
            return 2.0 * spec.area() / _perimeter(spec), "2 x area / perimeter"
    raise ValueError(f"no width for shape {spec.shape!r}")


def _transition(h: float, h_fine: float) -> float:
    """Distance over which a refined size ``h_fine`` grows back to ``h``."""
    # never zero: gmsh's Threshold field needs DistMax > DistMin even when h_fine == h
    return max((h - h_fine) / _GRADING, 1e-3 * h)


def estimated_nodes(spec: ContainerSpec, opts: MeshOptions) -> float | None:
    """Rough node count of the mesh of ``spec`` with ``opts``.

    Parameters
    ----------
    spec : ContainerSpec
    opts : MeshOptions

    Returns
    -------
    float or None
        About ``2 / sqrt(3)`` nodes per ``h**2`` of area, with the refined band along the
        wall and the refined disc around the point counted at their finer sizes; None for
        shape ``"file"``, whose area is unknown before meshing.
    """
    area = spec.area()
    if area is None:
        return None
    return _estimate(area, _perimeter(spec), opts)


def _estimate(area: float, perimeter: float, opts: MeshOptions) -> float:
    """:func:`estimated_nodes` of a container of this area and wall length."""
    n = _per_h2(area, opts.h)
    if opts.refine_wall is not None:
        hw, width = opts.refine_wall
        band = min(perimeter * (width + 0.5 * _transition(opts.h, hw)), area)
        n += _per_h2(band, hw)
    if opts.refine_point is not None:
        _, _, hp, radius = opts.refine_point
        disc = min(math.pi * (radius + 0.5 * _transition(opts.h, hp)) ** 2, area)
        n += _per_h2(disc, hp)
    return _NODES_PER_H2 * n


def _per_h2(area: float, h: float) -> float:
    # h**2 underflows to 0 for h below ~1e-154: that is infinitely many nodes, not an error
    return area / h**2 if h**2 > 0 else math.inf


def check_resolution(spec: ContainerSpec, opts: MeshOptions) -> None:
    """Refuse element sizes that do not fit the container.

    Parameters
    ----------
    spec : ContainerSpec
    opts : MeshOptions

    Raises
    ------
    CaseError
        If ``h`` exceeds the container's half-width (so there would be hardly an element
        across it), or if the mesh would have more than :data:`MAX_NODES` nodes. Shape
        ``"file"`` is not checked: its size is known only after meshing.
    """
    if spec.shape == "file":
        return
    width, what = _half_width(spec)
    if opts.h > width:
        raise CaseError(
            f"[mesh] h = {_fmt(opts.h)} is larger than the container ({spec.describe()}, "
            f"{what} {_fmt(width)}); the mesh would have hardly an element across it. Use "
            f"h <= {_fmt(width)}, typically a tenth of that or less."
        )
    try:
        nodes = estimated_nodes(spec, opts)
    except OverflowError:      # sizes near the float range: certainly too many nodes
        nodes = math.inf
    _refuse_too_many(nodes, spec, opts)


def _refuse_too_many(nodes: float, spec: ContainerSpec, opts: MeshOptions,
                     basis: str = "") -> None:
    """Raise CaseError if ``nodes`` (an estimate, found from ``basis``) exceeds MAX_NODES."""
    if nodes > MAX_NODES:
        sizes = f"h = {_fmt(opts.h)}"
        if opts.refine_wall is not None:
            sizes += ", refine_wall = {{h = {:g}, width = {:g}}}".format(*opts.refine_wall)
        if opts.refine_point is not None:
            sizes += ", refine_point = {{x = {:g}, y = {:g}, h = {:g}, radius = {:g}}}".format(
                *opts.refine_point
            )
        raise CaseError(
            f"[mesh] h: the sizes {sizes} would give about {_sci(nodes)} nodes for the "
            f"container {spec.describe()}{basis}, more than the limit of {_sci(MAX_NODES)}; "
            "such a run would not fit in memory. Use a larger h or smaller refined regions."
        )


# --------------------------------------------------------------------------------------
# Mesh generation (gmsh) and the cache
# --------------------------------------------------------------------------------------


def default_cache_dir() -> Path:
    """Folder where generated meshes are cached.

    ``$FEM_GRANULAR_MESH_CACHE`` if set; else ``meshes/cache`` in a source checkout; else
    ``$XDG_CACHE_HOME/fem-granular/meshes`` (default ``~/.cache/fem-granular/meshes``).
    """
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    if _PROJECT_MESHES.is_dir():
        return _PROJECT_MESHES / "cache"
    xdg = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(xdg) / "fem-granular" / "meshes"


def _cache_key(spec: ContainerSpec, opts: MeshOptions) -> str:
    payload: dict[str, Any] = {
        "container": spec.to_table(),
        "mesh": opts.to_table(),
        "gmsh": gmsh.__version__,
        "format": MESH_FORMAT_VERSION,
    }
    if spec.shape == "file":
        # every file gmsh will read (the .geo and its Includes), checked before gmsh runs
        payload["geo_sha256"] = [hashlib.sha256(f.read_bytes()).hexdigest()
                                 for f in check_geo(Path(spec.path))]
    canonical = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(canonical.encode()).hexdigest()[:16]


def generate_mesh(spec: ContainerSpec, opts: MeshOptions, cache_dir: Path | None = None) -> Path:
    """Mesh the container (or find it in the cache) and return the ``.msh`` file.

    Parameters
    ----------
    spec : ContainerSpec
        The container. For shape ``"file"``, a ``.msh`` is returned as is (``opts`` and the
        cache are not used) and a ``.geo`` is meshed by gmsh with ``Mesh.MeshSizeMax = h``
        and the refinements of ``opts``, with the ``wall`` being every boundary curve.
    opts : MeshOptions
        Element sizes.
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
        If the mesh or geometry file is missing or gmsh cannot mesh it.
    """
    if spec.shape == "file":
        source = Path(spec.path)
        if not source.is_file():
            raise MeshError(f"Mesh file {source} does not exist (any more).")
        if source.suffix.lower() == ".msh":
            return source
    check_resolution(spec, opts)
    folder = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    target = folder / f"{spec.shape}-{_cache_key(spec, opts)}.msh"
    if target.is_file():
        return target
    folder.mkdir(parents=True, exist_ok=True)
    # Write under a temporary name in the same folder, then rename atomically, so that a
    # parallel run never reads a half-written file.
    fd, tmp_name = tempfile.mkstemp(dir=folder, prefix=f".{target.stem}-", suffix=".msh")
    os.close(fd)
    try:
        _run_gmsh(spec, opts, Path(tmp_name))
        os.chmod(tmp_name, 0o644)  # mkstemp makes it private; the cache may be shared
        os.replace(tmp_name, target)
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
    return target


# Options set for every meshing run (sizes are set per run on top of these).
_GMSH_OPTIONS: dict[str, float] = {
    "Mesh.ElementOrder": 1,
    "Mesh.Algorithm": 6,  # Frontal-Delaunay: well-shaped triangles
    "Mesh.MeshSizeMax": 1e22,
    "Mesh.MeshSizeMin": 0,
    "Mesh.MeshSizeFromPoints": 1,
    "Mesh.MeshSizeExtendFromBoundary": 1,
    "Mesh.MeshSizeFromCurvature": 0,
    "Mesh.MshFileVersion": 4.1,
    "Mesh.Binary": 1,
    "Mesh.SaveAll": 0,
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
        saved = {k: gmsh.option.getNumber(k) for k in _GMSH_OPTIONS}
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


def _run_gmsh(spec: ContainerSpec, opts: MeshOptions, out: Path) -> None:
    """Build the geometry of ``spec``, mesh it with ``opts`` and write ``out`` (.msh)."""
    with _gmsh_model(spec.shape):
        try:
            if spec.shape == "file":
                surfaces = _merge_geo(Path(spec.path))
            else:
                _add_occ_geometry(spec)
                gmsh.model.occ.synchronize()
                surfaces = gmsh.model.getEntities(2)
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
            if spec.shape != "file":
                # Generated walls carry no sizes of their own; without this, the many short
                # edges of a digitised polygon would set the size of the whole interior.
                gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
            # the surfaces written to the file: those of the 2D physical groups
            meshed = [(2, int(t)) for dim, group in gmsh.model.getPhysicalGroups(2)
                      for t in gmsh.model.getEntitiesForPhysicalGroup(dim, group)]
            loops = mesh_checks.boundary_loops(meshed)
            outline = None
            if spec.shape == "file":
                outline = _geo_outline(spec, opts, loops)
            _add_size_fields(opts, wall)
            gmsh.model.mesh.generate(1)
            if outline is None:
                area, perimeter = spec.area(), _perimeter(spec)
                estimate = estimated_nodes(spec, opts)
            else:
                area, perimeter = outline
                estimate = _geo_estimate(spec, opts, loops, outline)
            gmsh.model.mesh.generate(2)
            nodes_at_h = _estimate(area, perimeter, MeshOptions(h=opts.h))
            _check_generated(spec, opts, meshed, loops, wall, (nodes_at_h, estimate))
            gmsh.write(str(out))
        except (CaseError, MeshError):
            raise
        except Exception as exc:  # gmsh reports every failure as a bare Exception
            raise MeshError(
                f"gmsh could not mesh {spec.describe()} with h = {_fmt(opts.h)}: {exc}"
            ) from exc


def _geo_outline(spec: ContainerSpec, opts: MeshOptions,
                 loops: list[list[tuple[int, int]]]) -> tuple[float, float]:
    """Area and wall length of a .geo geometry, before meshing; refuse it if too large.

    Every element size is at most ``h`` (``Mesh.MeshSizeMax``), so a mesh of the outline's
    area has at least about :func:`estimated_nodes` of it: beyond :data:`MAX_NODES` the
    file is refused before gmsh allocates anything. No element is made smaller than the
    wall length / :data:`MAX_WALL_EDGES`, which bounds the 1D mesh that
    :func:`_geo_estimate` makes.
    """
    area, perimeter = mesh_checks.enclosed_area(loops, meshed=False)
    basis = f" (its outline encloses {area:.6g} with a wall of {perimeter:.6g})"
    _refuse_too_many(_estimate(area, perimeter, opts), spec, opts, basis)
    gmsh.option.setNumber("Mesh.MeshSizeMin", perimeter / MAX_WALL_EDGES)
    return area, perimeter


def _geo_estimate(spec: ContainerSpec, opts: MeshOptions, loops: list[list[tuple[int, int]]],
                  outline: tuple[float, float]) -> float:
    r"""Node count of a .geo mesh, from the 1D mesh of its wall; refuse it if too large.

    Without refinements, the sizes in a .geo file (``lc`` of its points) reach the interior
    from the wall (``Mesh.MeshSizeExtendFromBoundary``), so the interior is meshed at about
    the wall's edge length: the estimate uses the mean wall edge, capped by ``h``. That is
    exact for uniform sizes and rough (a factor of a few) where the sizes in the file vary
    strongly; its job is to stop the gross cases (a tiny ``lc`` or ``h``) before 2D
    meshing. With refinements the size fields alone set the sizes.
    """
    area, perimeter = outline
    segments = mesh_checks.curve_segments(sorted({t for loop in loops for t, _ in loop}))
    ell = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
    ell = ell[ell > 0]
    floor = perimeter / MAX_WALL_EDGES
    if ell.size and ell.min() < 1.5 * floor:  # gmsh stopped at Mesh.MeshSizeMin
        raise MeshError(
            f"Geometry file {Path(spec.path).name} (or the [mesh] refinements) asks for "
            f"elements smaller than {floor:.2g} on its wall, its length {perimeter:.6g} over "
            f"{_sci(MAX_WALL_EDGES)}; this tool makes no elements that small (the containers of "
            "the studies have fewer than 1e4 wall edges) and refuses the file before 2D "
            "meshing. Use larger sizes (lc) in the file."
        )
    sizes, basis = opts, ""
    if opts.refine_wall is None and opts.refine_point is None:
        typical = float(ell.mean()) if ell.size else opts.h
        if typical < opts.h:
            sizes = MeshOptions(h=typical)
            basis = (f" (the sizes given in the file make its wall edges {typical:.3g} long on "
                     "average, and gmsh carries them into the interior)")
    nodes = _estimate(area, perimeter, sizes)
    _refuse_too_many(nodes, spec, opts, basis)
    return nodes


def _check_generated(spec: ContainerSpec, opts: MeshOptions, meshed: list[tuple[int, int]],
                     loops: list[list[tuple[int, int]]], wall: list[int],
                     estimates: tuple[float, float]) -> None:
    """Refuse a gmsh mesh that does not cover the container at the sizes of ``opts``.

    The area to cover is the analytic one for generated shapes, within the chord deficit
    of the wall edges (:func:`~fem_granular.mesh_checks.chord_deficit`; zero for straight
    walls), and for a .geo file the polygon of its 1D wall mesh, which a correct
    triangulation tiles exactly. Both have a 1e-9 relative allowance for rounding.
    ``estimates`` are the node counts at the uniform size h and with the refinements.
    """
    points, triangles = mesh_checks.triangulation(meshed)
    walls = mesh_checks.curve_segments(wall)
    if spec.shape == "file":
        area, _ = mesh_checks.enclosed_area(loops, meshed=True)
        tol = 0.0
    else:
        area = spec.area()
        tol = mesh_checks.chord_deficit(
            np.linalg.norm(walls[:, 1] - walls[:, 0], axis=1), _min_wall_radius(spec))
    mesh_checks.check_mesh(
        points, triangles, name=f"{spec.describe()} with h = {_fmt(opts.h)}", area=area,
        area_tol=tol + 1e-9 * area, nodes_at_h=estimates[0], estimate=estimates[1],
        wall_nodes=len(walls),
        sizes=_target_sizes(points, opts, walls.reshape(-1, 2)),
    )


def _min_wall_radius(spec: ContainerSpec) -> float:
    """Smallest radius of curvature of the container wall (inf for straight walls)."""
    match spec.shape:
        case "disk" | "stadium":
            return spec.radius
        case "annulus":
            return spec.r_inner
        case "ellipse":
            return min(spec.rx, spec.ry) ** 2 / max(spec.rx, spec.ry)
    return math.inf


def _target_sizes(points: np.ndarray, opts: MeshOptions, wall: np.ndarray) -> np.ndarray:
    """The element size that :func:`_add_size_fields` asks for at ``points``.

    ``h``, lowered by each refinement to its fine size within its reach and growing back
    linearly over :func:`_transition` (gmsh's Threshold field). The distance to the wall is
    that to the nearest ``wall`` node, at most half a wall edge more than the true one.
    """
    sizes = np.full(len(points), opts.h)

    def ramp(distance: np.ndarray, h_fine: float, reach: float) -> np.ndarray:
        grow = np.clip((distance - reach) / _transition(opts.h, h_fine), 0.0, 1.0)
        return h_fine + (opts.h - h_fine) * grow

    if opts.refine_wall is not None and len(wall):
        distance, _ = cKDTree(wall).query(points)
        sizes = np.minimum(sizes, ramp(distance, *opts.refine_wall))
    if opts.refine_point is not None:
        x, y, h_point, radius = opts.refine_point
        sizes = np.minimum(sizes, ramp(np.hypot(points[:, 0] - x, points[:, 1] - y),
                                       h_point, radius))
    return sizes


def _merge_geo(path: Path) -> list[tuple[int, int]]:
    """Check a user's .geo file, read it into the current model; return its surfaces."""
    check_geo(path)  # refuses commands that run programs or touch files: before gmsh reads it
    gmsh.merge(str(path))
    if gmsh.model.getEntities(3):
        raise MeshError(
            f"Geometry file {path.name} defines volumes; the solver needs a plane 2D "
            "geometry (points, curves and plane surfaces only)."
        )
    surfaces = gmsh.model.getEntities(2)
    if not surfaces:
        raise MeshError(
            f"Geometry file {path.name} has no surface to mesh; it must define at least one "
            "Plane Surface (or an OpenCASCADE surface such as Disk or Rectangle)."
        )
    # (a surface that is not plane is caught by load_mesh on the meshed nodes)
    return surfaces


def _add_occ_geometry(spec: ContainerSpec) -> None:
    """Add the container surface to the current gmsh model (OpenCASCADE kernel)."""
    # Used without its context manager: _gmsh_model owns initialisation and the model.
    geom = pygmsh.occ.Geometry()
    match spec.shape:
        case "disk":
            geom.add_disk([0.0, 0.0], spec.radius)
        case "rectangle":
            geom.add_rectangle([-0.5 * spec.lx, -0.5 * spec.ly, 0.0], spec.lx, spec.ly)
        case "ellipse":
            # OCC wants the first semi-axis along x to be the larger one
            if spec.rx >= spec.ry:
                geom.add_disk([0.0, 0.0], spec.rx, spec.ry)
            else:
                disk = geom.add_disk([0.0, 0.0], spec.ry, spec.rx)
                geom.rotate(disk, (0.0, 0.0, 0.0), 0.5 * math.pi, (0.0, 0.0, 1.0))
        case "annulus":
            outer = geom.add_disk([0.0, 0.0], spec.r_outer)
            geom.boolean_difference(outer, geom.add_disk([0.0, 0.0], spec.r_inner))
        case "polygon":
            geom.add_polygon([list(v) for v in spec.vertices])
        case "stadium":
            r, half = spec.radius, 0.5 * spec.lx
            if spec.lx == 0:
                geom.add_disk([0.0, 0.0], r)
            else:
                body = geom.add_rectangle([-half, -r, 0.0], spec.lx, 2.0 * r)
                caps = [geom.add_disk([-half, 0.0], r), geom.add_disk([half, 0.0], r)]
                geom.boolean_union([body, *caps])
        case _:
            raise ValueError(f"shape {spec.shape!r} has no generated geometry")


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
        field.setNumber(tag, "DistMax", reach + _transition(opts.h, h_fine))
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


# --------------------------------------------------------------------------------------
# Loading and checking meshes
# --------------------------------------------------------------------------------------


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
    return 0.5 * _orient(p0, p1, p2)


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
    path = Path(path)
    name = path.name
    try:
        # meshio.read would first try the ANSYS reader on .msh (printing its failure) and
        # call sys.exit on unreadable files; the Gmsh reader raises instead.
        mesh = meshio.gmsh.read(path)
    except FileNotFoundError as exc:
        raise MeshError(f"Mesh file {path} does not exist.") from exc
    except Exception as exc:  # meshio fails with many exception types on bad input
        raise MeshError(
            f"Mesh file {name} cannot be read as a Gmsh .msh file (truncated or not a mesh?): "
            f"{type(exc).__name__}: {exc}"
        ) from exc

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
            "(3-node) triangles are supported. Mesh with Mesh.ElementOrder = 1."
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
    if triangles.min() < 0 or triangles.max() >= len(points):
        raise MeshError(f"Mesh file {name} has triangles that refer to missing nodes.")

    return check_triangulation(points, triangles, name, renumber)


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
    from .operators import skfem_mesh

    fine = skfem_mesh(mesh.points, mesh.triangles).refined()
    points, triangles = fine.p.T, fine.t.T.copy()
    # scikit-fem does not keep the orientation of the children: make them all positive
    cw = _signed_areas(points, triangles) < 0
    triangles[cw] = triangles[cw][:, [0, 2, 1]]
    return check_triangulation(points, triangles, "refined mesh")


def build_mesh(spec: ContainerSpec, opts: MeshOptions, cache_dir: Path | None = None) -> Mesh2D:
    """Generate (or fetch from the cache) and load the mesh of a container.

    Parameters
    ----------
    spec : ContainerSpec
    opts : MeshOptions
    cache_dir : Path, optional
        See :func:`generate_mesh`.

    Returns
    -------
    Mesh2D
        The checked, RCM-renumbered mesh.
    """
    path = generate_mesh(spec, opts, cache_dir)
    try:
        return load_mesh(path)
    except MeshError as exc:
        if path.suffix == ".msh" and spec.shape == "file" and Path(spec.path) != path:
            raise MeshError(f"{exc} (The mesh was generated from {spec.path}.)") from exc
        raise
