r"""The settled Fig. 2 oscillon of a disk of radius 40 against the exact finite-disk value
|psi(0)| = 0.50272677804 (``docs/numerics.md``), by ``benchmarks/settled.py``.

- The peak finder: on P2 elements a quadratic field is represented exactly, so the maximum
  of :math:`1 - |x - x_0|^2/4000` (positive on the disk) with :math:`x_0` between the nodes
  must come out 1 (to the Newton steps' round-off, 1e-12 here) where the nodal maximum is
  below it.
- P3 at h = 2 (1.3e4 dofs) is the cheapest setting that meets the target 1e-4 on a mesh
  no finer than h = 1: the settled peak (the Aitken limit of readings every 200 time units,
  SBDF2 dt = 4) was -2.5e-5 off in 11 s of CPU; P2 meets it only at h = 1 (+2.9e-5, 2.4e4
  dofs, 14 s; +4.4e-4 at h = 2). The bound is the target, 1e-4; the run must be settled
  (its limit within 2e-5 of the last reading) and keep its mass to 1e-11.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from fem_granular.case import load_case, with_overrides
from fem_granular.simulation import build

ROOT = Path(__file__).resolve().parents[1]


def _settled():
    spec = importlib.util.spec_from_file_location("settled", ROOT / "benchmarks/settled.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


settled = _settled()


def test_the_peak_of_a_p2_field_is_found_between_the_nodes():
    sim = build(with_overrides(load_case(settled.CASE), mesh={"h": 4.0, "order": 2}))
    x0 = np.array([0.731, -0.412])
    psi = (1.0 - np.sum((sim.ops.points - x0) ** 2, axis=1) / 4000.0) * np.exp(0.3j)
    assert np.abs(psi).max() < 1.0 - 1e-5
    assert abs(settled.fe_peak(sim)(psi) - 1.0) < 1e-12


def test_the_settled_p3_oscillon_at_h_2_is_within_1e_4_of_the_exact_value():
    out = settled.settle(3, 2.0, 4.0, say=lambda *_: None)
    assert abs(out["error"]) < 1e-4
    assert abs(out["remaining"]) < 2e-5
    assert abs(out["mass_drift"]) < 1e-11


@pytest.mark.slow
def test_the_settled_value_does_not_depend_on_the_step():
    """An IMEX fixed point is the semi-discrete steady state at any dt: P2 at h = 2, dt = 4
    and 2 settle to the same peak (measured 4.5e-8 apart, the Aitken limits' own
    tolerance; bound 5e-7)."""
    a, b = (settled.settle(2, 2.0, dt, say=lambda *_: None)["limit"] for dt in (4.0, 2.0))
    assert abs(a - b) < 5e-7
