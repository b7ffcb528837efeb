"""Pattern analysis (fem_granular.analysis) on synthetic fields with known answers, and a
short real run through ``fem-granular analyze``.

The fields are sampled at the nodes of real Gmsh meshes: a 60 x 60 square at h = 0.5 and a
disk of radius 30 at h = 0.75. Two parameter sets: the paper's Fig. 2 (k_c = 0.3076,
pi/k_c = 10.2, unstable phase 0.234) for the oscillons, and one with k_c = 0.63 (b = 2,
mu = 0.5, omega from k_c^2 = (omega b - 1 - mu)/(1 + b^2)) for the cellular patterns, whose
wavelength 10 puts six of them across the square. Tolerances and why:

* oscillon positions: a smooth isotropic bump's largest nodal value is at the node nearest
  its centre, within the circumradius of the triangle holding the centre, below h;
  distances between two of them are then within 2h.
* k*: within one natural bin 2 pi / L of the container (L the smaller side or the
  diameter, 2 pi / 60 = 0.105): the windowed peak cannot be located better than its own
  width. The parabolic refinement does better (measured errors below 0.01).
* directions: within half the ring's angular resolution, (2 pi / L) / (2 k) = 4.8 degrees
  at k = 0.63 (measured below 0.5 degrees).
* areas on the lumped mass: the indicator of a region is wrong only in the elements cut by
  its contour, so the error is at most perimeter x h / 2.

The whole file takes about 12 s on 2 cores (each mesh is generated once per session).
"""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

import fem_granular as fg
from fem_granular import analysis as A
from fem_granular import oscillon
from fem_granular.analysis.spectrum import _angle_between
from fem_granular.case import ModelParams
from fem_granular.cli import main
from fem_granular.mesh_sizes import MeshOptions
from fem_granular.meshing import build_mesh
from fem_granular.operators import assemble
from fem_granular.shapes import ContainerSpec
from fem_granular.theory import threshold, unstable_phase

FIG2 = ModelParams(gamma=1.8, omega=1.0, b=2.0, alpha=1.0, beta=1 / 2.78, mu=0.527)
K = 0.63
CELL = ModelParams(gamma=2.0, omega=(1.5 + 5 * K**2) / 2, b=2.0, alpha=1.0, beta=0.5, mu=0.5)
SQUARE = ContainerSpec("rectangle", lx=60.0, ly=60.0)
DISK = ContainerSpec("disk", radius=30.0)
L = 60.0  # the square's side and the disk's diameter
DOCS = Path(__file__).resolve().parents[1] / "docs" / "analysis.md"


class Frame:
    """A mesh with its sampler, and analyze_frame on nodal fields given as functions."""

    def __init__(self, container: ContainerSpec, h: float) -> None:
        self.container, self.h = container, h
        mesh = build_mesh(container, MeshOptions(h=h))
        self.points, self.triangles = mesh.points, mesh.triangles
        self.x, self.y = mesh.points.T
        self.sampler = A.GridSampler.from_mesh(mesh.points, mesh.triangles)

    def analyze(self, psi: np.ndarray, params: ModelParams) -> dict:
        rho = np.full(len(self.x), params.mu)
        r = A.analyze_frame(self.points, self.triangles, np.asarray(psi, dtype=complex),
                            rho, self.container, params, sampler=self.sampler)
        assert r["classification"] in A.CLASSES
        return r

    def along(self, degrees: float) -> np.ndarray:
        """The coordinate along the direction at ``degrees`` from the x axis."""
        a = math.radians(degrees)
        return math.cos(a) * self.x + math.sin(a) * self.y

    def bump(self, x0: float, y0: float, amplitude: complex, width: float) -> np.ndarray:
        return amplitude * np.exp(-((self.x - x0) ** 2 + (self.y - y0) ** 2) / width**2)


@pytest.fixture(scope="module")
def square() -> Frame:
    return Frame(SQUARE, 0.5)


@pytest.fixture(scope="module")
def disk() -> Frame:
    return Frame(DISK, 0.75)


def test_parameter_sets():
    assert threshold(CELL).k_c == pytest.approx(K, rel=1e-12)
    assert threshold(FIG2).k_c == pytest.approx(0.3076, abs=1e-4)


def test_lumped_mass_is_the_solvers(disk):
    ops = assemble(disk.points, disk.triangles)
    np.testing.assert_allclose(disk.sampler.mass, ops.m, rtol=1e-12)


# ----------------------------------------------------------------------------- oscillons


def test_triangle_bound_state_one_positive_three_negative(disk):
    """Fig. 4b's geometry: + at the centre, three - at distance 14 and 120 degrees apart.

    The outer ones are 14 sqrt(3) = 24.2 apart, beyond 1.3 x 14 = 18.2, so the coordination
    is 3 at the centre and 1 outside; 14 is above the separation 0.8 pi/k_c = 8.2.
    """
    phi = unstable_phase(threshold(FIG2).k_c, FIG2)
    d = 14.0
    centres = [(0.0, 0.0, 1.0)] + [(d * math.cos(math.radians(a)), d * math.sin(math.radians(a)),
                                    -1.0) for a in (90.0, 210.0, 330.0)]
    psi = sum(disk.bump(x0, y0, s * np.exp(1j * phi), 4.0) for x0, y0, s in centres)
    r = disk.analyze(psi, FIG2)
    osc = r["oscillons"]
    assert osc["count"] == 4 and osc["n_positive"] == 1 and osc["n_negative"] == 3
    assert osc["separation"] == pytest.approx(0.8 * math.pi / threshold(FIG2).k_c)
    for x0, y0, s in centres:
        (hit,) = [o for o in osc["items"] if math.hypot(o["x"] - x0, o["y"] - y0) < disk.h]
        assert hit["polarity"] == s
        assert hit["coordination"] == (3 if s > 0 else 1)
        assert hit["nn_distance"] == pytest.approx(d, abs=2 * disk.h)
        assert hit["amplitude"] == pytest.approx(1.0, abs=0.02)  # tails of the others < 1e-5
    assert osc["max_coordination"] == 3
    assert r["classification"] == "localized"


@pytest.fixture(scope="module")
def oscillon_profile():
    """The radial Fig. 2 oscillon (|psi(0)| = 0.541) as a function of the distance."""
    sol = oscillon.solve(FIG2, R=40.0, h=0.25)
    return lambda r: np.interp(r, sol.r, sol.psi.real) + 1j * np.interp(r, sol.r, sol.psi.imag)


def test_fig4_bound_states_in_a_40_square_are_localized(oscillon_profile):
    """Fig. 4a, b with the real oscillon profile, superposed at the first minimum of the
    tail's projection (r = 12.4): a +- pair and the 1 + 3 triangle, on the paper's L = 40.
    The pair leaves part of the box flat (active fraction 0.78 < 0.9); the triangle's
    tails fill it (0.99), but the box is under two wavelengths across and it holds only 4
    oscillons, a cluster (docs/analysis.md, Classes). The neighbours' tails shift
    each maximum (measured by up to 0.27, 0.4 on the distances), still within h and 2h."""
    frame = Frame(ContainerSpec("rectangle", lx=40.0, ly=40.0), 0.5)
    d = 12.4

    def state(centres):
        return sum(s * oscillon_profile(np.hypot(frame.x - x0, frame.y - y0))
                   for x0, y0, s in centres)

    pair = [(-d / 2, 0.0, 1.0), (d / 2, 0.0, -1.0)]
    triangle = [(0.0, 0.0, 1.0)] + [(d * math.cos(math.radians(a)),
                                     d * math.sin(math.radians(a)), -1.0)
                                    for a in (90.0, 210.0, 330.0)]
    for centres, coordination in ((pair, [1, 1]), (triangle, [3, 1, 1, 1])):
        r = frame.analyze(state(centres), FIG2)
        assert r["classification"] == "localized"
        items = r["oscillons"]["items"]
        assert len(items) == len(centres)
        for x0, y0, s in centres:
            (hit,) = [o for o in items if math.hypot(o["x"] - x0, o["y"] - y0) < frame.h]
            assert hit["polarity"] == s
            assert hit["nn_distance"] == pytest.approx(d, abs=2 * frame.h)
        assert sorted(o["coordination"] for o in items) == sorted(coordination)


def test_polarity_is_the_projection_on_the_unstable_phase(square):
    """Two bumps whose Re psi has the opposite sign of Re(psi exp(-i phi_u)) at the peak."""
    phi = unstable_phase(threshold(FIG2).k_c, FIG2)
    # projections cos(1.45) > 0 and cos(-1.7) < 0; Re psi has the other signs
    plus, minus = phi + 1.45, phi - 1.70
    assert math.cos(plus) < 0 < math.cos(minus)
    psi = square.bump(-15.0, 0.0, np.exp(1j * plus), 4.0) + square.bump(15.0, 0.0,
                                                                         np.exp(1j * minus), 4.0)
    items = sorted(square.analyze(psi, FIG2)["oscillons"]["items"], key=lambda o: o["x"])
    assert [o["polarity"] for o in items] == [1, -1]
    assert all(abs(o["y"]) < square.h for o in items)


def test_threshold_and_separation(square):
    """Threshold max(0.2, 0.5 max|psi|), about 0.5: a 0.3 bump is left out, a 0.6 one found;
    a 0.9 bump 0.6 separation from the 1.0 one is a distinct maximum but not an oscillon.

    The nodal maximum of the narrow (w = 1.5) bump is at least exp(-(h/w)^2) = 0.89."""
    sep = 0.8 * math.pi / threshold(FIG2).k_c
    psi = (square.bump(-10.0, 0.0, 1.0, 1.5) + square.bump(-10.0 + 0.6 * sep, 0.0, 0.9, 1.5)
           + square.bump(15.0, 15.0, 0.3, 2.0) + square.bump(15.0, -15.0, 0.6, 2.0))
    r = square.analyze(psi, FIG2)
    osc = r["oscillons"]
    assert r["max_abs_psi"] >= math.exp(-((square.h / 1.5) ** 2))
    assert osc["threshold"] == 0.5 * r["max_abs_psi"]
    found = [(round(o["x"]), round(o["y"])) for o in osc["items"]]
    assert found == [(-10, 0), (15, -15)]
    assert 0.6 * math.exp(-((square.h / 2.0) ** 2)) <= osc["items"][1]["amplitude"] <= 0.6


# ----------------------------------------------------------------------------- cellular


def _check_k(r: dict, k: float) -> None:
    spec = r["spectrum"]
    assert spec["k_resolution"] == pytest.approx(2 * math.pi / L)
    assert abs(spec["k_star"] - k) <= 2 * math.pi / L
    assert abs(spec["k_ratio"] - k / threshold(CELL).k_c) <= 2 * math.pi / L / K


def _check_angles(r: dict, expected: list[float]) -> None:
    tol = math.degrees(2 * math.pi / L / (2 * K))
    got = r["directions"]["angles_deg"][: len(expected)]
    for a in expected:
        assert min(_angle_between(a, g) for g in got) <= tol, (a, got)


@pytest.mark.parametrize(("where", "angle"), [("square", 0.0), ("square", 30.0), ("disk", 15.0)])
def test_rolls(where, angle, request):
    frame = request.getfixturevalue(where)
    r = frame.analyze(np.cos(K * frame.along(angle)), CELL)
    assert r["classification"] == "rolls"
    _check_k(r, K)
    _check_angles(r, [angle])
    assert r["directions"]["shares"][0] > 0.9
    assert r["patterned_fraction"] > 0.95  # the local mean of cos^2 is 1/2 everywhere


@pytest.mark.parametrize("angle", [0.0, 20.0])
def test_squares(square, angle):
    r = square.analyze(np.cos(K * square.along(angle)) + np.cos(K * square.along(angle + 90)),
                       CELL)
    assert r["classification"] == "squares"
    _check_k(r, K)
    _check_angles(r, [angle, angle + 90.0])
    assert r["patterned_fraction"] > 0.95


@pytest.mark.parametrize("angle", [0.0, 10.0])
def test_hexagons(square, angle):
    psi = sum(np.cos(K * square.along(angle + a)) for a in (0.0, 120.0, 240.0))
    r = square.analyze(psi, CELL)
    assert r["classification"] == "hexagons"
    _check_k(r, K)
    _check_angles(r, [angle, angle + 60.0, angle + 120.0])
    # |psi| > half its maximum only on 16 % of the area, the envelope on most of it
    assert r["peak_fraction"] < 0.2 and r["patterned_fraction"] > 0.9


def test_hexagons_on_the_disk(disk):
    psi = sum(np.cos(K * disk.along(a)) for a in (0.0, 120.0, 240.0))
    r = disk.analyze(psi, CELL)
    assert r["classification"] == "hexagons"
    _check_k(r, K)


def test_small_noise_is_flat_and_larger_noise_disordered(square):
    """Nodal noise of standard deviation s per component has max|psi| ~ s sqrt(2 ln N),
    0.044 at s = 0.01 on 17k nodes: below 0.1, flat. At s = 0.1 it passes the oscillon
    threshold at many nodes, but its envelope covers the container (not localized) and its
    spectrum is broad (ring share ~ 0.005 < 0.25): disordered."""
    rng = np.random.default_rng(3)
    noise = rng.standard_normal(len(square.x)) + 1j * rng.standard_normal(len(square.x))
    small = square.analyze(0.01 * noise, CELL)
    assert small["classification"] == "flat" and small["oscillons"]["count"] == 0
    large = square.analyze(0.1 * noise, CELL)
    assert large["oscillons"]["count"] > 0 and large["patterned_fraction"] > 0.9
    assert large["directions"]["ring_share"] < 0.05
    assert large["classification"] == "disordered"


def test_flat_field(square):
    r = square.analyze(np.zeros(len(square.x)), CELL)
    assert r["classification"] == "flat"
    assert r["oscillons"]["count"] == 0 and r["spectrum"]["k_star"] is None
    assert r["patterned_fraction"] == 0.0 and r["mass"] == pytest.approx(CELL.mu * L * L)
    json.dumps(r, allow_nan=False)  # undefined values are None, not NaN


def test_uniform_oscillation_with_k_c_zero(square):
    p = ModelParams(gamma=2.0, omega=1.0, b=0.5, alpha=1.0, beta=1.0, mu=0.5)  # omega b < 1 + mu
    assert threshold(p).k_c == 0.0
    r = square.analyze(np.full(len(square.x), 0.5 * np.exp(1j * unstable_phase(0.0, p))), p)
    assert r["classification"] == "uniform" and r["spectrum"]["k_ratio"] is None


def test_areas_of_a_gaussian_bump(square):
    r"""|psi| = exp(-r^2/w^2): |psi| > 1/2 inside r = w sqrt(ln 2); the local mean of |psi|^2
    (Gaussian of width sigma = lambda_c / 3) is a Gaussian of variance sigma^2 + w^2/4, above
    half its maximum inside r = sqrt(2 ln 2 (sigma^2 + w^2/4)). Both to perimeter x h / 2."""
    w = 4.0
    r = square.analyze(square.bump(0.0, 0.0, 1.0, w), FIG2)
    sigma = 2 * math.pi / threshold(FIG2).k_c / 3
    for key, radius in (("peak_fraction", w * math.sqrt(math.log(2))),
                        ("patterned_fraction", math.sqrt(2 * math.log(2) * (sigma**2 + w**2 / 4)))):
        tol = 2 * math.pi * radius * square.h / 2 / L**2
        assert abs(r[key] - math.pi * radius**2 / L**2) <= tol, key
    assert r["classification"] == "localized"


# ----------------------------------------------------------------------------- shape


def test_refined_position_of_a_bump_off_the_nodes(square):
    """A Gaussian of width w = 4 centred between nodes: the node is up to h = 0.5 off, the
    paraboloid's vertex much closer. The fit over a disk of radius rho about a node delta
    off the centre is biased by the quartic term, of relative size (rho/w)^2 on the offset:
    with rho = max(0.1 lambda_c, 2.5 h) = 2.04, below 0.5 x 0.26 = 0.13; 0.15 allows it."""
    x0, y0 = 3.31, -2.73
    r = square.analyze(square.bump(x0, y0, np.exp(1j * unstable_phase(threshold(FIG2).k_c,
                                                                      FIG2)), 4.0), FIG2)
    (o,) = r["oscillons"]["items"]
    assert math.hypot(o["x_fit"] - x0, o["y_fit"] - y0) <= 0.15
    assert math.hypot(o["x"] - x0, o["y"] - y0) <= square.h
    assert r["oscillons"]["anisotropy"] is None  # one point: no axes
    assert r["envelope_anisotropy"] == pytest.approx(1.0, abs=0.01)  # isotropic bump


def test_principal_axes_of_a_rectangular_cluster(square):
    """Six alternating bumps on a 3 x 2 grid of spacing 12, rotated by 30 degrees: the
    positions have variances 96 and 36 along the grid (population variances of {-12, 0, 12}
    and {-6, 6}), so the axes are sqrt(96) and 6, their ratio 1.633, the major one at 30
    degrees. Each refined position is within 0.15 (test above), which moves a standard
    deviation by at most 0.15 (a 2 % and 2.5 % change): 4 % on the ratio, 1.5 degrees."""
    a = math.radians(30.0)
    phi = unstable_phase(threshold(FIG2).k_c, FIG2)
    psi = np.zeros(len(square.x), dtype=complex)
    for i, gx in enumerate((-12.0, 0.0, 12.0)):
        for j, gy in enumerate((-6.0, 6.0)):
            x0, y0 = gx * math.cos(a) - gy * math.sin(a), gx * math.sin(a) + gy * math.cos(a)
            psi += square.bump(x0, y0, (-1) ** (i + j) * np.exp(1j * phi), 4.0)
    osc = square.analyze(psi, FIG2)["oscillons"]
    assert osc["count"] == 6
    major, minor, angle = osc["axes"]
    assert major == pytest.approx(math.sqrt(96.0), abs=0.15)
    assert minor == pytest.approx(6.0, abs=0.15)
    assert osc["anisotropy"] == pytest.approx(math.sqrt(96.0) / 6.0, rel=0.04)
    assert _angle_between(angle, 30.0) <= 1.5
    # corners have 2 neighbours within 1.3 x 12 (the diagonal 16.97 is beyond 15.6), the
    # middle ones 3
    assert osc["mean_coordination"] == pytest.approx((4 * 2 + 2 * 3) / 6)


def test_envelope_axes_of_an_elongated_bump(square):
    """psi = exp(-x'^2/(2 s_x^2) - y'^2/(2 s_y^2)) along axes turned by 20 degrees: |psi|^2
    is a Gaussian of standard deviations s_x/sqrt(2), s_y/sqrt(2) (8 and 4 give 5.66 and
    2.83, ratio 2). The square's walls are 5 standard deviations out (weight lost < 1e-6);
    the lumped-mass quadrature errs by O((h/s)^2 / 12) ~ 0.3 %: 1 % on axes and ratio."""
    t = math.radians(20.0)
    xr = math.cos(t) * square.x + math.sin(t) * square.y
    yr = -math.sin(t) * square.x + math.cos(t) * square.y
    r = square.analyze(np.exp(-xr**2 / (2 * 8.0**2) - yr**2 / (2 * 4.0**2)), FIG2)
    major, minor, angle = r["envelope_axes"]
    assert major == pytest.approx(8 / math.sqrt(2), rel=0.01)
    assert minor == pytest.approx(4 / math.sqrt(2), rel=0.01)
    assert r["envelope_anisotropy"] == pytest.approx(2.0, rel=0.01)
    assert _angle_between(angle, 20.0) <= 0.5


def test_active_fraction_of_a_half_plane(square):
    """|psi| = 0.3 for x < 0, 0 beyond. The local mean of |psi|^2 is 0.09 Phi(-x/sigma)
    (sigma = lambda_c/3 = 6.81; the walls at y = +-30 cancel in the normalised filter, and
    the one at x = 30 is 3.2 sigma from the edge found), so it exceeds 0.1^2 for
    x < sigma Phi^-1(8/9) = 1.2206 sigma, an area fraction (30 + 8.31)/60 = 0.639. The step
    is smeared over one element by the P1 interpolation: 2h/L = 0.017 allows it."""
    sigma = 2 * math.pi / threshold(FIG2).k_c / 3
    psi = np.where(square.x < 0, 0.3, 0.0).astype(complex)
    r = square.analyze(psi, FIG2)
    assert r["active_fraction"] == pytest.approx((30 + 1.2206 * sigma) / 60, abs=2 * square.h / L)
    assert r["patterned_fraction"] < r["active_fraction"]  # half of max E is 0.045 > 0.01


def test_stripe_coherence_of_rolls_squares_hexagons(square, disk):
    """Rolls at any angle have one gradient direction per window: C = 1 up to the P1
    sampling of the direction (below 1 %: 3 %). Rings of radius R > 50 about a centre
    outside the square turn by sigma / R < 0.1 rad across a window: C > 1 - 0.1^2 - 3 %
    (> 0.95). Squares and
    hexagons have C = 0 in the interior (their ripples damped by e^-pi^2 at sigma = lambda/2);
    within sigma = 5 of a wall a truncated window leaves averages of order 1/(k sigma) = 0.3,
    on about 4 sigma / L = 1/3 of the square's area: C < 0.15."""
    for frame, angle in ((square, 30.0), (disk, 15.0)):
        r = frame.analyze(np.cos(K * frame.along(angle)), CELL)
        assert r["stripe_coherence"] > 0.97
    rings = np.cos(K * np.hypot(square.x + 80.0, square.y))        # curved rolls
    assert square.analyze(rings, CELL)["stripe_coherence"] > 0.95
    sq = np.cos(K * square.along(20.0)) + np.cos(K * square.along(110.0))
    hexa = sum(np.cos(K * square.along(10.0 + a)) for a in (0.0, 120.0, 240.0))
    for psi in (sq, hexa):
        assert square.analyze(psi, CELL)["stripe_coherence"] < 0.15
    assert square.analyze(np.zeros(len(square.x)), CELL)["stripe_coherence"] is None


# ----------------------------------------------------------------------------- a real run


def _documented_keys() -> set[str]:
    return set(re.findall(r"`([A-Za-z_0-9]+)`", DOCS.read_text()))


#: A seeded oscillon on a disk of radius 15 (h = 1), 4 steps, 5 frames.
SHORT_RUN = {"model": {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78,
                       "mu": 0.527},
             "container": {"shape": "disk", "radius": 15.0}, "mesh": {"h": 1.0},
             "initial": {"psi": "gaussians",
                         "bumps": [{"x": 0.0, "y": 0.0, "amplitude": 1.5, "width": 4.0}]},
             "time": {"dt": 0.5, "t_end": 2.0},
             "output": {"folder": "unused", "save_every": 0.5}}


def test_cli_analyze_a_short_run(tmp_path, capsys):
    """:data:`SHORT_RUN` through ``fem-granular analyze``."""
    folder = tmp_path / "run"
    fg.run(SHORT_RUN, folder=folder)
    assert main(["analyze", str(folder)]) == 0
    assert "localized" in capsys.readouterr().out
    summary = json.loads((folder / "analysis.json").read_text())
    with (folder / "analysis.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0]) == A.ROW_KEYS and len(rows) == 5
    assert [float(row["t"]) for row in rows] == [0.0, 0.5, 1.0, 1.5, 2.0]
    assert all(row["classification"] == "localized" and row["n_oscillons"] == "1"
               for row in rows)
    assert max(abs(float(row["mass_drift"])) for row in rows) < 1e-12
    assert summary["frame"] == 4 and summary["t"] == 2.0 and summary["frames_analysed"] == 5
    (osc,) = summary["oscillons"]["items"]
    assert osc["polarity"] == 1 and math.hypot(osc["x"], osc["y"]) < 1.0
    # every key written is documented in docs/analysis.md
    keys = set(summary) | set(A.ROW_KEYS)
    for part in ("oscillons", "spectrum", "directions"):
        keys |= set(summary[part])
    keys |= set(osc)
    assert keys <= _documented_keys(), keys - _documented_keys()
    # one frame, to a file of our choosing
    out = tmp_path / "last.json"
    assert main(["analyze", str(folder), "--frame", "last", "-o", str(out)]) == 0
    with out.with_suffix(".csv").open() as fh:
        assert [row["frame"] for row in csv.DictReader(fh)] == ["4"]
    assert json.loads(out.read_text())["frames_analysed"] == 1


def test_cli_analyze_bad_inputs(tmp_path, capsys):
    assert main(["analyze", str(tmp_path / "missing")]) == 2
    assert "no such run folder" in capsys.readouterr().err
    (tmp_path / "plain").mkdir()
    assert main(["analyze", str(tmp_path / "plain")]) == 2
