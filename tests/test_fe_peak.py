"""The analysis' ``max_abs_psi`` at element orders 2-4 is the finite-element peak of
|psi_h|, not the largest dof value; at order 1 it stays the nodal maximum (exact there)."""

from __future__ import annotations

import numpy as np
import pytest
from skfem import MeshTri
from test_order_runs import _case

import fem_granular as fg
from fem_granular.analysis import AnalysisTracker, GridSampler, analyze_frame, analyze_run
from fem_granular.analysis.elements import _lattice, fe_peak, lattice_elements
from fem_granular.case import ModelParams
from fem_granular.lagrange import straight
from fem_granular.operators import assemble_lagrange
from fem_granular.runfolder import open_run
from fem_granular.shapes import ContainerSpec

CENTRE = np.array([2.37, 2.91])     # inside an element, on no dof of orders 2-4


def _lattice_space(order: int):
    """P2-P4 on a 6 x 5 square of 24 triangles; sorting their vertices turns half of them
    clockwise, so both orientations of the lattice are read."""
    m = MeshTri.init_tensor(np.linspace(0, 6, 5), np.linspace(0, 5, 4))
    return assemble_lagrange(straight(m.p.T, m.t.T, order), order)


def _dense_max(psi: np.ndarray, elements: np.ndarray, order: int, n: int = 240) -> float:
    """max |psi_h| over a lattice of order n in every element: the brute-force peak."""
    xi = np.array(_lattice(n), dtype=float) / n
    ref = np.array(_lattice(order), dtype=float) / order
    mon = [(a, b) for a in range(order + 1) for b in range(order + 1 - a)]
    V = np.column_stack([ref[:, 0] ** a * ref[:, 1] ** b for a, b in mon])
    S = np.column_stack([xi[:, 0] ** a * xi[:, 1] ** b for a, b in mon])
    return float(np.abs(psi[elements] @ np.linalg.solve(V.T, S.T)).max())


@pytest.mark.parametrize("order", [2, 3, 4])
def test_the_elements_are_read_back_from_the_lattice(order):
    """Every element's dofs sit at the affine images of the reference lattice points."""
    ops = _lattice_space(order)
    el = lattice_elements(ops.triangles, order)
    assert el.shape == (24, (order + 1) * (order + 2) // 2)
    lat = np.array(_lattice(order), dtype=float) / order
    xy = ops.points[el]
    v0, v1, v2 = (xy[:, _lattice(order).index(ij)] for ij in ((0, 0), (order, 0), (0, order)))
    expected = v0[:, None] + lat[None, :, :1] * (v1 - v0)[:, None] + lat[None, :, 1:] * (
        v2 - v0)[:, None]
    np.testing.assert_allclose(xy, expected, atol=1e-12)
    with pytest.raises(ValueError, match="not the lattices"):
        lattice_elements(ops.triangles[::-1], order)


@pytest.mark.parametrize("order", [2, 3, 4])
def test_the_peak_of_a_quadratic_off_the_dofs_is_found_exactly(order):
    """0.8 - 0.05 r^2 is in every space of order >= 2: its peak 0.8 at CENTRE, which no
    dof reaches (the nodal maximum is 1e-3 to 1e-2 below), comes out to rounding."""
    ops = _lattice_space(order)
    r2 = ((ops.points - CENTRE) ** 2).sum(axis=1)
    psi = (0.8 - 0.05 * r2) * np.exp(0.7j)
    el = lattice_elements(ops.triangles, order)
    assert np.abs(psi).max() < 0.8 - 1e-4
    assert fe_peak(psi, el, order) == pytest.approx(0.8, abs=1e-12)


@pytest.mark.parametrize("order", [2, 3, 4])
def test_the_peak_of_an_interpolated_gaussian_is_the_fields(order):
    """A Gaussian's interpolant: its maximum (not the Gaussian's) is what is reported. A
    brute-force search on a lattice of order 240 in every element can only be lower; its
    spacing (1.5/240) misses the top by at most |f''| s^2 / 4 ~ 2e-6 here (the tolerance)."""
    ops = _lattice_space(order)
    r2 = ((ops.points - CENTRE) ** 2).sum(axis=1)
    psi = 0.8 * np.exp(-r2 / 4.0) * np.exp(-0.3j)
    el = lattice_elements(ops.triangles, order)
    peak, dense = fe_peak(psi, el, order), _dense_max(psi, el, order)
    assert peak >= dense - 1e-12 and peak - dense < 2e-6
    assert peak > np.abs(psi).max() + 1e-4


def test_the_analysis_reports_the_peak_at_orders_2_4_and_the_node_at_order_1():
    ops = _lattice_space(3)
    r2 = ((ops.points - CENTRE) ** 2).sum(axis=1)
    psi = (0.8 - 0.05 * r2).astype(complex)
    rho = np.full(len(psi), 0.527)
    container = ContainerSpec("rectangle", lx=6.0, ly=5.0)
    params = ModelParams(gamma=1.8, omega=1.0, b=2.0, alpha=1.0, beta=1 / 2.78, mu=0.527)
    p3 = analyze_frame(ops.points, ops.triangles, psi, rho, container, params, order=3)
    assert p3["max_abs_psi"] == pytest.approx(0.8, abs=1e-12)
    # order 1 reads the same lattice as a P1 mesh: its nodal maximum, unchanged
    p1 = analyze_frame(ops.points, ops.triangles, psi, rho, container, params)
    assert p1["max_abs_psi"] == np.abs(psi).max()
    assert GridSampler.from_mesh(ops.points, ops.triangles).elements is None


def test_a_p3_run_analysed_live_and_from_its_folder_reports_the_fe_peak(tmp_path):
    """The tracker and the run folder's analysis agree, and at each frame the peak is the
    field's: above the largest dof value, and at or above the brute-force search on a lattice
    of order 240 in every element, which misses the top by up to |f''| s^2 / 2 ~ 7e-6 (the
    Gaussian of amplitude 1.5 and width 4 at t = 0, s = 2 / 240; the tolerance 1e-5)."""
    case = _case(tmp_path / "run", order=3)
    case["time"]["t_end"] = 5.0
    live = AnalysisTracker(case)
    fg.run(case, trackers=[live])
    _, rows = analyze_run(tmp_path / "run")
    assert [r["max_abs_psi"] for r in rows] == [r["max_abs_psi"] for _, r in live.results]
    run = open_run(tmp_path / "run")
    for k, row in enumerate(rows):
        fr = run.frame(k)
        el = lattice_elements(fr.triangles, 3)
        dense = _dense_max(fr.psi, el, 3)
        assert row["max_abs_psi"] > np.abs(fr.psi).max()
        assert dense - 1e-12 <= row["max_abs_psi"] < dense + 1e-5
