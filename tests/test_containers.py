"""Tests for the containers: parsing, mesh generation, caching and mesh checks.

The generated meshes are checked against the analytic geometry (area, wall position,
orientation, resolution), not against printed output.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from unittest import mock

import gmsh
import meshio
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_geo_safety import write_case

from fem_granular import gmsh_child, mesh_sizes, meshing
from fem_granular.errors import CaseError, MeshError
from fem_granular.geo_safety import CheckedGeo
from fem_granular.mesh_sizes import MeshOptions, check_resolution, parse_mesh_options
from fem_granular.meshing import build_mesh, generate_mesh
from fem_granular.shapes import SHAPES, ContainerSpec, parse_container, polygon
from fem_granular.triangulation import Mesh2D, load_mesh


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    """Never write into the project's meshes/cache from the tests."""
    monkeypatch.setenv(meshing.CACHE_ENV, str(tmp_path_factory.mktemp("mesh-cache")))


# --------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------


def triangle_areas(mesh: Mesh2D) -> np.ndarray:
    p = mesh.points
    a, b, c = (p[mesh.triangles[:, k]] for k in range(3))
    return 0.5 * (
        (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    )


def edges_of(mesh: Mesh2D) -> np.ndarray:
    t = mesh.triangles
    return np.unique(np.sort(np.vstack([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1), axis=0)


def segment_distance(p: np.ndarray, a, b) -> np.ndarray:
    """Distance of points p (N, 2) from the segment a-b."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    ab = b - a
    s = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


def polygon_distance(p: np.ndarray, vertices) -> np.ndarray:
    v = np.asarray(vertices, float)
    return np.min([segment_distance(p, v[i], v[(i + 1) % len(v)]) for i in range(len(v))], axis=0)


def ellipse_distance(p: np.ndarray, rx: float, ry: float) -> np.ndarray:
    """Distance from the ellipse to first order: |F| / |grad F| with F = (x/rx)^2 + (y/ry)^2 - 1."""
    f = (p[:, 0] / rx) ** 2 + (p[:, 1] / ry) ** 2 - 1.0
    grad = np.hypot(2 * p[:, 0] / rx**2, 2 * p[:, 1] / ry**2)
    return np.abs(f) / grad


def ellipse_perimeter(rx: float, ry: float) -> float:
    t = np.linspace(0.0, 2 * math.pi, 100_001)
    return float(np.hypot(np.diff(rx * np.cos(t)), np.diff(ry * np.sin(t))).sum())


# Each case: spec, its characteristic size, distance of a point from the wall, and the
# total length and smallest radius of curvature of its curved walls (0 length: straight).
CCW_POLY = [(0.0, 0.0), (8.0, 0.0), (8.0, 6.0), (4.0, 2.0), (0.0, 6.0)]
CASES = {
    "disk": (
        ContainerSpec("disk", radius=6.0),
        6.0,
        lambda p: np.abs(np.hypot(p[:, 0], p[:, 1]) - 6.0),
        2 * math.pi * 6.0,
        6.0,
    ),
    "rectangle": (
        ContainerSpec("rectangle", lx=10.0, ly=6.0),
        10.0,
        lambda p: polygon_distance(p, [(-5, -3), (5, -3), (5, 3), (-5, 3)]),
        0.0,
        math.inf,
    ),
    "ellipse": (
        # ry > rx exercises the rotated OCC ellipse
        ContainerSpec("ellipse", rx=4.0, ry=7.0),
        7.0,
        lambda p: ellipse_distance(p, 4.0, 7.0),
        ellipse_perimeter(4.0, 7.0),
        4.0**2 / 7.0,
    ),
    "annulus": (
        ContainerSpec("annulus", r_inner=3.0, r_outer=7.0),
        7.0,
        lambda p: np.minimum(
            np.abs(np.hypot(p[:, 0], p[:, 1]) - 3.0), np.abs(np.hypot(p[:, 0], p[:, 1]) - 7.0)
        ),
        2 * math.pi * (3.0 + 7.0),
        3.0,
    ),
    "polygon_cw": (
        # clockwise and non-convex: the mesh must still come out counterclockwise
        ContainerSpec("polygon", vertices=tuple(reversed(CCW_POLY))),
        8.0,
        lambda p: polygon_distance(p, CCW_POLY),
        0.0,
        math.inf,
    ),
    "stadium": (
        ContainerSpec("stadium", lx=6.0, radius=3.0),
        12.0,
        lambda p: np.abs(segment_distance(p, (-3.0, 0.0), (3.0, 0.0)) - 3.0),
        2 * math.pi * 3.0,
        3.0,
    ),
}


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    """Meshes of every case at h and h/2, generated once for the module."""
    cache = tmp_path_factory.mktemp("shapes")
    out = {}
    for name, (spec, *_rest) in CASES.items():
        for h in (1.0, 0.5):
            out[name, h] = build_mesh(spec, MeshOptions(h=h), cache)
    return out


@pytest.mark.parametrize("name", CASES)
def test_mesh_area_matches_analytic_area(meshes, name):
    spec, _size, _dist, curved_length, r_min = CASES[name]
    h = 0.5
    mesh = meshes[name, h]
    area = triangle_areas(mesh).sum()
    # A chord of length h across an arc of radius R cuts off a segment of area h^3 / (12 R),
    # i.e. h^2 / (12 R) per unit length of wall. Wall edges are at most ~h long, so the
    # polygonal mesh differs from the exact area by at most L_curved h^2 / (12 R_min); the
    # factor 2 allows for edges somewhat longer than h. Straight walls are exact.
    tol = 2.0 * curved_length * h**2 / (12.0 * r_min) + 1e-9 * spec.area()
    assert abs(area - spec.area()) <= tol
    # the tolerance is meaningful: it is a small fraction of the area
    assert tol < 0.02 * spec.area()


@pytest.mark.parametrize("name", CASES)
def test_boundary_nodes_lie_on_the_wall(meshes, name):
    spec, size, distance, _, _ = CASES[name]
    mesh = meshes[name, 1.0]
    nodes = np.unique(mesh.boundary_edges)
    assert distance(mesh.points[nodes]).max() < 1e-8 * size
    # and the interior nodes do not (the boundary edges are the whole wall, nothing else)
    interior = np.setdiff1d(np.arange(len(mesh.points)), nodes)
    assert distance(mesh.points[interior]).min() > 1e-3


@pytest.mark.parametrize("name", CASES)
def test_triangles_counterclockwise_and_mesh_checked(meshes, name):
    mesh = meshes[name, 1.0]
    assert mesh.points.dtype == np.float64 and mesh.points.shape[1] == 2
    assert mesh.triangles.dtype == np.int64 and mesh.boundary_edges.dtype == np.int64
    assert triangle_areas(mesh).min() > 0
    # every node is used by a triangle
    assert np.array_equal(np.unique(mesh.triangles), np.arange(len(mesh.points)))


@pytest.mark.parametrize("name", CASES)
def test_node_count_scales_like_inverse_h_squared(meshes, name):
    ratio = len(meshes[name, 0.5].points) / len(meshes[name, 1.0].points)
    assert 3.0 <= ratio <= 5.0


def test_boundary_edges_have_the_domain_on_their_left(meshes):
    mesh = meshes["disk", 1.0]
    a, b = mesh.points[mesh.boundary_edges[:, 0]], mesh.points[mesh.boundary_edges[:, 1]]
    outward = np.column_stack([b[:, 1] - a[:, 1], a[:, 0] - b[:, 0]])  # (dy, -dx)
    assert np.all(np.sum(outward * 0.5 * (a + b), axis=1) > 0)
    # the wall is closed: its length is the circumference minus the chord deficit
    length = np.linalg.norm(b - a, axis=1).sum()
    assert length == pytest.approx(2 * math.pi * 6.0, rel=1e-2)


def test_annulus_has_both_walls(meshes):
    mesh = meshes["annulus", 1.0]
    r = np.hypot(*mesh.points[np.unique(mesh.boundary_edges)].T)
    assert np.isclose(r, 3.0).sum() > 10 and np.isclose(r, 7.0).sum() > 10


def test_digitised_polygon_is_not_over_refined(tmp_path):
    # 400 short wall edges (length ~0.09) must not set the size of the whole interior
    t = np.linspace(0.0, 2 * math.pi, 400, endpoint=False)
    spec = ContainerSpec("polygon", vertices=np.column_stack([8 * np.cos(t), 5 * np.sin(t)]))
    mesh = build_mesh(spec, MeshOptions(h=0.5), tmp_path)
    assert len(mesh.points) < 2 * mesh_sizes.estimated_nodes(spec, MeshOptions(h=0.5))
    assert triangle_areas(mesh).sum() == pytest.approx(spec.area(), rel=1e-12)


def test_stadium_of_zero_length_is_a_disk(tmp_path):
    spec = ContainerSpec("stadium", lx=0.0, radius=3.0)
    mesh = build_mesh(spec, MeshOptions(h=0.5), tmp_path)
    r = np.hypot(*mesh.points[np.unique(mesh.boundary_edges)].T)
    np.testing.assert_allclose(r, 3.0, rtol=1e-10)


# --------------------------------------------------------------------------------------
# Refinement
# --------------------------------------------------------------------------------------


def edge_lengths_and_midpoints(mesh: Mesh2D) -> tuple[np.ndarray, np.ndarray]:
    e = edges_of(mesh)
    a, b = mesh.points[e[:, 0]], mesh.points[e[:, 1]]
    return np.linalg.norm(b - a, axis=1), 0.5 * (a + b)


def test_refine_wall(tmp_path):
    spec = ContainerSpec("disk", radius=8.0)
    mesh = build_mesh(spec, MeshOptions(h=1.0, refine_wall=(0.25, 1.0)), tmp_path)
    length, mid = edge_lengths_and_midpoints(mesh)
    depth = 8.0 - np.hypot(mid[:, 0], mid[:, 1])
    near = length[depth < 0.5].mean()
    far = length[depth > 1.0 + (1.0 - 0.25) / mesh_sizes.GRADING + 0.5].mean()
    assert near == pytest.approx(0.25, rel=0.25)
    assert far == pytest.approx(1.0, rel=0.25)


def test_refine_point(tmp_path):
    spec = ContainerSpec("rectangle", lx=16.0, ly=12.0)
    opts = MeshOptions(h=1.0, refine_point=(2.0, -1.0, 0.2, 1.5))
    mesh = build_mesh(spec, opts, tmp_path)
    length, mid = edge_lengths_and_midpoints(mesh)
    dist = np.hypot(mid[:, 0] - 2.0, mid[:, 1] + 1.0)
    near = length[dist < 1.0].mean()
    far = length[dist > 1.5 + (1.0 - 0.2) / mesh_sizes.GRADING + 1.0].mean()
    assert near == pytest.approx(0.2, rel=0.25)
    assert far == pytest.approx(1.0, rel=0.25)
    # the uniform mesh is much coarser near the point
    plain = build_mesh(spec, MeshOptions(h=1.0), tmp_path)
    plain_length, plain_mid = edge_lengths_and_midpoints(plain)
    assert (
        length[dist < 1.0].mean()
        < 0.5 * plain_length[np.hypot(plain_mid[:, 0] - 2.0, plain_mid[:, 1] + 1.0) < 1.0].mean()
    )


# --------------------------------------------------------------------------------------
# Cache and gmsh session handling
# --------------------------------------------------------------------------------------


def test_cache_hit_does_not_run_gmsh(tmp_path, monkeypatch):
    spec = ContainerSpec("disk", radius=5.0)
    first = generate_mesh(spec, MeshOptions(h=1.0), tmp_path)
    other = generate_mesh(spec, MeshOptions(h=0.8), tmp_path)
    assert re.fullmatch(r"disk-[0-9a-f]{16}\.msh", first.name)
    assert first.parent == tmp_path and first != other
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([first.name, other.name])

    def no_gmsh(*args, **kwargs):
        raise AssertionError("gmsh was called on a cache hit")

    monkeypatch.setattr(meshing, "_run_gmsh", no_gmsh)
    again = generate_mesh(ContainerSpec("disk", radius=5), MeshOptions(h=1), tmp_path)
    assert again == first
    assert len(build_mesh(spec, MeshOptions(h=1.0), tmp_path).points) > 0


def test_cache_folder_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv(meshing.CACHE_ENV, str(tmp_path / "env-cache"))
    path = generate_mesh(ContainerSpec("rectangle", lx=4, ly=3), MeshOptions(h=1.0))
    assert path.parent == tmp_path / "env-cache"


def test_gmsh_is_silent_and_a_running_session_is_left_alone(tmp_path, capfd):
    spec = ContainerSpec("disk", radius=3.0)
    generate_mesh(spec, MeshOptions(h=1.0), tmp_path / "a")
    assert capfd.readouterr() == ("", "")
    assert not gmsh.isInitialized()

    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("caller")
        gmsh.option.setNumber("Mesh.MeshSizeMax", 42.0)
        generate_mesh(spec, MeshOptions(h=1.0), tmp_path / "b")
        assert gmsh.isInitialized()
        assert gmsh.model.getCurrent() == "caller"
        assert gmsh.option.getNumber("Mesh.MeshSizeMax") == 42.0
    finally:
        gmsh.finalize()
    assert (tmp_path / "a").iterdir().__next__().read_bytes() == (
        (tmp_path / "b").iterdir().__next__().read_bytes()
    )


# --------------------------------------------------------------------------------------
# RCM renumbering
# --------------------------------------------------------------------------------------


def bandwidth(mesh: Mesh2D) -> int:
    e = edges_of(mesh)
    return int(np.abs(e[:, 0] - e[:, 1]).max())


def test_rcm_reduces_bandwidth(tmp_path):
    path = generate_mesh(ContainerSpec("disk", radius=10.0), MeshOptions(h=0.5), tmp_path)
    plain, rcm = load_mesh(path, renumber=False), load_mesh(path)
    assert bandwidth(rcm) < 0.2 * bandwidth(plain)
    # the same mesh, only renumbered
    assert len(rcm.points) == len(plain.points)
    assert triangle_areas(rcm).sum() == pytest.approx(triangle_areas(plain).sum(), rel=1e-12)
    assert {tuple(sorted(map(tuple, rcm.points[t]))) for t in rcm.triangles[:50]} <= {
        tuple(sorted(map(tuple, plain.points[t]))) for t in plain.triangles
    }


# --------------------------------------------------------------------------------------
# Parsing
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", CASES)
def test_to_table_round_trip(name, tmp_path):
    spec = CASES[name][0]
    assert parse_container(spec.to_table(), tmp_path) == spec
    assert set(spec.to_table()) == {"shape", *SHAPES[spec.shape]}


def test_parse_container_values():
    spec = parse_container({"shape": "disk", "radius": 20}, Path("."))
    assert spec == ContainerSpec("disk", radius=20.0) and isinstance(spec.radius, float)
    assert spec.describe() == "disk R=20"
    assert spec.area() == pytest.approx(math.pi * 400)
    rect = parse_container({"shape": "rectangle", "lx": 40, "ly": 30.0}, Path("."))
    assert rect.describe() == "rectangle 40x30" and rect.area() == 1200
    # a closing vertex that repeats the first is dropped
    tri = parse_container(
        {"shape": "polygon", "vertices": [[0, 0], [4, 0], [0, 3], [0, 0]]}, Path(".")
    )
    assert tri.vertices == ((0.0, 0.0), (4.0, 0.0), (0.0, 3.0)) and tri.area() == 6.0


def test_parse_mesh_options_round_trip():
    table = {
        "h": 0.5,
        "refine_wall": {"h": 0.2, "width": 2},
        "refine_point": {"x": 0, "y": 1, "h": 0.1, "radius": 3},
    }
    opts = parse_mesh_options(table)
    assert opts == MeshOptions(0.5, refine_wall=(0.2, 2.0), refine_point=(0.0, 1.0, 0.1, 3.0))
    assert parse_mesh_options(opts.to_table()) == opts
    assert parse_mesh_options({"h": 1}).to_table() == {"h": 1.0}


BAD_CONTAINERS = [
    ({"shape": "circle", "radius": 1}, ["shape", "circle", "disk", "stadium"]),
    ({"radius": 1}, ["shape"]),
    ({"shape": "disk", "radius": 1, "r": 2}, ["r", "radius"]),
    ({"shape": "disk", "radius": -2}, ["radius", "> 0", "-2"]),
    ({"shape": "disk", "radius": float("inf")}, ["radius", "finite"]),
    ({"shape": "disk", "radius": 10**400}, ["radius", "finite"]),
    ({"shape": "rectangle", "ly": 2}, ["lx"]),
    ({"shape": "rectangle", "lx": "3", "ly": 2}, ["lx", "number"]),
    ({"shape": "ellipse", "rx": True, "ry": 2}, ["rx", "boolean"]),
    ({"shape": "annulus", "r_inner": 5, "r_outer": 5}, ["r_inner", "r_outer"]),
    ({"shape": "stadium", "lx": -1, "radius": 2}, ["lx", ">= 0"]),
    ({"shape": "polygon", "vertices": [[0, 0], [2, 2], [2, 0], [0, 2]]}, ["vertices", "simple"]),
    ({"shape": "polygon", "vertices": [[0, 0], [1, 0], [2, 0]]}, ["vertices", "zero area"]),
    ({"shape": "polygon", "vertices": [[0, 0], [1, 0]]}, ["vertices", "at least 3"]),
    ({"shape": "polygon", "vertices": [[0, 0], [1, 0], [1]]}, ["vertices", "#3"]),
    ({"shape": "polygon", "vertices": [[k, k % 2] for k in range(5002)]},
     ["vertices", "5002 vertices", "5000"]),
    ({"shape": "file", "path": "nowhere.msh"}, ["path", "nowhere.msh", "looked"]),
    ({"shape": "file", "path": "shape.stl"}, ["path", ".msh", ".geo"]),
]


@pytest.mark.parametrize(("table", "words"), BAD_CONTAINERS)
def test_bad_container_tables(table, words, tmp_path):
    with pytest.raises(CaseError) as err:
        parse_container(table, tmp_path)
    message = str(err.value)
    assert message.startswith("[container]")
    for word in words:
        assert word in message
    assert "\n" not in message


BAD_MESH_TABLES = [
    ({}, ["h", "missing"]),
    ({"h": 0}, ["[mesh] h", "> 0"]),
    ({"h": float("nan")}, ["[mesh] h", "finite"]),
    ({"h": False}, ["[mesh] h", "boolean"]),
    ({"h": 1, "size": 2}, ["size"]),
    ({"h": 1, "refine_wall": {"h": 2, "width": 1}}, ["refine_wall.h", "<= h"]),
    ({"h": 1, "refine_wall": {"h": 0.5}}, ["refine_wall", "width"]),
    ({"h": 1, "refine_wall": {"h": 0.5, "width": 0}}, ["refine_wall.width"]),
    ({"h": 1, "refine_point": {"x": 0, "y": 0, "h": 0.1, "r": 1}}, ["refine_point", "r", "radius"]),
    ({"h": 1, "refine_point": 0.5}, ["refine_point", "table"]),
]


def brute_force_first_meeting(a, b, eps, slack):
    """The O(n^2) check that the sweep replaced: every non-adjacent pair, i then k."""
    n = len(a)
    for i in range(n - 2):
        for k in range(i + 2, n if i > 0 else n - 1):
            if polygon.segments_meet(a[i:i + 1], b[i:i + 1], a[k:k + 1], b[k:k + 1],
                                         eps, slack)[0]:
                return i, k
    return None


# Small polygons on a 5 x 5 grid (crossings, touching vertices, collinear overlaps and
# T-junctions are common there) and with random floats (general position).
grid_polygons = st.lists(st.tuples(st.integers(0, 4), st.integers(0, 4)), min_size=3,
                         max_size=9)
float_polygons = st.lists(st.tuples(st.floats(-10, 10), st.floats(-10, 10)), min_size=3,
                          max_size=12)


@settings(max_examples=400, deadline=None)
@given(st.one_of(grid_polygons, float_polygons), st.sampled_from([1, 3, 10**6]))
def test_sweep_finds_the_pair_the_brute_force_finds(vertices, batch):
    v = np.asarray(vertices, dtype=float)
    scale = float(np.ptp(v, axis=0).max())
    if scale == 0:
        return
    a, b = v, np.roll(v, -1, axis=0)
    eps, slack = 1e-12 * scale**2, 1e-12 * scale
    # small batches exercise the batching (a pair found in a later batch)
    with mock.patch.object(polygon, "PAIR_BATCH", batch):
        found = polygon.first_meeting_edges(a, b, eps, slack)
    assert found == brute_force_first_meeting(a, b, eps, slack)


def test_sweep_on_large_outlines():
    t = np.linspace(0.0, 2 * np.pi, polygon.MAX_POLYGON_VERTICES, endpoint=False)
    outline = np.column_stack([8 * np.cos(t) * (1 + 0.3 * np.sin(7 * t)), 5 * np.sin(t)])
    start = time.perf_counter()
    spec = ContainerSpec("polygon", vertices=outline)
    # measured 0.08 s at load 11 on 2 cores (the O(n^2) check took 12 s)
    assert time.perf_counter() - start < 5.0
    assert len(spec.vertices) == polygon.MAX_POLYGON_VERTICES
    # swapping two vertices makes crossings: the first (in the old check's order) is named
    crossed = outline.copy()
    crossed[[1000, 3000]] = crossed[[3000, 1000]]
    with pytest.raises(CaseError, match="edge from vertex #1000 to #1001 meets the edge from "
                                        "vertex #2663 to #2664"):
        ContainerSpec("polygon", vertices=crossed)


@pytest.mark.parametrize(("table", "words"), BAD_MESH_TABLES)
def test_bad_mesh_tables(table, words):
    with pytest.raises(CaseError) as err:
        parse_mesh_options(table)
    for word in words:
        assert word in str(err.value)


def test_resolution_limits(tmp_path, monkeypatch):
    disk = ContainerSpec("disk", radius=10.0)
    with pytest.raises(CaseError, match=r"\[mesh\] h = 11 is larger than the container"):
        check_resolution(disk, MeshOptions(h=11.0))
    with pytest.raises(CaseError, match=r"\[mesh\] h.*nodes"):
        check_resolution(disk, MeshOptions(h=0.005))
    # a fine wall band counts too
    with pytest.raises(CaseError, match=r"refine_wall"):
        check_resolution(disk, MeshOptions(h=1.0, refine_wall=(0.002, 1.0)))
    check_resolution(disk, MeshOptions(h=0.1, refine_wall=(0.05, 1.0)))
    # generate_mesh refuses before calling gmsh
    monkeypatch.setattr(meshing, "_run_gmsh", None)
    with pytest.raises(CaseError):
        generate_mesh(disk, MeshOptions(h=11.0), tmp_path)


def test_estimated_nodes_is_close(meshes):
    spec = CASES["disk"][0]
    estimate = mesh_sizes.estimated_nodes(spec, MeshOptions(h=0.5))
    assert 0.7 < len(meshes["disk", 0.5].points) / estimate < 1.4


# --------------------------------------------------------------------------------------
# Mesh files: user files and bad meshes
# --------------------------------------------------------------------------------------

SQUARE_GEO = """\
// 3 x 2 rectangle, built-in kernel, no mesh sizes given
Point(1) = {0, 0, 0};
Point(2) = {3, 0, 0};
Point(3) = {3, 2, 0};
Point(4) = {0, 2, 0};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};
Curve Loop(1) = {1, 2, 3, 4};
Plane Surface(1) = {1};
"""


def test_user_geo_file_is_meshed_and_cached(tmp_path, monkeypatch):
    (tmp_path / "square.geo").write_text(SQUARE_GEO)
    spec = parse_container({"shape": "file", "path": "square.geo"}, tmp_path)
    assert Path(spec.path).is_absolute() and spec.area() is None
    cache = tmp_path / "cache"
    mesh = build_mesh(spec, MeshOptions(h=0.25), cache)
    assert triangle_areas(mesh).sum() == pytest.approx(6.0, rel=1e-12)
    assert triangle_areas(mesh).min() > 0
    assert np.linalg.norm(np.diff(mesh.points[mesh.boundary_edges], axis=1), axis=2).max() <= (
        0.25 * 1.01
    )
    cached = generate_mesh(spec, MeshOptions(h=0.25), cache)
    assert cached.name.startswith("file-")
    # editing the .geo file invalidates the cache entry
    (tmp_path / "square.geo").write_text(SQUARE_GEO.replace("{3, 2, 0}", "{3, 3, 0}"))
    assert generate_mesh(spec, MeshOptions(h=0.25), cache) != cached
    # a 3D geometry is refused
    (tmp_path / "square.geo").write_text('SetFactory("OpenCASCADE");\nBox(1) = {0,0,0,1,1,1};\n')
    with pytest.raises(MeshError, match="square.geo defines volumes"):
        generate_mesh(spec, MeshOptions(h=0.25), cache)
    # a broken .geo file is reported as a MeshError
    (tmp_path / "square.geo").write_text("Point(1) = {0, 0, 0};\nLine(1) = {1, 7};\n")
    with pytest.raises(MeshError, match="square.geo"):
        generate_mesh(spec, MeshOptions(h=0.25), cache)


def test_user_msh_file_is_used_as_is(tmp_path, monkeypatch):
    source = generate_mesh(ContainerSpec("disk", radius=3.0), MeshOptions(h=1.0), tmp_path)
    (tmp_path / "case").mkdir()
    spec = parse_container({"shape": "file", "path": f"../{source.name}"}, tmp_path / "case")
    monkeypatch.setattr(meshing, "_run_gmsh", None)
    assert generate_mesh(spec, MeshOptions(h=0.1)) == source
    assert len(build_mesh(spec, MeshOptions(h=0.1)).points) == len(load_mesh(source).points)


def write_msh(path: Path, points, cells) -> Path:
    points = np.asarray(points, dtype=float)
    if points.shape[1] == 2:
        points = np.column_stack([points, np.zeros(len(points))])
    mesh = meshio.Mesh(points, [(kind, np.asarray(data)) for kind, data in cells])
    # meshio notes the missing gmsh tags on stderr; harmless for these test files
    meshio.gmsh.write(path, mesh, fmt_version="2.2", binary=False)
    return path


SQUARE = [(0, 0), (1, 0), (1, 1), (0, 1)]
SQUARE_TRIS = [(0, 1, 2), (0, 2, 3)]


def test_clockwise_mesh_is_reoriented_and_unused_points_dropped(tmp_path):
    points = [*SQUARE, (5, 5)]  # the last point belongs to no triangle
    path = write_msh(tmp_path / "cw.msh", points, [("triangle", [(0, 2, 1), (0, 3, 2)])])
    mesh = load_mesh(path)
    assert len(mesh.points) == 4 and triangle_areas(mesh).min() > 0
    assert len(mesh.boundary_edges) == 4


BAD_MESHES = {
    "tetra": (
        [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)],
        [("tetra", [(0, 1, 2, 3)]), ("triangle", [(0, 1, 2)])],
        "not a 2D mesh",
    ),
    "surface_in_3d": (
        [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)],
        [("triangle", [(0, 1, 2), (0, 1, 3)])],
        "not a 2D mesh",
    ),
    "lines_only": (SQUARE, [("line", [(0, 1), (1, 2), (2, 3), (3, 0)])], "no triangle"),
    "quadratic": (
        [(0, 0), (1, 0), (0, 1), (0.5, 0), (0.5, 0.5), (0, 0.5)],
        [("triangle6", [(0, 1, 2, 3, 4, 5)])],
        "only linear",
    ),
    "degenerate": (
        [*SQUARE, (2, 0), (3, 0)],
        [("triangle", [*SQUARE_TRIS, (1, 4, 5)])],
        "1 degenerate",
    ),
    "mixed_orientation": (SQUARE, [("triangle", [(0, 1, 2), (0, 3, 2)])], "inverted"),
    "disconnected": (
        [*SQUARE, (3, 0), (4, 0), (4, 1)],
        [("triangle", [*SQUARE_TRIS, (4, 5, 6)])],
        "2 disconnected pieces",
    ),
    "overlapping": (
        [*SQUARE, (0.5, -1)],
        [("triangle", [*SQUARE_TRIS, (0, 4, 1), (0, 1, 2)])],
        "more than two triangles",
    ),
}


@pytest.mark.parametrize("name", BAD_MESHES)
def test_bad_meshes(name, tmp_path):
    points, cells, reason = BAD_MESHES[name]
    path = write_msh(tmp_path / f"{name}.msh", points, cells)
    with pytest.raises(MeshError) as err:
        load_mesh(path)
    assert reason in str(err.value)
    assert f"{name}.msh" in str(err.value)


def test_truncated_and_missing_files(tmp_path):
    good = generate_mesh(ContainerSpec("disk", radius=3.0), MeshOptions(h=0.5), tmp_path)
    data = good.read_bytes()
    broken = tmp_path / "broken.msh"
    broken.write_bytes(data[: len(data) // 2])
    with pytest.raises(MeshError, match="broken.msh.*cannot be read"):
        load_mesh(broken)
    (tmp_path / "text.msh").write_text("hello\n")
    with pytest.raises(MeshError, match="text.msh"):
        load_mesh(tmp_path / "text.msh")
    with pytest.raises(MeshError, match="does not exist"):
        load_mesh(tmp_path / "absent.msh")


def test_oversized_mesh_files_are_not_read(tmp_path, monkeypatch):
    """An untrusted .msh beyond MAX_MESH_BYTES is refused from its size alone (a sparse
    file: nothing is read, so the test takes no time and no disk), and one with more nodes
    than MAX_NODES after reading."""
    import fem_granular.triangulation as tri

    huge = tmp_path / "huge.msh"
    with open(huge, "wb") as fh:
        fh.truncate(tri.MAX_MESH_BYTES + 1)
    with pytest.raises(MeshError, match="huge.msh is .* MiB, more than the limit"):
        load_mesh(huge)
    good = generate_mesh(ContainerSpec("disk", radius=3.0), MeshOptions(h=0.5), tmp_path)
    n = len(load_mesh(good).points)
    monkeypatch.setattr(tri, "MAX_NODES", n - 1)
    with pytest.raises(MeshError, match=re.escape(f"has {n:.3e} nodes, more than the limit")):
        load_mesh(good)


# --------------------------------------------------------------------------------------
# The .geo meshing child: isolated, and never outliving its parent
# --------------------------------------------------------------------------------------

DISK_GEO = 'SetFactory("OpenCASCADE");\nDisk(1) = {0, 0, 0, 3};\n'
LOOP_GEO = "x = 0;\nFor i In {1:1e9}\n  x = x + 1;\nEndFor\nPoint(1) = {0, 0, 0};\n"
CLI = Path(sys.executable).with_name("fem-granular")
ROOT = Path(__file__).resolve().parents[1]


def plant_code(folder: Path, sentinel: Path) -> None:
    """A pygmsh.py and a fem_granular package in ``folder`` that touch ``sentinel``."""
    touch = f"open({str(sentinel)!r}, 'a').close()\n"
    (folder / "pygmsh.py").write_text(touch)
    (folder / "fem_granular").mkdir()
    (folder / "fem_granular" / "__init__.py").write_text(touch)


def test_the_cli_ignores_code_in_the_current_folder(tmp_path):
    """The review: a pygmsh.py in the current folder ran in the meshing child (python -c
    puts that folder first on sys.path) and the run completed. Now the run completes and
    the planted code never runs."""
    sentinel = tmp_path / "SENTINEL"
    plant_code(tmp_path, sentinel)
    (tmp_path / "disk.geo").write_text(DISK_GEO)
    write_case(tmp_path / "case.toml", "disk.geo")
    env = {**os.environ, meshing.CACHE_ENV: str(tmp_path / "cache")}
    done = subprocess.run([str(CLI), "run", "case.toml", "-q"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert not sentinel.exists()


def test_the_child_ignores_the_environment_and_imports_this_package(tmp_path, monkeypatch):
    """PYTHONPATH and the current folder both hold a planted fem_granular: the child
    (python -I, clean environment, this package's folder first) imports neither, and
    checks it imported the parent's own fem_granular."""
    sentinel = tmp_path / "SENTINEL"
    plant_code(tmp_path, sentinel)
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    monkeypatch.setenv("PYTHONSTARTUP", str(tmp_path / "pygmsh.py"))
    (tmp_path / "disk.geo").write_text(DISK_GEO)
    spec = parse_container({"shape": "file", "path": "disk.geo"}, tmp_path)
    mesh = build_mesh(spec, MeshOptions(h=1.0), tmp_path / "cache")
    assert triangle_areas(mesh).sum() == pytest.approx(9 * math.pi, rel=0.05)
    assert not sentinel.exists()
    assert Path(gmsh_child._PACKAGE_PARENT) == Path(meshing.__file__).resolve().parents[1]
    assert (f"!= {str(Path(meshing.__file__).with_name('__init__.py'))!r}"
            in gmsh_child._CHILD_CODE)


def processes() -> dict[int, tuple[int, str]]:
    """pid: (parent pid, state) of every process, from /proc."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except (OSError, ValueError):
            continue
        fields = stat.rsplit(")", 1)[-1].split()
        found[int(entry.name)] = (int(fields[1]), fields[0])
    return found


def wait_for(condition, timeout: float) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(0.1)
    return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_the_child_does_not_outlive_a_killed_run(sig, tmp_path):
    """The review: a SIGTERM to run during .geo meshing (or a killed Dask worker) left
    gmsh running with no time limit. The CLI meshes a looping .geo (limit an hour) and is
    killed while the child runs: the child is gone within 30 s (measured well under 1 s on
    an idle machine, but once over 5 s at load 20 with the suite on both cores; 30 s still
    tells an exit from a child that runs to its hour; a SIGKILLed child that no process
    reaps stays a zombie, which runs nothing)."""
    (tmp_path / "loop.geo").write_text(LOOP_GEO)
    write_case(tmp_path / "case.toml", "loop.geo")
    env = {**os.environ, meshing.CACHE_ENV: str(tmp_path / "cache")}
    run = subprocess.Popen([str(CLI), "run", "case.toml", "-q"], cwd=tmp_path, env=env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    children: list[int] = []
    try:
        assert wait_for(lambda: children.extend(
            p for p, (ppid, _) in processes().items() if ppid == run.pid) or children, 120)
        time.sleep(1.0)  # well inside gmsh's loop
        run.send_signal(sig)
        run.wait(30)

        def gone() -> bool:
            alive = processes()
            return all(c not in alive or alive[c][1] == "Z" for c in children)

        assert wait_for(gone, 30.0), processes()
        assert run.returncode in (-sig, 128 + sig)
        assert b"Traceback" not in run.stderr.read()
        # no cache entry; after SIGTERM no temporary file either (SIGKILL allows no clean-up)
        left = list((tmp_path / "cache").iterdir())
        assert not left if sig == signal.SIGTERM else all(p.name[0] == "." for p in left)
    finally:
        run.kill()
        for child in children:  # the test's own processes, if the check failed
            with contextlib.suppress(ProcessLookupError):
                os.kill(child, signal.SIGKILL)
        run.wait()


# --------------------------------------------------------------------------------------
# The mesh cache folder
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("where", ["file", "proc", "below_a_file", "unwritable"])
def test_an_unusable_cache_folder_is_exit_2_with_one_paragraph(where, tmp_path, monkeypatch,
                                                                capsys):
    from fem_granular.cli import main

    (tmp_path / "afile").write_text("x")
    folder = {"file": tmp_path / "afile", "proc": Path("/proc/self/fem-cache"),
              "below_a_file": tmp_path / "afile" / "cache", "unwritable": tmp_path / "ro"}[where]
    if where == "unwritable":
        if os.geteuid() == 0:
            pytest.skip("root writes into any folder")
        folder.mkdir(mode=0o500)
    monkeypatch.setenv(meshing.CACHE_ENV, str(folder))
    (tmp_path / "disk.geo").write_text(DISK_GEO)
    write_case(tmp_path / "case.toml", "disk.geo")
    code = main(["run", str(tmp_path / "case.toml"), "-o", str(tmp_path / "run"), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err
    assert err.count("\n") == 1 and f"mesh cache folder {str(folder)!r}" in err, err
    assert f"${meshing.CACHE_ENV}" in err
    assert (tmp_path / "afile").read_text() == "x"


def test_the_default_cache_folder_needs_an_absolute_home(tmp_path, monkeypatch):
    monkeypatch.delenv(meshing.CACHE_ENV)
    monkeypatch.setattr(meshing, "PROJECT_MESHES", tmp_path / "no-checkout")
    monkeypatch.setenv("XDG_CACHE_HOME", "relative")  # ignored: XDG paths are absolute
    monkeypatch.setenv("HOME", str(tmp_path))
    assert meshing.default_cache_dir() == tmp_path / ".cache" / "fem-granular" / "meshes"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert meshing.default_cache_dir() == tmp_path / "xdg" / "fem-granular" / "meshes"
    monkeypatch.delenv("XDG_CACHE_HOME")
    for home in ("", "relative/home"):
        monkeypatch.setenv("HOME", home)
        with pytest.raises(meshing.MeshCacheError, match="HOME"):
            meshing.default_cache_dir()
    monkeypatch.setenv(meshing.CACHE_ENV, "~nosuchuser/cache")  # no RuntimeError
    assert meshing.default_cache_dir() == Path("~nosuchuser/cache")


@pytest.mark.skipif(not gmsh_child._EXEC_SYSCALLS.get(os.uname().machine)
                    or not sys.platform.startswith("linux"), reason="seccomp filter of Linux")
def test_the_child_cannot_start_a_program_even_unchecked(tmp_path):
    """The second wall: the child's seccomp filter makes execve fail, so a SystemCall that
    got past the check (here the child is handed an unchecked text directly) runs nothing;
    gmsh reports that it found no /bin/sh. (test_geo_safety shows gmsh alone runs it.)"""
    sentinel = tmp_path / "SENTINEL"
    evil = CheckedGeo(DISK_GEO + f'SystemCall "touch {sentinel}";\n', [])
    spec = ContainerSpec("file", path=str(tmp_path / "evil.geo"))
    with pytest.raises(MeshError, match="aborting system call"):
        gmsh_child.run_isolated(spec, MeshOptions(h=1.0), evil, tmp_path / "evil.msh", 60.0)
    assert not sentinel.exists()


def test_the_child_imports_an_uninstalled_checkout_of_the_parent(tmp_path):
    """A copy of the package that is not installed (the venv's fem_granular is this
    worktree's): the parent imports the copy, and so does its meshing child, which marks
    the import with its own pid."""
    checkout = tmp_path / "checkout"
    shutil.copytree(ROOT / "fem_granular", checkout / "fem_granular",
                    ignore=shutil.ignore_patterns("__pycache__"))
    marks = tmp_path / "marks"
    marks.mkdir()
    with (checkout / "fem_granular" / "meshing.py").open("a") as f:
        f.write(f"\nPath({str(marks)!r}, str(os.getpid())).touch()\n")
    (tmp_path / "disk.geo").write_text(DISK_GEO)
    code = ("import sys; sys.path.insert(0, sys.argv[1]); import fem_granular; "
            "from fem_granular.mesh_sizes import MeshOptions; "
            "from fem_granular.meshing import build_mesh; "
            "from fem_granular.shapes import parse_container; "
            "spec = parse_container({'shape': 'file', 'path': 'disk.geo'}, sys.argv[2]); "
            "build_mesh(spec, MeshOptions(h=1.0), sys.argv[3]); print(fem_granular.__file__)")
    done = subprocess.run([sys.executable, "-c", code, str(checkout), str(tmp_path),
                           str(tmp_path / "cache")], capture_output=True, text=True,
                          timeout=300, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == str(checkout / "fem_granular" / "__init__.py")
    assert len(list(marks.iterdir())) == 2  # the parent and the child
