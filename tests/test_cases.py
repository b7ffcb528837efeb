"""Every shipped case file is valid, builds, and takes its first steps cleanly."""

from pathlib import Path

import numpy as np
import pytest

from fem_granular.case import load_case
from fem_granular.controller import check_step, integrate, integrate_adaptive
from fem_granular.simulation import build

CASES = sorted((Path(__file__).resolve().parents[1] / "cases").glob("*.toml"))


def test_cases_are_shipped():
    assert len(CASES) >= 10


@pytest.mark.parametrize("path", CASES, ids=[p.stem for p in CASES])
def test_case_builds_and_steps(path):
    case = load_case(path)
    assert "Tsimring" in path.read_text() or "noise" in path.stem   # the paper reference
    sim = build(case)
    if sim.ladder is None:
        state, status = integrate(sim.stepper, sim.state, 3, mu=case.model.mu)
    else:   # adaptive cases: up to the first base step, from dt_min on
        state, status = integrate_adaptive(sim.stepper, sim.state, case.time.dt, sim.ladder,
                                           case.time.tol, mu=case.model.mu)
    assert status == "completed" and check_step(state, case.model.mu) is None
    assert np.abs(state.psi).max() > 0        # every case starts from a nonzero seed
