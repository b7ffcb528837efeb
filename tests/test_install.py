"""Installing in layers, and the package's metadata and shipped examples.

- The core modules load neither extra (pyvista/VTK for ``render``, Dask for ``study``);
  ``fem_granular`` and its command line load none of the solver's libraries either, so
  ``fem-granular --help`` starts in well under a second.
- A command whose extra is missing refuses with exit status 2 and names the extra. A
  missing package is simulated by ``sys.modules[name] = None``: ``import name`` then raises
  the ``ModuleNotFoundError`` (with ``err.name == name``) of an absent package, and
  ``importlib.util.find_spec(name)`` returns None, as for an absent package.
- The extras of ``pyproject.toml`` and :data:`fem_granular.extras.EXTRAS` agree.
- ``--version`` and ``__version__`` are the distribution's version.
- ``fem-granular cases`` lists and copies the shipped cases, studies and meshes, and a
  copied file's relative paths still hold.
- A wheel built from the source holds the licence, ``py.typed``, the cases and the meshes,
  and the examples work from it.
"""

from __future__ import annotations

import importlib.metadata
import os
import re
import resource
import shutil
import statistics
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

import fem_granular
from fem_granular.cli import main
from fem_granular.errors import InputError
from fem_granular.extras import EXTRAS, MissingExtra, needs
from fem_granular.study import load_study

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
SHIPPED = sorted([*(ROOT / "cases").rglob("*.toml"), *(ROOT / "meshes").glob("*.geo")])
EXTRA_MODULES = ("pyvista", "vtk", "vtkmodules", "dask", "distributed", "bokeh", "pyarrow")
SOLVER_MODULES = ("numpy", "scipy", "skfem", "gmsh", "pygmsh", "meshio", "matplotlib")


def python(code: str, *, cwd: Path | None = None, env: dict | None = None
           ) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter (nothing imported yet)."""
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=300)


def loaded(modules: list[str], candidates: tuple[str, ...]) -> list[str]:
    """Which of ``candidates`` a fresh interpreter has loaded after importing ``modules``."""
    done = python(f"import sys, {', '.join(modules)}\n"
                  f"print(*[m for m in {candidates!r} if m in sys.modules])")
    assert done.returncode == 0, done.stderr
    return done.stdout.split()


# ---- layers ------------------------------------------------------------------------------

def test_the_core_loads_no_extra():
    # every module of the core commands, in one interpreter (a failure: import them one at
    # a time to find the culprit). analysis reads frames with meshio, and parallel (the
    # Dask workers' module) imports Dask only in the functions that talk to a cluster.
    core = ["fem_granular", "fem_granular.cli", "fem_granular.simulation",
            "fem_granular.analysis", "fem_granular.plots", "fem_granular.oscillon",
            "fem_granular.amplitude", "fem_granular.parallel", "fem_granular.examples"]
    assert loaded(core, EXTRA_MODULES) == []


def test_the_command_line_starts_without_the_solver():
    assert loaded(["fem_granular.cli"], SOLVER_MODULES + EXTRA_MODULES) == []


def test_every_export_resolves_on_first_use():
    # the package imports its names lazily (fem_granular._HOMES says from where)
    done = python("import fem_granular as fg\n"
                  "print(*[n for n in fg.__all__ if getattr(fg, n) is None])\n"
                  "print(sorted(fg.__all__) == sorted([*fg._HOMES, '__version__']))")
    assert done.stdout.split() == ["True"], done.stderr


def test_help_starts_in_under_a_second():
    """The bar of the issue, measured in CPU seconds of the child (user + system), which a
    loaded machine does not inflate as it does wall time (1.6 s of wall at load 21 for the
    same 0.13 s of CPU). The eager start cost 1.6 to 2 s on this 2-core machine (gmsh,
    scipy.sparse, scipy.interpolate, scikit-fem) and the lazy one 0.13 s of CPU, so 0.6 s
    fails if any of those returns to the start-up path; the median of 3 (after a warm-up
    for the bytecode and file caches) ignores one stall."""
    script = Path(sys.executable).with_name("fem-granular")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "fem_granular"]

    def cpu_seconds() -> float:
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        done = subprocess.run([*command, "--help"], capture_output=True, text=True, timeout=60)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        assert done.returncode == 0 and "usage: fem-granular" in done.stdout, done.stderr
        return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)

    cpu_seconds()
    times = [cpu_seconds() for _ in range(3)]
    assert statistics.median(times) < 0.6, times


# ---- extras ------------------------------------------------------------------------------

STUDY = str(ROOT / "cases" / "studies" / "shapes.toml")


@pytest.mark.parametrize("blocked, argv, extra", [
    ("pyvista", ["render", "RUN"], "render"),
    ("imageio", ["movie", "RUN"], "render"),
    ("pyvista", ["montage", "A", "B", "-o", "ab.png"], "render"),
    ("distributed", ["study", STUDY], "study"),
    ("pyvista", ["study", STUDY], "render"),        # the montages: refused before the runs
])
def test_a_missing_extra_is_refused_with_exit_2(blocked, argv, extra, tmp_path):
    done = python(f"import sys\nsys.modules[{blocked!r}] = None\n"
                  f"from fem_granular.cli import main\nsys.exit(main({argv!r}))", cwd=tmp_path)
    assert done.returncode == 2, done.stderr
    assert f"needs the '{extra}' extra" in done.stderr
    assert f"pip install 'fem-granular[{extra}]'" in done.stderr
    assert repr(blocked) in done.stderr and "Traceback" not in done.stderr
    assert list(tmp_path.iterdir()) == []          # nothing written


def test_the_python_api_refuses_with_an_input_error():
    done = python("import sys\nsys.modules['pyvista'] = None\n"
                  "from fem_granular.errors import InputError\n"
                  "try:\n    import fem_granular.render\n"
                  "except InputError as err:\n    print(type(err).__name__, err.extra, err.module)")
    assert done.stdout.split() == ["MissingExtra", "render", "pyvista"], done.stderr


def test_needs_turns_only_its_own_extras_modules_into_a_refusal(monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(MissingExtra) as caught, needs("render", "Movies"):
        import imageio_ffmpeg  # noqa: F401
    assert isinstance(caught.value, InputError)
    assert (caught.value.extra, caught.value.module) == ("render", "imageio_ffmpeg")
    try:                      # the notebook idiom catches it
        with needs("render", "Movies"):
            import imageio_ffmpeg  # noqa: F401
    except ImportError as err:
        assert "fem-granular[render]" in str(err)
    else:
        pytest.fail("MissingExtra is not an ImportError")
    # a module of another extra, or of none, is a plain import error (a bug or a broken
    # install, not a missing extra)
    monkeypatch.setitem(sys.modules, "distributed", None)
    with pytest.raises(ModuleNotFoundError), needs("render", "Movies"):
        import distributed  # noqa: F401


def _closure(extra: str) -> set[str]:
    """Every distribution name that ``pip install 'fem-granular[extra]'`` adds to the core,
    through the extras that refer back to fem-granular."""
    names = set()
    for requirement in PROJECT["optional-dependencies"][extra]:
        name = re.match(r"[A-Za-z0-9._-]+", requirement).group()
        inner = re.search(r"\[([^\]]*)\]", requirement)
        if name == PROJECT["name"]:
            names |= {n for e in inner.group(1).split(",") for n in _closure(e.strip())}
        else:
            names |= {name, *(inner.group(1).split(",") if inner else ())}
    return names


def test_the_extras_of_pyproject_are_those_of_extras_py():
    for extra, modules in EXTRAS.items():
        own = {re.match(r"[A-Za-z0-9._-]+", r).group() for r in
               PROJECT["optional-dependencies"][extra] if not r.startswith(PROJECT["name"])}
        assert {n.replace("-", "_") for n in own} <= set(modules), extra
    core = {re.match(r"[A-Za-z0-9._-]+", r).group() for r in PROJECT["dependencies"]}
    every_extra = _closure("render") | _closure("study")
    assert not core & every_extra
    assert _closure("all") == every_extra
    assert every_extra <= _closure("test")       # the suite tests every command


# ---- version -----------------------------------------------------------------------------

def test_version_is_the_distributions(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.strip() == f"fem-granular {fem_granular.__version__}"
    assert fem_granular.__version__ == importlib.metadata.version("fem-granular")
    assert fem_granular.__version__ == PROJECT["version"]   # else the install is stale


def test_a_source_tree_without_metadata_reads_the_version_from_pyproject():
    done = python("import importlib.metadata as m\n"
                  "def absent(name):\n    raise m.PackageNotFoundError(name)\n"
                  "m.version = absent\nimport fem_granular\nprint(fem_granular.__version__)")
    assert done.stdout.strip() == PROJECT["version"], done.stderr


# ---- shipped examples --------------------------------------------------------------------

def test_cases_lists_every_shipped_case_and_study(capsys):
    assert main(["cases"]) == 0
    listed = [line.split()[0] for line in capsys.readouterr().out.splitlines()[:-1]]
    cases = ROOT / "cases"
    assert listed == sorted(p.relative_to(cases).with_suffix("").as_posix()
                            for p in SHIPPED if p.suffix == ".toml")


def files_under(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


def test_a_copied_case_is_the_shipped_file(tmp_path):
    assert main(["cases", "--copy", "oscillon_disk", str(tmp_path)]) == 0
    assert files_under(tmp_path) == ["cases/oscillon_disk.toml"]
    assert (tmp_path / "cases/oscillon_disk.toml").read_bytes() == \
        (ROOT / "cases/oscillon_disk.toml").read_bytes()


def test_a_copied_study_finds_its_base_case_and_its_mesh(tmp_path):
    # all_shapes names its base as ../fig4d_lattice.toml and the guitar as
    # ../../meshes/guitar.geo: both must come along, at the same relative places
    assert main(["cases", "--copy", "studies/all_shapes", str(tmp_path)]) == 0
    assert files_under(tmp_path) == ["cases/fig4d_lattice.toml", "cases/studies/all_shapes.toml",
                                     "meshes/guitar.geo"]
    study = load_study(tmp_path / "cases/studies/all_shapes.toml")
    assert Path(study.base.source).resolve() == tmp_path / "cases/fig4d_lattice.toml"
    files = [c.spec.path for c in study.containers if c.spec.shape == "file"]
    assert files == [str(tmp_path / "meshes/guitar.geo")]


def test_copy_never_overwrites_an_edited_file(tmp_path, capsys):
    assert main(["cases", "--copy", "oscillon_disk", str(tmp_path)]) == 0
    assert main(["cases", "--copy", "oscillon_disk", str(tmp_path)]) == 0   # same: a no-op
    edited = tmp_path / "cases/oscillon_disk.toml"
    edited.write_text("# mine\n")
    capsys.readouterr()
    assert main(["cases", "--copy", "oscillon_disk", str(tmp_path)]) == 2
    assert str(edited) in capsys.readouterr().err
    assert edited.read_text() == "# mine\n"
    assert main(["cases", "--copy", "no_such_case", str(tmp_path)]) == 2


# ---- the wheel ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built (with pip, in build isolation: about 8 s) from a copy of what the build
    reads, so that the work tree gets no build/ folder."""
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    for folder in ("fem_granular", "cases", "meshes"):
        shutil.copytree(ROOT / folder, src / folder,
                        ignore=shutil.ignore_patterns("cache", "__pycache__"))
    out = tmp_path_factory.mktemp("wheel")
    done = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps",
                           "-w", str(out), "-q"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    (path,) = out.glob("fem_granular-*.whl")
    return path


def test_the_wheel_holds_the_licence_the_types_and_the_examples(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {f"fem_granular/{p.relative_to(ROOT).as_posix()}" for p in SHIPPED}
    assert expected <= names
    # pyproject lists the packages by hand (for the mapped data folders): a new subpackage
    # must be added there
    code = {p.relative_to(ROOT).as_posix() for p in (ROOT / "fem_granular").rglob("*.py")}
    assert code <= names
    assert not [n for n in names if "/cache/" in n]
    assert "fem_granular/py.typed" in names
    info = wheel.name.removesuffix("-py3-none-any.whl") + ".dist-info"
    assert f"{info}/licenses/LICENSE" in names
    metadata = zipfile.ZipFile(wheel).read(f"{info}/METADATA").decode()
    assert "License-Expression: MIT" in metadata.splitlines()
    unconditional = {re.match(r"Requires-Dist: ([A-Za-z0-9._-]+)", line).group(1)
                     for line in metadata.splitlines()
                     if line.startswith("Requires-Dist:") and "extra ==" not in line}
    assert unconditional == {re.match(r"[A-Za-z0-9._-]+", r).group()
                             for r in PROJECT["dependencies"]}


def test_the_examples_work_from_the_wheel(wheel, tmp_path):
    site, work = tmp_path / "site", tmp_path / "work"
    zipfile.ZipFile(wheel).extractall(site)
    work.mkdir()
    # PYTHONPATH comes before site-packages and the editable install's finder, so the
    # unpacked wheel is the fem_granular imported
    env = {**os.environ, "PYTHONPATH": str(site)}
    done = python("import sys, fem_granular.examples as ex\nfrom fem_granular.cli import main\n"
                  "print(ex.data_root())\nsys.exit(main(['cases', '--copy', "
                  "'studies/all_shapes']))", cwd=work, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[0] == str(site / "fem_granular")
    assert files_under(work) == ["cases/fig4d_lattice.toml", "cases/studies/all_shapes.toml",
                                 "meshes/guitar.geo"]
    study = load_study(work / "cases/studies/all_shapes.toml")
    assert [c.spec.path for c in study.containers if c.spec.shape == "file"] == \
        [str(work / "meshes/guitar.geo")]
