"""The validation toolkit: one message for one fault, wherever the input comes from.

The messages are the contract with the user, so they are checked word for word; the
fuzz test checks the other half of the contract: a check either returns a value that
satisfies it or raises the chosen error with a one-line message naming the field.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fem_granular import cli
from fem_granular.case import parse_case
from fem_granular.errors import CaseError, InputError
from fem_granular.mesh_sizes import MeshOptions, parse_mesh_options
from fem_granular.shapes import ContainerSpec
from fem_granular.study import parse_study
from fem_granular.validation import MISSING, Table, as_float, choice, integer, real, show


def message(call) -> str:
    with pytest.raises(InputError) as err:
        call()
    return str(err.value)


def test_table_messages():
    t = Table({"a": -1, "s": "x", "n": 1.0}, "[sec]", "f.toml: ")
    assert message(lambda: t.real("a", low=0)) == \
        "f.toml: [sec] a must be a finite number >= 0; given -1."
    assert message(lambda: t.real("a", low=-1, strict=True)) == \
        "f.toml: [sec] a must be a finite number > -1; given -1."
    assert message(lambda: t.real("s", nonzero=True)) == \
        'f.toml: [sec] s must be a finite number other than 0; given "x" (a string).'
    assert message(lambda: t.integer("n")) == \
        "f.toml: [sec] n must be a whole number >= 0; given 1.0."
    assert message(lambda: t.choice("s", ("p", "q"))) == \
        'f.toml: [sec] s must be one of "p", "q"; given "x" (a string).'
    assert message(lambda: t.real("missing", low=0, strict=True)) == \
        "f.toml: Missing required key [sec] missing: give a finite number > 0."
    assert message(lambda: t.check_keys(("a", "s"), " (here)")) == \
        "f.toml: Unknown key [sec] n (here); the allowed keys are a, s."
    assert message(lambda: Table([1], "[sec]")) == "[sec] must be a table of keys, given [1]."
    # defaults are returned unchecked-by-presence, and present keys win
    assert t.real("b", 2.5) == 2.5 and t.get("a", MISSING, "") == -1


def test_the_error_type_is_chosen_by_the_caller():
    with pytest.raises(CaseError):
        real("x", math.nan)
    with pytest.raises(InputError) as err:
        real("--x", math.nan, error=InputError)
    assert type(err.value) is InputError
    with pytest.raises(InputError) as err:
        Table({"k": True}, "[t]", error=InputError).integer("k")
    assert type(err.value) is InputError and "true (a boolean)" in str(err.value)


@pytest.mark.parametrize(("value", "expected"), [
    (True, None), (1, 1.0), (-2.5, -2.5), (math.nan, None), (-math.inf, None),
    (10**400, None), (np.float32(0.5), 0.5), (np.int64(3), 3.0), ("1", None), ([1.0], None),
])
def test_as_float(value, expected):
    assert as_float(value) == expected


def test_show_renders_values_as_the_toml_file_has_them():
    assert show(False) == "false (a boolean)"
    assert show({"a": 1}) == "a table"
    assert show('say "hi"\n') == r'"say \"hi\"\u000a" (a string)'
    assert show([1, 2.0]) == "[1, 2.0]"
    assert show(None) == "a value of type NoneType"
    long = show(list(range(40)))
    assert long.endswith("... (cut)") and len(long) == 59


@settings(max_examples=300, deadline=None)
@given(value=st.one_of(st.none(), st.booleans(), st.integers(), st.floats(), st.text(max_size=4),
                       st.lists(st.integers(), max_size=2)),
       low=st.one_of(st.none(), st.floats(-10, 10)), strict=st.booleans(),
       nonzero=st.booleans())
def test_real_accepts_exactly_the_values_it_promises(value, low, strict, nonzero):
    try:
        x = real("[s] k", value, low=low, strict=strict, nonzero=nonzero, prefix="p: ")
    except CaseError as err:
        text = str(err)
        assert text.startswith("p: [s] k must be a finite number") and "\n" not in text
        number = as_float(value)
        assert (number is None or (low is not None and (number < low or strict and number == low))
                or (nonzero and number == 0))
        return
    assert isinstance(x, float) and math.isfinite(x) and x == float(value)
    assert low is None or (x > low if strict else x >= low)
    assert not (nonzero and x == 0)


@settings(max_examples=200, deadline=None)
@given(value=st.one_of(st.booleans(), st.integers(-5, 5), st.floats(), st.text(max_size=3)))
def test_integer_and_choice(value):
    try:
        assert integer("k", value, low=-2) == value and value >= -2
        assert isinstance(value, int) and not isinstance(value, bool)
    except CaseError as err:
        assert str(err).startswith("k must be a whole number >= -2; given ")
    try:
        assert choice("c", value, ("a", "")) in ("a", "")
    except CaseError as err:
        assert str(err).startswith('c must be one of "a", ""; given ')


# ------------------------------------------------------------------ every input uses it

def test_the_same_fault_reads_the_same_in_cases_containers_meshes_studies_and_flags():
    """A negative length in each kind of input: the same words, only the name differs."""
    model = {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527}
    case = {"model": model, "container": {"shape": "disk", "radius": -2}, "mesh": {"h": 1},
            "time": {"dt": 0.5, "t_end": 1}}
    assert message(lambda: parse_case(case)) == \
        "[container] radius must be a finite number > 0; given -2."
    assert message(lambda: ContainerSpec("sector", radius=-2, angle=90)) == \
        "[container] radius must be a finite number > 0; given -2."
    assert message(lambda: parse_mesh_options({"h": -2})) == \
        "[mesh] h must be a finite number > 0; given -2."
    assert message(lambda: MeshOptions(h=1.0, refine_wall=(0.5, -2))) == \
        "[mesh] refine_wall.width must be a finite number > 0; given -2."
    study = {"study": {"area": -2}, "container": [{"shape": "disk", "radius": 1.0}],
             "base": {k: v for k, v in case.items() if k != "container"}}
    assert message(lambda: parse_study(study)) == \
        "[study] area must be a finite number > 0; given -2."
    assert message(lambda: cli.model_params(1.8, 0.5, 2.0, 1.0, 1.0, -2.0)) == \
        "--eta must be a finite number > 0; given -2.0."
    # the flags are checked for finiteness like the case file's [model]
    assert message(lambda: cli.model_params(1.8, 0.5, math.nan, 1.0, 1.0, 2.0)) == \
        "--b must be a finite number; given nan."
    p = cli.model_params(1.8, 0.5, 2.0, 1.0, 1.0, 2.78)
    assert p == parse_case({**case, "container": {"shape": "disk", "radius": 2}}
                           | {"model": {**model, "mu": 0.5}}).model
