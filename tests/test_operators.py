"""The precomputed operators against scikit-fem assembling the same weak forms directly."""

import numpy as np
import pytest
from skfem import Basis, ElementTriP1, LinearForm, asm
from skfem.helpers import dot, grad

from fem_granular.case import ModelParams
from fem_granular.mesh_sizes import MeshOptions
from fem_granular.meshing import build_mesh
from fem_granular.operators import assemble, skfem_mesh
from fem_granular.pde import TsimringAranson
from fem_granular.shapes import ContainerSpec


@pytest.fixture(scope="module")
def mesh():
    return build_mesh(ContainerSpec("ellipse", rx=6.0, ry=4.0), MeshOptions(h=0.6))


@LinearForm
def drift_form(v, w):
    return w.rho * dot(grad(w.q), grad(v))


def test_drift_operator_equals_the_assembled_weak_form(mesh):
    ops = assemble(mesh.points, mesh.triangles)
    x, y = mesh.points.T
    rho, q = 1 + 0.3 * np.sin(x) * np.cos(0.7 * y), np.exp(-(x**2 + y**2) / 5)
    basis = Basis(skfem_mesh(mesh.points, mesh.triangles), ElementTriP1(), intorder=2)
    ref = asm(drift_form, basis, rho=basis.interpolate(rho), q=basis.interpolate(q))
    d = ops.drift(rho, q)
    assert np.allclose(d, ref, rtol=0, atol=1e-13 * np.abs(ref).max())
    # the sum over test functions vanishes for any data: the drift moves mass, never makes it
    assert abs(d.sum()) < 1e-13 * np.abs(d).sum()


def test_mass_and_stiffness(mesh):
    ops = assemble(mesh.points, mesh.triangles)
    e1, e2 = (mesh.points[mesh.triangles[:, i]] - mesh.points[mesh.triangles[:, 0]] for i in (1, 2))
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    assert ops.m.sum() == pytest.approx(area.sum(), rel=1e-13)
    assert ops.area.sum() == pytest.approx(area.sum(), rel=1e-13)
    assert np.abs(ops.K @ np.ones(ops.n_nodes)).max() < 1e-12
    x = mesh.points[:, 0]
    assert x @ (ops.K @ x) == pytest.approx(area.sum(), rel=1e-12)   # int |grad x|^2 = |Omega|


def test_linear_block_operator_acts_like_the_equations(mesh):
    """L_psi applied to (u, v) equals the weak form of the linear part written out."""
    p = ModelParams(gamma=1.7, omega=0.9, b=2.2, alpha=1.0, beta=0.5, mu=0.5)
    ops = assemble(mesh.points, mesh.triangles)
    pde = TsimringAranson(p, ops, shift=0.8)
    rng = np.random.default_rng(0)
    u, v = rng.standard_normal((2, ops.n_nodes))
    U = np.empty(2 * ops.n_nodes)
    U[0::2], U[1::2] = u, v
    out = pde.linear_psi() @ U
    m, K, s = ops.m, ops.K, 0.8
    assert np.allclose(out[0::2], m * ((p.gamma - 1 - s) * u - p.omega * v) - K @ u + p.b * (K @ v))
    assert np.allclose(out[1::2], m * (p.omega * u - (p.gamma + 1 + s) * v) - p.b * (K @ u) - K @ v)
    F_psi, F_rho = pde.explicit(U, np.full(ops.n_nodes, 0.5))
    assert np.allclose(F_psi[0::2], -m * (u**2 + v**2 + 0.5 - s) * u)
