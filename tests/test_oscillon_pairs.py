"""The pair measurement of the oscillon interaction law (fem_granular.pairs):
the trackers on fields with known centres, the velocity fit on a d(t) with a known
derivative, the case, and one short real run."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fem_granular import pairs as P
from fem_granular.analysis import lumped_mass
from fem_granular.case import parse_case
from fem_granular.errors import InputError
from fem_granular.initial import oscillon_profile
from fem_granular.mesh_sizes import MeshOptions
from fem_granular.meshing import build_mesh
from fem_granular.oscillon import FIG2
from fem_granular.oscillon.interaction import phase_sign
from fem_granular.shapes import ContainerSpec

H = 0.7


@pytest.fixture(scope="module")
def mesh():
    m = build_mesh(ContainerSpec("rectangle", lx=40.0, ly=24.0), MeshOptions(h=H))
    return m.points, lumped_mass(m.points, m.triangles)


@pytest.fixture(scope="module")
def profile():
    return P.RadialProfile.of(oscillon_profile(FIG2, 40.0, 0.1), 40.0)


def _bumps(points, centres, width):
    x, y = points.T
    return sum(np.exp(-((x - cx)**2 + (y - cy)**2) / width**2) for cx, cy in centres)


# Off the nodes and not mirror images of each other, so that nothing cancels by symmetry.
LEFT, RIGHT = (-6.13, 0.07), (6.41, -0.11)


def test_centroids_of_two_bumps_are_their_centres_far_below_a_mesh_size(mesh):
    # Width 2: |psi|^4 = exp(-4 r^2/4) has standard deviation 0.71, so the weight that
    # crosses x = 0 from a bump 6.1 away (8.6 deviations) is exp(-37), nothing: what is
    # left is the lumped (vertex) quadrature, exact for linear integrands, O(h^2 |D^2 g|)
    # per triangle, with the smooth part of the sum cancelling for a first moment
    # (int of a divergence). A node maximum errs by up to h/2; the tracker must resolve
    # 1e-2 (a drift of 1e-4 over a window of 100), so we ask for 1 % of h.
    points, mass = mesh
    psi = _bumps(points, [LEFT, RIGHT], 2.0)
    xl, yl, xr, yr = P.half_plane_centroids(points[:, 0], points[:, 1], mass, psi**2)
    assert abs(xl - LEFT[0]) < 0.01 * H and abs(xr - RIGHT[0]) < 0.01 * H
    assert abs(yl - LEFT[1]) < 0.01 * H and abs(yr - RIGHT[1]) < 0.01 * H
    # sub-mesh: a shift by a fifteenth of h shows in d to 1 % of itself (the quadrature
    # error changes by O(h^2/sigma^2) of the shift, and less after the cancellation)
    shift = H / 15
    moved = _bumps(points, [LEFT, (RIGHT[0] + shift, RIGHT[1])], 2.0)
    xr2 = P.half_plane_centroids(points[:, 0], points[:, 1], mass, moved**2)[2]
    assert (xr2 - xr) == pytest.approx(shift, rel=0.01)


def test_the_fit_returns_the_centres_of_an_exact_superposition(mesh, profile):
    # The model holds exactly, so the fit is limited by the profile table's interpolation
    # (6e-8 relative, RadialProfile) and the Gauss-Newton tolerance (1e-9): 1e-5 is a
    # hundred times those, and a thousandth of the starting errors of 0.3-0.5.
    points, mass = mesh
    x, y = points.T
    a = np.array([0.97 * np.exp(0.2j), -1.02 * np.exp(-0.1j)])
    psi = sum(ak * profile(np.hypot(x - c[0], y - c[1]))[0]
              for ak, c in zip(a, (LEFT, RIGHT), strict=True))
    start = np.array([[LEFT[0] + 0.5, LEFT[1] - 0.3], [RIGHT[0] - 0.4, RIGHT[1] + 0.3]])
    fit = P.fit_pair(points, mass, psi, profile, start)
    np.testing.assert_allclose(fit.centres, [LEFT, RIGHT], atol=1e-5)
    np.testing.assert_allclose(fit.amplitudes, a, atol=1e-5)
    assert fit.residual < 1e-5


def _synthetic_track(t, d, flags=()):
    zero = np.zeros_like(t)
    series = {n: zero.copy() for n in P.COLUMNS}
    series.update(t=t, x_left=-d / 2, x_right=d / 2, xf_left=-d / 2, xf_right=d / 2,
                  xp_left=-d / 2, xp_right=d / 2, psi_max=zero + 0.54)
    return P.PairTrack(12.0, "opposite", {"h": H}, series, list(flags))


def test_velocity_recovers_the_derivative_of_an_exponential_approach():
    # d = d_inf + a exp(-t/tau): the slope of a least-squares line over a symmetric window
    # W is d' + d''' W^2/40 + ..., relative error W^2/(40 tau^2) = 0.28 % for W = 100,
    # tau = 300; its value at the centre is d + d'' W^2/24 + ..., off by
    # a exp(-t/tau) W^2/(24 tau^2). Tolerances: 0.4 %, and 1.1 times the second bound.
    tau, a, window = 300.0, 2.0, 100.0
    t = np.arange(0.0, 1500.0 + 1e-9, 2.0)
    track = _synthetic_track(t, 12.0 + a * np.exp(-t / tau))
    d, ddot = P.velocity(track, skip=100.0, window=window)
    tc = np.arange(150.0, 1451.0, 50.0)   # the window centres: skip + W/2, then every W/2
    assert len(d) == len(tc)
    decay = a * np.exp(-tc / tau)
    np.testing.assert_allclose(ddot, -decay / tau, rtol=0.004)
    assert np.all(np.abs(d - (12.0 + decay)) <= 1.1 * decay * window**2 / (24 * tau**2))


def test_velocity_uses_a_track_only_until_a_third_structure_starts():
    t = np.arange(0.0, 1500.0 + 1e-9, 5.0)
    track = _synthetic_track(t, 22.0 + 1e-3 * t, ["third-oscillon"])
    track.series["psi_outside"] = np.where(t >= 700.0, 0.3, 0.15)
    assert P.clean_until(track) == 700.0
    d, ddot = P.velocity(track, skip=200.0, window=100.0)
    # windows centred 250, 300, ..., 650: the last one ends at 700
    np.testing.assert_allclose(d, 22.0 + 1e-3 * np.arange(250.0, 651.0, 50.0))
    np.testing.assert_allclose(ddot, 1e-3)
    # two cores closer than MERGE_DISTANCE after the skip end it too, before it they don't
    track = _synthetic_track(t, np.where(t < 100.0, 5.0, np.where(t < 900.0, 8.0, 5.0)))
    assert P.clean_until(track, skip=200.0) == 900.0


def test_pair_case_rejects_a_bad_phase_and_keeps_the_walls_a_margin_away():
    with pytest.raises(InputError, match="'like', 'opposite'"):
        P.pair_case(12.0, "same")
    with pytest.raises(InputError, match="d0"):
        P.pair_case(-1.0, "like")
    for d0, phase, margin in ((9.0, "opposite", 30.0), (29.0, "like", 25.0)):
        case = parse_case(P.pair_case(d0, phase, margin=margin), name="pair")
        lx, ly = case.container.lx, case.container.ly
        osc = case.initial.oscillons
        assert [(o.x, o.y) for o in osc] == [(-d0 / 2, 0.0), (d0 / 2, 0.0)]
        assert [o.polarity for o in osc] == [1, phase_sign(phase)]
        for o in osc:   # the nearest wall, of the four, is at least margin away
            nearest = min(lx / 2 - abs(o.x), ly / 2 - abs(o.y))
            assert nearest >= margin - 1e-12
        assert case.initial.rho == "far-field" and case.time.scheme == "sbdf2"


def test_json_round_trip_and_a_bad_file(tmp_path):
    t = np.arange(0.0, 400.0 + 1e-9, 2.0)
    track = _synthetic_track(t, 12.0 - 1e-3 * t)
    path = tmp_path / "pairs.json"
    P.write_pairs(path, [track], load_start=[1.0, 1.0, 1.0])
    header, [back] = P.read_pairs(path)
    assert header["load_start"] == [1.0, 1.0, 1.0] and header["thin"] == 20.0
    np.testing.assert_array_equal(back.t, np.arange(0.0, 401.0, 20.0))
    np.testing.assert_allclose(back.d, 12.0 - 1e-3 * back.t, rtol=0, atol=2e-7)  # rounded
    (tmp_path / "bad.json").write_text("{\"tracks\": [{}]}")
    with pytest.raises(InputError, match="bad.json"):
        P.read_pairs(tmp_path / "bad.json")


def test_a_short_real_pair_run_stays_on_its_axis_and_symmetric():
    # An opposite pair at 12 in a small box (walls 10 away; t = 20, h = 1). The seed is
    # the superposition of two radial profiles, so the fit's d is d0 at t = 0 to the fit's
    # accuracy (1e-5, as above). Both oscillons and the mesh are mirror images about
    # x = 0 only up to the unstructured mesh, whose asymmetry is O(h^2) in the
    # quadrature; against a mesh size 1 we allow 1e-2 for the centroids' asymmetry
    # |x_left + x_right| and |y| (a pair that moved sideways or a broken tracker is off
    # by O(1)), and the pair must keep two oscillons of amplitude near the radial 0.54.
    track = P.measure_pair(12.0, "opposite", margin=10.0, h=1.0, t_end=20.0, every=2.0,
                           skip=0.0)
    assert track.flags == []
    assert track.t[0] == 0.0 and track.t[-1] == 20.0 and len(track.t) == 11
    assert track.d_fit[0] == pytest.approx(12.0, abs=1e-5)
    s = track.series
    for left, right in (("x_left", "x_right"), ("xf_left", "xf_right"),
                        ("xp_left", "xp_right")):
        assert np.abs(s[left] + s[right]).max() < 1e-2
    assert max(np.abs(track.y_left).max(), np.abs(track.y_right).max()) < 1e-2
    assert np.all((0.5 < track.psi_max) & (track.psi_max < 0.62))
    assert np.all(s["psi_outside"] < P.THIRD_LEVEL)
    # the centroid and the peak agree with each other to a few tenths (both are pulled
    # by the partner's tail: docs); against d0 they are off by the superposition bias
    assert np.abs(track.d - track.d_peak).max() < 0.5
    assert math.isfinite(track.wall_time)


def test_radial_profile_table_matches_the_solution_between_its_points(profile):
    # the table's linear interpolation errs by |phi''| delta^2 / 8 < 1e-7 (delta = 0.005)
    f = oscillon_profile(FIG2, 40.0, 0.1)
    r = np.linspace(0.0013, 30.0, 777)
    np.testing.assert_allclose(profile(r)[0], f(r)[0], atol=1e-7)


@pytest.mark.slow
@pytest.mark.parametrize("phase, sign", [("opposite", -1), ("like", +1)])
def test_pairs_34_apart_move_as_the_law_says(phase, sign):
    """Two runs 34 apart to t = 700 (about 25 s of CPU each): there the law
    (fem_granular.oscillon.interaction, R = 60, h = 0.1) gives ddot = +1.37e-4 for a like
    pair and -1.37e-4 for an opposite one, between the rest distances 32.72 and 42.00, so
    the two phases must move apart in opposite directions at the same speed. Measured with
    the fitted centres after the transient (SKIP): within 20 % of the law, allowing the
    first-order truncation (|psi(17)|/|psi(0)| ~ 5 % at the partner's half distance) and
    the mesh (h = 0.7 against 0.5 changes the fit's ddot by up to 7 %); measured: opposite
    3-4 % below the law, like within 2 %."""
    from fem_granular.oscillon import solve
    from fem_granular.oscillon.interaction import interaction_law

    law = interaction_law(solve(FIG2, R=60.0, h=0.1))
    track = P.measure_pair(34.0, phase, t_end=700.0)
    assert not track.flags
    d, ddot = P.velocity(track, which="fit")
    assert len(d) >= 5
    predicted = law.velocity(d, phase)
    assert np.all(np.sign(ddot) == sign) and np.all(np.sign(predicted) == sign)
    assert np.allclose(ddot, predicted, rtol=0.2), (ddot, predicted)
