"""The matched-accuracy search of benchmarks/vs_pypde.py (its pruning) and the exponential
integrator of benchmarks/exponential.py (its self-check on the linear problem).

The benchmark modules are loaded by path (benchmarks/ is not a package), with the thread
variables vs_pypde.py sets on import kept out of the rest of the suite.
"""

import importlib.util
import math
import os
import sys
from pathlib import Path
from unittest import mock

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module          # the benchmarks import each other by name
    spec.loader.exec_module(module)
    return module


with mock.patch.dict(os.environ):
    _load("spectral")
    vp = _load("vs_pypde")
    exponential = _load("exponential")


def _result(n: int, cpu_per: float, err: float, ok: bool = True):
    """A finished run of cost ``cpu_per`` whose |psi(0)| is 1 + err (the reference is 1)."""
    return vp.Result("fem-granular", "mode", n, f"n={n} cost {cpu_per:g}", 1.0, cpu_per,
                     cpu_per, psi0=1.0 + err, err=err, ok=ok)


def _candidates(results, ran):
    """Candidates that return the given results and note which ran (fresh keys)."""
    def make(r):
        def run():
            ran.append(r.setting)
            return (lambda: r), r
        return vp.Candidate(("test", id(r), r.setting), run)
    return [make(r) for r in results]


@pytest.fixture(autouse=True)
def _fresh_log():
    with mock.patch.object(vp, "LOG", []), mock.patch.object(vp, "_TRIED", {}):
        yield


def test_search_stops_a_ladder_dearer_than_the_limit():
    """Cheap to dear, none passing: the first failing setting that costs the limit or more
    ends the ladder, so the dearer ones are never run. Without a limit all run, as before."""
    ladder = [_result(8, c, 1e-2) for c in (0.1, 0.2, 0.4, 0.8)]
    ran = []
    assert vp.search(_candidates(ladder, ran), 1.0, 1e-3, 1, "t", limit=0.3) is None
    assert ran == [r.setting for r in ladder[:3]]
    ran.clear()
    vp._TRIED.clear()                   # the runs are cached: run them afresh
    assert vp.search(_candidates(ladder, ran), 1.0, 1e-3, 1, "t") is None
    assert len(ran) == 4


def test_search_keeps_a_pass_and_ignores_blown_up_runs():
    """A blown-up run (cheap: it stopped early) does not end the ladder; the first passing
    setting is returned even if it costs more than the limit (cheapest() compares it)."""
    ladder = [_result(8, 0.5, math.nan, ok=False), _result(8, 0.6, 5e-4)]
    ran = []
    got = vp.search(_candidates(ladder, ran), 1.0, 1e-3, 1, "t", limit=0.3)
    assert got is ladder[1] and len(ran) == 2


def test_over_grids_skips_and_stops_at_the_floor():
    """Grids coarse to fine: a skipped grid is not searched, the search goes on past a
    dearer grid while the floor (a lower bound on a grid's cost) is below the best so far,
    and stops at the first grid whose floor reaches it; the cheapest pass is kept."""
    cost = {8: None, 12: 0.5, 14: 0.3, 16: 0.9, 20: 0.4}
    floor = {8: 0.01, 12: 0.02, 14: 0.1, 16: 0.2, 20: 0.35}
    searched = []

    def best_at(n, bound):
        searched.append((n, bound))
        return None if cost[n] is None else _result(n, cost[n], 1e-4)

    best = vp.over_grids((8, 12, 14, 16, 20), best_at, lambda n: "space" if n == 8 else None,
                         floor=lambda n: floor[n])
    assert best.n == 14
    assert searched == [(12, math.inf), (14, 0.5), (16, 0.3)]      # 20: floor 0.35 >= 0.3


def test_over_grids_without_a_floor_stops_at_the_first_dearer_grid():
    """py-pde and the spectral code (no floor): the first grid dearer than the best so far
    ends the search, and a given limit (another order's best) counts as a best."""
    cost = {64: 0.2, 96: 0.3, 128: 0.1}
    searched = []

    def best_at(n, bound):
        searched.append(n)
        return _result(n, cost[n], 1e-4)

    assert vp.over_grids((64, 96, 128), best_at).n == 64 and searched == [64, 96]
    searched.clear()
    assert vp.over_grids((64, 96, 128), best_at, limit=0.1) is None and searched == [64]


def test_pypde_skip_scales_the_coarser_grids_error_by_h2():
    """A py-pde grid is skipped when the least error reached on a coarser grid, scaled by
    h^2, misses the threshold: 7.5e-4 on 65^2 predicts 8.5e-5 on 193^2 (passes 1e-4) and
    1.9e-4 on 129^2 (skipped)."""
    vp.LOG.append(vp.Result("py-pde", "mode", 64, "euler", vp.T_END["mode"], 1.0, 1.0,
                            err=7.5e-4))
    assert "1.9e-04" in vp.pypde_skip("mode", 128, 1e-4)
    assert vp.pypde_skip("mode", 192, 1e-4) is None
    assert vp.pypde_skip("oscillon", 128, 1e-4) is None        # another task: no estimate


def test_pypde_skip_trusts_rk4_over_a_cancellation():
    """The mode task's 65^2 grid: adaptive Euler at tol 1e-9 reaches 1.1e-5 by a
    cancellation of its space and time errors, RK4 (no time error to speak of) 4.4e-4.
    The estimate for a finer grid uses RK4's: 97^2 is skipped at 1e-5 (2.0e-4 predicted),
    where the Euler run alone would have predicted 4.9e-6 and searched it."""
    vp.LOG.append(vp.Result("py-pde", "mode", 64, "euler", vp.T_END["mode"], 1.0, 1.0,
                            err=1.1e-5, extra={"kind": "euler-adaptive"}))
    assert vp.pypde_skip("mode", 96, 1e-5) is None
    vp.LOG.append(vp.Result("py-pde", "mode", 64, "rk4", vp.T_END["mode"], 1.0, 1.0,
                            err=4.37e-4, extra={"kind": "rk-fixed"}))
    assert "2.0e-04" in vp.pypde_skip("mode", 96, 1e-5)


@pytest.mark.parametrize("scheme", exponential.SCHEMES)
def test_exponential_is_exact_on_the_linear_problem(scheme):
    """Explicit terms zero, P2 on 6 x 6 squares (169 nodes), dt = 2.5 to t = 100: an exact
    discrete Neumann eigenmode grows by exp(lambda_+ t) and a random state matches expm of
    the dense t M^-1 L, to round-off (measured 6.6e-14 and 1.3e-13; 1e-11 asserted: 40
    steps of dense transforms of 169 terms each). Checked to fail: the 2x2 blocks built
    with B2 on the mass and B0 on the stiffness give errors of order 1."""
    mode_err, expm_err = exponential.linear_check(scheme=scheme)
    assert mode_err < 1e-11
    assert expm_err < 1e-11


def test_a_threshold_no_tool_reached_says_why(capsys):
    """Each threshold ends with both ratio lines; where a tool reached no setting the line
    says which and why (the last skip or stop of its grid search)."""
    ours = dict(setting="P3 SBDF4 s=1 dt=1", n=16, side=48, err=5e-6, mass=0.0,
                cpu_per=0.004, wall_per=0.01, reps=1)
    row = dict(task="mode", threshold=1e-5, ours=ours, pypde=None,
               spectral=dict(ours, side=32, cpu_per=0.001), load=(5.0, 5.0, 5.0),
               why={"ours": "", "pypde": "grid n=256 skipped: py-pde spatial error about "
                    "3.1e-05", "spectral": ""})
    vp._print_matched([row])
    out = capsys.readouterr().out
    assert ("ratio py-pde / fem-granular: CPU n/a (py-pde reached no setting: grid n=256 "
            "skipped: py-pde spatial error about 3.1e-05)") in out
    assert "ratio spectral / fem-granular: CPU 0.25x" in out
