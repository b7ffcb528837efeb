"""The roll and square seeds and the far-field density of ``[initial]`` (issue 15 parts 4, 5).

Synthetic checks, no time stepping, in the default suite (about 15 s, mostly meshing):

* ``psi = "rolls"`` / ``"squares"`` are what they claim: one or two standing waves at k_c
  (S(k) peaks at k_c in one or two directions at 0 and 90 degrees, the classifier's class),
  exactly on the phase of the growing linear mode, with the amplitude asked for and noise
  of the standard deviation asked for.
* ``rho = "far-field"``: rho = rho_far exactly where psi = 0, the mean is the documented
  mu_eff = rho_far <exp(-eta |psi|^2)>, and that mean agrees with the closed form of a
  Gaussian's deficit.

Slow (``-m slow``, about 4 min of wall on the loaded 2-core machine, 75 s of CPU): the
paper's L = 40 pair with the far field held keeps both oscillons (cases/fig4a_pair_farfield
shortened to t = 400); seeded squares give way to rolls at mu eta = 0.79 at the Eq. (A)
roll amplitude; seeded squares hold at mu eta = 1.465, epsilon = 0.05 at the amplitude of
Eq. (A) with the density's quintic coefficient kappa = 1/2 (docs/gallery.md, "Rolls against
squares, seeded").
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import make_case
from scipy.special import exp1

import fem_granular as fg
from fem_granular import analysis as A
from fem_granular.amplitude import fixed_points
from fem_granular.case import load_case, parse_case, with_overrides
from fem_granular.examples import example_path
from fem_granular.initial import density_note
from fem_granular.simulation import Simulation, build
from fem_granular.theory import supercriticality, threshold, unstable_phase

ETA = 2.78               # the Fig. 2 model of conftest.make_case
K_C = 0.30757112998459396
SIDE = 3 * 2 * math.pi / K_C   # three critical wavelengths: cos(k_c x') fits the walls


def _seed(kind: str, **initial) -> Simulation:
    return build(parse_case(make_case(
        {"shape": "rectangle", "lx": SIDE, "ly": SIDE}, 0.75, dt=0.5, t_end=1.0,
        initial={"psi": kind, **initial})))


@pytest.fixture(scope="module", params=["rolls", "squares"])
def seeded(request):
    sim = _seed(request.param, amplitude=0.2)
    result = A.analyze_frame(sim.mesh.points, sim.mesh.triangles, sim.state.psi,
                             sim.state.rho, sim.case.container, sim.case.model)
    return request.param, sim, result


def test_k_c_is_the_one_of_the_model():
    assert threshold(parse_case(make_case({"shape": "disk", "radius": 5.0}, 1.0, dt=0.5,
                                          t_end=1.0, initial={"psi": "flat"})).model
                     ).k_c == pytest.approx(K_C, rel=1e-15)


def test_wave_seeds_peak_at_k_c_in_their_directions(seeded):
    """k* within one natural bin 2 pi / L of k_c (the windowed peak cannot be placed
    better); the picked directions within the sector half-width (15 degrees) of 0 (rolls,
    wavevector along x) or of 0 and 90 (squares), each holding at least 15 % of the ring;
    and the class."""
    kind, _, r = seeded
    spec, dirs = r["spectrum"], r["directions"]
    assert abs(spec["k_star"] - K_C) <= spec["k_resolution"]
    angles = np.asarray(dirs["angles_deg"][:dirs["n_dominant"]])
    want = [0.0] if kind == "rolls" else [0.0, 90.0]
    assert dirs["n_dominant"] == len(want)
    off = [min(abs(a - w) % 180, 180 - abs(a - w) % 180) for a, w in
           zip(sorted(angles, key=lambda a: min(a, 180 - a)), want, strict=True)]
    assert max(off) <= dirs["half_width_deg"]
    assert r["classification"] == kind


def test_wave_seeds_are_exact_standing_waves_on_the_unstable_phase(seeded):
    """psi e^{-i phi_u} is real to round-off (phi_u = theory.unstable_phase(k_c)); its
    maximum is the amplitude (rolls: a crest on the wall x' = 0) or twice it (squares: the
    corner x' = y' = 0, where both waves crest), a node of every Gmsh rectangle; and it is
    a sum of cos(k_c x') and cos(k_c y'), checked by least squares on those two functions
    (residual at round-off, coefficients 0.2 and 0 or 0.2)."""
    kind, sim, _ = seeded
    rotated = sim.state.psi * np.exp(-1j * unstable_phase(K_C, sim.case.model))
    assert np.max(np.abs(rotated.imag)) < 1e-15
    top = 0.2 if kind == "rolls" else 0.4
    assert np.max(rotated.real) == pytest.approx(top, rel=1e-12)
    shifted = sim.ops.points - sim.ops.points.min(axis=0)
    basis = np.cos(K_C * shifted)
    coef, *_ = np.linalg.lstsq(basis, rotated.real, rcond=None)
    assert np.allclose(coef, [0.2, 0.0 if kind == "rolls" else 0.2], atol=1e-13)
    assert np.max(np.abs(basis @ coef - rotated.real)) < 1e-13


def test_wave_seed_noise_has_the_asked_standard_deviation():
    """The noisy seed minus the clean one: independent normal u and v of standard deviation
    0.01. With N ~ 7.7e3 nodes the sample deviation is within 1/sqrt(2N) = 0.8 % of it
    (one sigma); 5 % is six sigma."""
    clean, noisy = _seed("squares", amplitude=0.2), _seed("squares", amplitude=0.2,
                                                          noise=0.01, seed=3)
    d = noisy.state.psi - clean.state.psi
    for part in (d.real, d.imag):
        assert np.std(part) == pytest.approx(0.01, rel=0.05)
        assert abs(np.mean(part)) < 5 * 0.01 / math.sqrt(len(part))


def test_wave_seed_k_is_honoured():
    """k = 2 k_c: the S(k) peak moves there (within one bin)."""
    sim = _seed("rolls", amplitude=0.2, k=2 * K_C)
    r = A.analyze_frame(sim.mesh.points, sim.mesh.triangles, sim.state.psi, sim.state.rho,
                        sim.case.container, sim.case.model)
    assert abs(r["spectrum"]["k_star"] - 2 * K_C) <= r["spectrum"]["k_resolution"]


# ----------------------------------------------------------------------------- far field


def _far_field(shape: dict, amplitude: float, width: float, **initial):
    return build(parse_case(make_case(shape, 0.5, dt=0.5, t_end=1.0, initial={
        "psi": "gaussians", "rho": "far-field",
        "bumps": [{"x": 0.3, "y": -0.2, "amplitude": amplitude, "width": width}],
        **initial})))


@pytest.mark.parametrize("shape", [{"shape": "rectangle", "lx": 40.0, "ly": 40.0},
                                   {"shape": "disk", "radius": 20.0}], ids=["square", "disk"])
def test_far_field_density_and_mean(shape):
    r"""rho_far = 0.55 (not [model] mu = 0.527, so the default cannot pass for it):

    * where |psi| < 1e-8, exp(-eta |psi|^2) rounds to 1 (eta |psi|^2 < 3e-16), so rho is
      rho_far to round-off (more than half the nodes: the Gaussian is that small beyond
      r = 3.3 w = 10);
    * the lumped mean is rho_far <exp(-eta |psi|^2)>, the documented mu_eff, to round-off;
    * that mean against the continuum: the deficit of a Gaussian of amplitude A and width
      w is int (exp(-eta A^2 e^{-2 r^2/w^2}) - 1) dx = -(pi w^2/2) Ein(eta A^2),
      Ein(c) = E1(c) + ln c + gamma_Euler. The lumped (vertex) quadrature of this smooth,
      wall-free integrand was measured at 3e-14 (square) and 5e-14 (disk) relative to the
      deficit at w = 3, h = 0.5, falling faster than any power of h/w like a trapezoid
      rule's (1e-9 at w/h = 3.4); 1e-9 leaves room for another Gmsh version's mesh.
    """
    far, amp, width = 0.55, 0.6, 3.0
    sim = _far_field(shape, amp, width, rho_far=far)
    psi, rho, m = sim.state.psi, sim.state.rho, sim.ops.m
    quiet = np.abs(psi) < 1e-8
    assert quiet.sum() > len(psi) / 2
    assert np.max(np.abs(rho[quiet] - far)) <= 4 * np.finfo(float).eps * far
    area = m.sum()
    mean = (m @ rho) / area
    assert mean == pytest.approx(far * (m @ np.exp(-ETA * np.abs(psi) ** 2)) / area,
                                 rel=1e-14)
    c = ETA * amp**2
    deficit = -math.pi * width**2 / 2 * (exp1(c) + math.log(c) + np.euler_gamma)
    assert (mean * area - far * area) == pytest.approx(far * deficit, rel=1e-9)
    note = density_note(sim.case, sim.ops, sim.ops.integral(rho))
    assert "rho_far = 0.55" in note and f"mu_eff = {mean:.6g}" in note


def test_far_field_defaults_to_mu_and_other_kinds_keep_mu_as_the_mean():
    """No rho_far: the far field is [model] mu; rho = "equilibrium": the mean is mu
    (to round-off) and there is no note."""
    far = _far_field({"shape": "disk", "radius": 20.0}, 0.6, 3.0)
    quiet = np.abs(far.state.psi) < 1e-8
    assert np.allclose(far.state.rho[quiet], 0.527, rtol=1e-15, atol=0)
    eq = _far_field({"shape": "disk", "radius": 20.0}, 0.6, 3.0, rho="equilibrium")
    assert eq.ops.integral(eq.state.rho) / eq.ops.m.sum() == pytest.approx(0.527, rel=1e-14)
    assert density_note(eq.case, eq.ops, eq.mass0) is None


def test_oscillons_are_solved_at_the_far_field():
    """rho = "far-field" with rho_far = 0.524: the oscillon seeded is the radial solution
    whose far field is 0.524, not [model] mu = 0.527 (the same function of r at every node,
    to round-off), and its density is rho_far exp(-eta |psi|^2), its own slaved density.
    The two radial solutions differ by 0.0087 at r = 0 (|psi(0)| = 0.5501 against 0.5414),
    so the check can tell them apart."""
    from fem_granular.oscillon import FIG2, profile_function, solve

    profile = profile_function(solve(dataclasses.replace(FIG2, mu=0.524), R=40.0, h=0.1))
    sim = build(parse_case(make_case(
        {"shape": "rectangle", "lx": 40.0, "ly": 40.0}, 0.5, dt=0.5, t_end=1.0,
        initial={"psi": "oscillons", "rho": "far-field", "rho_far": 0.524,
                 "oscillons": [{"x": 1.5, "y": -2.0}]})))
    r = np.hypot(sim.ops.points[:, 0] - 1.5, sim.ops.points[:, 1] + 2.0)
    psi, rho = profile(r)
    assert np.max(np.abs(sim.state.psi - psi)) < 1e-14
    assert np.allclose(sim.state.rho, rho, rtol=1e-14, atol=0)
    other = profile_function(solve(FIG2, R=40.0, h=0.1))(r)[0]
    assert np.max(np.abs(other - psi)) > 5e-3


def test_shipped_far_field_cases_say_what_is_held():
    for name in ("fig4a_pair_farfield", "fig4b_triangle_farfield"):
        path = example_path(name)
        case = load_case(path)
        assert case.initial.rho == "far-field" and case.initial.rho_far is None
        assert "Which density is held" in open(path).read()
        back = with_overrides(case, initial={"rho_far": 0.52})
        assert back.initial.rho_far == 0.52


# ----------------------------------------------------------------------------- slow runs


def _pair_distance(result: dict) -> float:
    a, b = result["oscillons"]["items"][:2]
    return math.hypot(a["x_fit"] - b["x_fit"], a["y_fit"] - b["y_fit"])


@pytest.mark.slow
def test_far_field_pair_holds_in_the_papers_box():
    """cases/fig4a_pair_farfield.toml to t = 400 (about 30 s): two oscillons of opposite
    polarity at the end, their distance within 1.0 of its value at t = 0 (a fifth of the
    tail lobe's half-width; measured at P2 h = 1.5: 12.32 -> 12.63), and max|psi| within 5 %
    of the radial oscillon's 0.5414 (measured 0.5467; with the mean held instead,
    cases/fig4a_pair.toml, it falls by a quarter over the same time)."""
    case = with_overrides(load_case(example_path("fig4a_pair_farfield")),
                          time={"t_end": 400.0}, output={"save_every": 400.0})
    run = fg.run(case, write=False)
    first, last = (A.analyze_frame(f.points, f.triangles, f.fields["re_psi"]
                                   + 1j * f.fields["im_psi"], f.fields["rho"],
                                   case.container, case.model)
                   for f in (run.frames[0], run.frames[-1]))
    assert last["oscillons"]["count"] == 2
    assert (last["oscillons"]["n_positive"], last["oscillons"]["n_negative"]) == (1, 1)
    assert abs(_pair_distance(last) - _pair_distance(first)) < 1.0
    assert last["max_abs_psi"] == pytest.approx(0.5414, rel=0.05)


def _amplitudes(run, case) -> tuple[float, float]:
    """A and B of Eq. (A): the projections of Re(psi e^{-i phi_u}) on cos(k_c x') and
    cos(k_c y') with the lumped mass (orthogonal on a box of whole wavelengths)."""
    m, xy = run.ops.m, run.mesh.points - run.mesh.points.min(axis=0)
    f = (run.state.psi * np.exp(-1j * unstable_phase(K_C, case.model))).real
    cx, cy = np.cos(K_C * xy[:, 0]), np.cos(K_C * xy[:, 1])
    return float(m @ (f * cx) / (m @ cx**2)), float(m @ (f * cy) / (m @ cy**2))


@pytest.mark.slow
def test_squares_give_way_to_rolls_below_mu_eta_one():
    """mu eta = 0.79, epsilon = 0.020 (cases/seed_squares.toml with --set model.eta=1.5
    model.gamma=1.83089): Eq. (A) has rolls stable at A = sqrt(-eps/a) = 0.1903 and squares
    unstable (rate 0.006). The squares seed (A = B = 0.1245) becomes rolls by t = 2000
    (measured A = 0.1902, B = 0.004, stripe coherence 1.00; about 30 s of CPU). Asserted:
    the rolls class, A within 1 % of Eq. (A) (measured 0.05 %: the mesh and the harmonics
    of the full model), |B| < 0.02 (a tenth of A). The rolls seed stays rolls."""
    base = load_case(example_path("seed_squares"))
    for kind, amp, t_end in (("squares", 0.1245, 2000.0), ("rolls", 0.1903, 400.0)):
        case = with_overrides(base, model={"eta": 1.5, "gamma": 1.83089},
                              initial={"psi": kind, "amplitude": amp, "noise": 0.01,
                                       "seed": 1},
                              time={"t_end": t_end}, output={"save_every": t_end})
        run = fg.run(case, write=False)
        r = A.analyze_frame(run.mesh.points, run.mesh.triangles, run.state.psi,
                            run.state.rho, case.container, case.model)
        a, b = _amplitudes(run, case)
        assert r["classification"] == "rolls"
        assert abs(a) == pytest.approx(0.1903, rel=0.01) and abs(b) < 0.02


def _squares_amplitude(eps: float, mu: float, eta: float, kappa: float) -> float:
    """The upper squares branch of Eq. (A) with quintic coefficient kappa."""
    (sq,) = [f for f in fixed_points(eps, mu, eta, kappa) if f.kind == "squares"]
    return sq.A


@pytest.mark.slow
def test_squares_hold_where_the_density_quintic_says():
    """cases/seed_squares.toml to t = 800 (about 12 s of CPU): mu eta = 1.465, epsilon =
    0.050, where the printed Eq. (A) (kappa = 2) has squares unstable (rate 0.020, so they
    would be gone by t = 800) and the density's quintic terms (kappa = 1/2) have them
    stable. The run keeps squares (class), A = B (the antisymmetric mode decays; measured
    |A - B| < 1e-4, asserted 1e-3) at the kappa = 1/2 amplitude (0.2768; measured 0.2767,
    asserted 1 %), 10 % above the kappa = 2 one (0.2499)."""
    case = with_overrides(load_case(example_path("seed_squares")), time={"t_end": 800.0},
                          output={"save_every": 800.0})
    eps = supercriticality(case.model)
    assert eps == pytest.approx(0.05, abs=1e-4)
    run = fg.run(case, write=False)
    r = A.analyze_frame(run.mesh.points, run.mesh.triangles, run.state.psi, run.state.rho,
                        case.container, case.model)
    a, b = _amplitudes(run, case)
    mu, eta = case.model.mu, case.model.eta
    assert r["classification"] == "squares"
    assert abs(a - b) < 1e-3
    assert a == pytest.approx(_squares_amplitude(eps, mu, eta, 0.5), rel=0.01)
    assert a > 1.05 * _squares_amplitude(eps, mu, eta, 2.0)
