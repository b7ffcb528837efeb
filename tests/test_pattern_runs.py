"""Short real runs whose outcome is fast, checked against theory or a physical bound.

Default suite (about 15 s on the shared 2-core machine):

* a flat state with noise stays flat just below threshold, and its norm obeys the bound of
  the linear theory;
* the paper's Fig. 4a pair (L = 40) keeps its distance over t = 100;
* the paper's Fig. 4b triangle (L = 40) cannot survive: with conserved mass its four
  deficits hold the far-field density above the highest one at which an oscillon exists at
  gamma = 1.8, so oscillons must disappear by the case's t_end = 400.

Slow (``-m slow``, 72 s wall measured on the shared machine): the pair in a 160 x 160 box,
where the far field stays below that density, stays bound at the tail's first lobe and
keeps its amplitude over t = 400.

Where the numbers come from: docs/oscillons.md (the radial Fig. 2 oscillon, its mass
deficit m = -24.12, its tail exponent p = -0.1429 + 0.3392i and the first negative lobe of
its projected tail at r = 12.39) and docs/gallery.md (the existence limit of the oscillon
in the far-field density at gamma = 1.8, rho0 < 0.5310, from the radial solver).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.linalg import expm

import fem_granular as fg
from fem_granular.analysis import analysed_frames, analyze_run
from fem_granular.runfolder import read_diagnostics

CASES = Path(__file__).resolve().parents[1] / "cases"
FIG2 = {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527}
#: First negative lobe of the Fig. 2 oscillon's tail, projected on the unstable phase.
LOBE = 12.39
#: Half the distance between two lobes of the tail, pi / Im p / 2 (Im p = 0.3392).
HALF_LOBE = math.pi / 0.3392 / 2
#: Mass deficit of one Fig. 2 oscillon and the far-field density above which no oscillon
#: exists at gamma = 1.8 (radial solver, R = 60, h = 0.2: found at 0.53096, not at 0.53101;
#: bisection in docs/make_gallery.py).
DEFICIT, RHO0_FOLD = 24.12, 0.5310


def _case(name: str, **time) -> dict:
    case = tomllib.loads((CASES / f"{name}.toml").read_text())
    case["time"].update(time)
    return case


def _pair_distances(folder: Path) -> list[tuple[float, list[int], float]]:
    """(t, polarities, refined distance) of every frame; NaN unless exactly two oscillons."""
    out = []
    for t, result, *_ in analysed_frames(folder):
        items = result["oscillons"]["items"]
        if len(items) == 2:
            (a, b) = items
            d = math.hypot(a["x_fit"] - b["x_fit"], a["y_fit"] - b["y_fit"])
            out.append((float(t), sorted(o["polarity"] for o in items), d))
        else:
            out.append((float(t), [], math.nan))
    return out


def _symbol(k2: float, p: dict) -> np.ndarray:
    """The 2 x 2 linear operator of (u, v) for a mode of wavenumber^2 k2 about psi = 0."""
    g, w, b, r = p["gamma"], p["omega"], p["b"], p["mu"]
    return np.array([[g - 1 - r - k2, -w + b * k2], [w - b * k2, -g - 1 - r - k2]])


def test_flat_state_stays_flat_below_threshold(tmp_path):
    """gamma = 1.8 < gamma_c = 1.813 (inside the oscillon window, so the flat state is
    only linearly stable there): noise of amplitude 0.01 in a 40 x 40 square (h = 1).

    Bound: in the modes of the discrete Neumann Laplacian (M-orthonormal), each (u, v) pair
    evolves by exp(J(k^2) t), so ||psi(t)||_M <= max_k ||exp(J(k^2) t)||_2 ||psi(0)||_M for
    the linear problem; the cubic term only damps, and rho - mu = O(mu eta |psi|^2) ~ 5e-3
    here. 10 % is allowed for that and for the SBDF2 time error at dt = 0.5 (the slowest
    modes decay at rate 0.0145, their step error is ~ (0.0145 dt)^2 per step). The bound is
    0.23 of the initial norm at t = 100 (the near-critical rate lambda_+(k_c) = -0.0145)."""
    case = {"model": dict(FIG2), "container": {"shape": "rectangle", "lx": 40.0, "ly": 40.0},
            "mesh": {"h": 1.0},
            "initial": {"psi": "noise", "amplitude": 0.01, "seed": 3, "rho": "equilibrium"},
            "time": {"scheme": "sbdf2", "dt": 0.5, "t_end": 100.0, "shift": 1.0},
            "output": {"folder": "unused", "save_every": 25.0}}
    folder = tmp_path / "flat"
    fg.run(case, folder=folder)
    diag = read_diagnostics(folder)
    k2_max = 4 * (math.pi / 0.5) ** 2      # well beyond the mesh's largest k^2 ~ (pi/h)^2
    k2 = np.concatenate([np.linspace(0, 1, 2001), np.linspace(1, k2_max, 200)])
    for t, norm in zip(diag["t"], diag["l2_psi"], strict=True):
        growth = max(np.linalg.norm(expm(_symbol(q, FIG2) * t), 2) for q in k2)
        assert norm <= 1.1 * growth * diag["l2_psi"][0], t
    summary, _ = analyze_run(folder, frames="last")
    assert summary["classification"] == "flat" and summary["max_abs_psi"] < 0.01


def test_fig4a_pair_keeps_its_distance_over_t_100(tmp_path):
    """cases/fig4a_pair.toml (the paper's L = 40) to t = 100: the pair stays a pair of
    opposite polarity, and its distance stays within 1.0 of where it started. Why 1.0: a
    bound pair sits in the first lobe of its partner's tail (at 12.39), which extends
    pi / (2 Im p) = 4.6 to either side; a pair not held there would slide down the lobe
    towards its edge. 1.0 is a fifth of that (the L = 40 pair weakens as the far field
    rises, so it need not sit still; see docs/gallery.md)."""
    folder = tmp_path / "pair"
    fg.run(_case("fig4a_pair", t_end=100.0), folder=folder)
    track = _pair_distances(folder)
    d0 = track[0][2]
    assert abs(d0 - LOBE) < HALF_LOBE     # seeded 12 apart, in the lobe
    for t, pols, d in track:
        assert pols == [-1, 1], t
        assert abs(d - d0) <= 1.0, (t, d)


def test_fig4b_triangle_cannot_survive_in_the_paper_box(tmp_path):
    """cases/fig4b_triangle.toml (L = 40, mass conserved): four oscillons of deficit 24.1
    each would hold the far-field density near 0.527 + 4 x 24.1 / 1600 = 0.587, far above
    the highest far field at which any oscillon exists at gamma = 1.8 (0.5310). So the
    state must lose oscillons by t_end = 400, and its mass stay conserved (1e-12)."""
    assert FIG2["mu"] + 4 * DEFICIT / 1600 > RHO0_FOLD + 0.05
    folder = tmp_path / "triangle"
    fg.run(_case("fig4b_triangle"), folder=folder)
    summary, rows = analyze_run(folder, frames="all")
    assert rows[0]["n_oscillons"] == 4
    assert summary["oscillons"]["count"] < 4
    assert summary["max_abs_mass_drift"] < 1e-12


@pytest.mark.slow
def test_pair_in_a_large_box_stays_bound(tmp_path):
    """cases/fig4a_pair_L160.toml (P3, h = 3) to t = 400 (about 100 s wall at load 15): far field
    0.527 + 2 x 24.1 / 160^2 = 0.5289 < 0.5310, so single oscillons exist there. The pair
    stays within 1.0 of the tail's first lobe 12.39 (the same reason as above), keeps
    opposite polarity, and its amplitude after the seed's transient (t >= 100) changes by
    less than 5 % (a pair that decays, as in L = 40, loses 25 % over t = 400)."""
    assert FIG2["mu"] + 2 * DEFICIT / 160**2 < RHO0_FOLD
    folder = tmp_path / "pair_L160"
    fg.run(_case("fig4a_pair_L160", t_end=400.0), folder=folder)
    for t, pols, d in _pair_distances(folder):
        assert pols == [-1, 1] and abs(d - LOBE) <= 1.0, (t, d)
    _, rows = analyze_run(folder, frames="all")
    amp = {r["t"]: r["max_abs_psi"] for r in rows}
    assert abs(amp[400.0] / amp[100.0] - 1) < 0.05
