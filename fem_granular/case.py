"""Case files: the TOML description of one simulation, validated into frozen dataclasses.

A case file has the sections ``[model]``, ``[container]``, ``[mesh]`` and ``[time]``
(required) and ``[initial]``, ``[output]``, ``[noise]`` (optional; ``[noise]`` is
:mod:`fem_granular.noise`'s). ``[container]`` is validated by
:mod:`fem_granular.shapes`, ``[mesh]`` by :mod:`fem_granular.mesh_sizes` and ``[initial]``
by :mod:`fem_granular.case_initial` (whose names this module re-exports); everything
else here, all through the reader of :mod:`fem_granular.validation`. Every mistake a user can
make in a case file raises :class:`~fem_granular.errors.CaseError` whose message names the
field as ``[section] key``, says what is allowed and what was given.

Examples
--------
>>> import tomllib
>>> from fem_granular.examples import example_path
>>> case = load_case(example_path("oscillon_disk"))        # cases/oscillon_disk.toml
>>> longer = with_overrides(case, time={"t_end": 400.0})
>>> case.time.t_end, longer.time.t_end
(200.0, 400.0)
>>> text = case_to_toml(longer)                             # every default filled in
>>> parse_case(tomllib.loads(text), name=longer.name, source=longer.source) == longer
True
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fem_granular.case_initial import (  # Bump, InitialSpec, Oscillon: re-exported
    MODEL_BOUND,
    Bump,
    InitialSpec,
    Oscillon,
    initial_table,
    parse_initial,
    path_key,
)
from fem_granular.errors import CaseError
from fem_granular.mesh_sizes import MeshOptions, parse_mesh_options
from fem_granular.model import ModelParams  # re-exported: the case's [model]
from fem_granular.noise import OFF, NoiseSpec, noise_table, parse_noise
from fem_granular.runfolder.formats import FORMATS
from fem_granular.schemes import SCHEMES
from fem_granular.shapes import ContainerSpec, parse_container
from fem_granular.validation import Table, as_float, read_toml, show, toml_string

__all__ = [
    "Bump",
    "Case",
    "InitialSpec",
    "ModelParams",
    "Oscillon",
    "OutputSpec",
    "TimeSpec",
    "as_case",
    "case_to_toml",
    "load_case",
    "parse_case",
    "with_overrides",
]

SECTIONS = ("model", "container", "mesh", "initial", "time", "output", "noise")
REQUIRED_SECTIONS = ("model", "container", "mesh", "time")
# The key that selects what the rest of a section means (used when merging overrides).
_KIND_KEYS = {"container": "shape", "initial": "psi"}


# ----------------------------------------------------------------------------- dataclasses


@dataclass(frozen=True)
class TimeSpec:
    """Time stepping: IMEX scheme, step, final time and implicit shift ``s``.

    With ``tol`` set the step adapts on the ladder ``dt * 2**k`` between ``dt_min``
    (default dt/64) and ``dt_max`` (default 16 dt), both ``dt`` times a power of two.
    """

    dt: float
    t_end: float
    scheme: str = "sbdf2"
    shift: float = 1.0
    tol: float | None = None
    dt_min: float | None = None
    dt_max: float | None = None


@dataclass(frozen=True)
class OutputSpec:
    """Where results go (as given; relative to the working directory at run time), how
    much simulated time separates saved frames, and when checkpoints are written: every
    ``checkpoint_every`` of simulated time and at least every ``checkpoint_wall`` seconds
    of wall time. ``given_save_every`` is False where ``save_every`` is the default
    ``t_end/20``, which :func:`with_overrides` then recomputes from a new ``t_end``."""

    folder: str
    save_every: float
    checkpoint_every: float | None = None   # None: at every saved frame
    checkpoint_wall: float = 600.0
    format: str = "vtu"    # "vtu": a VTU per frame and run.pvd; "xdmf": mesh.h5 once,
    #                        an HDF5 file of fields per frame and run.xdmf
    given_save_every: bool = dataclasses.field(default=True, compare=False)


@dataclass(frozen=True)
class Case:
    """A fully validated case. ``source`` is the file it was read from, if any; ``noise``
    the ``[noise]`` section (:mod:`fem_granular.noise`)."""

    name: str
    model: ModelParams
    container: ContainerSpec
    mesh: MeshOptions
    initial: InitialSpec
    time: TimeSpec
    output: OutputSpec
    source: str | None = None
    noise: NoiseSpec = OFF


# ----------------------------------------------------------------------------- validation



def _parse_model(data: Any, prefix: str) -> ModelParams:
    t = Table(data, "[model]", prefix)
    t.check_keys(("gamma", "omega", "b", "alpha", "beta", "eta", "mu"))
    for key, value in t.data.items():
        number = as_float(value)
        if number is not None and abs(number) > MODEL_BOUND * (1 + 1e-9):  # round-trip slack
            t.fail(f"[model] {key} = {value!r} is beyond the range of this scaled model "
                   f"(|{key}| <= {MODEL_BOUND:g}); the parameters are of order one.")
    gamma = t.real("gamma", low=0)
    omega = t.real("omega")
    b = t.real("b")
    alpha = t.real("alpha", low=0)
    mu = t.real("mu", low=0)
    if ("beta" in t.data) == ("eta" in t.data):
        given = "both were given" if "beta" in t.data else "neither was given"
        t.fail(
            "Give exactly one of [model] beta (granular diffusion, a finite number > 0) and "
            f"[model] eta (= alpha/beta, a finite number > 0); {given}."
        )
    if "beta" in t.data:
        return ModelParams(gamma, omega, b, alpha, t.real("beta", low=0, strict=True), mu)
    eta = t.real("eta", low=0, strict=True)
    if alpha == 0:
        t.fail(
            "[model] eta = alpha/beta needs [model] alpha > 0, but alpha = 0; "
            "give [model] beta (a finite number > 0) instead."
        )
    beta = alpha / eta
    if not (math.isfinite(beta) and beta > 0):
        t.fail(
            f"[model] eta = {eta!r} with alpha = {alpha!r} gives beta = alpha/eta = {beta!r}, "
            "which must be a finite number > 0; give [model] beta directly."
        )
    return ModelParams(gamma, omega, b, alpha, beta, mu, given_eta=True)


def _parse_time(data: Any, prefix: str) -> TimeSpec:
    t = Table(data, "[time]", prefix)
    t.check_keys(("scheme", "dt", "t_end", "shift", "tol", "dt_min", "dt_max"))
    scheme = t.choice("scheme", SCHEMES, "sbdf2")
    dt = t.real("dt", low=0, strict=True)
    t_end = t.real("t_end", low=0, strict=True)
    if t_end < dt:
        t.fail(f"[time] t_end must be >= [time] dt = {dt!r}; given {t_end!r}.")
    adaptive = {}
    for key in ("tol", "dt_min", "dt_max"):
        if t.get(key, None, "") is not None:
            adaptive[key] = t.real(key, low=0, strict=True)
    if adaptive and "tol" not in adaptive:
        t.fail("[time] dt_min and dt_max need [time] tol (which turns on the adaptive step).")
    if adaptive and not SCHEMES[scheme].variable_step:
        steps = ", ".join(f'"{k}"' for k, s in SCHEMES.items() if s.variable_step)
        t.fail(f"[time] tol: the adaptive step needs a variable-step scheme ({steps}); "
               f'"{scheme}" has fixed-step coefficients only. Remove [time] tol (and '
               "dt_min, dt_max), or choose one of those schemes.")
    for key, ratio, side in (("dt_min", dt / adaptive.get("dt_min", dt), "at most"),
                             ("dt_max", adaptive.get("dt_max", dt) / dt, "at least")):
        if not (ratio >= 1 and math.log2(ratio).is_integer()):
            t.fail(f"[time] {key} must be dt times a power of two, {side} dt = {dt!r} (the "
                   f"step ladder dt * 2**k); given {adaptive[key]!r}.")
    return TimeSpec(dt=dt, t_end=t_end, scheme=scheme, shift=t.real("shift", 1.0, low=0),
                    **adaptive)


def _check_stability_angle(model: ModelParams, time: TimeSpec, prefix: str) -> None:
    r"""Refuse a scheme whose implicit part is not stable on the whole spectrum.

    The eigenvalues of :math:`(1 + ib)\nabla^2` are :math:`-k^2(1 + ib)`, at the angle
    :math:`\arctan|b|` from the negative real axis, and reach any size on fine meshes, so
    the BDF part must be :math:`A(\alpha)`-stable with :math:`\alpha \ge \arctan|b|`.
    """
    scheme = SCHEMES[time.scheme]
    angle = math.degrees(math.atan(abs(model.b)))
    if angle > scheme.angle:
        ok = ", ".join(f'"{k}"' for k, s in SCHEMES.items() if s.angle >= angle)
        raise CaseError(
            f'{prefix}[time] scheme = "{time.scheme}" is unstable for [model] b = {model.b!r}: '
            f"the dispersion puts eigenvalues at arctan|b| = {angle:.2f} degrees from the "
            f"negative real axis, beyond the scheme's stability angle A({scheme.angle:.2f} "
            f"degrees). Use a scheme stable there ({ok}), or a smaller |b|.")


def _parse_output(data: Any, name: str, time: TimeSpec, prefix: str) -> OutputSpec:
    t = Table(data, "[output]", prefix)
    t.check_keys(("folder", "save_every", "checkpoint_every", "checkpoint_wall", "format"))
    folder = path_key(t, "folder", t.get("folder", f"runs/{name}", ""),
                   "a non-empty string (a path)")
    save_every = t.real("save_every", time.t_end / 20, low=0, strict=True)
    if save_every > time.t_end:
        t.fail(
            f"[output] save_every must be <= [time] t_end = {time.t_end!r}; given {save_every!r}."
        )
    checkpoint_every = t.get("checkpoint_every", None, "")
    if checkpoint_every is not None:
        checkpoint_every = t.real("checkpoint_every", low=0, strict=True)
    checkpoint_wall = t.real("checkpoint_wall", 600.0, low=0, strict=True)
    fmt = t.choice("format", tuple(FORMATS), "vtu")      # the registered frame formats
    return OutputSpec(folder=folder, save_every=save_every, checkpoint_every=checkpoint_every,
                      checkpoint_wall=checkpoint_wall, format=fmt,
                      given_save_every="save_every" in t.data)


def _delegate(parse: Callable[..., Any], *args: Any, prefix: str) -> Any:
    """Run the parser of ``[container]`` or ``[mesh]``, adding the file name to its errors."""
    try:
        return parse(*args)
    except CaseError as err:
        raise CaseError(prefix + str(err)) from err


def parse_case(
    data: dict,
    name: str = "case",
    base_dir: Path | None = None,
    source: str | None = None,
) -> Case:
    """Validate a parsed TOML structure into a :class:`Case`.

    Parameters
    ----------
    data : dict
        The case as ``tomllib`` returns it: one table per section.
    name : str
        Name of the case; the default output folder is ``runs/<name>``.
    base_dir : Path, optional
        Directory that relative file names in ``[container]`` are relative to; defaults
        to the directory of ``source``, else the current working directory.
    source : str, optional
        The file the data came from; it prefixes every error message.

    Returns
    -------
    Case

    Raises
    ------
    CaseError
        On the first problem found: unknown or missing sections or keys, wrong types,
        values out of range, contradictory keys.
    """
    prefix = f"{source}: " if source else ""
    if base_dir is None:
        base_dir = Path(source).parent if source else Path.cwd()
    if not isinstance(data, dict):
        raise CaseError(f"{prefix}A case must be a table of sections; given {show(data)}.")
    allowed = ", ".join(f"[{s}]" for s in SECTIONS)
    for key, value in data.items():
        if key not in SECTIONS:
            kind = "section" if isinstance(value, dict) else "top-level key"
            raise CaseError(
                f"{prefix}Unknown {kind} [{key}]; a case file has only the sections {allowed}."
            )
    for section in REQUIRED_SECTIONS:
        if section not in data:
            raise CaseError(
                f"{prefix}Missing required section [{section}]; the sections are {allowed}, "
                f"of which [initial], [output] and [noise] are optional."
            )
    model = _parse_model(data["model"], prefix)
    table = Table(data["container"], "[container]", prefix)
    if isinstance(table.data.get("path"), str):     # the rest is parse_container's
        path_key(table, "path", table.data["path"], "the path of a .msh or .geo file")
    container_table = table.data
    container = _delegate(parse_container, container_table, base_dir, prefix=prefix)
    mesh_table = Table(data["mesh"], "[mesh]", prefix).data
    mesh = _delegate(parse_mesh_options, mesh_table, prefix=prefix)
    initial = parse_initial(data.get("initial", {}), container, prefix, base_dir)
    time = _parse_time(data["time"], prefix)
    _check_stability_angle(model, time, prefix)
    output = _parse_output(data.get("output", {}), name, time, prefix)
    noise = parse_noise(data.get("noise", {}), time.tol is not None, prefix)
    return Case(name, model, container, mesh, initial, time, output, source, noise)


def load_case(path: str | Path) -> Case:
    """Read and validate a case file.

    The case is named after the file's stem, and relative file names in ``[container]``
    are relative to the file's directory.

    Parameters
    ----------
    path : str or Path
        The TOML case file.

    Returns
    -------
    Case

    Raises
    ------
    CaseError
        If the file cannot be read, is not valid TOML (the message gives the line and the
        parser's reason), or does not describe a valid case.
    """
    path = Path(path)
    data = read_toml(path, "case file")
    return parse_case(data, name=path.stem, base_dir=path.absolute().parent, source=str(path))


def as_case(obj: Case | dict | str | Path) -> Case:
    """A :class:`Case` from a case, a parsed TOML structure, or the path of a case file."""
    if isinstance(obj, Case):
        return obj
    if isinstance(obj, dict):
        return parse_case(obj)
    if isinstance(obj, str | Path):
        return load_case(obj)
    raise TypeError(f"as_case needs a Case, a dict or a path, not {type(obj).__name__}")


# ----------------------------------------------------------------------------- writing


def _eta_for(alpha: float, beta: float) -> float:
    """An eta that parses back to exactly ``beta = alpha / eta``.

    ``alpha / (alpha / eta)`` can miss the user's eta by an ulp or two, which would change
    beta on re-reading; the wanted eta lies within a few ulps, so step through them.
    """
    guess = alpha / beta
    candidates = [guess]
    up = down = guess
    for _ in range(8):
        up, down = math.nextafter(up, math.inf), math.nextafter(down, 0.0)
        candidates += [up, down]
    return next((e for e in candidates if alpha / e == beta), guess)


def _case_tables(case: Case) -> dict[str, dict[str, Any]]:
    """The case as TOML tables that :func:`parse_case` turns back into an equal case."""
    m = case.model
    model: dict[str, Any] = {"gamma": m.gamma, "omega": m.omega, "b": m.b, "alpha": m.alpha}
    if m.given_eta:
        model["eta"] = _eta_for(m.alpha, m.beta)
    else:
        model["beta"] = m.beta
    model["mu"] = m.mu
    t = case.time
    return {
        "model": model,
        "container": case.container.to_table(),
        "mesh": case.mesh.to_table(),
        "initial": initial_table(case.initial),
        "time": {"scheme": t.scheme, "dt": t.dt, "t_end": t.t_end, "shift": t.shift}
        | {k: getattr(t, k) for k in ("tol", "dt_min", "dt_max") if getattr(t, k) is not None},
        "output": {"folder": case.output.folder, "save_every": case.output.save_every,
                   "checkpoint_wall": case.output.checkpoint_wall,
                   "format": case.output.format}
        | ({"checkpoint_every": case.output.checkpoint_every}
           if case.output.checkpoint_every is not None else {}),
    } | noise_table(case.noise)


def case_to_toml(case: Case) -> str:
    """Write a case as TOML text that :func:`parse_case` reads back into an equal case.

    ``name`` and ``source`` are not part of the text (they come from the file's name and
    location); pass them to :func:`parse_case` to restore them.

    Parameters
    ----------
    case : Case

    Returns
    -------
    str
        The case file, with a header comment.
    """
    # ASCII (other characters escaped), whatever the name and the locale: a comment needs
    # no round trip, and the text is read back in the locale's encoding
    origin = (f" (read from {case.source.encode('ascii', 'backslashreplace').decode()})"
              if case.source else "")
    lines = [f"# fem-granular case {case.name!r}{origin}, written by case_to_toml."]
    for section, table in _case_tables(case).items():
        lines += ["", f"[{section}]"]
        lines += [f"{_toml_key(k)} = {_toml_value(v, multiline=True)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else toml_string(key)


def _toml_value(value: Any, multiline: bool = False) -> str:
    """One TOML value; arrays of tables go one entry per line when ``multiline``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)  # repr round-trips floats and spells inf/nan the TOML way
    if isinstance(value, str):
        return toml_string(value)
    if isinstance(value, list | tuple):
        items = [_toml_value(v) for v in value]
        if multiline and any(isinstance(v, dict) for v in value):
            return "[\n" + "".join(f"    {item},\n" for item in items) + "]"
        return "[" + ", ".join(items) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"cannot write a {type(value).__name__} as TOML")


# ----------------------------------------------------------------------------- overrides


def with_overrides(case: Case, **sections: dict[str, Any]) -> Case:
    """A copy of ``case`` with some keys changed, validated like a case file.

    Each keyword is a section name whose dict is merged into that section's table, e.g.
    ``with_overrides(case, model={"gamma": 1.9}, time={"t_end": 10})``. Four rules keep
    the merge from producing contradictions: giving ``beta`` or ``eta`` drops the other;
    an ``[initial] rho`` other than ``"far-field"`` drops ``rho_far`` (which only that
    density reads) unless ``rho_far`` is given too; an override that changes
    ``[container] shape`` or ``[initial] psi`` replaces that section instead of merging
    into it; and a ``save_every`` that the case left to its default ``t_end/20`` stays
    the default, so it follows a new ``t_end``, while one the case gives is kept as it
    is (give ``output={"save_every": ...}`` to change it).

    Parameters
    ----------
    case : Case
        The case to start from; its ``name`` and ``source`` are kept.
    **sections : dict
        Keys to change, by section.

    Returns
    -------
    Case

    Raises
    ------
    CaseError
        If the result is not a valid case; the message says it came from overrides.
    """
    tables: dict[str, Any] = _case_tables(case)
    if not case.output.given_save_every:     # a default stays one: t_end/20 of the new t_end
        del tables["output"]["save_every"]
    for section, override in sections.items():
        base = tables.get(section, {})
        kind = _KIND_KEYS.get(section)
        if not isinstance(override, dict):
            tables[section] = override  # parse_case reports it
            continue
        if kind in override and override[kind] != base.get(kind):
            base = {}
        if section == "model" and override.keys() & {"beta", "eta"}:
            base = {k: v for k, v in base.items() if k not in ("beta", "eta")}
        if (section == "initial" and override.get("rho", "far-field") != "far-field"
                and "rho_far" not in override):
            base = {k: v for k, v in base.items() if k != "rho_far"}
        tables[section] = {**base, **override}
    base_dir = Path(case.source).absolute().parent if case.source else None
    try:
        new = parse_case(tables, name=case.name, base_dir=base_dir)
    except CaseError as err:
        label = case.source or f"case {case.name!r}"
        raise CaseError(f"{label} with overrides: {err}") from err
    return dataclasses.replace(new, source=case.source)
