"""Environment variables are input too: every value gives exit 0 or 2, never a traceback.

The variables the tool reads are fuzzed with hypothesis through the real CLI
(``fem_granular.cli.main``, in this process) on tiny runs: the shipped
``cases/oscillon_disk_p1.toml`` (P1, the cheapest build) shrunk to a disk of radius 4 at
h = 1 for one step, and the shipped ``meshes/guitar.geo`` at h = 4 for the .geo path.

- ``FEM_GRANULAR_MESH_CACHE``: a file, a FIFO, a folder below a file, ``/proc``, ``/dev/null``,
  names longer than the kernel takes, ``~`` forms, relative paths and random text;
- ``FEM_GRANULAR_GEO_TIME_LIMIT``: numbers of every size and sign, ``nan``, ``inf``, hex,
  underscores, spaces and random text;
- ``FEM_GRANULAR_THREADS``: random text and numbers;
- ``XDG_CACHE_HOME`` and ``HOME``, for the default cache folder (the source checkout's
  ``meshes/cache`` is hidden for those).

Generated absolute paths are kept inside the test's temporary folder (the tests may run as
root, which could create a folder anywhere); the fixed unusable ones (``/proc``,
``/dev/null``, ``/sys``) cannot be created by anyone. Each run happens in a fresh current
folder, where relative paths land. Exit 2 must be one line, ``fem-granular: error: ...``
(``test_fuzz_inputs.cli``). ``FEM_GRANULAR_FUZZ_EXAMPLES=N`` runs N examples per property
instead of the default 20 (the file takes about a minute).
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from test_fuzz_inputs import COUNTS, budget, cli, to_toml

from fem_granular import meshing, stepper

ROOT = Path(__file__).resolve().parents[1]
DISK_ARGS = ["--set", "container.radius=4.0", "--set", "mesh.h=1.0", "--set", "time.t_end=0.5",
             "--set", "output.save_every=0.5"]
GEO_CASE = {
    "model": {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527},
    "container": {"shape": "file", "path": str(ROOT / "meshes" / "guitar.geo")},
    "mesh": {"h": 4.0},
    "initial": {"psi": "noise", "amplitude": 0.1, "seed": 1},
    "time": {"dt": 0.5, "t_end": 0.5},
    "output": {"folder": "run", "save_every": 0.5},
}
# text an environment variable can hold: no NUL, no lone surrogates
TEXT = st.text(st.characters(exclude_categories=["Cs"], exclude_characters="\x00"),
               max_size=12)
_RUNS = itertools.count()


@pytest.fixture(scope="module")
def places(tmp_path_factory) -> Path:
    """A folder with a file, a FIFO and a symlink to a file, for the path values."""
    base = tmp_path_factory.mktemp("env-places")
    (base / "file").write_text("x")
    os.mkfifo(base / "fifo")
    (base / "link").symlink_to(base / "file")
    (base / "folder").mkdir()
    return base


def path_values(base: Path):
    """Paths for a folder variable: fixed awkward ones and random text, under ``base``."""
    fixed = [str(base / name) for name in ("file", "fifo", "link", "folder", "file/below",
                                           "fifo/below", "new/deeper", "file/a\nb")]
    fixed += ["/proc", "/proc/self/x", "/dev/null", "/dev/null/x", "/sys/fem", "", ".", "~",
              "~nosuchuser/x", "rel/cache", "a\nb", str(base / ("n" * 300)),
              str(base / "/".join(["d" * 200] * 25))]
    return st.one_of(st.sampled_from(fixed), TEXT.map(lambda t: str(base / t)),
                     TEXT.filter(lambda t: not t.startswith(("/", "~"))))


def run(capsys, test: str, tmp_path: Path, monkeypatch, geo: bool = False) -> int:
    """One tiny run in a fresh current folder; exit 0 or 2 checked by ``cli``."""
    here = tmp_path / f"cwd{next(_RUNS)}"
    here.mkdir()
    monkeypatch.chdir(here)
    if geo:
        (here / "case.toml").write_text(to_toml(GEO_CASE))
        argv = ["run", "case.toml", "-q"]
    else:
        argv = ["run", str(ROOT / "cases" / "oscillon_disk_p1.toml"), "-o", "run", "-q", *DISK_ARGS]
    return cli(test, argv, capsys)


@budget(20)
@given(value=st.data())
def test_mesh_cache_variable(tmp_path, places, capsys, monkeypatch, value):
    with monkeypatch.context() as mp:
        mp.setenv(meshing.CACHE_ENV, value.draw(path_values(places)))
        run(capsys, "FEM_GRANULAR_MESH_CACHE", tmp_path, mp)


@budget(20)
@given(value=st.one_of(
    st.sampled_from(["0", "-0", "-1", "1e-300", "1e400", "-inf", "inf", "nan", "0x10", " 5 ",
                     "1_000", "3e6", str(meshing.MAX_GEO_TIME_LIMIT),
                     str(meshing.MAX_GEO_TIME_LIMIT * 1.01), "", "\n", "600"]),
    st.floats().map(repr), st.integers().map(str), TEXT))
def test_geo_time_limit_variable(tmp_path, capsys, monkeypatch, value):
    with monkeypatch.context() as mp:
        mp.setenv(meshing.CACHE_ENV, str(tmp_path / "cache"))  # one cache: mostly hits
        mp.setenv(meshing.GEO_TIME_ENV, value)
        run(capsys, "FEM_GRANULAR_GEO_TIME_LIMIT", tmp_path, mp, geo=True)


@budget(20)
@given(value=st.one_of(st.sampled_from(["1", "2", "0", "3", " 1", "1.0", "", "２"]),
                       st.integers().map(str), TEXT))
def test_threads_variable(tmp_path, capsys, monkeypatch, value):
    with monkeypatch.context() as mp:
        mp.setenv(meshing.CACHE_ENV, str(tmp_path / "cache"))
        mp.setenv(stepper.THREADS_ENV, value)
        run(capsys, "FEM_GRANULAR_THREADS", tmp_path, mp)


@budget(20)
@given(value=st.data(), which=st.sampled_from(["XDG_CACHE_HOME", "HOME", "both"]))
def test_default_cache_variables(tmp_path, places, capsys, monkeypatch, value, which):
    with monkeypatch.context() as mp:
        mp.delenv(meshing.CACHE_ENV, raising=False)
        mp.setattr(meshing, "PROJECT_MESHES", tmp_path / "not-a-checkout")
        mp.setenv("HOME", str(places / "folder"))
        mp.delenv("XDG_CACHE_HOME", raising=False)
        for name in (["XDG_CACHE_HOME", "HOME"] if which == "both" else [which]):
            mp.setenv(name, value.draw(path_values(places)))
        run(capsys, which, tmp_path, mp)


def test_report_how_many_values_were_tried():
    """With ``pytest -s -k report``: the outcomes per variable (after the tests above)."""
    for name in ("FEM_GRANULAR_MESH_CACHE", "FEM_GRANULAR_GEO_TIME_LIMIT",
                 "FEM_GRANULAR_THREADS", "XDG_CACHE_HOME", "HOME", "both"):
        if name in COUNTS:
            print(name, dict(COUNTS[name]))
