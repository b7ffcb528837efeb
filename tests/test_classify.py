"""The pattern class (fem_granular.analysis.classify) on synthetic fields with known answers,
and on the final frames of the shipped cases.

The synthetic fields are sampled at the nodes of real Gmsh meshes (a 60 x 60 square at
h = 0.5, a disk of radius 30 at h = 0.75), as in ``tests/test_analysis.py``, whose
parameter sets they use: the paper's Fig. 2 (k_c = 0.3076, lambda_c = 20.4: three
wavelengths across the square) for oscillons on flat, and k_c = 0.63 (lambda_c = 10, six
across) for the cellular patterns. Every field carries the phase of the growing mode and,
where the brief asks for noise, complex nodal white noise of 5 % of its amplitude, and is
turned by angles that are not multiples of the mesh's or the box's symmetry, so that the
class cannot come from the grid. Classes are discrete; what makes each test able to fail
is a neighbour it must be told from, with the measured margins (docs/analysis.md):

* in the paper's L = 40 box (under two wavelengths) the 1 + 3 state, whose tails fill it, is
  still ``localized``, and squares filling the same box are not;
* a chain of five oscillons is ``chain``, four in a row are not (at least five, with half of
  them two-coordinated), nor are the 1 + 3 and 1 + 4 stars of the same bonds;
* rolls have stripe coherence above 0.9 even with the noise (threshold 0.4);
* squares and hexagons have sector contrasts above 0.95 (thresholds 0.8 and 0.85), which a
  random superposition of 32 directions never reaches at the right angles (at most 0.62
  and 0.76 over 25 seeds);
* the random superposition is ``disordered``, although it fills the box, its ring is
  narrow and its stripe coherence reaches 0.55: its peak fraction (below 0.21, Rayleigh
  envelope) keeps it out of ``rolls``.

The shipped cases each name their expected class in a comment ``# expected class: ...``;
the slow test runs every case (at the coarser h of ``tests/test_cases.py`` where the case
is large) and checks the class, and for oscillons on flat the count, of its final frame.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
import test_analysis
from matplotlib.colors import to_hex
from test_analysis import CELL, FIG2, Frame
from test_cases import CASES, coarse

import fem_granular as fg
from fem_granular import analysis as A
from fem_granular.case import load_case
from fem_granular.shapes import ContainerSpec
from fem_granular.study import load_study, point_labels
from fem_granular.study_report import CLASS_COLORS, summary_figure
from fem_granular.theory import threshold, unstable_phase

K_C = threshold(CELL).k_c
PHASE_CELL = unstable_phase(K_C, CELL)
PHASE_FIG2 = unstable_phase(threshold(FIG2).k_c, FIG2)
#: Nodal noise, relative to the pattern's amplitude.
NOISE = 0.05
#: Binding distance of an opposite-phase pair at Fig. 2 (the tail's first negative lobe).
BOND = 12.4
EXPECTED = re.compile(r"^# expected class: (\w+)(?: \((\d+) oscillons?\))?\s*$", re.MULTILINE)


#: The fixtures of tests/test_analysis.py: the 60 x 60 square at h = 0.5, the disk of
#: radius 30 at h = 0.75, and the radial Fig. 2 oscillon (|psi(0)| = 0.541) as a function
#: of r.
square, disk = test_analysis.square, test_analysis.disk
oscillon_profile = test_analysis.oscillon_profile


def _noise(frame: Frame, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return (rng.standard_normal(len(frame.x)) + 1j * rng.standard_normal(len(frame.x))) / 2**0.5


def _classified(frame: Frame, pattern: np.ndarray, params, *, amplitude: float = 0.5,
                noise: float = NOISE, seed: int = 0) -> dict:
    """analyze_frame of amplitude x pattern x exp(i phi_u), plus relative nodal noise."""
    phase = unstable_phase(threshold(params).k_c, params)
    psi = amplitude * (pattern * np.exp(1j * phase) + noise * _noise(frame, seed))
    return frame.analyze(psi, params)


def _bumps(frame: Frame, centres) -> np.ndarray:
    """Alternating-sign Gaussian oscillons of width 4 (core half-width 3.3, as Fig. 2's 5.4
    order) at ``centres``, (x, y, polarity)."""
    return sum(frame.bump(x0, y0, s, 4.0) for x0, y0, s in centres)


def _line(n: int, spacing: float, degrees: float, x0: float = 0.0, y0: float = 0.0):
    """n points centred on (x0, y0) along ``degrees``, alternating polarity."""
    a = math.radians(degrees)
    return [(x0 + (i - (n - 1) / 2) * spacing * math.cos(a),
             y0 + (i - (n - 1) / 2) * spacing * math.sin(a), (-1) ** i) for i in range(n)]


def _star(arms: int, degrees: float):
    a0 = math.radians(degrees)
    return [(0.0, 0.0, 1)] + [(BOND * math.cos(a0 + 2 * math.pi * j / arms),
                               BOND * math.sin(a0 + 2 * math.pi * j / arms), -1)
                              for j in range(arms)]


# ----------------------------------------------------------------------------- flat


def test_flat_below_the_linear_level(square):
    """max|psi| < 0.1: white noise of 0.02 (max about 0.02 x 4.4 = 0.09 on 15k nodes) on a
    bump of 0.05 is flat; the same bump at 0.3 is not (one oscillon)."""
    noise = 0.02 * _noise(square, 1)
    assert square.analyze(noise + 0.05 * square.bump(5.0, -3.0, 1.0, 4.0),
                          FIG2)["classification"] == "flat"
    r = square.analyze(noise + square.bump(5.0, -3.0, 0.3, 4.0), FIG2)
    assert r["classification"] == "localized" and r["oscillons"]["count"] == 1


# ----------------------------------------------------------------------------- oscillons on flat


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_few_oscillons_on_flat_are_localized_with_their_count(square, seed):
    """One to four Gaussian oscillons at random places at least BOND apart and 8 from the
    walls, random polarities: localized (active fraction 0.1-0.6 < 0.9), count exact."""
    rng = np.random.default_rng(seed)
    n = 1 + seed + (seed == 2)
    centres: list[tuple[float, float, int]] = []
    while len(centres) < n:
        x0, y0 = rng.uniform(-22.0, 22.0, 2)
        if all(math.hypot(x0 - x, y0 - y) >= BOND for x, y, _ in centres):
            centres.append((x0, y0, int(rng.choice([-1, 1]))))
    r = _classified(square, _bumps(square, centres), FIG2, amplitude=0.6, seed=seed)
    assert r["classification"] == "localized"
    assert r["oscillons"]["count"] == n
    assert r["active_fraction"] < A.FILLED


@pytest.mark.parametrize("arms", [3, 4])
def test_stars_of_real_oscillons_are_localized_not_chains(square, oscillon_profile, arms):
    """The 1 + 3 and 1 + 4 bound states of the radial Fig. 2 oscillon at the binding
    distance on the 60 x 60 square: the centre has 3 or 4 neighbours, the others one, so
    no oscillon has two: localized, though 1 + 4 has as many oscillons as a chain of five.
    The noise is 5 % of the oscillon's peak 0.54."""
    centres = _star(arms, 17.0)
    psi = sum(s * oscillon_profile(np.hypot(square.x - x0, square.y - y0))
              for x0, y0, s in centres) + NOISE * 0.54 * _noise(square, arms)
    r = square.analyze(psi, FIG2)
    assert r["classification"] == "localized" and r["oscillons"]["count"] == arms + 1


def test_small_box_a_cluster_is_localized_a_pattern_is_not(oscillon_profile):
    """The paper's L = 40 box is under two wavelengths across (w = 1.8). The tails of the
    1 + 3 state fill it (active fraction 0.99 >= 0.9), but 4 oscillons are a cluster (at
    most 5): localized. Squares at k_c filling the same box have more |psi| maxima than
    that (about 2 (L/lambda_c)^2 = 8): disordered, as no order can show in it."""
    frame = Frame(ContainerSpec("rectangle", lx=40.0, ly=40.0), 0.5)
    psi = sum(s * oscillon_profile(np.hypot(frame.x - x0, frame.y - y0))
              for x0, y0, s in _star(3, 90.0))
    r = frame.analyze(psi, FIG2)
    assert r["active_fraction"] >= A.FILLED and r["directions"]["wavelengths"] < 2
    assert r["classification"] == "localized" and r["oscillons"]["count"] == 4
    k = threshold(FIG2).k_c
    r = _classified(frame, (np.cos(k * frame.along(21.0)) + np.cos(k * frame.along(111.0))) / 2,
                    FIG2, seed=13)
    assert r["oscillons"]["count"] > A.CLUSTER_MAX
    assert r["classification"] == "disordered"


# ----------------------------------------------------------------------------- chains


@pytest.mark.parametrize(("n", "degrees"), [(5, 23.0), (6, 71.0), (7, 143.0)])
def test_a_row_of_oscillons_is_a_chain(square, n, degrees):
    """n alternating oscillons BOND apart along a line: coordination 1, 2, ..., 2, 1, so
    (n - 2)/n >= 0.6 of them are two-coordinated: chain. Seven are 11 apart (66 long, the
    ends 3.6 from the walls at 143 degrees), still above the separation 8.2."""
    spacing = BOND if n < 7 else 11.0
    r = _classified(square, _bumps(square, _line(n, spacing, degrees)), FIG2, amplitude=0.6,
                    seed=n)
    assert r["classification"] == "chain"
    assert r["oscillons"]["count"] == n


def test_a_bent_chain_is_a_chain_and_four_in_a_row_are_not(square):
    """A chain need not be straight: six oscillons on an arc of radius 25 (the bond 12.4 seen
    under 29 degrees, next-nearest at 24.3 > 1.3 x 12.4), where the principal axes are
    nearly equal, is still a chain; four in a row (two of four two-coordinated, but fewer
    than five oscillons) are only localized."""
    arc = [(25.0 * math.cos(math.radians(-70 + 29 * i)) - 12.0,
            25.0 * math.sin(math.radians(-70 + 29 * i)), (-1) ** i) for i in range(6)]
    r = _classified(square, _bumps(square, arc), FIG2, amplitude=0.6, seed=11)
    assert r["classification"] == "chain" and r["oscillons"]["count"] == 6
    r = _classified(square, _bumps(square, _line(4, BOND, 37.0)), FIG2, amplitude=0.6, seed=12)
    assert r["classification"] == "localized" and r["oscillons"]["count"] == 4


# ----------------------------------------------------------------------------- cellular


@pytest.mark.parametrize(("where", "degrees"), [("square", 13.0), ("square", 61.0),
                                                ("disk", 104.0)])
def test_rolls_with_noise_at_any_angle(where, degrees, request):
    frame = request.getfixturevalue(where)
    r = _classified(frame, np.cos(K_C * frame.along(degrees) + 0.7), CELL, seed=3)
    assert r["classification"] == "rolls"
    assert r["stripe_coherence"] > 0.9


def test_curved_rolls_are_rolls(square):
    """Rings about a centre outside the square (radius 50 to 115): one orientation nowhere,
    so no sector holds them, but stripes everywhere."""
    r = _classified(square, np.cos(K_C * np.hypot(square.x + 80.0, square.y - 20.0)), CELL,
                    seed=4)
    assert r["classification"] == "rolls"


def test_weak_rolls_fill_the_box_by_the_relative_rule(square):
    """Rolls of amplitude 0.13 have an r.m.s. 0.092 < 0.1: active fraction 0, but their
    envelope is uniform (patterned fraction 1), so they fill the box: rolls, not
    localized (no oscillon passes the floor 0.2)."""
    r = _classified(square, np.cos(K_C * square.along(29.0)), CELL, amplitude=0.13, seed=5)
    assert r["active_fraction"] < 0.1 and r["oscillons"]["count"] == 0
    assert r["classification"] == "rolls"


@pytest.mark.parametrize(("where", "degrees"), [("square", 7.0), ("square", 32.0),
                                                ("disk", 58.0)])
def test_squares_with_noise_at_any_angle(where, degrees, request):
    frame = request.getfixturevalue(where)
    pattern = (np.cos(K_C * frame.along(degrees) + 0.3)
               + np.cos(K_C * frame.along(degrees + 90.0) + 1.1)) / 2
    r = _classified(frame, pattern, CELL, seed=6)
    assert r["classification"] == "squares"
    assert r["directions"]["contrast"][1] > 0.95


@pytest.mark.parametrize(("where", "degrees"), [("square", 11.0), ("square", 47.0),
                                                ("disk", 23.0)])
def test_hexagons_with_noise_at_any_angle(where, degrees, request):
    frame = request.getfixturevalue(where)
    pattern = sum(np.cos(K_C * frame.along(degrees + a)) for a in (0.0, 120.0, 240.0)) / 3
    r = _classified(frame, pattern, CELL, seed=7)
    assert r["classification"] == "hexagons"
    assert r["directions"]["contrast"][2] > 0.95


@pytest.mark.parametrize("seed", range(5))
def test_random_superposition_at_k_c_is_disordered_cellular(square, seed):
    """32 plane waves at |k| = k_c, random directions and phases, r.m.s. amplitude 0.5:
    a narrow ring (ring share 0.6-0.8) filling the box, but no
    lattice and no stripes."""
    rng = np.random.default_rng(seed)
    theta, phase = rng.uniform(0.0, 180.0, 32), rng.uniform(0.0, 2 * math.pi, 32)
    pattern = sum(np.cos(K_C * square.along(t) + p) for t, p in zip(theta, phase, strict=True))
    r = _classified(square, pattern / 4.0, CELL, seed=seed)
    assert r["active_fraction"] >= A.FILLED and r["directions"]["ring_share"] > A.RING_SHARE
    assert r["classification"] == "disordered"


def test_broad_band_noise_is_disordered(square):
    """Nodal noise of 0.1: filled (patterned fraction 1), its ring holds < 1 % of the power."""
    r = square.analyze(0.1 * _noise(square, 8), CELL)
    assert r["classification"] == "disordered"


def test_classify_reads_a_written_analysis(square):
    """classify uses only the measures of the result: the JSON round trip gives the same
    class, and changing a measure across its threshold changes the class."""
    r = _classified(square, np.cos(K_C * square.along(13.0)), CELL, seed=9)
    back = json.loads(json.dumps(r))
    assert A.classify(back) == r["classification"] == "rolls"
    back["stripe_coherence"] = A.ROLL_COHERENCE - 0.01
    assert A.classify(back) != "rolls"


# ----------------------------------------------------------------------------- the study plot


def test_study_summary_shows_every_class():
    """The summary plot of the shape study, with one class per cell: each cell has its
    class's colour and name, the count only where it describes oscillons on flat."""
    study = load_study(Path(__file__).resolve().parents[1] / "cases/studies/shapes.toml")
    cells = [(c.label, p) for p in point_labels(study) for c in study.containers]
    assert len(cells) >= len(A.CLASSES)
    rows = [{"container": c, "point": p, "status": "completed", "n_oscillons": 7,
             "k_ratio": 1.0, "classification": A.CLASSES[i % len(A.CLASSES)]}
            for i, (c, p) in enumerate(cells)]
    ax = summary_figure(study, rows).axes[0]
    texts = [t.get_text() for t in ax.texts]
    colours = [to_hex(patch.get_facecolor()) for patch in ax.patches]
    for row, text, colour in zip(rows, texts, colours, strict=True):
        cls = row["classification"]
        assert text.splitlines()[0] == cls and colour == CLASS_COLORS[cls]
        assert ("n = 7" in text) == (cls in ("localized", "chain"))
    assert [t.get_text() for t in ax.get_legend().get_texts()] == list(A.CLASSES)


# ----------------------------------------------------------------------------- shipped cases


def _expected(path: Path) -> tuple[str, int | None]:
    found = EXPECTED.findall(path.read_text())
    assert len(found) == 1, f"{path.name}: needs one '# expected class: ...' line"
    cls, count = found[0]
    return cls, int(count) if count else None


@pytest.mark.parametrize("path", CASES, ids=[p.stem for p in CASES])
def test_every_case_states_its_expected_class(path):
    cls, count = _expected(path)
    assert cls in A.CLASSES
    assert (count is not None) == (cls == "localized")    # a chain's length is not a claim


@pytest.mark.slow
@pytest.mark.parametrize("path", CASES, ids=[p.stem for p in CASES])
def test_shipped_case_ends_in_its_expected_class(path):
    """The final frame of the whole run (to its t_end, in memory): its class, and for
    oscillons on flat their number."""
    cls, count = _expected(path)
    case = coarse(load_case(path))  # the h of tests/test_cases.py
    result = fg.run(case, write=False)
    assert result.status == "completed"
    r = A.analyze_frame(result.mesh.points, result.mesh.triangles, result.state.psi,
                        result.state.rho, case.container, case.model)
    assert r["classification"] == cls, (path.stem, r["classification"])
    if count is not None:
        assert r["oscillons"]["count"] == count
