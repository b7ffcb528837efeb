"""The density at the start of a run at orders 2-4: an oscillon seed in a disk of its
radial extent has no holes at the wall, and a seed whose density dip the mesh does not
resolve is named at build.

A wall node of the R = 40 disk lies at r = 40 only to rounding (5-7 % of them up to 7e-15
beyond it), where the radial profile is 0. At gamma = 1.81 the profile has not decayed at
the wall (|psi| = 0.58 there), so those nodes were holes of one node in the seed; the
explicit drift of the first SBDF2 step over their gradients moved rho by 0.66 at P3 h = 2
(min 0.12) and by 0.84 at P3 h = 1, where it tripped the density guard (rho = -0.018).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from fem_granular.case import load_case, with_overrides
from fem_granular.simulation import build

CASES = Path(__file__).resolve().parents[1] / "cases"
CASE = CASES / "oscillon_disk.toml"


def _disk(h: float, order: int, **time):
    """The Fig. 2 disk case at gamma = 1.81 (the profile is 0.58 at the wall)."""
    return with_overrides(load_case(CASE), model={"gamma": 1.81},
                          mesh={"h": h, "order": order},
                          time={"t_end": 5.0, **time}, output={"save_every": 5.0})


def _steps(sim, steps: int) -> tuple[float, float]:
    """(largest |rho change| of one step, min rho) over the first ``steps`` SBDF2 steps."""
    state, change, low = sim.state, 0.0, float(sim.state.rho.min())
    for _ in range(steps):
        new = sim.stepper.step(state)
        change = max(change, float(np.abs(new.rho - state.rho).max()))
        low = min(low, float(new.rho.min()))
        state = new
    return change, low


@pytest.fixture(scope="module")
def p3_h4():
    return build(_disk(4.0, 3))


def test_the_wall_nodes_take_the_profile_at_the_wall(p3_h4):
    """Every dof at r = 40 to rounding gets the same |psi| (the profile at 40, to 1e-9:
    rounding of r only), none 0; P3 at h = 4 has 9 of its 189 such dofs beyond 40."""
    r = np.hypot(*p3_h4.ops.points.T)
    wall = np.abs(r - 40.0) < 1e-9
    assert (r[wall] > 40.0).any()              # the case the test is about is present
    a = np.abs(p3_h4.state.psi[wall])
    assert a.min() > 0.5 and np.ptp(a) < 1e-9


def test_the_first_multistep_step_does_not_kick_the_density(p3_h4):
    """P3 h = 4: the largest change of rho over the first two steps is 0.007 (0.37 with
    the holes, min rho 0.28); 0.05 leaves room for the ordinary relaxation."""
    change, low = _steps(p3_h4, 2)
    assert change < 0.05 and low > 0.3


@pytest.mark.slow
def test_p3_h1_at_gamma_181_passes_the_density_guard():
    """The reported case: P3 h = 1, dt = 0.5 (53,137 dofs, ~15 CPU-s): six steps, rho
    stays above 0.32 (it was -0.018 at step 2)."""
    change, low = _steps(build(_disk(1.0, 3)), 6)
    assert change < 0.05 and low > 0.3


@pytest.mark.parametrize(("order", "h", "named"), [(3, 5.0, True), (3, 2.5, False)])
def test_an_unresolved_density_dip_is_named_at_build(order, h, named, caplog):
    """The square's Gaussian seed (A = 1.5, w = 4: rho down to 0.002 of its far field):
    at P3 h = 5 its discrete zero-flux density dips to -4.7e-3 and the first SBDF2 step
    (dt = 0.5) reaches rho = -1.9e-3, at dt = 0.125 -3.3e-4, so the build says so and
    names [mesh] h; at h = 2.5 (positive, 9.3e-4) it says nothing."""
    case = with_overrides(load_case(CASES / "oscillon_square.toml"),
                          mesh={"h": h, "order": order}, time={"t_end": 1.0},
                          output={"save_every": 1.0})
    with caplog.at_level(logging.WARNING, logger="fem_granular"):
        build(case)
    said = [r.getMessage() for r in caplog.records if "density dip" in r.getMessage()]
    assert bool(said) == named
    if named:
        assert "[mesh] h" in said[0] and "order = 3" in said[0] and "-0.00472" in said[0]
