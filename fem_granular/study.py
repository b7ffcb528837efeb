"""Study files: one base case, several containers and a set of parameter points.

A study is the question "how does the container's shape change the pattern?" asked as a
grid of runs, one per (container, parameter point). This module reads and validates the
study file and expands it into a plan of fully validated cases; :mod:`fem_granular.parallel`
runs the plan on Dask and :mod:`fem_granular.study_report` draws it.

A study file (TOML)::

    [study]
    base = "../fig4d_lattice.toml"   # a case file, relative to this file; or a [base] table
    folder = "runs/studies/shapes"   # default runs/studies/<file stem>
    scale = "area"                   # "area" (default), "size" or "none"
    area = 3600.0                    # target area; default the base container's
    field = "re_psi"                 # the field the montages show
    seeds = 32                       # optional: an ensemble of 32 noisy runs per point
    event = {column = "max_abs_psi", above = 0.3}   # optional, with seeds: an event time

    [[container]]                    # proportions only, when scaled
    label = "disk"                   # optional; default the shape (numbered if repeated)
    shape = "disk"
    radius = 1.0

    [grid]                           # every combination of these (a Cartesian product)
    model.gamma = [1.84, 1.86]
    mesh.h = [0.7, 1.0]

or, instead of ``[grid]``, a list of points, ``[[point]]`` with ``model.gamma = 1.84`` and
so on. Without either the study has one point, the base case itself.

Ensembles. ``seeds = n`` runs every (container, point) ``n`` times, with the base case's
``[noise] seed`` (which must be given, with ``psi > 0``) and ``[noise] stream = 0 …
n - 1``: the streams of :class:`~numpy.random.SeedSequence` that ``spawn(n)`` gives,
independent by construction. The parameter ``noise.stream`` is then one more column of
the results, and :func:`ensemble` reduces the table to one row per (container, point):
the mean and spread of each measure over the streams. ``event = {column, above | below}``
adds the time of an event, the first saved frame at which a column of
``diagnostics.csv`` reaches the value (for example when noise below threshold has grown
``max_abs_psi`` to an oscillon's): its mean and spread over the runs that had it, and
how many did.

Scaling. With ``scale = "area"`` every container is scaled about the origin by
:math:`s = \\sqrt{A/A_0}` so that its area is :math:`A`; with ``scale = "size"`` by
:math:`s = D/D_0`, where :math:`D_0` is the container's longest extent (the longer side
of its bounding box: the diameter of a disk); ``"none"`` keeps the containers as given.
Only the container is scaled: the mesh size ``h``, the model and the positions of the
initial seeds keep their values, because they are physical lengths. A ``file`` container
(a user's ``.msh`` or ``.geo``) is always used at its own size, whatever ``scale`` says;
its measured area is in the results table.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .case import Case, case_to_toml, load_case, parse_case, with_overrides
from .errors import CaseError
from .runfolder import CSV_COLUMNS, read_rows
from .shapes import ContainerSpec, parse_container
from .validation import Table, path_problem, read_toml

__all__ = ["PlannedRun", "Study", "StudyContainer", "ensemble", "extent", "load_study",
           "parameters", "parse_study", "plan", "point_labels", "safe_label",
           "scale_container"]

SCALES = ("area", "size", "none")
FIELDS = ("re_psi", "im_psi", "abs_psi", "rho")
#: Sections a parameter point may change; the container and the output belong to the study.
POINT_SECTIONS = ("model", "mesh", "initial", "time", "noise")
_STUDY_KEYS = ("base", "folder", "scale", "area", "size", "field", "seeds", "event")
#: The parameter a ``seeds`` ensemble adds to every point.
STREAM = "noise.stream"
#: The measures of ``results.csv`` that :func:`ensemble` averages over the streams.
MEASURES = ("n_oscillons", "n_positive", "n_negative", "mean_nn_distance",
            "max_coordination", "k_star", "k_ratio", "patterned_fraction", "max_abs_psi",
            "mass_drift", "t", "wall_time")
_TOP_KEYS = ("study", "base", "container", "grid", "point")


@dataclass(frozen=True)
class Event:
    """``[study] event``: the first saved time at which ``column`` of ``diagnostics.csv``
    is at least ``above`` (or at most ``below``)."""

    column: str
    above: float | None = None
    below: float | None = None

    def time(self, folder: Path) -> float | None:
        """When it happened in the run folder, or ``None`` if it did not."""
        for row in read_rows(folder, strict=False):
            x = row[self.column]
            if (x >= self.above) if self.above is not None else (x <= self.below):
                return float(row["t"])
        return None


@dataclass(frozen=True)
class StudyContainer:
    """One container of a study: its label (used in folder names and plots) and shape."""

    label: str
    spec: ContainerSpec


@dataclass(frozen=True)
class Study:
    """A validated study file.

    Attributes
    ----------
    name
        The file's stem.
    base
        The base case; every run is this case with its container and a point's keys
        changed.
    containers
        The containers, as scaled for the study.
    points
        Parameter points: each maps a section to the keys it changes, e.g.
        ``{"model": {"gamma": 1.84}}``; ``({},)`` for the base case alone.
    folder
        The study folder; run ``k`` goes to ``folder / runs / <run id>``.
    scale, target
        How the containers were scaled (:data:`SCALES`) and to what area or size.
    field
        The field of the montages.
    source
        The study file, if any.
    seeds
        The runs of each (container, point) with ``[noise] stream`` 0 … seeds - 1 (its
        points then include :data:`STREAM`), or ``None``.
    event
        The event whose time :func:`ensemble` reports, or ``None``.
    """

    name: str
    base: Case
    containers: tuple[StudyContainer, ...]
    points: tuple[dict[str, dict[str, Any]], ...]
    folder: Path
    scale: str = "area"
    target: float | None = None
    field: str = "re_psi"
    source: str | None = None
    seeds: int | None = None
    event: Event | None = None


@dataclass(frozen=True)
class PlannedRun:
    """One run of a study: a validated case and where it goes.

    Attributes
    ----------
    run_id
        ``<container label>__<point label>``, unique in the study and safe as a folder name.
    container
        The container's label.
    point
        The point's label, such as ``"model.gamma=1.84,mesh.h=0.7"`` (``"base"`` for none).
    params
        The point's values by dotted key (``{"model.gamma": 1.84}``).
    case_toml
        The case, as TOML (it is what a worker receives: workers build their own mesh).
    folder
        The run folder (absolute).
    """

    run_id: str
    container: str
    point: str
    params: dict[str, Any]
    case_toml: str
    folder: Path

    @property
    def fingerprint(self) -> str:
        """sha256 of the case: a resumed study reruns a run whose case changed."""
        return hashlib.sha256(self.case_toml.encode()).hexdigest()


# ------------------------------------------------------------------------------ scaling


def extent(spec: ContainerSpec) -> float | None:
    """Longest side of the container's bounding box (None for a ``file`` container)."""
    return spec.extent()


def scale_container(spec: ContainerSpec, factor: float) -> ContainerSpec:
    r"""The container scaled by ``factor`` about the origin (lengths times ``factor``).

    Areas scale as ``factor**2``. A ``file`` container is returned unchanged.
    """
    return spec.scaled(factor)


def _scaled(top: Table, container: StudyContainer, scale: str,
            target: float) -> ContainerSpec:
    """The container scaled to the study's ``area`` or ``size`` (``target``).

    Raises
    ------
    CaseError
        Its area or size is past the range of a double (a disk of radius 1e160: ``r**2``
        raises OverflowError in Python) or rounds to 0 in it, so no finite factor scales it.
    """
    spec = container.spec
    if scale == "none" or extent(spec) is None:
        return spec                     # a file: used at its own size (module docstring)
    try:
        factor = (math.sqrt(target / spec.area()) if scale == "area"
                  else target / extent(spec))
    except (OverflowError, ZeroDivisionError):
        factor = math.nan
    if not 0 < factor < math.inf:
        top.fail(f"[[container]] {container.label!r} ({spec.describe()}) cannot be scaled to "
                 f"[study] {scale} = {target:g}: its {scale} is beyond the range of a "
                 "double-precision number or rounds to 0 in it; give lengths between about "
                 "1e-150 and 1e150.")
    return scale_container(spec, factor)


# ------------------------------------------------------------------------------ parsing


def safe_label(text: str) -> str:
    """``text`` made safe as part of a folder name."""
    return re.sub(r"[^A-Za-z0-9._=+-]+", "-", text).strip("-") or "run"


def _base_case(top: Table, study: Table, base_dir: Path, first_container: dict) -> Case:
    inline, path = top.data.get("base"), study.data.get("base")
    if inline is not None and not isinstance(inline, dict):
        top.fail(f"[base] must be a table of case sections, got {inline!r}.")
    if path is None and inline is None:
        top.fail("a study needs a base case: [study] base = \"case.toml\" (relative "
                 "to the study file) or a [base] table with the case's sections.")
    if path is not None:
        if not isinstance(path, str):
            top.fail(f"[study] base must be the path of a case file, got {path!r}.")
        base = load_case(base_dir / path)
        return with_overrides(base, **inline) if inline else base
    tables = {"container": first_container, **inline}
    try:
        return parse_case(tables, name="base", base_dir=base_dir)
    except CaseError as err:
        top.fail(f"[base]: {err}")


def _containers(top: Table, base_dir: Path) -> list[StudyContainer]:
    raw = top.data.get("container")
    if not isinstance(raw, list) or not raw or not all(isinstance(c, dict) for c in raw):
        top.fail("a study needs at least one [[container]] table, e.g. "
                 "[[container]] shape = \"disk\" radius = 1.0.")
    out: list[StudyContainer] = []
    for k, table in enumerate(raw, start=1):
        table = dict(table)
        label = table.pop("label", None)
        try:
            spec = parse_container(table, base_dir)
        except CaseError as err:
            top.fail(f"[[container]] #{k}: {err}")
        if label is not None and not (isinstance(label, str) and label.strip()):
            top.fail(f"[[container]] #{k}: label must be a non-empty string, got "
                     f"{label!r}.")
        name = safe_label(label if label is not None else spec.shape)
        taken = {c.label for c in out}
        if label is None:            # a repeated shape is numbered: disk, disk-2, ...
            base, n = name, 1
            while name in taken:
                n += 1
                name = f"{base}-{n}"
        elif name in taken:
            top.fail(f"[[container]] #{k}: label {name!r} is used twice; labels "
                     "name the run folders and must be unique.")
        out.append(StudyContainer(name, spec))
    return out


def _flat(table: Any, top: Table, what: str) -> dict[str, Any]:
    """``{"model": {"gamma": v}}`` -> ``{"model.gamma": v}``, with the sections checked."""
    if not isinstance(table, dict):
        top.fail(f"{what} must be a table of section.key = value entries, got "
                 f"{table!r}.")
    out = {}
    for section, keys in table.items():
        if section not in POINT_SECTIONS:
            top.fail(f"{what}: {section!r} is not a section a study may vary; the "
                     f"sections are {', '.join(POINT_SECTIONS)} (the containers "
                     "come from [[container]], the folders from [study]).")
        if not isinstance(keys, dict) or not keys:
            top.fail(f"{what}: write {section}.KEY = ..., e.g. {section}.gamma; "
                     f"got {section} = {keys!r}.")
        for key, value in keys.items():
            out[f"{section}.{key}"] = value
    return out


def _points(top: Table) -> list[dict[str, Any]]:
    grid, points = top.data.get("grid"), top.data.get("point")
    if grid is not None and points is not None:
        top.fail("give either [grid] (every combination) or [[point]] (a list), "
                 "not both.")
    if grid is not None:
        flat = _flat(grid, top, "[grid]")
        for key, values in flat.items():
            if not isinstance(values, list) or not values:
                top.fail(f"[grid] {key} must be a non-empty list of values, e.g. "
                         f"{key} = [1.8, 1.85]; got {values!r}.")
        keys = list(flat)
        return [dict(zip(keys, combo, strict=True))
                for combo in itertools.product(*(flat[k] for k in keys))]
    if points is not None:
        if not isinstance(points, list) or not points:
            top.fail("[[point]] must be a list of tables, e.g. [[point]] "
                     "model.gamma = 1.84.")
        return [_flat(p, top, f"[[point]] #{k}") for k, p in enumerate(points, start=1)]
    return [{}]


def _nested(params: dict[str, Any]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for dotted, value in params.items():
        section, key = dotted.split(".", 1)
        out.setdefault(section, {})[key] = value
    return out


def _flat_point(point: dict[str, dict[str, Any]]) -> dict[str, Any]:
    return {f"{s}.{k}": v for s, keys in point.items() for k, v in keys.items()}


def _point_label(params: dict[str, Any]) -> str:
    return ",".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                    for k, v in params.items()) or "base"


def parameters(study: Study) -> list[str]:
    """The study's parameters by dotted key (``"model.gamma"``), in the order of its points
    (each once): the parameter columns of ``results.csv`` and of the ensemble."""
    keys: list[str] = []
    for point in study.points:
        keys += [k for k in _flat_point(point) if k not in keys]
    return keys


def point_labels(study: Study) -> list[str]:
    """The labels of the study's points, in order (``"model.gamma=1.84"``, ``"base"``)."""
    return [_point_label(_flat_point(p)) for p in study.points]


def parse_study(data: dict, name: str = "study", base_dir: Path | None = None,
                source: str | None = None) -> Study:
    """Validate a parsed study file into a :class:`Study` (module docstring).

    Every run is validated too (:func:`plan`), so that a bad value in the grid is reported
    now, with its container and point, and not by a worker later.

    Raises
    ------
    CaseError
        The first problem found, naming the field and what is allowed.
    """
    where = f"{source}: " if source else ""
    base_dir = Path(base_dir) if base_dir is not None else Path.cwd()
    top = Table(data, "a study file", where)
    for key in top.data:
        if key not in _TOP_KEYS:
            top.fail(f"unknown section [{key}]; a study file has [study], [base], "
                     "[[container]], and [grid] or [[point]].")
    study = Table(top.data.get("study", {}), "[study]", where)
    study.check_keys(_STUDY_KEYS)
    scale = study.choice("scale", SCALES, "area")
    field = study.choice("field", FIELDS, "re_psi")
    for key in ("area", "size"):
        if key in study.data and scale != key:
            study.fail(f"[study] {key} is used only with scale = {key!r} (scale is "
                       f"{scale!r}).")
    containers = _containers(top, base_dir)
    base = _base_case(top, study, base_dir, containers[0].spec.to_table())
    target = None
    if scale == "area":
        target = (study.real("area", low=0, strict=True) if "area" in study.data
                  else base.container.area())
    elif scale == "size":
        target = (study.real("size", low=0, strict=True) if "size" in study.data
                  else extent(base.container))
    if scale != "none" and target is None:
        top.fail(f"[study] {scale} is needed: the base container is a file, whose "
                 f"{scale} is not known before meshing.")
    if target is not None:
        containers = [StudyContainer(c.label, _scaled(top, c, scale, target))
                      for c in containers]
    folder = study.data.get("folder", f"runs/studies/{name}")
    if not isinstance(folder, str) or not folder.strip():
        top.fail(f"[study] folder must be a path, got {folder!r}.")
    if path_problem(folder) is not None:
        top.fail(f"[study] folder = {folder!r} is not a usable path: "
                 f"{path_problem(folder)}.")
    folder_path = Path(folder)
    if not folder_path.is_absolute():
        folder_path = Path.cwd() / folder_path
    points = _points(top)
    seeds = study.integer("seeds", low=1) if "seeds" in study.data else None
    if seeds is not None:
        points = _with_streams(study, base, points, seeds)
    event = _event(study, where) if "event" in study.data else None
    if event is not None and seeds is None:
        study.fail("[study] event is an ensemble statistic: it needs [study] seeds.")
    result = Study(name=name, base=base, containers=tuple(containers),
                   points=tuple(_nested(p) for p in points),
                   folder=folder_path, scale=scale, target=target, field=field, source=source,
                   seeds=seeds, event=event)
    plan(result)
    return result


def _with_streams(study: Table, base: Case, points: list[dict[str, Any]],
                  seeds: int) -> list[dict[str, Any]]:
    """Each point once per stream 0 … seeds - 1 (``[study] seeds``)."""
    if not base.noise.on or base.noise.seed is None:
        study.fail(f"[study] seeds = {seeds} runs an ensemble over the streams of one seed: "
                   "the base case needs [noise] psi > 0 and a [noise] seed (a whole "
                   "number), so that every run of the study can be repeated.")
    for point in points:
        for key in (STREAM, "noise.seed"):
            if key in point:
                study.fail(f"[study] seeds sets {STREAM} (0 to {seeds - 1}) with the base "
                           f"case's seed; a point may not give {key} too.")
    return [{**p, STREAM: i} for p in points for i in range(seeds)]


def _event(study: Table, where: str) -> Event:
    """``[study] event = {column = "...", above = x}`` (or ``below``)."""
    t = Table(study.data["event"], "[study] event", where)
    t.check_keys(("column", "above", "below"))
    numeric = [c for c in CSV_COLUMNS if c not in ("t", "step")]
    column = t.choice("column", numeric)
    given = [k for k in ("above", "below") if k in t.data]
    if len(given) != 1:
        t.fail("[study] event needs exactly one of above or below, e.g. "
               '{column = "max_abs_psi", above = 0.3}.')
    return Event(column, **{given[0]: t.real(given[0])})


def _spread(values: list[float]) -> tuple[float | None, float | None]:
    """Mean and sample standard deviation (ddof = 1) of ``values`` (None where undefined)."""
    if not values:
        return None, None
    mean = sum(values) / len(values)
    if len(values) == 1:
        return mean, None
    return mean, math.sqrt(sum((v - mean)**2 for v in values) / (len(values) - 1))


def ensemble(study: Study, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The results of a ``seeds`` study, one row per (container, point) over its streams.

    Each row has the container, the point's parameters (without :data:`STREAM`), ``runs``
    (rows given) and ``completed``, and for each of :data:`MEASURES` its ``mean_*`` and
    ``std_*`` (sample standard deviation, ddof = 1) over the completed runs whose value is
    a number (``None`` where there are none, or one for the spread), and
    ``classification``: how many runs ended in each class, as ``"squares: 30; rolls: 2"``.
    With a :attr:`Study.event`, also ``events`` (how many completed runs had it) and the
    ``mean_event_t`` and ``std_event_t`` of its time over those, read from each run
    folder's ``diagnostics.csv``.
    """
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for row in rows:
        params = tuple((k, row.get(k)) for k in parameters(study) if k != STREAM)
        groups.setdefault((row.get("container"), params), []).append(row)
    out = []
    for (container, params), members in groups.items():
        done = [r for r in members if r.get("status") == "completed"]
        entry: dict[str, Any] = {"container": container, **dict(params),
                                 "runs": len(members), "completed": len(done)}
        for key in MEASURES:
            values = [v for v in (_number(r.get(key)) for r in done) if v is not None]
            entry[f"mean_{key}"], entry[f"std_{key}"] = _spread(values)
        if study.event is not None:
            times = [t for t in (study.event.time(Path(r["folder"])) for r in done)
                     if t is not None]
            entry["events"] = len(times)
            entry["mean_event_t"], entry["std_event_t"] = _spread(times)
        counts: dict[str, int] = {}
        for r in done:
            counts[str(r.get("classification"))] = counts.get(str(r.get("classification")),
                                                              0) + 1
        entry["classification"] = "; ".join(f"{k}: {n}" for k, n in
                                            sorted(counts.items(), key=lambda kv: -kv[1]))
        out.append(entry)
    return out


def _number(value: Any) -> float | None:
    """A finite number from a results value (a number, or its text in ``results.csv``)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def load_study(path: str | Path) -> Study:
    """Read and validate a study file; relative paths in it are relative to the file.

    The study folder (``[study] folder``) is relative to the current directory, like a
    case's ``[output] folder``.
    """
    path = Path(path)
    data = read_toml(path, "study file")
    return parse_study(data, name=path.stem, base_dir=path.absolute().parent, source=str(path))


def plan(study: Study) -> list[PlannedRun]:
    """Every run of the study, container-major, each with a validated case.

    Raises
    ------
    CaseError
        A combination that is not a valid case (the message names the run).
    """
    runs = []
    for container in study.containers:
        for point in study.points:
            params = _flat_point(point)
            label = _point_label(params)
            run_id = safe_label(f"{container.label}__{label}")
            folder = study.folder / "runs" / run_id
            try:
                case = with_overrides(study.base, container=container.spec.to_table(),
                                      output={"folder": str(folder)}, **point)
            except CaseError as err:
                raise CaseError(f"study {study.name!r}, container {container.label!r}, point "
                                f"{label}: {err}") from None
            case = dataclasses.replace(case, name=run_id)
            runs.append(PlannedRun(run_id, container.label, label, params,
                                   case_to_toml(case), folder))
    return runs
