r"""The shapes package: the registry, every shape's measures against its mesh, the spec type,
and the circular sector (the shape added as one file) with its exact Neumann eigenmodes.

The sector's modes :math:`J_\nu(kr)\cos(\nu(\theta + \alpha/2))`, :math:`\nu = m\pi/\alpha`,
:math:`J_\nu'(kR) = 0` are checked three ways: the zeros of :math:`J_\nu'` against SciPy's
for whole orders, the mode's Rayleigh quotient on the mesh against :math:`k^2` (P1 error
:math:`O(h^2)`, so it must fall by about 4 when h halves), and a seeded mode's growth rate
against the dispersion relation, as ``tests/test_linear_growth.py`` does for the disk and
the rectangle.
"""

from __future__ import annotations

import copy
import math
import pickle
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import make_case
from scipy.special import jnp_zeros, jvp
from test_linear_growth import measured_growth, space_tolerance

from fem_granular import shapes
from fem_granular.case import case_to_toml, parse_case
from fem_granular.errors import CaseError
from fem_granular.mesh_sizes import MeshOptions, check_resolution
from fem_granular.meshing import build_mesh
from fem_granular.operators import assemble
from fem_granular.shapes import SHAPES, ContainerSpec, parse_container
from fem_granular.shapes.sector import bessel_derivative_zero
from fem_granular.theory import neutral_gamma

SECTOR = ContainerSpec("sector", radius=15.0, angle=120.0)
# One of each generated shape, with the sector twice (convex and re-entrant apex).
SPECS = {
    "disk": ContainerSpec("disk", radius=6.0),
    "rectangle": ContainerSpec("rectangle", lx=10.0, ly=6.0),
    "ellipse": ContainerSpec("ellipse", rx=4.0, ry=7.0),
    "annulus": ContainerSpec("annulus", r_inner=3.0, r_outer=7.0),
    "stadium": ContainerSpec("stadium", lx=6.0, radius=3.0),
    "polygon": ContainerSpec("polygon", vertices=((0, 0), (8, 0), (8, 6), (4, 2), (0, 6))),
    "sector-60": ContainerSpec("sector", radius=8.0, angle=60.0),
    "sector-270": ContainerSpec("sector", radius=8.0, angle=270.0),
}


@pytest.fixture(autouse=True)
def _private_cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("FEM_GRANULAR_MESH_CACHE", str(tmp_path_factory.mktemp("mesh-cache")))


@pytest.fixture(scope="module")
def meshes(tmp_path_factory):
    cache = tmp_path_factory.mktemp("shape-meshes")
    return {name: build_mesh(spec, MeshOptions(h=0.25), cache) for name, spec in SPECS.items()}


# ----------------------------------------------------------------------------- registry


def test_every_module_of_the_package_is_a_registered_shape():
    """Adding a shape is adding a module: each one (but base and spec) is found and named."""
    folder = Path(shapes.__file__).parent
    modules = {p.stem for p in folder.glob("*.py")} - {"__init__", "base", "spec"}
    owners = {cls.__module__.rsplit(".", 1)[1] for cls in shapes.REGISTRY.values()}
    assert owners == modules
    assert list(SHAPES) == sorted(SHAPES) and "sector" in SHAPES
    assert SHAPES["sector"] == ("radius", "angle") and SHAPES["disk"] == ("radius",)


# ----------------------------------------------------------------------------- measures


def wall_of(mesh):
    a, b = mesh.points[mesh.boundary_edges[:, 0]], mesh.points[mesh.boundary_edges[:, 1]]
    return a, b


@pytest.mark.parametrize("name", SPECS)
def test_measures_match_the_mesh(meshes, name):
    """Area, wall length and extent of each shape against its mesh at h = 0.25.

    The mesh is the polygon inscribed in the curved walls: its area and wall length fall
    short by the chord deficits, at most L h^2 / (12 R_min) and L h^2 / (24 R_min^2) for a
    curved wall of length L (factor 2 for edges somewhat longer than h); straight walls
    are exact to round-off. Ramanujan's ellipse perimeter is good to 4e-4 relative.
    """
    spec, mesh = SPECS[name], meshes[name]
    g = spec.geometry
    h, r_min = 0.25, g.min_wall_radius()
    p = mesh.points
    t = mesh.triangles
    e1, e2 = p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    a, b = wall_of(mesh)
    length = np.linalg.norm(b - a, axis=1).sum()
    curved = 0.0 if math.isinf(r_min) else g.perimeter()
    assert abs(area - g.area()) <= 2 * curved * h**2 / (12 * r_min) + 1e-9 * g.area()
    rel = 4e-4 if name == "ellipse" else 0.0
    assert abs(length - g.perimeter()) <= (2 * curved * h**2 / (24 * r_min**2)
                                           + (rel + 1e-9) * g.perimeter())
    # the wall nodes reach the bounding box (arcs between nodes bulge by < h^2 / (8 R))
    box = np.ptp(p, axis=0).max()
    assert g.extent() - (h**2 / (4 * r_min) if curved else 1e-9) <= box <= g.extent() + 1e-9
    # half_width is the inradius (but for polygons, where it is 2 A / P): the node farthest
    # from the wall is within h of the incentre, and no node is farther than the inradius
    # plus the chord deficit h^2 / (8 R) of the polygonal wall
    if name != "polygon":
        width, _ = g.half_width()
        deepest = max(segment_distances(p, a, b).min(axis=1))
        assert width - h <= deepest <= width + h**2 / (8 * r_min) + 1e-9


def segment_distances(p, a, b):
    """Distances (N, B) of points p from the segments a-b."""
    ab = b - a
    s = np.clip(np.einsum("nbk,bk->nb", p[:, None] - a[None], ab) / np.sum(ab * ab, axis=1),
                0.0, 1.0)
    return np.linalg.norm(p[:, None] - (a[None] + s[..., None] * ab[None]), axis=2)


@pytest.mark.parametrize("name", SPECS)
def test_scaling_multiplies_lengths_only(name):
    spec = SPECS[name]
    big = spec.scaled(3.0)
    assert big.shape == spec.shape
    assert big.area() == pytest.approx(9 * spec.area(), rel=1e-12)
    assert big.geometry.perimeter() == pytest.approx(3 * spec.geometry.perimeter(), rel=1e-12)
    assert big.extent() == pytest.approx(3 * spec.extent(), rel=1e-12)
    if spec.shape == "sector":
        assert big.angle == spec.angle
    assert parse_container(big.to_table(), Path.cwd()) == big


# ----------------------------------------------------------------------------- the spec


def test_container_spec_is_an_immutable_value():
    spec = ContainerSpec("sector", radius=10, angle=90)
    assert spec.radius == 10.0 and isinstance(spec.angle, float)
    assert spec.lx is None and spec.vertices is None       # another shape's parameter
    with pytest.raises(AttributeError):
        _ = spec.colour
    with pytest.raises(AttributeError):
        spec.radius = 3.0
    same = ContainerSpec("sector", radius=10.0, angle=90.0, lx=None)
    assert same == spec and hash(same) == hash(spec) and spec != ContainerSpec("disk", radius=10)
    assert pickle.loads(pickle.dumps(spec)) == spec == copy.deepcopy(spec)
    assert repr(spec) == "ContainerSpec('sector', radius=10.0, angle=90.0)"
    assert spec.describe() == "sector R=10 angle=90"


BAD_SECTORS = [
    ({"shape": "sector", "radius": 10}, "[container] angle missing; shape 'sector' needs "
                                        "radius, angle."),
    ({"shape": "sector", "radius": 10, "angle": 0}, "[container] angle must be a finite "
                                                    "number > 0; given 0."),
    ({"shape": "sector", "radius": 10, "angle": 360}, "[container] angle must be below 360 "
                                                      "degrees (a sector, 0 < angle < 360), "
                                                      "got angle = 360."),
    ({"shape": "sector", "radius": 10, "angle": 90, "lx": 1}, "[container] key(s) lx not "
                                                              "allowed for shape 'sector'"),
]


@pytest.mark.parametrize(("table", "text"), BAD_SECTORS)
def test_bad_sectors(table, text):
    with pytest.raises(CaseError) as err:
        parse_container(table, Path.cwd())
    assert str(err.value).startswith(text)


def test_resolution_check_uses_the_inradius():
    # a 60 degree sector of radius 9 has inradius 9 sin 30 / (1 + sin 30) = 3
    thin = ContainerSpec("sector", radius=9.0, angle=60.0)
    assert thin.geometry.half_width() == (pytest.approx(3.0, rel=1e-15), "inradius")
    check_resolution(thin, MeshOptions(h=2.99))
    with pytest.raises(CaseError, match=r"h = 3.1 is larger than the container \(sector R=9 "
                                        r"angle=60, inradius 3\)"):
        check_resolution(thin, MeshOptions(h=3.1))


# ----------------------------------------------------------------------------- eigenmodes


@pytest.mark.parametrize("nu", [0, 1, 2, 5])
def test_bessel_derivative_zeros_match_scipy_for_whole_orders(nu):
    mine = [bessel_derivative_zero(nu, j) for j in range(1, 6)]
    np.testing.assert_allclose(mine, jnp_zeros(nu, 5), rtol=1e-13)


@pytest.mark.parametrize("nu", [0.01, 0.75, 1.5, 4.5])
def test_bessel_derivative_zeros_are_zeros_and_in_order(nu):
    """Real zeros of J_nu' at 1e-14 relative, none skipped: J_nu' changes sign between
    consecutive ones only (checked on a grid 100 times finer than the scan)."""
    zeros = [bessel_derivative_zero(nu, j) for j in range(1, 5)]
    assert np.all(np.abs(jvp(nu, zeros)) < 1e-12)
    x = np.linspace(1e-3, zeros[-1] + 1e-9, 400_001)
    changes = x[1:][np.sign(jvp(nu, x[1:])) != np.sign(jvp(nu, x[:-1]))]
    np.testing.assert_allclose(changes, zeros, atol=2 * (x[1] - x[0]))


def rayleigh_quotient(spec, mode, h):
    mesh = build_mesh(spec, MeshOptions(h=h))
    ops = assemble(mesh.points, mesh.triangles)
    f = spec.geometry.eigenmode(mode, ops.points)
    return f @ (ops.K @ f) / (ops.m @ (f * f))


@pytest.mark.parametrize("mode", [(0, 1), (1, 2), (3, 1)])
def test_sector_modes_are_neumann_eigenfunctions(mode):
    """k_h^2 - k^2 = O(h^2) for an eigenfunction with the Neumann condition; a function
    that misses the condition on a side (a wrong nu or phase) would keep an O(1) error.
    The apex exponent nu = 1.5 and 4.5 (or 0) keeps the mode smooth enough for h^2."""
    k2 = SECTOR.geometry.eigenmode_wavenumber(mode) ** 2
    errors = [abs(rayleigh_quotient(SECTOR, mode, h) / k2 - 1) for h in (1.0, 0.5)]
    assert errors[1] < 0.02
    assert 3.0 < errors[0] / errors[1] < 5.0


@pytest.mark.parametrize("dgamma", [-0.03, 0.03], ids=["decaying", "growing"])
def test_sector_mode_grows_at_the_rate_of_the_dispersion_relation(dgamma):
    """The (1, 2) mode of the 120 degree sector of radius 15: nu = 1.5, k = 0.402."""
    table, mode = SECTOR.to_table(), (1, 2)
    k = SECTOR.geometry.eigenmode_wavenumber(mode)
    model = parse_case(make_case(table, 1.0, dt=1.0, t_end=1.0, initial={"psi": "flat"})).model
    gamma = float(neutral_gamma(k, model)) + dgamma
    rate, theory, theory_h, k_seen = measured_growth(table, mode, 0.5, gamma)
    assert k_seen == k
    assert np.sign(rate) == np.sign(dgamma)
    assert abs(rate - theory) < space_tolerance(k, 0.5, gamma)
    # as in test_linear_growth: against the discrete k_h only the time error is left
    assert abs(rate - theory_h) < 5e-5


def test_a_sector_case_round_trips_and_its_mode_is_checked():
    case = parse_case(make_case(SECTOR.to_table(), 1.0, dt=0.5, t_end=1.0,
                                initial={"psi": "eigenmode", "mode": [2, 1]}))
    assert case.container == SECTOR and case.initial.mode == (2, 1)
    assert parse_case(tomllib.loads(case_to_toml(case))) == case
    with pytest.raises(CaseError, match=r"\[initial\] mode on a sector must be two whole "
                                        r"numbers \[m, j\] for J_nu"):
        parse_case(make_case(SECTOR.to_table(), 1.0, dt=0.5, t_end=1.0,
                             initial={"psi": "eigenmode", "mode": [2, 0]}))
