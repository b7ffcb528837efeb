"""The scripts of ``examples/`` (the documentation's gallery) run, and their numbers agree
with the theory, as scikit-fem checks its examples.

Each script runs once, in this process (``runpy``, as sphinx-gallery runs it: the figures
are pyplot's, on Agg), and the test reads the numbers from the globals it leaves. Every
tolerance says where it comes from.
"""

from __future__ import annotations

import re
import runpy
import sys
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from fem_granular.theory import growth_rate, threshold  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name: str, *argv: str) -> dict:
    """The globals of ``examples/NAME.py`` after running it with ``argv``."""
    old = sys.argv[:]
    sys.argv = [str(EXAMPLES / name), *argv]
    try:
        out = runpy.run_path(str(EXAMPLES / name), run_name="__main__")
        # what the gallery shows: sphinx-gallery scrapes the pyplot figures left open
        assert plt.get_fignums(), f"{name} drew no figure for the gallery"
        return out
    finally:
        sys.argv = old
        plt.close("all")


def test_every_example_is_tested_here():
    """A new script in examples/ needs a test here and a place in the gallery's order
    (docs/gallery_config.py)."""
    tested = set(re.findall(r'run_example\("(\w+\.py)"', Path(__file__).read_text()))
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested
    sys.path.insert(0, str(EXAMPLES.parent / "docs"))
    try:
        from gallery_config import ORDER
    finally:
        sys.path.remove(str(EXAMPLES.parent / "docs"))
    assert set(ORDER) == tested


def test_first_run_grows_at_the_rate_of_the_dispersion_relation():
    """The (3, 2) mode of the 40 x 30 rectangle, k = 0.315, at h = 1: the rate is within the
    change of lambda_+ under the P1 error of k^2, k^2 (kh)^2/6 (tests/test_linear_growth.py),
    plus 1e-4 for the time error. Measured: 1e-5."""
    g = run_example("first_run.py")
    k, h = g["k"], g["case"].mesh.h
    dk2 = k**2 * (k * h) ** 2 / 6
    bound = max(abs(float(growth_rate(np.sqrt(k**2 + s * dk2), g["case"].model)) - g["theory"])
                for s in (-1, 1)) + 1e-4
    assert g["theory"] > 0.01
    assert abs(g["measured"] - g["theory"]) < bound


def test_parameter_scan_quick_mode_and_its_live_plot(tmp_path):
    """The quick scan writes its three pictures; the live plot colours its curves by time on
    a colour bar instead of a legend, which in the full mode held 41 entries and ran off the
    figure."""
    g = run_example("parameter_scan.py", "--quick", "--out", str(tmp_path))
    for name in ("scan.png", "live.png", "picture.png"):
        assert (tmp_path / name).stat().st_size > 1000, name
    plot, bar = g["live"].axes
    assert plot.get_legend() is None and bar.get_ylabel() == "t"
    assert len(plot.lines) == round(g["case"].time.t_end / 5) + 1
    for r in g["runs"].values():
        assert np.max(np.abs(r.diagnostics["mass_drift"])) < 1e-12


def test_container_shapes_follow_the_linear_theory_of_their_own_mesh():
    """Noise in four containers of area 900 at gamma_c + 0.02: ‖psi(t)‖ from t = 10 to 100
    within 1.5 % of the linear theory on the same mesh's eigenmodes (measured 0.74-0.79 %:
    the SBDF2 error at dt = 0.5 in the band's rates, about 8e-5, accumulating over t = 100).
    The fastest mode of each lies in the band around k_c, and the late rate is below its
    lambda_+ (the neighbours still count), as the page says."""
    g = run_example("container_shapes.py")
    k_c = threshold(g["base"].model).k_c
    assert set(g["results"]) == set(g["CONTAINERS"])
    for label, res in g["results"].items():
        assert res["error"] < 1.5e-2, label
        assert abs(res["k"] - k_c) < 0.03, label
        top = float(growth_rate(res["k"], res["run"].case.model))
        assert 0 < res["rate"] < top, label
        assert np.max(np.abs(res["run"].diagnostics["mass_drift"])) < 1e-12, label


def test_oscillon_branch_folds_within_the_radial_tolerance():
    """R = 50, h = 0.2: the folds within 1e-4 of the converged 1.7972487 and 1.8042624
    (R = 80, h = 0.05), the tolerance of tests/test_oscillon.py on the same space."""
    g = run_example("oscillon_branch.py")
    assert g["lower"].gamma == pytest.approx(1.7972487, abs=1e-4)
    assert g["upper"].gamma == pytest.approx(1.8042624, abs=1e-4)
    assert g["lower"].gamma < 1.8 < g["upper"].gamma


def test_oscillon_pair_moves_as_the_interaction_law_says():
    """The law's rest distances within 5e-3 of docs/oscillons.md's (14.095 opposite-bound,
    23.426 like-bound at R = 60, h = 0.1; this is R = 40, h = 0.2). Each 2D pair moves the
    way the law says, at its speed within 35 %: the law is first order in the tails and was
    within 20-25 % of the 2D runs at these distances in large boxes (docs/oscillons.md);
    walls 20 away and h = 1 add to that. Measured: 0.79 (like) and 0.92 (opposite)."""
    g = run_example("oscillon_pair.py")
    law = g["law"]
    assert law.bound_distances("opposite", d_max=20.0) == pytest.approx([14.095], abs=5e-3)
    assert law.bound_distances("like", d_max=30.0) == pytest.approx([23.426], abs=5e-3)
    assert g["pairs"]["like"]["ddot"] > 0 > g["pairs"]["opposite"]["ddot"]
    for phase, p in g["pairs"].items():
        assert not p["track"].flags, phase
        assert abs(p["ddot"] / p["law"] - 1) < 0.35, phase


def test_steady_state_is_the_radial_fixed_mass_oscillon_and_stable():
    """Newton on the h = 2 mesh: |psi(0)| within 0.01 h^2 of the radial fixed-mass oscillon
    of the disk (the bound of tests/test_steady.py; measured 0.0072 h^2), an eigenvalue
    within 1e-5 of its m = 2 mode (measured 3e-6), and every leading eigenvalue below 0."""
    g = run_example("steady_state.py")
    s = g["s"]
    assert s.residual < 1e-10
    assert abs(s.psi_abs_center - g["psi0"]) < 0.01 * g["H"] ** 2
    assert abs(g["closest"] - g["m2"]) < 1e-5
    assert s.eigenvalues.size == 6 and np.all(s.eigenvalues.real < 0)
