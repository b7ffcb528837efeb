"""Every shipped case file is valid, builds, and takes its first steps cleanly.

Cases with more than :data:`NODE_LIMIT` unknowns (the large boxes of the bound-state
claims, up to 94k; building one takes 10-20 s on the shared machine) are built at a coarser
h that gives about that many (but a dof spacing h/p of at most lambda_c / 12 at order p)
in the default suite, which checks the same file, container, order, seed and step code; at
their own h they are built in the slow suite (``-m slow``: about 90 s for all of them).
"""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from fem_granular.case import load_case
from fem_granular.controller import integrate, integrate_adaptive
from fem_granular.simulation import build
from fem_granular.theory import threshold

CASES = sorted((Path(__file__).resolve().parents[1] / "cases").glob("*.toml"))
#: Above this estimated number of unknowns a case is built coarser in the default suite.
NODE_LIMIT = 10_000
#: ... but its dof spacing h/p (order p) never coarser than this fraction of the critical
#: wavelength 2 pi / k_c (1.7 at Fig. 2, where the oscillon core's half-width is 5.4; the
#: worm's 0.74 is its own h: at h = 1.07 its narrow seed drives rho negative within the
#: first steps).
COARSEST = 1 / 12


def _nodes(case) -> float:
    """Unknowns of a uniform triangulation of the container at order p: p^2 times its
    2 A / (sqrt(3) h^2) vertices (P3 at h = 3 on the 160 x 160 box: 29,600 against 30,385)."""
    return case.mesh.order**2 * 2 * case.container.area() / (math.sqrt(3) * case.mesh.h**2)


def _large(path: Path) -> bool:
    return _nodes(load_case(path)) > NODE_LIMIT


def coarse(case):
    """``case`` at about :data:`NODE_LIMIT` unknowns, its dof spacing at most
    ``COARSEST`` lambda_c, never finer than its own h."""
    k_c = threshold(case.model).k_c
    h = min(case.mesh.h * math.sqrt(_nodes(case) / NODE_LIMIT),
            case.mesh.order * COARSEST * 2 * math.pi / k_c if k_c > 0 else math.inf)
    if h <= case.mesh.h:
        return case
    return dataclasses.replace(case, mesh=dataclasses.replace(case.mesh, h=h))


def _build_and_step(case) -> None:
    sim = build(case)
    if sim.ladder is None:
        state, status = integrate(sim.stepper, sim.state, 3)
    else:   # adaptive cases: up to the first base step, from dt_min on
        state, status = integrate_adaptive(sim.stepper, sim.state, case.time.dt, sim.ladder,
                                           case.time.tol)
    assert status == "completed" and sim.stepper.check(state) is None
    assert np.abs(state.psi).max() > 0        # every case starts from a nonzero seed


def test_cases_are_shipped():
    assert len(CASES) >= 10


@pytest.mark.parametrize("path", CASES, ids=[p.stem for p in CASES])
def test_case_builds_and_steps(path):
    assert "Tsimring" in path.read_text() or "noise" in path.stem   # the paper reference
    _build_and_step(coarse(load_case(path)))


@pytest.mark.slow
@pytest.mark.parametrize("path", [p for p in CASES if _large(p)],
                         ids=[p.stem for p in CASES if _large(p)])
def test_large_case_builds_and_steps_at_its_own_h(path):
    _build_and_step(load_case(path))


@pytest.mark.slow
def test_fig2_case_relaxes_between_its_two_radial_oscillons():
    """cases/oscillon_disk.toml (P3, h = 2) checked by numbers, not only that it runs
    (about 10 s).

    The seed is the radial oscillon with its far field at density mu, |psi(0)| = 0.54142
    at R = 40 (docs/oscillons.md, section 2). The disk conserves its mass, so the state
    must relax towards the radial oscillon of this disk at fixed mass, |psi(0)| = 0.50273:
    |psi(0)| (the nodal maximum, for one oscillon at the centre) must fall monotonically
    once the seed has adjusted to the 2D mesh and stay strictly between the two radial
    values, and the mass must be conserved to round-off. The seed's nodal maximum is
    1.2e-3 below 0.54142 at P3 h = 2 (no dof at the centre; 6e-4 at P1 h = 0.5), inside
    the bound 2e-3. The adjustment takes the first few saved frames: the core drops by
    2e-3 in the first 10 time units and recovers by 1e-4 by t = 20 (the frames are 10
    apart), far above the slow relaxation's 1e-6 scale, so the monotone part starts at
    t = 30 (measured: each later frame 2.4e-4 to 3.4e-4 below the one before)."""
    r = run_case("oscillon_disk")
    psi0 = r.diagnostics["max_abs_psi"]
    assert abs(psi0[0] - 0.54142) < 2e-3             # the seed, at the dofs
    later = psi0[3:]
    assert np.all(np.diff(later) <= 1e-6), later      # relaxing, never rebounding
    assert 0.50273 < later[-1] < 0.54142 - 1e-3       # moved, but not past the fixed-mass one
    assert np.max(np.abs(r.diagnostics["mass_drift"])) < 1e-12


def run_case(name: str):
    from fem_granular.simulation import run

    return run(load_case(CASES[0].parent / f"{name}.toml"), write=False)
