"""Who may import whom: the layering of the package, read from the source (ast) and checked
by importing in a fresh interpreter.

* The physics (the model, the solvers, the linear theory, the radial oscillon, the initial
  state) does not import the case parser ``fem_granular.case``: the parser depends on the
  container shapes and gmsh, and the physics must run without it. ``ModelParams`` and the
  model's shared pieces live in ``fem_granular.model``.
* No module uses ``matplotlib.pyplot``: figures are ``matplotlib.figure.Figure`` objects on
  the Agg canvas, so that importing or calling the package never changes the backend (or
  the open figures) of a notebook.
* ``import fem_granular.analysis`` does not load pyvista (VTK): pattern analysis, and every
  Dask worker of a study, reads run folders without it.
* No import runs back up the layers (:data:`LAYERS`): every module of the package is in
  one layer and imports only from its own layer or those below it, at any depth of the
  file (a function-level import counts: it is the same dependency, only later).
* No import cycle, at import time or later: the modules' imports, with the packages each
  implies (importing ``a.b`` runs ``a/__init__``) and an import inside a function (the same
  dependency, only later), form no cycle. A package that imports names on first use
  (:mod:`fem_granular.lazy`) is read through its ``_HOMES``: ``from .runfolder import
  RunFolder`` imports ``runfolder.run``.
* The run-folder package is layered: each of its modules imports only those before it
  in RUNFOLDER_LAYERS, and none of the package imports the simulation, the commands or
  the pictures at import time.
"""

from __future__ import annotations

import ast
import functools
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "fem_granular"

#: The physics modules (paths relative to the package); the radial oscillon is a
#: subpackage, every module of which counts.
PHYSICS = ("model.py", "pde.py", "theory.py", "initial.py", "amplitude.py", "operators.py",
           "stepper.py", "schemes.py", "controller.py", "imex_stability.py")


#: The layers of the package, bottom first: a module imports from its own layer and those
#: below, never from one above (``docs/architecture.md``). A package name stands for all its
#: modules. A new module must be placed here.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("foundations", ("errors", "version", "lazy", "model", "lagrange", "mass", "ordering",
                     "schemes", "state", "safe_read", "extras", "amplitude", "inline")),
    ("input", ("validation",)),
    ("geometry", ("shapes", "mesh_sizes", "geo_safety", "mesh_checks")),
    # the run folder's file primitives (names, atomic writes, frame formats), which the
    # mesh cache and the case's [output] check use, and the package's __init__, which loads
    # only them (the storage layer's names are imported on first use)
    ("files", ("runfolder.__init__", "runfolder.names", "runfolder.safe", "runfolder.formats",
               "runfolder.selection")),
    ("mesh", ("triangulation", "gmsh_child", "meshing", "curved_meshing")),
    ("numerics", ("operators", "pde", "stepper", "controller", "diagnostics", "jacobian",
                  "theory", "imex_stability", "oscillon", "trackers", "noise")),
    ("case", ("case_initial", "case")),
    ("storage", ("runfolder", "checkpoint", "provenance", "gitinfo", "destination")),
    ("setup", ("initial",)),
    ("run", ("simulation", "steady", "steady_frames", "branch", "bound_states", "analysis", "plots",
             "render")),
    ("experiments", ("pairs", "noise_pairs", "patterns", "study", "parallel", "study_report")),
    ("interface", ("cli", "examples", "__main__", "")),
)


def _physics_files() -> list[Path]:
    files = [PACKAGE / name for name in PHYSICS]
    files += sorted((PACKAGE / "oscillon").glob("*.py")) + sorted(PACKAGE.glob("oscillon*.py"))
    return files


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _runtime_imports(path: Path, module: str | None = None, deferred: bool = True) -> set[str]:
    """Absolute names of the modules (and ``module.name`` for ``from module import name``)
    that ``path`` imports when it runs: every import statement, at any depth, except those
    under ``if TYPE_CHECKING:``, which only annotations see, and (unless ``deferred``)
    those inside a function, which run only when it is called. ``module``: the file's
    dotted name, by default from its place in the package."""
    module = _module_name(path) if module is None else module
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            for child in node.orelse:
                visit(child)
            return
        if not deferred and isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            return
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            found.add(source)
            found.update(_resolved(f"{source}.{alias.name}") for alias in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text(), filename=str(path)))
    return found


@functools.cache
def _lazy_homes(init: Path) -> dict[str, str]:
    """The ``_HOMES`` of a package's ``__init__.py`` (:mod:`fem_granular.lazy`): each name
    it imports on first use -> its module, relative to the package; {} if none."""
    if not init.is_file():
        return {}
    for node in ast.parse(init.read_text(), filename=str(init)).body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "_HOMES" for t in node.targets):
            return ast.literal_eval(node.value)
    return {}


def _resolved(name: str) -> str:
    """``package.name`` as the module that defines it when the package imports ``name`` on
    first use (``fem_granular.runfolder.RunFolder`` -> ``fem_granular.runfolder.run.
    RunFolder``); any other name as it is."""
    package, _, attr = name.rpartition(".")
    home = _lazy_homes(PACKAGE.parent.joinpath(*package.split("."), "__init__.py")).get(attr)
    if home is None:
        return name
    return f"{package}.{home}" + ("" if home == attr else f".{attr}")


def _imports(found: set[str], module: str) -> bool:
    return any(name == module or name.startswith(module + ".") for name in found)


def test_import_reader_resolves_relative_and_type_checking_imports(tmp_path):
    # the checks below are only as good as this reader: a relative import, a function-level
    # one, one in a TYPE_CHECKING block (ignored), and 'from . import case'
    source = ("from typing import TYPE_CHECKING\nfrom .model import ModelParams\n"
              "if TYPE_CHECKING:\n    from .case import Case\n"
              "def f():\n    from . import case\n    import matplotlib.pyplot as plt\n")
    (tmp_path / "x.py").write_text(source)
    found = _runtime_imports(tmp_path / "x.py", "fem_granular.x")
    assert "fem_granular.model.ModelParams" in found
    assert "fem_granular.case" in found  # from 'from . import case' inside f
    assert "fem_granular.case.Case" not in found  # the TYPE_CHECKING block
    assert _imports(found, "matplotlib.pyplot")


def test_import_reader_sees_the_module_behind_a_lazy_name(tmp_path):
    # the runfolder package imports RunFolder on first use, from runfolder.run
    (tmp_path / "x.py").write_text("from .runfolder import RunFolder, FRAMES\n"
                                   "from . import open_run\n")
    found = _runtime_imports(tmp_path / "x.py", "fem_granular.x")
    assert "fem_granular.runfolder.run.RunFolder" in found
    assert "fem_granular.runfolder.FRAMES" in found           # imported eagerly: as it is
    assert "fem_granular.runfolder.view.open_run" in found    # the package root's lazy name


@pytest.mark.parametrize("path", _physics_files(), ids=lambda p: _module_name(p))
def test_physics_does_not_import_the_case_parser(path):
    assert path.is_file(), f"{path} is listed as a physics module but does not exist"
    found = _runtime_imports(path)
    assert not _imports(found, "fem_granular.case"), (
        f"{_module_name(path)} imports fem_granular.case; take ModelParams and the model's "
        "pieces from fem_granular.model (type-only imports go under TYPE_CHECKING)")


def test_the_model_imports_nothing_of_the_package():
    # fem_granular.model is the bottom layer: every solver may import it, it imports no solver
    found = _runtime_imports(PACKAGE / "model.py")
    assert not any(name.startswith("fem_granular") for name in found), sorted(found)


def test_no_module_uses_pyplot():
    modules = sorted(PACKAGE.rglob("*.py"))
    assert len(modules) > 30  # the whole package was read, not an empty glob
    users = [_module_name(p) for p in modules if _imports(_runtime_imports(p),
                                                          "matplotlib.pyplot")]
    assert users == [], f"these modules use matplotlib.pyplot: {users}"


def test_analysis_does_not_load_pyvista():
    code = ("import sys, fem_granular.analysis\n"
            "assert 'fem_granular.analysis' in sys.modules\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('pyvista', 'vtk', "
            "'vtkmodules')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]", out.stdout


@pytest.mark.parametrize("module", ["analysis", "initial", "checkpoint"])
def test_readers_of_fields_do_not_load_the_mesher(module):
    """Analysing frames, making initial fields and reading checkpoints need no gmsh: a
    notebook that only reads runs does not pay for (or depend on) the mesher."""
    code = (f"import sys, fem_granular.{module}\n"
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('gmsh', 'pygmsh') "
            "or m == 'fem_granular.meshing'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]", out.stdout


def _layer_of(module: str) -> int | None:
    """The index in :data:`LAYERS` of ``fem_granular.<module>`` (None if not placed), by
    the longest member that names it: ``x.__init__`` is the package ``x`` alone, ``x``
    every module of it."""
    relative = module.removeprefix("fem_granular").removeprefix(".")
    places = [(len(m), index) for index, (_, members) in enumerate(LAYERS) for m in members
              if (relative == m.removesuffix(".__init__") if m.endswith(".__init__") else
                  relative == m or (m and relative.startswith(m + ".")))]
    return max(places)[1] if places else None


def _package_imports(path: Path) -> set[str]:
    """The package modules that ``path`` imports: each name resolved to the longest module
    of the package it names, with the packages that one implies (importing ``a.b.c`` runs
    ``a/__init__`` and ``a/b/__init__``), without the file's own parent packages (importing
    it runs them anyway: ``from . import x`` names the parent and ``x``)."""
    module = _module_name(path)
    modules = {_module_name(p) for p in PACKAGE.rglob("*.py")}
    parents = {".".join(module.split(".")[:i]) for i in range(1, module.count(".") + 1)}
    if path.name == "__init__.py":
        parents.add(module)
    found = set()
    for name in _runtime_imports(path):
        parts = name.split(".")
        found.update(".".join(parts[:i]) for i in range(1, len(parts) + 1)
                     if ".".join(parts[:i]) in modules)
    return found - parents - {module}


def test_every_module_is_in_one_layer():
    unplaced = sorted(m for p in PACKAGE.rglob("*.py")
                      if _layer_of(m := _module_name(p)) is None)
    assert unplaced == [], f"place these modules in LAYERS: {unplaced}"


def test_no_import_runs_back_up_the_layers():
    upwards = []
    for path in sorted(PACKAGE.rglob("*.py")):
        module = _module_name(path)
        here = _layer_of(module)
        for target in sorted(_package_imports(path)):
            there = _layer_of(target)
            if there is not None and here is not None and there > here:
                upwards.append(f"{module} ({LAYERS[here][0]}) imports {target} "
                               f"({LAYERS[there][0]})")
    assert upwards == [], "imports that run back up the layers:\n" + "\n".join(upwards)


def test_the_layer_check_sees_an_upward_import(tmp_path, monkeypatch):
    # a mesh module that imports the run layer, inside a function, is caught
    package = tmp_path / "fem_granular"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "simulation.py").write_text("")
    (package / "triangulation.py").write_text("def f():\n    from .simulation import run\n")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", package)
    assert _package_imports(package / "triangulation.py") == {"fem_granular.simulation"}
    assert _layer_of("fem_granular.simulation") > _layer_of("fem_granular.triangulation")


def test_the_layer_check_sees_the_package_a_submodule_import_runs(tmp_path, monkeypatch):
    # importing a file primitive of the run folder runs the package's __init__: that is an
    # import of its own, placed in its own layer (files, below the case parser)
    package = tmp_path / "fem_granular"
    (package / "runfolder").mkdir(parents=True)
    for name in ("__init__.py", "case.py", "runfolder/__init__.py", "runfolder/names.py"):
        (package / name).write_text("")
    (package / "case.py").write_text("from .runfolder.names import FRAMES\n")
    monkeypatch.setattr(sys.modules[__name__], "PACKAGE", package)
    assert _package_imports(package / "case.py") == {"fem_granular.runfolder",
                                                     "fem_granular.runfolder.names"}
    assert _layer_of("fem_granular.runfolder") < _layer_of("fem_granular.case")
    assert _layer_of("fem_granular.runfolder.run") > _layer_of("fem_granular.case")


def _shape_name_tests(path: Path) -> list[int]:
    """Lines of ``path`` that compare a ``.shape`` with a string (``spec.shape == "file"``)."""
    lines = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Compare):
            sides = [node.left, *node.comparators]
            if (any(isinstance(s, ast.Attribute) and s.attr == "shape" for s in sides)
                    and any(isinstance(s, ast.Constant) and isinstance(s.value, str)
                            for s in sides)):
                lines.append(node.lineno)
    return lines


def test_no_module_outside_shapes_tests_a_shape_by_name(tmp_path):
    """What differs between shapes (the file shape's whole pipeline) is asked of the shape
    class, never branched on its name elsewhere."""
    (tmp_path / "x.py").write_text('def f(spec):\n    return spec.shape == "file"\n')
    assert _shape_name_tests(tmp_path / "x.py") == [2]  # the reader sees one
    found = {_module_name(p): lines for p in sorted(PACKAGE.rglob("*.py"))
             if p.parent.name != "shapes" and (lines := _shape_name_tests(p))}
    assert found == {}, f"these modules branch on a shape's name: {found}"
def _module_graph(deferred: bool) -> dict[str, set[str]]:
    """Each module of the package -> the modules of the package it imports (with every
    package a dotted import implies: ``a.b.c`` runs ``a/__init__`` and ``a/b/__init__``)."""
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph = {}
    for name, path in modules.items():
        deps = set()
        for found in _runtime_imports(path, deferred=deferred):
            parts = found.split(".")
            deps.update(".".join(parts[:i]) for i in range(1, len(parts) + 1)
                        if ".".join(parts[:i]) in modules)
        graph[name] = deps - {name} - {n for n in deps if name.startswith(n + ".")}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while (w := stack.pop()) != v:
                component.append(w)
            if component:
                found.append(sorted([v, *component]))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_function_level_cycle():
    """Not even through an import inside a function: the case parser reads the frame
    formats' registry (``[output] format``), which runs ``runfolder/__init__``; that loads
    only the file primitives, so ``RunFolder.case()`` (``runfolder.run``, which parses
    ``case.toml``) is not in the parser's imports."""
    graph = _module_graph(deferred=True)
    assert "fem_granular.case" in graph["fem_granular.runfolder.run"]   # read, not empty
    assert "fem_granular.runfolder" in graph["fem_granular.case"]
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_a_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles():
    graph = _module_graph(deferred=False)
    assert "fem_granular.runfolder" in graph["fem_granular.simulation"]   # read, not empty
    assert "fem_granular.runfolder.formats" in graph["fem_granular.runfolder"]
    assert "fem_granular.runfolder.run" in graph["fem_granular.analysis.run"]  # a lazy name
    assert _cycles(graph) == []


#: The modules of fem_granular.runfolder, each importing only those before it (selection,
#: the --frames grammar, needs only the names).
RUNFOLDER_LAYERS = ("names", "safe", "formats", "table", "folder", "run", "view")
RUNFOLDER = PACKAGE / "runfolder"


def _inside(graph: dict[str, set[str]], package: str, name: str) -> set[str]:
    """The modules of ``fem_granular.<package>`` (short names) that its ``name`` imports."""
    prefix = f"fem_granular.{package}."
    return {d.removeprefix(prefix) for d in graph[prefix + name] if d.startswith(prefix)}


def test_the_run_folder_package_is_layered():
    modules = {p.stem for p in RUNFOLDER.glob("*.py")} - {"__init__"}
    assert modules == {*RUNFOLDER_LAYERS, "selection"}, "a new module needs its layer"
    graph = _module_graph(deferred=True)
    for i, name in enumerate((*RUNFOLDER_LAYERS, "selection")):
        allowed = set(RUNFOLDER_LAYERS[:i]) if name != "selection" else {"names"}
        inside = _inside(graph, "runfolder", name)
        assert inside <= allowed, f"runfolder.{name} imports {sorted(inside - allowed)}"
    above = ("simulation", "cli", "render", "plots", "analysis", "parallel", "study")
    at_import = _module_graph(deferred=False)
    for name in (*RUNFOLDER_LAYERS, "selection", "__init__"):
        module = "fem_granular.runfolder" + ("" if name == "__init__" else f".{name}")
        bad = [d for d in at_import[module]
               if d.removeprefix("fem_granular.").partition(".")[0] in above]
        assert bad == [], f"{module} imports {bad}"


#: The modules of fem_granular.render, each importing only those before it; its
#: ``__init__`` (the headless set-up and the public names) imports them all.
RENDER_LAYERS = ("series", "scene", "pictures", "movies", "montages")
RENDER = PACKAGE / "render"


def test_the_render_package_is_layered():
    modules = {p.stem for p in RENDER.glob("*.py")} - {"__init__"}
    assert modules == set(RENDER_LAYERS), "a new module needs its layer"
    graph = _module_graph(deferred=True)
    for i, name in enumerate(RENDER_LAYERS):
        inside = _inside(graph, "render", name)
        assert inside <= set(RENDER_LAYERS[:i]), f"render.{name} imports {sorted(inside)}"


#: The most lines a module may have: past it, a module holds more than one concern.
MAX_MODULE_LINES = 700


@pytest.mark.parametrize("path", sorted(PACKAGE.rglob("*.py")), ids=_module_name)
def test_every_module_stays_small(path):
    assert len(path.read_text().splitlines()) <= MAX_MODULE_LINES


def test_the_file_primitives_load_no_storage_module():
    """The case parser and the mesh cache import the run folder's file primitives, which
    run ``runfolder/__init__``: it loads those alone (the reader, ``runfolder.run``, whose
    ``case()`` needs the parser, and the rest of the storage layer, are loaded on first
    use), and the package's names are all there when asked."""
    code = ("import sys, fem_granular.case, fem_granular.meshing\n"
            "print(sorted(m for m in sys.modules if m.startswith('fem_granular.runfolder')))\n"
            "import fem_granular.runfolder as rf\n"
            "assert all(getattr(rf, name) is not None for name in rf.__all__)\n"
            "assert rf.RunFolder.__module__ == 'fem_granular.runfolder.run'\n"
            "assert set(dir(rf)) >= set(rf.__all__)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split("\n")[0] == str(["fem_granular.runfolder", *(
        f"fem_granular.runfolder.{m}" for m in ("formats", "names", "safe", "selection"))])


@pytest.mark.parametrize("package", ["fem_granular", "fem_granular.runfolder"])
def test_every_lazy_name_is_public_and_resolves(package):
    module = importlib.import_module(package)
    homes = _lazy_homes(PACKAGE.parent.joinpath(*package.split("."), "__init__.py"))
    assert homes and set(homes) - set(module.__all__) <= {"folder", "table", "run", "view"}
    for name in homes:
        assert getattr(module, name) is not None
    with pytest.raises(AttributeError, match="no attribute 'nonexistent'"):
        module.nonexistent  # noqa: B018
