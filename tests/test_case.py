"""Tests of case files: parsing, defaults, round trips, and the error for each bad input."""

import copy
import dataclasses
import math
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fem_granular.case import (
    Bump,
    Case,
    InitialSpec,
    ModelParams,
    OutputSpec,
    TimeSpec,
    as_case,
    case_to_toml,
    load_case,
    parse_case,
    with_overrides,
)
from fem_granular.errors import CaseError
from fem_granular.examples import example_path
from fem_granular.mesh_sizes import parse_mesh_options
from fem_granular.shapes import parse_container

# Container tables, valid for fem_granular.shapes.parse_container.
RECT = {"shape": "rectangle", "lx": 40.0, "ly": 30.0}
DISK = {"shape": "disk", "radius": 20.0}
POLYGON = {"shape": "polygon", "vertices": [[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]}
MESH = {"h": 1.0}

FULL = """
[model]
gamma = 1.8
omega = 1.0
b = 2.0
alpha = 1.0
eta = 2.78
mu = 0.527

[container]
shape = "rectangle"
lx = 40.0
ly = 30.0

[mesh]
h = 1.0

[initial]
psi = "gaussians"
phase = 0.5
bumps = [
    {x = 0.0, y = 0.0, amplitude = 1.5, width = 4.0},
    {x = 5, y = -3.0, amplitude = -0.5, width = 2.0, phase = "unstable"},
]

[time]
dt = 0.5
t_end = 200
"""


def base(**sections):
    """A valid case table (rectangle, gaussians, eta given), with whole sections replaced."""
    data = tomllib.loads(FULL)
    data.update(copy.deepcopy(sections))
    return data


def test_full_case_values():
    case = parse_case(base(), name="oscillon")
    assert case.model == ModelParams(1.8, 1.0, 2.0, 1.0, 1.0 / 2.78, 0.527, given_eta=True)
    assert case.model.eta == pytest.approx(2.78, rel=1e-15)
    assert case.container == parse_container(RECT, Path.cwd())
    assert case.mesh == parse_mesh_options(MESH)
    assert case.initial == InitialSpec(
        psi="gaussians",
        bumps=(Bump(0.0, 0.0, 1.5, 4.0, 0.5), Bump(5.0, -3.0, -0.5, 2.0, "unstable")),
        phase=0.5,
        rho="equilibrium",
    )
    assert case.time == TimeSpec(dt=0.5, t_end=200.0, scheme="sbdf2", shift=1.0)
    assert case.output == OutputSpec(folder="runs/oscillon", save_every=10.0)
    assert case.source is None
    assert isinstance(case.time.t_end, float) and isinstance(case.initial.bumps[1].x, float)


def test_default_initial_and_beta():
    data = base()
    del data["initial"]
    data["model"] = {"gamma": 1, "omega": 0, "b": 0, "alpha": 0, "beta": 0.3, "mu": 0}
    data["time"] = {"scheme": "sbdf1", "dt": 0.1, "t_end": 1.0, "shift": 0}
    case = parse_case(data)
    assert case.initial == InitialSpec(psi="noise", amplitude=0.01, seed=0, rho="equilibrium")
    assert case.model.beta == 0.3 and not case.model.given_eta
    assert case.time == TimeSpec(dt=0.1, t_end=1.0, scheme="sbdf1", shift=0.0)
    assert case.output == OutputSpec(folder="runs/case", save_every=0.05)


def test_load_case_name_source_and_prefix(tmp_path):
    path = tmp_path / "oscillon.toml"
    path.write_text(FULL)
    case = load_case(path)
    assert case.name == "oscillon" and case.source == str(path)
    assert case.output.folder == "runs/oscillon"
    assert as_case(path) == case and as_case(str(path)) == case and as_case(case) is case
    assert as_case(base()) == parse_case(base())
    path.write_text(FULL.replace("gamma = 1.8", "gamma = -1.8"))
    with pytest.raises(CaseError, match=r"oscillon\.toml: \[model\] gamma must be"):
        load_case(path)


def test_broken_toml_names_file_and_line(tmp_path):
    path = tmp_path / "broken.toml"
    path.write_text(FULL.replace("omega = 1.0", "omega = 1.0.3"))
    with pytest.raises(CaseError) as err:
        load_case(path)
    message = str(err.value)
    assert "broken.toml" in message and "line 4" in message and "omega = 1.0.3" in message


def test_missing_or_unreadable_file(tmp_path):
    with pytest.raises(CaseError, match="not found"):
        load_case(tmp_path / "nope.toml")
    (tmp_path / "latin.toml").write_bytes(b"# \xe9\n")
    with pytest.raises(CaseError, match="UTF-8"):
        load_case(tmp_path / "latin.toml")
    with pytest.raises(TypeError):
        as_case(3)


# ----------------------------------------------------------------------------- round trips

ROUND_TRIP = {
    "gaussians-eta-rect": base(),
    "flat-beta-disk": base(
        model={"gamma": 0, "omega": -1, "b": 0.5, "alpha": 0, "beta": 1e-3, "mu": 0},
        container=DISK,
        mesh={"h": 2, "refine_wall": {"h": 0.5, "width": 3}},
        initial={"psi": "flat", "rho": "uniform"},
    ),
    "noise": base(initial={"psi": "noise", "amplitude": 0.2, "seed": 7}),
    "noise-default": base(initial={}),
    "eigenmode-rect": base(initial={"psi": "eigenmode", "mode": [3, 0], "amplitude": -0.01}),
    "eigenmode-disk": base(
        container=DISK, initial={"psi": "eigenmode", "mode": [0, 1], "phase": 1.25}
    ),
    "odd-output": base(
        time={"dt": 0.1, "t_end": 0.3, "scheme": "sbdf1", "shift": 0.5},
        output={"folder": 'runs/"quoted"\\back\tslash é', "save_every": 0.1},
    ),
}


@pytest.mark.parametrize("name", ROUND_TRIP)
def test_round_trip(name):
    case = parse_case(ROUND_TRIP[name])
    text = case_to_toml(case)
    assert text.startswith("#")
    assert parse_case(tomllib.loads(text)) == case


@settings(max_examples=100, deadline=None)
@given(
    alpha=st.floats(1e-6, 1e6),
    eta=st.floats(1e-6, 1e6),
)
def test_round_trip_keeps_beta_exactly_when_eta_given(alpha, eta):
    data = base()
    data["model"].update(alpha=alpha, eta=eta)
    case = parse_case(data)
    again = parse_case(tomllib.loads(case_to_toml(case)))
    assert again.model.beta == case.model.beta and again.model.given_eta


# ----------------------------------------------------------------------------- bad inputs

DROP = object()


def edited(edits):
    """``base()`` with ``(section, key, value)`` edits; key None sets the whole section,
    value DROP deletes."""
    data = base()
    for section, key, value in edits:
        if key is None:
            if value is DROP:
                del data[section]
            else:
                data[section] = copy.deepcopy(value)
        elif value is DROP:
            del data[section][key]
        else:
            data[section][key] = value
    return data


NOISE = {"psi": "noise"}
EIGEN = {"psi": "eigenmode", "mode": [1, 1]}
NO_ETA = ("model", "eta", DROP)


def bump(**changes):
    one = {"x": 0.0, "y": 0.0, "amplitude": 1.0, "width": 2.0}
    one.update(changes)
    return [one]


BAD = [
    # sections
    ([("extra", None, {"a": 1})], ["[extra]", "[model]", "[output]"]),
    ([("gamma", None, 1.8)], ["[gamma]", "sections"]),
    ([("time", None, DROP)], ["[time]", "required"]),
    ([("model", None, DROP)], ["[model]", "required"]),
    ([("container", None, DROP)], ["[container]", "required"]),
    ([("mesh", None, DROP)], ["[mesh]", "required"]),
    ([("model", None, 3)], ["[model]", "table"]),
    ([("initial", None, "noise")], ["[initial]", "table"]),
    ([("container", None, [1])], ["[container]", "table"]),
    # [model]
    ([("model", "gamma", -0.1)], ["[model] gamma", ">= 0", "-0.1"]),
    ([("model", "gamma", math.nan)], ["[model] gamma", "finite", "nan"]),
    ([("model", "gamma", math.inf)], ["[model] gamma", "finite", "inf"]),
    ([("model", "gamma", True)], ["[model] gamma", "number", "true (a boolean)"]),
    ([("model", "gamma", "1.8")], ["[model] gamma", "number", '"1.8" (a string)']),
    ([("model", "gamma", 10**400)], ["[model] gamma", "finite"]),
    ([("model", "gamma", DROP)], ["Missing", "[model] gamma", ">= 0"]),
    ([("model", "omega", DROP)], ["Missing", "[model] omega", "finite number"]),
    ([("model", "omega", -math.inf)], ["[model] omega", "finite", "-inf"]),
    ([("model", "b", [2.0])], ["[model] b", "finite number", "[2.0]"]),
    ([("model", "alpha", -1)], ["[model] alpha", ">= 0", "-1"]),
    ([("model", "mu", -0.5)], ["[model] mu", ">= 0"]),
    ([("model", "mu", DROP)], ["[model] mu", "Missing"]),
    ([("model", "beta", 0.3)], ["exactly one", "[model] beta", "[model] eta", "both"]),
    ([NO_ETA], ["exactly one", "[model] beta", "[model] eta", "neither"]),
    ([("model", "eta", 0)], ["[model] eta", "> 0"]),
    ([("model", "eta", -2.0)], ["[model] eta", "> 0"]),
    ([("model", "alpha", 0)], ["[model] eta", "[model] alpha > 0", "beta"]),
    ([("model", "alpha", 1e300), ("model", "eta", 1e-300)], ["[model] alpha", "<= 1e+06"]),
    ([("model", "alpha", 1e5), ("model", "eta", 1e-310)], ["[model] eta", "finite", "inf"]),
    ([NO_ETA, ("model", "beta", 0)], ["[model] beta", "> 0", "given 0"]),
    ([NO_ETA, ("model", "beta", math.nan)], ["[model] beta", "finite"]),
    ([("model", "delta", 1.0)], ["[model] delta", "allowed keys", "gamma", "eta"]),
    # [initial]
    ([("initial", "psi", "waves")], ["[initial] psi", '"noise"', '"eigenmode"', "waves"]),
    ([("initial", "psi", 1)], ["[initial] psi", '"flat"', "given 1"]),
    ([("initial", "psi", "file")], ["[initial] phase", "path"]),
    ([("initial", None, {"psi": "noise", "bumps": []})], ["[initial] bumps", "not used", "seed"]),
    ([("initial", None, {"psi": "flat", "amplitude": 0.1})], ["[initial] amplitude", "rho"]),
    ([("initial", None, {"psi": "eigenmode", "mode": [1, 0], "seed": 1})], ["[initial] seed"]),
    ([("initial", "rho", "gaussian")], ["[initial] rho", '"uniform"', '"equilibrium"']),
    ([("initial", "phase", "stable")], ["[initial] phase", '"unstable"', "radians"]),
    ([("initial", "phase", math.nan)], ["[initial] phase", '"unstable"', "nan"]),
    ([("initial", None, {**NOISE, "amplitude": -0.1})], ["[initial] amplitude", ">= 0"]),
    ([("initial", None, {**NOISE, "amplitude": math.inf})], ["[initial] amplitude", "finite"]),
    ([("initial", None, {**NOISE, "seed": 1.0})], ["[initial] seed", "whole number >= 0"]),
    ([("initial", None, {**NOISE, "seed": -1})], ["[initial] seed", "whole number >= 0"]),
    ([("initial", None, {**NOISE, "seed": True})], ["[initial] seed", "whole number"]),
    ([("initial", "bumps", DROP)], ["Missing", "[initial] bumps", "array of tables"]),
    ([("initial", "bumps", [])], ["[initial] bumps", "non-empty array"]),
    ([("initial", "bumps", {"x": 0})], ["[initial] bumps", "non-empty array", "a table"]),
    ([("initial", "bumps", [1.0])], ["[initial] bumps #1", "table"]),
    ([("initial", "bumps", bump(width=0))], ["[initial] bumps #1 width", "> 0"]),
    ([("initial", "bumps", bump(width=-1))], ["[initial] bumps #1 width", "> 0"]),
    ([("initial", "bumps", bump(amplitude=0))], ["bumps #1 amplitude", "other than 0"]),
    ([("initial", "bumps", bump(x=math.nan))], ["[initial] bumps #1 x", "finite"]),
    ([("initial", "bumps", bump(y="0"))], ["[initial] bumps #1 y", "finite"]),
    ([("initial", "bumps", bump(phase="up"))], ["[initial] bumps #1 phase", '"unstable"']),
    ([("initial", "bumps", bump(sigma=1.0))], ["[initial] bumps #1 sigma", "width"]),
    ([("initial", "bumps", [{"x": 0, "y": 0, "amplitude": 1}])], ["bumps #1 width", "Missing"]),
    ([("initial", None, {"psi": "eigenmode"})], ["Missing", "[initial] mode", "m, n >= 0"]),
    ([("initial", None, {**EIGEN, "mode": [1]})], ["[initial] mode", "two whole numbers"]),
    ([("initial", None, {**EIGEN, "mode": [1, -1]})], ["[initial] mode", "m, n >= 0"]),
    ([("initial", None, {**EIGEN, "mode": [1.0, 0]})], ["[initial] mode", "whole numbers"]),
    ([("initial", None, {**EIGEN, "mode": [True, 0]})], ["[initial] mode", "whole numbers"]),
    ([("initial", None, {**EIGEN, "mode": "1 0"})], ["[initial] mode", "whole numbers"]),
    (
        [("container", None, DISK), ("initial", None, {**EIGEN, "mode": [0, 0]})],
        ["[initial] mode", "j >= 1", "J_m"],
    ),
    (
        [("container", None, POLYGON), ("initial", None, EIGEN)],
        ["eigenmode", '"rectangle"', '"disk"', "polygon"],
    ),
    ([("initial", None, {**EIGEN, "amplitude": math.nan})], ["[initial] amplitude", "finite"]),
    # [time]
    ([("time", "scheme", "rk4")], ["[time] scheme", '"sbdf1"', '"sbdf2"', "rk4"]),
    ([("time", "dt", DROP)], ["Missing", "[time] dt", "> 0"]),
    ([("time", "dt", 0)], ["[time] dt", "> 0"]),
    ([("time", "dt", -0.5)], ["[time] dt", "> 0"]),
    ([("time", "dt", math.inf)], ["[time] dt", "finite"]),
    ([("time", "t_end", DROP)], ["Missing", "[time] t_end"]),
    ([("time", "t_end", 0.1)], ["[time] t_end", ">= [time] dt", "0.1"]),
    ([("time", "t_end", math.nan)], ["[time] t_end", "finite"]),
    ([("time", "shift", -1)], ["[time] shift", ">= 0"]),
    ([("time", "shift", math.nan)], ["[time] shift", "finite"]),
    ([("time", "order", 2)], ["[time] order", "scheme", "dt", "t_end", "shift"]),
    # [output]
    ([("output", None, {"save_every": 0})], ["[output] save_every", "> 0"]),
    ([("output", None, {"save_every": 300})], ["[output] save_every", "<= [time] t_end"]),
    ([("output", None, {"save_every": math.nan})], ["[output] save_every", "finite"]),
    ([("output", None, {"folder": ""})], ["[output] folder", "non-empty string"]),
    ([("output", None, {"folder": 3})], ["[output] folder", "string", "given 3"]),
    ([("output", None, {"every": 3})], ["[output] every", "folder", "save_every"]),
]


BAD_IDS = [f"{i}:" + ",".join(f"{s}.{k}" for s, k, _ in edits) for i, (edits, _) in enumerate(BAD)]


@pytest.mark.parametrize(("edits", "fragments"), BAD, ids=BAD_IDS)
def test_bad_input(edits, fragments):
    with pytest.raises(CaseError) as err:
        parse_case(edited(edits), source="bad.toml")
    message = str(err.value)
    assert message.startswith("bad.toml: ")
    assert "\n" not in message
    for fragment in fragments:
        assert fragment in message


def test_container_errors_get_the_file_name():
    with pytest.raises(CaseError, match=r"^bad\.toml: .*shape"):
        parse_case(base(container={"shape": "hexagon"}), source="bad.toml")


# ----------------------------------------------------------------------------- overrides


def test_with_overrides():
    case = parse_case(base(), name="run")
    changed = with_overrides(case, model={"gamma": 1.9}, time={"t_end": 10})
    assert changed.model == dataclasses.replace(case.model, gamma=1.9)
    assert changed.time == dataclasses.replace(case.time, t_end=10.0)
    assert changed.output == OutputSpec(folder="runs/run", save_every=0.5)  # follows t_end
    assert not changed.output.given_save_every      # still the default
    assert changed.name == "run" and changed.initial == case.initial
    kept = with_overrides(case, time={"t_end": 100}, output={"save_every": 50})
    assert kept.output.save_every == 50.0
    beta = with_overrides(case, model={"beta": 0.5})
    assert beta.model.beta == 0.5 and not beta.model.given_eta
    flat = with_overrides(case, initial={"psi": "flat"})
    assert flat.initial == InitialSpec(psi="flat")
    assert with_overrides(case) == case


def test_a_save_every_the_case_gives_is_kept_when_t_end_changes():
    """``save_every`` written in the case always wins over a new ``t_end``, also where it
    equals ``t_end/20`` (the old rule took that for the default: t_end = 20 of a case with
    t_end = 200 and save_every = 10 gave 21 frames, not 3)."""
    data = base()
    data["time"]["t_end"] = 200.0
    data["output"] = {"save_every": 10.0}
    case = parse_case(data, name="run")
    assert case.output.given_save_every
    shorter = with_overrides(case, time={"t_end": 20.0})
    assert shorter.output.save_every == 10.0 and shorter.output.given_save_every
    assert with_overrides(shorter, model={"gamma": 1.9}).output.save_every == 10.0
    # a default stays a default through any chain of overrides
    del data["output"]
    default = with_overrides(parse_case(data, name="run"), model={"gamma": 1.9})
    assert not default.output.given_save_every
    assert with_overrides(default, time={"t_end": 20.0}).output.save_every == 1.0
    # and a case read back from its TOML (a run folder's case.toml) gives it explicitly
    again = parse_case(tomllib.loads(case_to_toml(default)), name="run")
    assert again.output.given_save_every and again == default


def test_overriding_the_density_drops_rho_far():
    """rho_far is read only with rho = "far-field": switching the density away drops it
    (instead of failing on a key the new density does not take); giving both keeps it."""
    case = load_case(example_path("fig4a_pair_farfield"))
    held = with_overrides(case, initial={"rho_far": 0.52})
    assert held.initial.rho == "far-field" and held.initial.rho_far == 0.52
    mean = with_overrides(held, initial={"rho": "equilibrium"})
    assert mean.initial.rho == "equilibrium" and mean.initial.rho_far is None
    with pytest.raises(CaseError, match="rho_far is used only with"):
        with_overrides(held, initial={"rho": "equilibrium", "rho_far": 0.52})


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        ({"model": {"gamma": -1}}, "[model] gamma"),
        ({"time": {"dt": 0}}, "[time] dt"),
        ({"initial": {"seed": 3}}, "[initial] seed"),  # gaussians take no seed
        ({"output": {"save_every": 1e9}}, "[output] save_every"),
        ({"model": 1.0}, "[model]"),
        ({"solver": {"tol": 1}}, "[solver]"),
    ],
)
def test_with_overrides_revalidates(overrides, fragment):
    case = parse_case(base())
    with pytest.raises(CaseError, match="with overrides") as err:
        with_overrides(case, **overrides)
    assert fragment in str(err.value)


# ----------------------------------------------------------------------------- fuzzing

WRONG = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(),
    st.sampled_from([-1, 0, -1e-300, 10**400, -(10**400), 1e308, -1e308, math.nan, math.inf]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.sampled_from(["noise", "disk", "unstable", "sbdf1", "uniform", "eigenmode", "file"]),
    st.lists(st.one_of(st.integers(-3, 3), st.floats(), st.text(max_size=2)), max_size=3),
    st.dictionaries(st.text(max_size=3), st.integers(-2, 2), max_size=2),
)
VALID = list(ROUND_TRIP.values())


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_cases_raise_only_case_error(data):
    table = copy.deepcopy(data.draw(st.sampled_from(VALID)))
    for _ in range(data.draw(st.integers(1, 3))):
        section = data.draw(st.sampled_from(sorted(table) + ["bogus"]))
        target = table.get(section)
        if isinstance(target, dict) and isinstance(target.get("bumps"), list):
            if data.draw(st.booleans()):
                target = data.draw(st.sampled_from(target["bumps"]))
        op = data.draw(st.sampled_from(["drop", "add", "replace", "section"]))
        if op == "section" or not isinstance(target, dict):
            table[section] = data.draw(WRONG)
        elif op == "drop" and target:
            del target[data.draw(st.sampled_from(sorted(target)))]
        elif op == "add":
            target[data.draw(st.text(min_size=1, max_size=6))] = data.draw(WRONG)
        elif target:
            target[data.draw(st.sampled_from(sorted(target)))] = data.draw(WRONG)
    try:
        case = parse_case(table)
    except CaseError:
        return
    assert isinstance(case, Case)
    assert parse_case(tomllib.loads(case_to_toml(case))) == case


@pytest.mark.parametrize("section", ["container", "mesh"])
def test_huge_integer_in_container(section):
    # TOML integers are unbounded in tomllib, so a file can give this value.
    data = base()
    data[section]["lx" if section == "container" else "h"] = 10**400
    with pytest.raises(CaseError):
        parse_case(data)
