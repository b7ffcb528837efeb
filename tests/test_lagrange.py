"""Lagrange elements of order 1-4, on a curved disk and on a rectangle: exact Neumann
eigenvalues, their measured order of convergence, and the output sub-triangulation.

For the Neumann Laplacian the eigenvalue error of order-p elements falls as h^(2p) when the
wall is represented to order p (isoparametric elements on a curved wall). The slopes are
measured between two meshes whose h halves; the tolerances allow for the pre-asymptotic
meshes these tests can afford (measured slopes: disk 1.98, 3.97, 5.78, 7.47; rectangle
within 0.1 of 2p): a slope below 2p - 0.7 fails, which a polygonal wall (slope 2 at every
order) or mixed-up edge dofs (no convergence at all) cannot pass.
"""

import numpy as np
import pytest
from scipy.sparse.linalg import eigsh
from scipy.special import jnp_zeros
from skfem import asm

from fem_granular.curved_meshing import curved_mesh
from fem_granular.lagrange import space, straight, sub_triangles
from fem_granular.mesh_sizes import MeshOptions
from fem_granular.operators import mass_form, stiffness_form
from fem_granular.shapes import ContainerSpec

R = 20.0
N_EIG = 10
#: (order, coarse h, fine h): meshes where the error is above the eigensolver's round-off.
LEVELS = [(1, 2.0, 1.0), (2, 2.0, 1.0), (3, 4.0, 2.0), (4, 4.0, 2.0)]


def _disk_k2() -> np.ndarray:
    """The lowest nonzero Neumann eigenvalues of the disk, k^2 with J_m'(kR) = 0
    (m > 0 twice: cos and sin)."""
    k2 = [(z / R) ** 2 for m in range(8) for z in jnp_zeros(m, 3)
          for _ in range(1 if m == 0 else 2)]
    return np.sort(k2)[:N_EIG]


def _rect_k2(lx: float, ly: float) -> np.ndarray:
    k2 = [(m * np.pi / lx) ** 2 + (n * np.pi / ly) ** 2 for m in range(8) for n in range(8)]
    return np.sort(k2)[1:N_EIG + 1]


def _eigen_error(mesh, order: int, exact: np.ndarray) -> float:
    basis = space(mesh, order)
    M, K = asm(mass_form, basis), asm(stiffness_form, basis)
    w = np.sort(eigsh(K, k=N_EIG + 1, M=M, sigma=-1e-3, which="LM")[0])[1:]
    return float(np.max(np.abs(w - exact) / exact))


@pytest.mark.parametrize(("order", "h0", "h1"), LEVELS)
def test_disk_eigenvalues_converge_as_h_to_the_2p(order, h0, h1):
    spec, exact = ContainerSpec("disk", radius=R), _disk_k2()
    e0, e1 = (_eigen_error(curved_mesh(spec, MeshOptions(h=h), order), order, exact)
              for h in (h0, h1))
    slope = np.log2(e0 / e1)
    assert slope > 2 * order - 0.7, (e0, e1, slope)
    assert e1 < 2e-2 * 10.0 ** (-1.5 * (order - 1))   # and the error itself is small


@pytest.mark.parametrize(("order", "h0", "h1"), LEVELS)
def test_rectangle_eigenvalues_converge_as_h_to_the_2p(order, h0, h1):
    spec, exact = ContainerSpec("rectangle", lx=30.0, ly=20.0), _rect_k2(30.0, 20.0)
    e0, e1 = (_eigen_error(curved_mesh(spec, MeshOptions(h=h), order), order, exact)
              for h in (h0, h1))
    assert np.log2(e0 / e1) > 2 * order - 0.7, (e0, e1)


def test_a_straight_disk_caps_every_order_at_h2():
    """The reason for curved elements: P3 on straight triangles converges as h^2 only."""
    spec, exact = ContainerSpec("disk", radius=R), _disk_k2()
    errors = []
    for h in (2.0, 1.0):
        m = curved_mesh(spec, MeshOptions(h=h), 1)
        errors.append(_eigen_error(straight(m.vertices, m.triangles), 3, exact))
    assert 1.6 < np.log2(errors[0] / errors[1]) < 2.4


@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_sub_triangles_tile_the_curved_disk(order):
    """p^2 triangles an element, all counterclockwise, covering the disk to O((h/p)^2)."""
    basis = space(curved_mesh(ContainerSpec("disk", radius=R), MeshOptions(h=4.0), order),
                  order)
    tri = sub_triangles(basis)
    xy = basis.doflocs.T
    a, b, c = xy[tri[:, 0]], xy[tri[:, 1]], xy[tri[:, 2]]
    area = 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1])
                  - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    assert len(tri) == order ** 2 * basis.mesh.t.shape[1]
    assert area.min() > 0
    # chords of length l on a circle of radius R lose (2 pi R / l) l^3 / (12 R) = pi l^2 / 6
    # of its area; here l is at most the element size over p (1.5: gmsh's sizes vary)
    lost = np.pi * R ** 2 - area.sum()
    assert 0 < lost < 1.5 * np.pi * (4.0 / order) ** 2 / 6
    assert np.unique(tri).size == basis.N                      # every dof is a corner
