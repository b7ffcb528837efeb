"""Initial states: eigenmodes and frames read from a file (on a mesh), and the validation and
round trip of rho = "far-field" and psi = "rolls" / "squares" (their values: test_seeds.py)."""

import numpy as np
import pytest
from conftest import make_case

import fem_granular as fg
from fem_granular.case import parse_case
from fem_granular.errors import CaseError
from fem_granular.initial import eigenmode_shape
from fem_granular.simulation import build

DISK = {"shape": "disk", "radius": 8.0}
BUMP = {"psi": "gaussians", "bumps": [{"x": 1.0, "y": 0.5, "amplitude": 1.2, "width": 3.0}]}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    folder = tmp_path_factory.mktemp("src") / "run"
    fg.run(make_case(DISK, 0.8, dt=0.5, t_end=5.0, initial=BUMP), folder=folder)
    return folder


def test_file_on_the_same_mesh_is_copied_exactly(finished):
    src = fg.run(make_case(DISK, 0.8, dt=0.5, t_end=5.0, initial=BUMP), write=False)
    sim = build(make_case(DISK, 0.8, dt=0.5, t_end=1.0,
                          initial={"psi": "file", "path": str(finished)}))
    assert np.array_equal(sim.state.psi, src.psi)
    # rho = "file" keeps the frame's density (already of mean mu, so unchanged to round-off)
    assert np.allclose(sim.state.rho, src.rho, rtol=1e-13, atol=0)


def test_file_on_another_mesh_is_interpolated(finished):
    """P1 interpolation of a smooth field: the error is O(h^2 |psi''|), below 2e-2 here
    (h = 0.8 source, |psi''| ~ 2 A / w^2 = 0.27)."""
    src = fg.run(make_case(DISK, 0.8, dt=0.5, t_end=5.0, initial=BUMP), write=False)
    case = make_case(DISK, 0.5, dt=0.5, t_end=1.0, gamma=1.9, mu=0.6,
                     initial={"psi": "file", "path": str(finished)})
    sim = build(case)
    x, y = sim.ops.points.T
    near = np.argmin((src.points[:, 0] - 1.0) ** 2 + (src.points[:, 1] - 0.5) ** 2)
    here = np.argmin((x - src.points[near, 0]) ** 2 + (y - src.points[near, 1]) ** 2)
    assert abs(sim.state.psi[here] - src.psi[near]) < 2e-2
    assert sim.ops.integral(sim.state.rho) / sim.ops.m.sum() == pytest.approx(0.6, rel=1e-13)


def test_file_errors_name_the_key(tmp_path):
    with pytest.raises(CaseError, match=r"\[initial\] path"):
        parse_case(make_case(DISK, 0.8, dt=0.5, t_end=1.0,
                             initial={"psi": "file", "path": str(tmp_path / "nope.vtu")}))
    with pytest.raises(CaseError, match=r'rho = "file" needs psi = "file"'):
        parse_case(make_case(DISK, 0.8, dt=0.5, t_end=1.0, initial={"psi": "flat",
                                                                    "rho": "file"}))


def test_disk_eigenmode_satisfies_the_neumann_condition():
    """J_2(kr) cos(2 theta) with J_2'(kR) = 0: the radial derivative vanishes at the wall."""
    case = parse_case(make_case(DISK, 0.8, dt=0.5, t_end=1.0, initial={"psi": "flat"}))
    r = np.array([8.0 - 1e-4, 8.0])
    xy = np.column_stack([r, np.zeros(2)])
    f = eigenmode_shape(case.container, (2, 2), xy)
    assert abs(f[1] - f[0]) / 1e-4 < 1e-3


def test_oscillon_seeds_take_the_radial_solution_with_polarity():
    """At each centre psi is +-psi_o(0) plus the other oscillon's tail at distance 16
    (|psi_o(16)| < 2e-2 measured), and the phase of the radial solution is kept."""
    from fem_granular.oscillon import FIG2, profile_function, solve

    sol = solve(FIG2, R=40.0, h=0.1)
    psi0 = profile_function(sol)(np.array([0.0]))[0][0]
    case = make_case({"shape": "rectangle", "lx": 40.0, "ly": 24.0}, 0.5, dt=0.5, t_end=1.0,
                     initial={"psi": "oscillons", "oscillons": [
                         {"x": -8.0, "y": 0.0, "polarity": 1},
                         {"x": 8.0, "y": 0.0, "polarity": -1}]})
    sim = build(case)
    for x, s in ((-8.0, 1), (8.0, -1)):
        i = np.argmin((sim.ops.points[:, 0] - x) ** 2 + sim.ops.points[:, 1] ** 2)
        assert abs(sim.state.psi[i] - s * psi0) < 2e-2 + 1e-2   # + the P2 -> node offset
    with pytest.raises(CaseError, match="polarity"):
        parse_case({**case, "initial": {"psi": "oscillons",
                                        "oscillons": [{"x": 0.0, "y": 0.0, "polarity": 2}]}})


# ------------------------------------------- rho = "far-field", psi = "rolls" / "squares"

SQUARE = {"shape": "rectangle", "lx": 40.0, "ly": 40.0}


def _initial(**initial):
    return parse_case(make_case(SQUARE, 1.0, dt=0.5, t_end=1.0, initial=initial))


@pytest.mark.parametrize("initial, message", [
    ({"psi": "flat", "rho": "far field"},
     r'\[initial\] rho must be one of "uniform", "equilibrium", "far-field", "file"'),
    ({"psi": "flat", "rho": "equilibrium", "rho_far": 0.5},
     r'\[initial\] rho_far is used only with rho = "far-field"'),
    ({"psi": "flat", "rho_far": 0.5}, r'rho_far is used only with rho = "far-field"'),
    ({"psi": "flat", "rho": "far-field", "rho_far": -0.1},
     r"\[initial\] rho_far must be a finite number >= 0; given -0.1"),
    ({"psi": "flat", "rho": "far-field", "rho_far": "mu"},
     r"\[initial\] rho_far must be a finite number >= 0"),
    ({"psi": "flat", "rho": "far-field", "rho_far": 1e9},
     r"\[initial\] rho_far = 1000000000.0 is beyond the range"),
    ({"psi": "rolls", "k": 0.0}, r"\[initial\] k must be a finite number > 0; given 0"),
    ({"psi": "squares", "noise": -0.01}, r"\[initial\] noise must be a finite number >= 0"),
    ({"psi": "squares", "seed": 1.5}, r"\[initial\] seed must be a whole number"),
    ({"psi": "rolls", "phase": "growing"}, r'\[initial\] phase must be .*"unstable"'),
    ({"psi": "rolls", "mode": [1, 1]}, r'mode.*not used with psi = "rolls"'),
    ({"psi": "stripes"}, r'\[initial\] psi must be one of .*"rolls", "squares"'),
])
def test_far_field_and_wave_errors_name_the_key_and_what_is_allowed(initial, message):
    with pytest.raises(CaseError, match=message):
        _initial(**initial)


@pytest.mark.parametrize("initial", [
    {"psi": "flat", "rho": "far-field"},
    {"psi": "noise", "rho": "far-field", "rho_far": 0.5},
    {"psi": "rolls", "amplitude": 0.2, "k": 0.31, "noise": 0.01, "seed": 4},
    {"psi": "squares", "rho": "far-field", "rho_far": 0.52},
])
def test_far_field_and_wave_cases_round_trip(initial):
    """case_to_toml writes rho_far and k only when given (None: the [model] default), and
    reads back into an equal case."""
    import tomllib

    from fem_granular.case import case_to_toml

    case = _initial(**initial)
    text = case_to_toml(case)
    assert ("rho_far" in text) == ("rho_far" in initial)
    assert ("\nk = " in text) == ("k" in initial)
    assert parse_case(tomllib.loads(text), name=case.name) == case


def test_wave_and_far_field_defaults():
    case = _initial(psi="squares")
    ini = case.initial
    assert (ini.amplitude, ini.k, ini.phase, ini.noise, ini.seed, ini.rho, ini.rho_far) == (
        0.01, None, "unstable", 0.0, 0, "equilibrium", None)
