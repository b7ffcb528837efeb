"""Curved meshes of order 2-4 through the one meshing path: cached under a key that holds
the order, checked as written (corners by the mesh checks, the other nodes by
``mesh_checks.check_high_order``), sealed, and refused and made again when the cached file
is not as written; and a shape added as one class, meshed at orders 1 and 2.

Tolerances: a cached mesh is the written one, so the nodes compare exactly; the node
checks' own tolerances are those of ``mesh_checks.LATTICE_TOL`` and ``WALL_TOL`` (their
comments say why).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import meshio
import numpy as np
import pytest

from fem_granular import meshing
from fem_granular.curved_meshing import curved_mesh
from fem_granular.errors import CaseError, MeshError
from fem_granular.lagrange import CurvedMesh
from fem_granular.mesh_checks import LATTICE_TOL, WALL_TOL
from fem_granular.mesh_sizes import MeshOptions
from fem_granular.shapes import REGISTRY, ContainerSpec, parse_container
from fem_granular.triangulation import Mesh2D

DISK = ContainerSpec("disk", radius=6.0)
DOCS = Path(__file__).resolve().parents[1] / "docs" / "shapes.md"


def _counting_runner(monkeypatch) -> list:
    """Count the calls of the gmsh runner (and still run it)."""
    calls, real = [], meshing._run_gmsh
    monkeypatch.setattr(meshing, "_run_gmsh", lambda *a, **k: calls.append(a) or real(*a, **k))
    return calls


def _entry(cache: Path) -> Path:
    [path] = cache.glob("disk-*.msh")
    return path


@pytest.mark.parametrize("order", [2, 3, 4])
def test_a_second_build_of_a_curved_mesh_comes_from_the_cache(order, tmp_path, monkeypatch):
    opts = MeshOptions(h=1.5, order=order)
    first = meshing.build_mesh(DISK, opts, tmp_path)
    assert isinstance(first, CurvedMesh) and first.geo_order == order

    def no_gmsh(*args, **kwargs):
        raise AssertionError("gmsh was called for a cached mesh")

    monkeypatch.setattr(meshing, "_run_gmsh", no_gmsh)
    again = meshing.build_mesh(DISK, opts, tmp_path)
    np.testing.assert_array_equal(again.nodes, first.nodes)
    np.testing.assert_array_equal(again.triangles, first.triangles)


def test_the_cache_key_holds_the_order(tmp_path):
    paths = {p: meshing.generate_mesh(DISK, MeshOptions(h=1.5, order=p), tmp_path)
             for p in (1, 2, 3)}
    assert len(set(paths.values())) == 3
    cells = {p: {c.type for c in meshio.gmsh.read(str(path)).cells} for p, path in paths.items()}
    assert "triangle" in cells[1] and "triangle6" in cells[2] and "triangle10" in cells[3]


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _flip_a_node_byte(path: Path) -> None:
    # one byte in the binary node block: a coordinate changes, the file still reads
    data = bytearray(path.read_bytes())
    start = data.index(b"$Nodes") + 200
    data[start] ^= 0x01
    path.write_bytes(bytes(data))


def _move_a_node(path: Path) -> None:
    # a whole, valid .msh written by meshio: one node moved, and no seal
    mesh = meshio.gmsh.read(str(path))
    mesh.points[len(mesh.points) // 2, :2] += 0.25
    meshio.gmsh.write(str(path), mesh, fmt_version="4.1", binary=True)


@pytest.mark.parametrize("corrupt", [_truncate, _flip_a_node_byte, _move_a_node])
def test_a_corrupted_cached_curved_mesh_is_refused_and_rebuilt(corrupt, tmp_path, monkeypatch):
    opts = MeshOptions(h=1.5, order=3)
    good = meshing.build_mesh(DISK, opts, tmp_path)
    path = _entry(tmp_path)
    written = path.read_bytes()
    corrupt(path)
    assert path.read_bytes() != written
    calls = _counting_runner(monkeypatch)
    again = meshing.build_mesh(DISK, opts, tmp_path)
    assert len(calls) == 1                                  # made again, not used
    np.testing.assert_array_equal(again.nodes, good.nodes)
    assert path.read_bytes() == written                     # the entry is whole again
    assert meshing._intact(path)


def test_a_cached_mesh_left_alone_is_intact(tmp_path):
    meshing.generate_mesh(DISK, MeshOptions(h=1.5, order=2), tmp_path)
    assert meshing._intact(_entry(tmp_path))
    assert not meshing._intact(tmp_path / "missing.msh")


@pytest.mark.parametrize("spec", [
    ContainerSpec("disk", radius=6.0),
    ContainerSpec("annulus", r_inner=2.0, r_outer=5.0),
    ContainerSpec("stadium", lx=3.0, radius=2.5),
    ContainerSpec("sector", radius=6.0, angle=120.0),
    ContainerSpec("rectangle", lx=6.0, ly=4.0),
], ids=lambda s: s.shape)
@pytest.mark.parametrize("order", [2, 4])
def test_gmsh_curved_meshes_pass_the_high_order_check(spec, order, tmp_path):
    mesh = meshing.build_mesh(spec, MeshOptions(h=1.0, order=order), tmp_path)
    assert mesh.geo_order == order
    if spec.geometry.min_wall_radius() == math.inf:        # straight walls stay straight
        p1 = meshing.build_mesh(spec, MeshOptions(h=1.0), tmp_path)
        assert len(mesh.vertices) == len(p1.points)


def _run_with_moved_node(monkeypatch, tmp_path, move) -> None:
    """Mesh the disk at order 3 in this process, with ``move`` applied to the file as read
    back (nodes, cells, walls) before the checks."""
    real = meshing._written_mesh

    def moved(out, order):
        nodes, cells, walls = real(out, order)
        nodes = nodes.copy()
        move(nodes, cells, walls)
        return nodes, cells, walls

    monkeypatch.setattr(meshing, "_written_mesh", moved)
    meshing._run_gmsh(DISK, MeshOptions(h=1.5, order=3), tmp_path / "disk.msh")


def test_a_wall_node_off_the_wall_is_refused(monkeypatch, tmp_path):
    def onto_the_chord(nodes, cells, walls):
        lines = walls[0][0]
        a, b, mid = lines[0, 0], lines[0, 1], lines[0, 2]  # line4: ends, then edge nodes
        nodes[mid] = nodes[a] + (nodes[b] - nodes[a]) / 3   # where a straight edge has it

    with pytest.raises(MeshError, match="from the wall"):
        _run_with_moved_node(monkeypatch, tmp_path, onto_the_chord)


def test_a_node_off_its_lattice_point_is_refused(monkeypatch, tmp_path):
    def off_the_lattice(nodes, cells, walls):
        wall = {int(n) for lines, _ in walls for n in lines.ravel()}
        inner = next(c for c in cells if not wall & set(map(int, c)))
        nodes[inner[3]] += 1e-4 * 12.0        # 1e-4 of the extent, far above LATTICE_TOL

    with pytest.raises(MeshError, match="lattice puts it"):
        _run_with_moved_node(monkeypatch, tmp_path, off_the_lattice)


def test_the_checks_pass_an_unmoved_mesh(monkeypatch, tmp_path):
    _run_with_moved_node(monkeypatch, tmp_path, lambda *a: None)
    assert meshing._intact(tmp_path / "disk.msh")
    assert 1e-12 < LATTICE_TOL < WALL_TOL < 1e-5


def test_a_file_container_gets_straight_elements_from_its_cached_p1_mesh(tmp_path, monkeypatch):
    (tmp_path / "square.geo").write_text(
        "Point(1) = {0, 0, 0, 1}; Point(2) = {3, 0, 0, 1}; Point(3) = {3, 2, 0, 1};\n"
        "Point(4) = {0, 2, 0, 1}; Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4};\n"
        "Line(4) = {4, 1}; Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1};\n")
    spec = parse_container({"shape": "file", "path": "square.geo"}, tmp_path)
    p1 = meshing.build_mesh(spec, MeshOptions(h=0.5), tmp_path / "cache")
    p2 = meshing.build_mesh(spec, MeshOptions(h=0.5, order=2), tmp_path / "cache")
    assert isinstance(p1, Mesh2D) and p2.geo_order == 2
    np.testing.assert_array_equal(p2.vertices, p1.points)
    assert len(list((tmp_path / "cache").glob("*.msh"))) == 1  # the one P1 mesh


def test_curved_mesh_refuses_a_file_container(tmp_path):
    (tmp_path / "m.msh").write_text("")
    spec = ContainerSpec("file", path=str(tmp_path / "m.msh"))
    with pytest.raises(ValueError, match="generated containers"):
        curved_mesh(spec, MeshOptions(h=1.0), 2)


# ------------------------------------------------------------------ a shape in one class


@pytest.fixture
def hexagon():
    """The example class of docs/shapes.md, defined (and so registered) here."""
    block = re.search(r"```python\n(.*?)```", DOCS.read_text(), re.S).group(1)
    namespace: dict = {}
    exec(compile(block, str(DOCS), "exec"), namespace)
    yield namespace["Hexagon"]
    REGISTRY.pop("hexagon", None)


def test_a_shape_added_as_one_class_is_meshed(hexagon, tmp_path):
    spec = parse_container({"shape": "hexagon", "radius": 4.0}, tmp_path)
    assert spec.describe() == "hexagon R=4" and spec.geometry == hexagon(4.0)
    area = 1.5 * math.sqrt(3.0) * 16.0
    mesh = meshing.build_mesh(spec, MeshOptions(h=0.5), tmp_path)
    p = mesh.points[mesh.triangles]
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    # straight walls: the triangles tile the hexagon to round-off
    assert 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]).sum() == pytest.approx(
        area, rel=1e-12)
    assert np.allclose(np.ptp(mesh.points, axis=0), [8.0, 4.0 * math.sqrt(3.0)])
    curved = meshing.build_mesh(spec, MeshOptions(h=0.5, order=2), tmp_path)
    assert curved.geo_order == 2 and len(curved.vertices) == len(mesh.points)
    with pytest.raises(CaseError, match="radius"):
        parse_container({"shape": "hexagon", "radius": -1.0}, tmp_path)
    with pytest.raises(CaseError, match="h = 5"):     # above the inradius 3.46
        meshing.build_mesh(spec, MeshOptions(h=5.0), tmp_path)


def test_the_wall_edge_limit_is_a_tenth_of_the_node_limit():
    # written out in shapes/file.py, which cannot import mesh_sizes when the package loads
    from fem_granular.mesh_sizes import MAX_NODES
    from fem_granular.shapes.file import MAX_WALL_EDGES

    assert MAX_WALL_EDGES == MAX_NODES // 10 == meshing.MAX_WALL_EDGES
