"""Tests for fem_granular.mesh_checks and the size estimate of .geo meshes (issue 16, item 3).

The reported failure is reproduced as reported: gmsh 4.15 meshes the disk of radius 20 at
h = 0.02 (3.6e6 nodes estimated) into its 7,144 wall nodes, in about 3 s and 140 MB, and
the run used to go on with exit 0. The pure checks are tested on triangulations built here,
whose areas, node counts and edge lengths are known exactly.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import gmsh
import numpy as np
import pytest

from fem_granular import mesh_checks, mesh_sizes, meshing
from fem_granular.errors import CaseError, InputError, MeshError
from fem_granular.mesh_checks import NODE_FACTOR, check_mesh, chord_deficit
from fem_granular.mesh_sizes import MeshOptions, estimated_nodes
from fem_granular.meshing import build_mesh
from fem_granular.shapes import ContainerSpec, parse_container
from fem_granular.shapes.file import MeshFile
from fem_granular.triangulation import load_mesh


@pytest.mark.skipif(not gmsh.__version__.startswith("4.15"),
                    reason="reproduces gmsh 4.15's silent failure on this disk")
def test_the_wall_only_disk_of_the_report_is_refused(tmp_path):
    spec, opts = ContainerSpec("disk", radius=20.0), MeshOptions(h=0.02)
    assert 3.5e6 < estimated_nodes(spec, opts) < mesh_sizes.MAX_NODES  # passes the a-priori check
    with pytest.raises(MeshError, match=r"disk R=20 with h = 0\.02 with \d+ nodes, but about "
                                        r"3\.63e\+06 were expected"):
        build_mesh(spec, opts, tmp_path)
    assert not list(tmp_path.glob("*.msh"))  # and nothing wrong is left in the cache


def grid(n: int, length: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The square [0, length]^2 cut into n x n cells, each split into two triangles."""
    x = np.linspace(0.0, length, n + 1)
    points = np.array([(a, b) for b in x for a in x])
    k = np.arange(n * (n + 1)).reshape(n, n + 1)[:, :n].ravel()  # lower-left corners
    lower = np.column_stack([k, k + 1, k + n + 2])
    upper = np.column_stack([k, k + n + 2, k + n + 1])
    return points, np.vstack([lower, upper])


def check(points, triangles, h, **changes):
    """check_mesh with the exact values of a correct mesh of the unit square at size h."""
    args = dict(name="square", area=1.0, area_tol=1e-9, nodes_at_h=2 / math.sqrt(3) / h**2,
                estimate=2 / math.sqrt(3) / h**2, wall_nodes=int(4 / h),
                sizes=np.full(len(points), h))
    check_mesh(points, triangles, **{**args, **changes})


def test_a_correct_mesh_passes():
    points, triangles = grid(10)
    # edges are h and h sqrt(2) (diagonals) long: within EDGE_FACTOR = 2.5 of h
    check(points, triangles, 0.1)


def test_missing_or_doubled_triangles_are_refused():
    points, triangles = grid(10)
    with pytest.raises(MeshError, match="cover an area of 0.99, but the container's area is 1"):
        check(points, triangles[2:], 0.1)  # a hole of two triangles of area 0.005
    with pytest.raises(MeshError, match="covered twice"):
        check(points, np.vstack([triangles, triangles[:1]]), 0.1)


def test_too_few_or_too_many_nodes_are_refused():
    points, triangles = grid(10)  # 121 nodes; about 115 expected at h = 0.1
    with pytest.raises(MeshError, match="121 nodes, but about 1.15e"):
        check(points, triangles, 0.1, nodes_at_h=121 * NODE_FACTOR * 1.01, estimate=1.15e4)
    with pytest.raises(MeshError, match="121 nodes, but about 10"):
        check(points, triangles, 0.1, nodes_at_h=10, estimate=10, wall_nodes=0)
    # just inside the limits either way
    check(points, triangles, 0.1, nodes_at_h=121 * NODE_FACTOR, estimate=1e4)
    check(points, triangles, 0.1, nodes_at_h=10, estimate=121 / NODE_FACTOR, wall_nodes=0)


def test_an_edge_much_longer_than_the_target_size_is_refused():
    points, triangles = grid(10)
    sizes = np.full(len(points), 0.1)
    sizes[points[:, 0] < 0.35] = 0.02  # a refined strip that the mesh does not resolve
    with pytest.raises(MeshError, match=r"edge 7.07 times longer than the target size"):
        check(points, triangles, 0.1, sizes=sizes)
    # the wall-only failure: the wall of a disk triangulated as a fan from one wall node
    t = np.linspace(0.0, 2 * np.pi, 400, endpoint=False)
    wall = np.column_stack([np.cos(t), np.sin(t)])
    fan = np.column_stack([np.zeros(398, int), np.arange(1, 399), np.arange(2, 400)])
    with pytest.raises(MeshError, match="longer than the target size"):
        check(wall, fan, 2 * np.pi / 400, area=400 / 2 * math.sin(2 * math.pi / 400),
              nodes_at_h=1.0, estimate=400.0)


@pytest.mark.parametrize("n", [6, 12, 50, 400])
def test_chord_deficit_bounds_the_lost_area_of_a_regular_polygon(n):
    radius = 3.0
    chord = 2 * radius * math.sin(math.pi / n)
    lost = math.pi * radius**2 - 0.5 * n * radius**2 * math.sin(2 * math.pi / n)
    bound = chord_deficit(np.full(n, chord), radius)
    # the bound is c^3 / (12 R) per edge with a factor 1.5 for the O(c^2/R^2) term:
    # it must hold, and be tight to that factor (lost / bound -> 1/1.5 for many edges)
    assert lost <= bound
    assert lost >= bound / 1.5 * (1 - 1e-3)


def test_areas_from_the_geometry_and_from_the_1d_mesh():
    """The parametrisation gives the exact area; the 1D mesh the inscribed polygon's."""
    with meshing._gmsh_model("annulus"):
        surfaces = ContainerSpec("annulus", r_inner=3.0, r_outer=7.0).geometry.add_surfaces(None)
        loops = mesh_checks.boundary_loops(surfaces)
        area, length = mesh_checks.enclosed_area(loops, meshed=False)
        # 2001 samples per circle: relative error (2 pi / 2000)^2 / 6 = 1.6e-6
        assert area == pytest.approx(math.pi * 40.0, rel=1e-5)
        assert length == pytest.approx(2 * math.pi * 10.0, rel=1e-5)
        gmsh.option.setNumber("Mesh.MeshSizeMax", 1.0)
        gmsh.model.mesh.generate(1)
        area, _ = mesh_checks.enclosed_area(loops, meshed=True)
        counts = [len(gmsh.model.mesh.getElementsByType(1, c)[0]) for c, _ in loops[0]]
        radii = sorted((3.0, 7.0), key=lambda r: abs(2 * math.pi * r / max(counts) - 1.0))
        polygons = [0.5 * m * r**2 * math.sin(2 * math.pi / m)
                    for m, r in zip(sorted(counts, reverse=True), radii, strict=True)]
        assert area == pytest.approx(polygons[0] - polygons[1], rel=1e-12)


def test_an_unmeshed_geo_surface_is_refused(tmp_path, monkeypatch):
    """gmsh leaving a surface empty (here: 2D meshing skipped) is caught by the checks."""
    (tmp_path / "square.geo").write_text(SQUARE.format(lc=1.0))
    spec = parse_container({"shape": "file", "path": "square.geo"}, tmp_path)
    real = gmsh.model.mesh.generate
    monkeypatch.setattr(gmsh.model.mesh, "generate", lambda dim=3: real(min(dim, 1)))
    # in this process: generate_mesh meshes a .geo in a child, out of the patch's reach
    with pytest.raises(MeshError, match="square.geo with h = 0.25 with 0 nodes"):
        meshing._run_gmsh(spec, MeshOptions(h=0.25), tmp_path / "square.msh")


SQUARE = """\
Point(1) = {{0, 0, 0, {lc}}};
Point(2) = {{3, 0, 0, {lc}}};
Point(3) = {{3, 2, 0, {lc}}};
Point(4) = {{0, 2, 0, {lc}}};
Line(1) = {{1, 2}}; Line(2) = {{2, 3}}; Line(3) = {{3, 4}}; Line(4) = {{4, 1}};
Curve Loop(1) = {{1, 2, 3, 4}};
Plane Surface(1) = {{1}};
"""


@pytest.mark.parametrize("lc, h", [(1.0, 0.1), (0.05, 0.5), (0.02, 0.5)])
def test_geo_estimate_is_close_to_gmsh(lc, h, tmp_path, monkeypatch):
    """From the wall's 1D mesh: h, or the file's own sizes where smaller."""
    (tmp_path / "square.geo").write_text(SQUARE.format(lc=lc))
    spec = parse_container({"shape": "file", "path": "square.geo"}, tmp_path)
    seen = []
    estimate = MeshFile.node_estimate
    monkeypatch.setattr(MeshFile, "node_estimate",
                        lambda *a: seen.append(estimate(*a)) or seen[-1])
    meshing._run_gmsh(spec, MeshOptions(h=h), tmp_path / "square.msh")  # in this process
    mesh = load_mesh(tmp_path / "square.msh")
    size = min(lc, h)
    assert seen[0] == pytest.approx(2 / math.sqrt(3) * 6.0 / size**2, rel=0.05)
    # measured 1.05-1.10 (wall nodes not in the estimate)
    assert 0.9 < len(mesh.points) / seen[0] < 1.3


def test_a_looping_geo_is_stopped_at_the_time_limit(tmp_path, monkeypatch):
    """gmsh runs a .geo in a child process that is killed at the limit: a loop of 1e9
    iterations (hours in gmsh's parser) ends in a MeshError after the 3 s set here, plus
    the child's start (about 1 s), and leaves no file behind."""
    (tmp_path / "loop.geo").write_text("x = 0;\nFor i In {1:1e9}\n  x = x + 1;\nEndFor\n"
                                       "Point(1) = {0, 0, 0};\n")
    spec = parse_container({"shape": "file", "path": "loop.geo"}, tmp_path)
    monkeypatch.setenv(meshing.GEO_TIME_ENV, "3")
    start = time.perf_counter()
    with pytest.raises(MeshError, match="loop.geo within 3 s and was stopped"):
        build_mesh(spec, MeshOptions(h=0.5), tmp_path / "cache")
    assert time.perf_counter() - start < 30.0
    assert list((tmp_path / "cache").iterdir()) == []
    for bad in ("0", "-1", "soon", "inf"):
        monkeypatch.setenv(meshing.GEO_TIME_ENV, bad)
        with pytest.raises(CaseError, match=meshing.GEO_TIME_ENV):
            meshing.geo_time_limit()
    monkeypatch.delenv(meshing.GEO_TIME_ENV)
    assert meshing.geo_time_limit() == meshing.GEO_TIME_LIMIT


@pytest.mark.parametrize("lc, h, words", [
    (1.0, 1e-4, ["6.9e8 nodes", "outline encloses 6 with a wall of 10"]),
    (1e-4, 0.5, ["6.9e8 nodes", "wall edges 0.0001 long on average"]),
    (1e-9, 0.5, ["smaller than 2e-05 on its wall"]),
])
def test_a_huge_geo_mesh_is_refused_quickly(lc, h, words, tmp_path):
    (tmp_path / "square.geo").write_text(SQUARE.format(lc=lc))
    spec = parse_container({"shape": "file", "path": "square.geo"}, tmp_path)
    start = time.perf_counter()
    with pytest.raises(InputError) as err:
        build_mesh(spec, MeshOptions(h=h), tmp_path / "cache")
    # measured 0.01 s (outline), 0.3 s (1e5 wall edges), 1.1 s (5e5 wall edges) on a
    # loaded 2-core machine; the 2D meshes would have 7e8 to 1.7e12 nodes
    assert time.perf_counter() - start < 10.0
    for word in words:
        assert word in str(err.value)
    assert "square.geo" in str(err.value)


def test_geo_refinements_are_estimated_and_checked(tmp_path):
    (tmp_path / "square.geo").write_text(SQUARE.format(lc=1.0))
    spec = parse_container({"shape": "file", "path": "square.geo"}, tmp_path)
    opts = MeshOptions(h=0.5, refine_wall=(0.1, 0.3), refine_point=(1.5, 1.0, 0.05, 0.2))
    mesh = build_mesh(spec, opts, tmp_path / "cache")
    estimate = mesh_sizes.estimate(6.0, 10.0, opts)
    assert 1 / NODE_FACTOR < len(mesh.points) / estimate < NODE_FACTOR
    with pytest.raises(InputError, match="refine_point"):
        build_mesh(spec, MeshOptions(h=0.5, refine_point=(1.5, 1.0, 1e-4, 1.0)),
                   tmp_path / "cache")


def test_target_sizes_follow_the_size_fields():
    opts = MeshOptions(h=1.0, refine_wall=(0.2, 1.0), refine_point=(5.0, 0.0, 0.1, 0.5))
    wall = np.array([[0.0, y] for y in np.linspace(-10, 10, 2001)])
    points = np.array([[0.5, 0.0], [1.0 + 0.8 / mesh_sizes.GRADING / 2, 0.0], [9.0, 0.0],
                       [5.0, 0.0], [5.0 + 0.5 + 0.9 / mesh_sizes.GRADING, 0.0]])
    sizes = meshing._target_sizes(points, opts, wall)
    # in the band, half way up the ramp, far away, at the point, at the end of its ramp
    np.testing.assert_allclose(sizes, [0.2, 0.6, 1.0, 0.1, 1.0], atol=1e-9)


def test_generated_meshes_pass_with_the_measured_margins(tmp_path):
    """Every generated shape of the suite passes the checks (they run inside build_mesh)."""
    t = np.linspace(0.0, 2 * np.pi, 400, endpoint=False)
    for spec in (ContainerSpec("ellipse", rx=8.0, ry=3.0),
                 ContainerSpec("polygon", vertices=np.column_stack([8 * np.cos(t), 5 * np.sin(t)])),
                 ContainerSpec("annulus", r_inner=3.0, r_outer=7.0)):
        for opts in (MeshOptions(h=1.0), MeshOptions(h=1.0, refine_wall=(0.25, 1.0)),
                     MeshOptions(h=1.0, refine_point=(1.0, 0.5, 0.2, 1.0))):
            assert len(build_mesh(spec, opts, tmp_path).points) > 0


def test_nothing_is_cached_when_the_checks_refuse(tmp_path, monkeypatch):
    def refuse(*args, **kwargs):
        raise MeshError("refused")

    monkeypatch.setattr(mesh_checks, "check_mesh", refuse)
    with pytest.raises(MeshError, match="refused"):
        build_mesh(ContainerSpec("disk", radius=3.0), MeshOptions(h=1.0), tmp_path)
    assert list(Path(tmp_path).iterdir()) == []


DISK_GEO = 'SetFactory("OpenCASCADE");\nDisk(1) = {{0, 0, 0, 20}};\n{option}\n'


@pytest.mark.parametrize("option", [
    "Mesh.ScalingFactor = 1000;",  # the review: radius 20000, edges of 1331 at h = 1, exit 0
    "Mesh.SaveAll = 1;", "Mesh.Binary = 0;", "Mesh.MshFileVersion = 2.2;",
    "Mesh.ElementOrder = 2;", "Mesh.RecombineAll = 1;", "Mesh.SubdivisionAlgorithm = 1;",
    "Mesh.FirstNodeTag = 1000;", "Mesh.SaveParametric = 1;", "Mesh.NbPartitions = 3;",
    "Mesh.MeshOnlyEmpty = 1;", "Mesh.SaveElementTagType = 2;",
])
def test_geo_options_that_change_the_written_mesh_are_overridden(option, tmp_path):
    """A .geo may set any Mesh.* option; those that rescale, reorder, partition or change
    what is written are forced back before meshing or writing, so the cached mesh is the
    disk of radius 20 at h = 2 (in this process: _run_gmsh checks the file as written)."""
    (tmp_path / "disk.geo").write_text(DISK_GEO.format(option=option))
    spec = parse_container({"shape": "file", "path": "disk.geo"}, tmp_path)
    meshing._run_gmsh(spec, MeshOptions(h=2.0), tmp_path / "disk.msh")
    mesh = load_mesh(tmp_path / "disk.msh")
    assert np.abs(mesh.points).max() == pytest.approx(20.0, rel=1e-9)
    # the edges of the 1D wall mesh: chord deficit of edges <= 2 on R = 20 under 0.6 %
    assert mesh_area(mesh) == pytest.approx(400 * math.pi, rel=6e-3)


def test_a_mesh_rescaled_at_write_is_refused_as_written(tmp_path, monkeypatch):
    """The second wall: were Mesh.ScalingFactor not forced, the file as written (reloaded)
    covers 1e6 times the area gmsh's model did, and is refused before it is cached."""
    monkeypatch.setattr(meshing, "_WRITE_OPTIONS",
                        {k: v for k, v in meshing._WRITE_OPTIONS.items()
                         if k != "Mesh.ScalingFactor"})
    (tmp_path / "disk.geo").write_text(DISK_GEO.format(option="Mesh.ScalingFactor = 1000;"))
    spec = parse_container({"shape": "file", "path": "disk.geo"}, tmp_path)
    with pytest.raises(MeshError, match="cover an area of 1.2"):
        meshing._run_gmsh(spec, MeshOptions(h=2.0), tmp_path / "disk.msh")


def mesh_area(mesh) -> float:
    p = mesh.points[mesh.triangles]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return 0.5 * float(np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]).sum())


@pytest.mark.parametrize("container", [{"shape": "disk", "radius": 1.3407807929942597e154},
                                       {"shape": "rectangle", "lx": 1e200, "ly": 1e200}])
def test_a_container_whose_area_overflows_is_refused_as_too_many_nodes(container):
    # r**2 of a radius near sqrt(max float) raises OverflowError in Python (the fuzz test
    # of case files found it): the resolution check must refuse it as any too-large mesh
    spec = parse_container(container, Path("."))
    with pytest.raises(CaseError, match="would give about inf nodes"):
        mesh_sizes.check_resolution(spec, MeshOptions(h=1.0))
