"""The ``[initial]`` section of a case file: what psi and rho start as, validated into
:class:`InitialSpec` (its bumps and oscillons as :class:`Bump` and :class:`Oscillon`), and
written back as a TOML table. :mod:`fem_granular.case` parses the other sections and
re-exports these names; :mod:`fem_granular.initial` builds the fields they describe.

Two checks live here because ``[initial]`` needs them and :mod:`fem_granular.case` shares
them: :func:`path_key` (a key naming a file or folder) and :data:`MODEL_BOUND` (the range
of the scaled model, which ``[initial] rho_far`` obeys like ``[model] mu``).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fem_granular.runfolder.formats import FORMATS
from fem_granular.runfolder.names import FRAMES
from fem_granular.shapes import REGISTRY, ContainerSpec
from fem_granular.validation import MISSING, Table, as_float, options, path_problem, show

PSI_KINDS = ("flat", "noise", "gaussians", "eigenmode", "oscillons", "rolls", "squares", "file")
RHO_KINDS = ("uniform", "equilibrium", "far-field", "file")
#: Plane-wave seeds: rolls cos(k x'), squares cos(k x') + cos(k y') (fem_granular.initial).
WAVE_KINDS = ("rolls", "squares")
UNSTABLE = "unstable"
# Containers whose Neumann eigenfunctions are known in closed form.
EIGENMODE_SHAPES = tuple(name for name, shape in REGISTRY.items() if shape.modes is not None)

# The [initial] keys each kind of psi reads; any other key is a mistake worth reporting.
_INITIAL_KEYS = {
    "flat": ("psi", "rho"),
    "noise": ("psi", "amplitude", "seed", "rho"),
    "gaussians": ("psi", "bumps", "phase", "rho"),
    "eigenmode": ("psi", "mode", "amplitude", "phase", "rho"),
    "file": ("psi", "path", "rho"),
    "oscillons": ("psi", "oscillons", "radial_extent", "radial_h", "rho"),
    "rolls": ("psi", "amplitude", "k", "phase", "noise", "seed", "rho"),
    "squares": ("psi", "amplitude", "k", "phase", "noise", "seed", "rho"),
}
# rho = "far-field" reads one more key, with every kind of psi.
_FAR_FIELD_KEYS = ("rho_far",)
_BUMP_KEYS = ("x", "y", "amplitude", "width", "phase")
_OSCILLON_KEYS = ("x", "y", "polarity", "phase")


@dataclass(frozen=True)
class Bump:
    """One Gaussian bump ``amplitude exp(-|x - x0|^2 / width^2) exp(i phase)`` of psi.

    ``phase`` is in radians, or ``"unstable"`` for the phase of the growing linear mode,
    which the solver resolves from the model parameters.
    """

    x: float
    y: float
    amplitude: float
    width: float
    phase: float | str = UNSTABLE


@dataclass(frozen=True)
class Oscillon:
    """One stationary oscillon placed at ``(x, y)``: ``polarity`` (+1 or -1, the symmetry
    psi -> -psi) times the radial solution, turned by ``phase`` radians (0: as solved)."""

    x: float
    y: float
    polarity: int = 1
    phase: float = 0.0


@dataclass(frozen=True)
class InitialSpec:
    """Initial state: the kind of psi, its parameters, and how rho is set.

    Only the fields that belong to ``psi`` are meaningful; the others keep their defaults.

    Attributes
    ----------
    psi : str
        One of :data:`PSI_KINDS` (:mod:`fem_granular.initial` says what each is).
    amplitude : float
        Noise: standard deviation of u and v. Eigenmode: amplitude of the mode. Rolls and
        squares: amplitude of each standing wave.
    seed : int
        Noise, and the added noise of rolls and squares: seed of the random generator.
    bumps : tuple of Bump
        Gaussians: the bumps, each with its phase resolved (its own or ``phase``).
    mode : tuple of int or None
        Eigenmode: ``(m, n)`` on a rectangle, ``(m, j)`` on a disk or a sector.
    phase : float or str
        Eigenmode phase, and the default phase of bumps; ``"unstable"`` or radians.
    rho : str
        ``"uniform"`` (rho = mu), ``"equilibrium"`` (``rho = rho0 exp(-eta |psi|^2)``, mean mu),
        ``"far-field"`` (``rho = rho_far exp(-eta |psi|^2)``: the far field is held at rho_far
        and the mean follows from it), or ``"file"`` (psi = "file" only: the file's rho,
        rescaled to mean mu).
    rho_far : float or None
        Far-field: the density where psi = 0; ``None`` means [model] mu.
    k : float or None
        Rolls and squares: the wavenumber; ``None`` means k_c of [model].
    noise : float
        Rolls and squares: standard deviation of nodal noise added to u and v.
    oscillons : tuple of Oscillon
        Oscillons: where, with which polarity and phase; the radial profile is solved on
        0 < r < ``radial_extent`` with elements of ``radial_h`` (fem_granular.oscillon).
    path : str or None
        File: a VTU frame (or a run folder, meaning its last frame), resolved to an
        absolute path.
    """

    psi: str = "noise"
    amplitude: float = 0.01
    seed: int = 0
    bumps: tuple[Bump, ...] = ()
    mode: tuple[int, int] | None = None
    phase: float | str = UNSTABLE
    rho: str = "equilibrium"
    path: str | None = None
    oscillons: tuple[Oscillon, ...] = ()
    radial_extent: float = 40.0
    radial_h: float = 0.1
    rho_far: float | None = None
    k: float | None = None
    noise: float = 0.0


#: The model is scaled so that its parameters are of order one; beyond this they are typos.
MODEL_BOUND = 1e6


def _phase(t: Table, key: str, default: Any) -> float | str:
    """A phase: radians, or ``"unstable"`` for the phase of the growing linear mode."""
    value = t.get(key, default, "")
    if value == UNSTABLE and isinstance(value, str):
        return UNSTABLE
    number = as_float(value)
    if number is None:
        t.fail(
            f'{t.name(key)} must be a finite number (radians) or "{UNSTABLE}" (the '
            f"phase of the growing linear mode); given {show(value)}."
        )
    return number


def path_key(t: Table, key: str, value: Any, what: str) -> str:
    """A key naming a file or folder: a non-empty string that can be a path at all
    (:func:`~fem_granular.validation.path_problem`), with a leading ``~`` expanded to the
    home folder as a shell would."""
    if not isinstance(value, str) or not value.strip():
        t.fail(f"{t.name(key)} must be {what}; given {show(value)}.")
    problem = path_problem(value, recorded=True)   # case.toml records it
    if problem is not None:
        t.fail(f"{t.name(key)} = {show(value)} is not a usable path: {problem}.")
    return os.path.expanduser(value)


def _frame_path(t: Table, value: Any, base_dir: Path) -> str:
    """A frame file (a VTU, or an XDMF run's HDF5 frame), or a run folder's last frame,
    looked up beside the case, then the cwd."""
    value = path_key(t, "path", value, "the path of a .vtu frame or a run folder")
    for root in (base_dir, Path.cwd()):
        p = (root / value).resolve()
        if path_problem(str(p), recorded=True) is not None:     # case.toml records it
            t.fail(f"{t.name('path')} = {show(value)} is not a usable path: "
                   f"{path_problem(str(p), recorded=True)} (it resolves to {str(p)!r}).")
        if p.is_dir():
            frames = next((found for f in FORMATS.values() if (found := sorted(
                (p / FRAMES).glob(f"frame_*{f.suffix}")))), [])
            if frames:
                return str(frames[-1])
        elif p.is_file() and p.suffix in {f.suffix for f in FORMATS.values()}:
            return str(p)
    t.fail(f"[initial] path: {value!r} is neither a frame (.vtu, or .h5 of an XDMF run) nor "
           f"a run folder with frames (looked in {base_dir} and {Path.cwd()}).")


def parse_initial(data: Any, container: ContainerSpec, prefix: str,
                  base_dir: Path) -> InitialSpec:
    """Validate the ``[initial]`` table ``data`` (for the case's ``container``; a frame
    path looked up beside the case, in ``base_dir``, then the cwd).

    Raises
    ------
    CaseError
        A key its psi does not read, a wrong type or value, or a frame not found; the
        message starts with ``prefix`` (the case file).
    """
    t = Table(data, "[initial]", prefix)
    psi = t.choice("psi", PSI_KINDS, "noise")
    t.check_keys(_INITIAL_KEYS[psi] + _FAR_FIELD_KEYS, f' (not used with psi = "{psi}")')
    rho = t.choice("rho", RHO_KINDS, "file" if psi == "file" else "equilibrium")
    if rho == "file" and psi != "file":
        t.fail('[initial] rho = "file" needs psi = "file" (a frame to read rho from).')
    density = {"rho": rho, "rho_far": _rho_far(t, rho)}
    if psi == "file":
        path = t.get("path", MISSING, "the path of a VTU frame or of a run folder")
        return InitialSpec(psi=psi, path=_frame_path(t, path, base_dir), **density)
    if psi == "flat":
        return InitialSpec(psi=psi, **density)
    if psi == "oscillons":
        items = t.get("oscillons", MISSING, "an array of tables {x, y, polarity, phase}")
        if not isinstance(items, list) or not items:
            t.fail("[initial] oscillons must be a non-empty array of tables "
                   f"{{x, y, polarity, phase}}; given {show(items)}.")
        return InitialSpec(
            psi=psi,
            oscillons=tuple(_parse_oscillon(o, i, prefix) for i, o in enumerate(items, 1)),
            radial_extent=t.real("radial_extent", 40.0, low=0, strict=True),
            radial_h=t.real("radial_h", 0.1, low=0, strict=True), **density)
    if psi == "noise":
        return InitialSpec(
            psi=psi,
            amplitude=t.real("amplitude", 0.01, low=0),
            seed=t.integer("seed", 0),
            **density,
        )
    phase = _phase(t, "phase", UNSTABLE)
    if psi == "gaussians":
        bumps = t.get("bumps", MISSING, "an array of tables {x, y, amplitude, width, phase}")
        if not isinstance(bumps, list) or not bumps:
            t.fail(
                "[initial] bumps must be a non-empty array of tables "
                f"{{x, y, amplitude, width, phase}}; given {show(bumps)}."
            )
        parsed = tuple(_parse_bump(bump, i, phase, prefix) for i, bump in enumerate(bumps, 1))
        return InitialSpec(psi=psi, bumps=parsed, phase=phase, **density)
    if psi in WAVE_KINDS:
        return InitialSpec(
            psi=psi,
            amplitude=t.real("amplitude", 0.01),
            k=None if t.get("k", None, "") is None else t.real("k", low=0, strict=True),
            phase=phase,
            noise=t.real("noise", 0.0, low=0),
            seed=t.integer("seed", 0),
            **density,
        )
    return InitialSpec(
        psi=psi,
        amplitude=t.real("amplitude", 0.01),
        mode=_parse_mode(t, container),
        phase=phase,
        **density,
    )


def _rho_far(t: Table, rho: str) -> float | None:
    """``[initial] rho_far``, the density held where psi = 0; read only with
    ``rho = "far-field"``, and ``None`` (meaning [model] mu) when not given."""
    if rho != "far-field":
        if "rho_far" in t.data:
            t.fail(f'[initial] rho_far is used only with rho = "far-field" (the density held '
                   f'where psi = 0, default [model] mu); here rho = "{rho}". Remove rho_far, '
                   'or set rho = "far-field".')
        return None
    if t.get("rho_far", None, "") is None:
        return None
    value = t.real("rho_far", low=0)
    if value > MODEL_BOUND:
        t.fail(f"[initial] rho_far = {value!r} is beyond the range of this scaled model "
               f"(0 <= rho_far <= {MODEL_BOUND:g}, like [model] mu).")
    return value


def _parse_bump(data: Any, index: int, phase: float | str, prefix: str) -> Bump:
    t = Table(data, f"[initial] bumps #{index}", prefix)
    t.check_keys(_BUMP_KEYS)
    return Bump(
        x=t.real("x"),
        y=t.real("y"),
        amplitude=t.real("amplitude", nonzero=True),
        width=t.real("width", low=0, strict=True),
        phase=_phase(t, "phase", phase),
    )


def _parse_oscillon(data: Any, index: int, prefix: str) -> Oscillon:
    t = Table(data, f"[initial] oscillons #{index}", prefix)
    t.check_keys(_OSCILLON_KEYS)
    polarity = t.get("polarity", 1, "+1 or -1")
    if isinstance(polarity, bool) or polarity not in (1, -1):
        t.fail(f"{t.name('polarity')} must be +1 or -1; given {show(polarity)}.")
    return Oscillon(x=t.real("x"), y=t.real("y"), polarity=int(polarity),
                    phase=t.real("phase", 0.0))


def _parse_mode(t: Table, container: ContainerSpec) -> tuple[int, int]:
    shape = container.shape
    what, lows = container.geometry.modes, container.geometry.mode_lows
    if what is None:
        t.fail(
            '[initial] psi = "eigenmode" needs a container whose Neumann eigenmodes are known '
            f"exactly, one of {options(EIGENMODE_SHAPES)}; [container] shape is "
            f'"{shape}". Use psi = "noise" or "gaussians" there.'
        )
    mode = t.get("mode", MISSING, what)
    if not (
        isinstance(mode, list)
        and len(mode) == 2
        and all(
            isinstance(k, int) and not isinstance(k, bool) and k >= low
            for k, low in zip(mode, lows, strict=True)
        )
    ):
        t.fail(
            f"[initial] mode on a {shape} must be two whole numbers {what}; given {show(mode)}."
        )
    return (mode[0], mode[1])


def initial_table(ini: InitialSpec) -> dict[str, Any]:
    """``[initial]`` as the TOML table that :func:`parse_initial` reads back into ``ini``:
    only the keys its kind of psi reads, and none left to their default from [model]."""
    full = {
        "psi": ini.psi,
        "amplitude": ini.amplitude,
        "seed": ini.seed,
        "bumps": [dataclasses.asdict(b) for b in ini.bumps],
        "mode": list(ini.mode) if ini.mode is not None else None,
        "phase": ini.phase,
        "rho": ini.rho,
        "path": ini.path,
        "oscillons": [dataclasses.asdict(o) for o in ini.oscillons],
        "radial_extent": ini.radial_extent,
        "radial_h": ini.radial_h,
        "k": ini.k,
        "noise": ini.noise,
        "rho_far": ini.rho_far,
    }
    return {key: full[key] for key in _INITIAL_KEYS[ini.psi] + _FAR_FIELD_KEYS
            if full[key] is not None}     # None: the default from [model]
