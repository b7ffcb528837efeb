"""Newton's method, the spectrum and the continuation on the mesh at orders 2 and 3
(fem_granular.steady, fem_granular.branch) against the exact finite-disk oscillon of the
radial solver: Fig. 2's oscillon in the disk of radius 40 at fixed mass, started from the
initial state of the shipped ``cases/oscillon_disk.toml`` (P3, h = 2) at other orders and
mesh sizes (docs/steady.md, section 7). The commands at orders 2 and 3 on a coarse disk
are the fast tests; the validations are slow (Newton at P3 h = 2 is 30 CPU-s)."""

import json

import numpy as np
import pytest
from test_settled import settled

import fem_granular as fg
from fem_granular import cli
from fem_granular import oscillon as osc
from fem_granular import steady as st
from fem_granular.case import load_case, with_overrides
from fem_granular.oscillon.modes import mode_spectrum

CASE = "cases/oscillon_disk.toml"
#: The fold of the fixed-mass radial branch in gamma at R = 40 (tests/test_branch.py).
GAMMA_FOLD_R40 = 1.79912533


def _case(order: int, h: float, **sections):
    return with_overrides(load_case(CASE), mesh={"h": h, "order": order}, **sections)


@pytest.fixture(scope="module", params=[2, 3])
def coarse_run(request, tmp_path_factory):
    """Two steps of the case at order 2 or 3 on a disk of h = 8 (445 and 976 dofs)."""
    folder = tmp_path_factory.mktemp(f"p{request.param}") / "run"
    fg.run(_case(request.param, 8.0, time={"t_end": 1.0},
                 output={"save_every": 1.0, "folder": str(folder)}))
    return folder


def _json(capsys, *argv: str) -> dict:
    assert cli.main(list(argv)) == 0
    return json.loads(capsys.readouterr().out)


def test_steady_and_continue_commands_at_orders_2_and_3(coarse_run, capsys):
    """On a P2 and a P3 run folder (its curved mesh.msh, triangle6 or triangle10, read
    back): ``fem-granular steady RUN --json`` finds a steady state (residual < 1e-10) of
    the frame's mass, and ``fem-granular continue RUN --to 1.8005 --json`` lands on the
    target with every point at that mass; P2 runs ``continue``, whose start is the same
    Newton, and P3 ``steady`` (3 and 2.3 CPU-s; both commands at both orders took 10).
    At h = 8 the state is a coarse
    oscillon: this checks the commands, not the accuracy; the slow tests below do that."""
    sim, _, rho = st.start_simulation(coarse_run)
    mass = sim.ops.integral(rho)
    if sim.ops.order == 3:
        data = _json(capsys, "steady", str(coarse_run), "--eigs", "2", "--json")
        assert data["residual"] < 1e-10 and len(data["eigenvalues"]) == 2
        assert data["mass"] == pytest.approx(mass, rel=1e-12)
        return
    branch = _json(capsys, "continue", str(coarse_run), "--to", "1.8005", "--ds", "0.1",
                   "--eigs", "0", "-o", str(coarse_run.parent / "branch"), "--json")
    assert branch["stopped"] == "reached"
    assert branch["points"][-1]["gamma"] == pytest.approx(1.8005, abs=1e-12)
    assert all(p["mass"] == pytest.approx(mass, rel=1e-10) for p in branch["points"])


@pytest.fixture(scope="module")
def newton_states():
    """Newton (and 10 eigenvalues) from the case's initial state at P2 and P3, h = 3 and
    2: ``{(order, h): (SteadyState, peak of |psi_h|, integral of mu)}``."""
    out = {}
    for order in (2, 3):
        for h in (3.0, 2.0):
            sim = st.start_simulation(_case(order, h))[0]
            s = st.solve(sim.pde, sim.state.U, sim.state.rho, eigs=10)
            out[order, h] = (s, settled.fe_peak(sim)(s.psi),
                             sim.pde.params.mu * sim.ops.m.sum())
    return out


@pytest.mark.slow
def test_newton_gives_the_exact_disk_oscillon_at_orders_2_and_3(newton_states):
    """The peak of the finite-element |psi_h| (benchmarks/settled.py's fe_peak) against
    the exact fixed-mass value 0.50272677804: errors +2.263e-3, +4.451e-4 at P2 h = 3, 2
    and -1.204e-4, -2.472e-5 at P3 (the settled time runs of docs/numerics.md give
    +4.35e-4 and -2.47e-5 at h = 2). From h = 3 to 2 they fall by 5.1 (P2) and 4.9 (P3);
    the elements' O(h^(p+1)) would be 3.4 and 5.1, and the meshes are not nested, so the
    bounds are ratios above 3.0 and 4.0, and at h = 2 errors below 1e-3 (P2) and 5e-5 (P3).
    Every state is a steady state (residual < 1e-10) at the case's mass (mu times the
    area, to 1e-12)."""
    for (order, h), (s, _, mass) in newton_states.items():
        assert s.residual < 1e-10 and s.mass == pytest.approx(mass, rel=1e-12), (order, h)
    err = {k: peak - settled.EXACT for k, (_, peak, _) in newton_states.items()}
    assert abs(err[2, 2.0]) < 1e-3 and abs(err[3, 2.0]) < 5e-5
    assert abs(err[2, 3.0] / err[2, 2.0]) > 3.0
    assert abs(err[3, 3.0] / err[3, 2.0]) > 4.0


@pytest.mark.slow
def test_eigenvalues_match_the_radial_modes_at_order_3(newton_states):
    """The 10 leading 2D eigenvalues at P3 are the translation pair (|lambda| < 1e-6;
    measured 2.0e-7 at h = 2), then the largest of the radial ``mode_spectrum`` for
    m = 0, 1, 1, 2, 2, 3, 3 (each m > 0 twice, cos and sin), in that order. At h = 2 they
    match to 1e-6 for m = 0 (measured 3.6e-7: the slowest to converge, as at P1) and 1e-7
    for m = 1-3 (measured 1.1e-8, 7.9e-9, 2.5e-9, 1.5e-9), and every error is smaller than
    at h = 3 (7.4e-6, 1.4e-7 / 6.7e-6, 3.7e-8, 3.8e-9)."""
    radial = osc.solve(osc.FIG2, R=40.0, h=0.05, mode=osc.FIXED_MASS)
    lam_m = [mode_spectrum(radial, m, k=4).eigenvalues[0].real for m in range(4)]
    expected = np.array([lam_m[0], lam_m[1], lam_m[1], lam_m[2], lam_m[2], lam_m[3], lam_m[3]])
    errors = {}
    for h in (3.0, 2.0):
        lam = newton_states[3, h][0].eigenvalues
        assert np.all(np.abs(lam[2:9].imag) < 1e-12)
        errors[h] = np.abs(lam[2:9].real - expected)
    assert np.all(np.abs(newton_states[3, 2.0][0].eigenvalues[:2]) < 1e-6)
    assert errors[2.0][0] < 1e-6 and np.all(errors[2.0][1:] < 1e-7)
    assert np.all(errors[2.0] < errors[3.0])


@pytest.mark.slow
def test_the_fold_in_gamma_matches_the_radial_fold_at_order_2():
    """The continuation in gamma of the case at P2, h = 3 and 2, from its initial state
    down past the lower fold: one fold, 6.26e-5 and 1.27e-5 below the fixed-mass radial
    fold of the same disk (P1 at h = 3: 2.8e-3, tests/test_branch.py), a ratio of 4.9
    (O(h^3) would be 3.4, h^4 5.1). Accepted: below the radial fold, by less than 3e-5 at
    h = 2, and a ratio above 3.0. 23 and 59 CPU-s."""
    below = {}
    for h in (3.0, 2.0):
        b = fg.continue_branch(_case(2, h), "gamma", 1.79, ds=0.1, eigs=0)
        assert b.stopped == "turned back" and len(b.folds) == 1
        below[h] = GAMMA_FOLD_R40 - b.folds[0].parameter
    assert 0.0 < below[2.0] < 3e-5 and below[3.0] / below[2.0] > 3.0
