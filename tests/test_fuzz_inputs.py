"""Every input gives exit 0 or 2 with one paragraph, never a traceback (issue 16, "Also").

Three families of inputs are generated with hypothesis and fed to the real CLI
(``fem_granular.cli.main``):

- the string keys of a case that become paths (``[output] folder``, ``[initial] path``,
  ``[container] path``), and the path arguments of the commands that read a run folder:
  NUL bytes, names and paths longer than the kernel takes, a folder where a file belongs and
  the other way round, devices, ``~``, ``..``, absolute paths and files of the wrong kind;
- every structure the TOML parser can produce, made by mutating the leaves and the shapes of
  the shipped cases and studies (tables, arrays of tables, datetimes, dates, times, huge
  integers, inf and nan, empty strings, a wrong type at every key);
- every file the tool reads back, corrupted in a real run folder (made once per module):
  ``case.toml``, ``mesh.msh``, the frame VTUs, ``run.pvd``, ``diagnostics.csv``,
  ``status.json``, the checkpoints, and a study's ``plan.json``, ``result.json`` and
  ``results.csv``: truncated, bytes flipped, replaced by junk, emptied, rewritten with a
  valid syntax but the wrong structure or shapes, or swapped for a folder. Then ``resume``,
  ``render``, ``analyze``, ``plot`` or ``study --resume``, whichever reads that file.

Exit 2 must be one paragraph (``fem-granular: error: ...``, one line) naming the file or key;
exit 0 is allowed where the damage is harmless and the command legitimately succeeds (a
resume that falls back to the older checkpoint, or rebuilds ``run.pvd`` from the frames; a
byte flipped in a comment). The examples per test are bounded so that the file runs in
about a minute; ``FEM_GRANULAR_FUZZ_EXAMPLES=N`` runs N per property test instead, and
``pytest -s -k report`` prints the counts.
"""

from __future__ import annotations

import copy
import datetime as dt
import json
import math
import os
import shutil
import stat
import subprocess
import sys
import tomllib
from collections import Counter
from pathlib import Path

import meshio
import numpy as np
import pytest
from conftest import FIG2_MODEL, make_case
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fem_granular import parallel
from fem_granular import runfolder as rf
from fem_granular.checkpoint import list_checkpoints
from fem_granular.cli import main
from fem_granular.errors import InputError
from fem_granular.study import load_study, parse_study

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = sorted((ROOT / "cases").glob("*.toml"))
STUDIES = sorted((ROOT / "cases" / "studies").glob("*.toml"))
N = int(os.environ.get("FEM_GRANULAR_FUZZ_EXAMPLES", 0))


def budget(default: int):
    """Hypothesis settings: ``default`` examples, or FEM_GRANULAR_FUZZ_EXAMPLES."""
    return settings(max_examples=N or default, deadline=None, derandomize=not N,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow, HealthCheck.filter_too_much])


#: Per property test, a Counter of "inputs", "exit 0", "exit 2" (and any other outcome).
COUNTS: dict[str, Counter] = {}


def cli(test: str, argv: list[str], capsys, names: tuple[str, ...] = ()) -> int:
    """Run the CLI; check the outcome is exit 0 or 2, and that an exit 2 is one paragraph
    (its last line; a resume may print a warning about a checkpoint before) naming one of
    ``names`` when given. Count the outcome under ``test``."""
    code = main([str(a) for a in argv])
    err = capsys.readouterr().err
    COUNTS.setdefault(test, Counter()).update(["inputs", f"exit {code}"])
    assert "Traceback" not in err, err
    assert code in (0, 2), (code, err)
    if code == 2:
        last = err.rstrip("\n").split("\n")[-1]
        assert last.startswith("fem-granular: error: "), err
        assert not names or any(n in last for n in names), (names, err)
    return code


# ------------------------------------------------------------------------ TOML writing


def toml_string(text: str) -> str:
    """A TOML basic string: quote, backslash and control characters escaped, the rest as
    is (json.dumps would write astral characters as surrogate pairs, which TOML refuses)."""
    return '"' + "".join(f"\\u{ord(c):04x}" if c in '"\\' or ord(c) < 32 or ord(c) == 127
                         else c for c in text) + '"'


def toml_value(v) -> str:
    """``v`` as a TOML value (inline tables and arrays): what tomllib reads back as ``v``."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else {math.inf: "inf", -math.inf: "-inf"}.get(v, repr(v))
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, dt.datetime | dt.date | dt.time):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{toml_string(k)} = {toml_value(x)}" for k, x in v.items()) + "}"


def to_toml(data: dict) -> str:
    """A document whose top-level keys are written as inline values: any structure."""
    return "".join(f"{toml_string(k)} = {toml_value(v)}\n" for k, v in data.items())


# The tiny run of tests/test_runfolder.py (disk of radius 6, ~250 nodes), here 4 time units
# with 5 frames: a run takes a fraction of a second, so every example can resume a copy.
CASE_DATA = make_case({"shape": "disk", "radius": 6.0}, 0.8, dt=0.25, t_end=4.0, gamma=1.85,
                      initial={"psi": "gaussians", "bumps": [
                          {"x": 1.0, "y": 0.0, "amplitude": 1.5, "width": 3.0}]})
CASE_DATA["output"] = {"save_every": 1.0}
CASE = to_toml(CASE_DATA)


# -------------------------------------------------- 1. TOML structures of the shipped cases

TEXT = st.text(st.characters(exclude_categories=["Cs"]), max_size=6)
SCALARS = st.one_of(
    st.sampled_from([0, -1, 1, 10**30, -(2**63), 2**64, 0.0, -0.0, 1e-300, 1e300, math.inf,
                     -math.inf, math.nan, "", " ", "nan", "file", "disk", True, False]),
    st.integers(), st.floats(), TEXT, st.booleans(),
    st.datetimes(timezones=st.none() | st.just(dt.UTC)), st.dates(), st.times(),
)


def _containers(inner):
    return st.lists(inner, max_size=3) | st.dictionaries(TEXT, inner, max_size=3)


VALUES = st.recursive(SCALARS, _containers, max_leaves=6)


def _paths(node, here=()):
    """Every position in a parsed document: keys of tables and indices of arrays."""
    yield here
    items = node.items() if isinstance(node, dict) else (
        enumerate(node) if isinstance(node, list) else ())
    for k, v in items:
        yield from _paths(v, (*here, k))


def _mutate(data, path, op, value):
    if not path:
        return value if op == "replace" else data
    parent = data
    for k in path[:-1]:
        parent = parent[k]
    key, old = path[-1], parent[path[-1]]
    if op == "replace":
        parent[key] = value
    elif op == "wrap-array":
        parent[key] = [old]
    elif op == "wrap-table":
        parent[key] = {"x": old}
    elif op == "array-of-tables":
        parent[key] = [old, old] if isinstance(old, dict) else [{"v": old}]
    elif op == "drop":
        del parent[key]
    elif op == "add" and isinstance(old, dict):
        old[str(value)[:8] or "extra"] = value
    return data


@st.composite
def mutated_documents(draw, files):
    path = draw(st.sampled_from(files))
    data = tomllib.loads(path.read_text())
    for _ in range(draw(st.integers(1, 3))):
        where = draw(st.sampled_from(list(_paths(data))[1:]))
        op = draw(st.sampled_from(["replace", "replace", "replace", "wrap-array",
                                   "wrap-table", "array-of-tables", "drop", "add"]))
        data = _mutate(data, where, op, draw(VALUES))
    return path, data


@budget(60)
@given(mutated_documents(SHIPPED))
def test_mutated_shipped_cases_exit_0_or_2(tmp_path, capsys, example):
    """``theory`` reads and validates the whole case, so a mutated case is either still
    valid (exit 0) or refused (exit 2); the file name starts the message."""
    source, data = example
    text = to_toml(data)
    path = tmp_path / source.name
    path.write_text(text)
    assert tomllib.loads(text).keys() == data.keys()       # the writer wrote this structure
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(source.parent)                             # a case's meshes are beside it
        cli("shipped cases", ["theory", path], capsys, names=(source.name,))


@budget(30)
@given(mutated_documents(STUDIES))
def test_mutated_shipped_studies_are_valid_or_an_input_error(example):
    """A study file is validated in full (every run's case) before anything runs, so
    parsing it either succeeds or raises an InputError with a one-line message (which the
    CLI prints as its one paragraph). Parsed with the shipped file's folder as base, where
    its ``base = "../case.toml"`` points."""
    source, data = example
    counts = COUNTS.setdefault("shipped studies", Counter())
    counts["inputs"] += 1
    try:
        parse_study(data, name=source.stem, base_dir=source.parent, source=str(source))
    except InputError as err:
        counts["exit 2"] += 1
        # one line, naming the study file or (for a key of the base case) the base case
        assert "\n" not in str(err).strip() and ".toml" in str(err), err
    else:
        counts["exit 0"] += 1


# ------------------------------------------------------------- 2. strings that become paths


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    """A real run folder of CASE, made once; the examples work on copies of it."""
    d = tmp_path_factory.mktemp("pristine")
    (d / "case.toml").write_text(CASE)
    assert main(["run", str(d / "case.toml"), "-o", str(d / "run"), "-q"]) == 0
    return d / "run"


@pytest.fixture(scope="module")
def playground(tmp_path_factory, pristine) -> Path:
    """What a path in a case can point at: folders, files of the wrong kind with each
    suffix, empty and junk files, a run folder, a home folder of its own."""
    d = tmp_path_factory.mktemp("paths")
    frame = pristine / rf.frame_name(0)
    for suffix in ("", ".msh", ".geo", ".vtu"):
        (d / f"adir{suffix}").mkdir()
        (d / f"empty{suffix}").write_bytes(b"")
        (d / f"junk{suffix}").write_bytes(bytes(range(256)) * 3)
        shutil.copy(frame, d / f"frame{suffix}")
        shutil.copy(pristine / rf.MESH, d / f"mesh{suffix}")
    (d / "bad.geo").write_text("Point(1) = {0, 0, 0, 1};\nLine(1) = {1, 1};\nSystemCall 'x';\n")
    shutil.copytree(pristine, d / "run")
    (d / "home").mkdir()
    return d


NAMES = ("adir", "empty", "junk", "frame", "mesh", "run", "run/frames", "run/mesh",
         f"run/{rf.frame_name(0)[:-4]}", "bad", "afile/sub", "nothing", "é", " x", "-o")
HOSTILE = st.sampled_from([
    "a\0b", "x" * 256, "/".join(["y" * 200] * 25), "~", "~/", "~nosuchuser/x", ".", "..",
    "../..", "/", "/dev/null", "/proc", "", " ", "\t", "../adir", "./run", "run/.."])


@st.composite
def path_values(draw, root: Path):
    """A hostile string for a path key: a fixed one, or a name from the playground (or
    text) with a prefix (absolute, ./, ../, ~/) and a suffix of any kind."""
    if draw(st.booleans()):
        return draw(HOSTILE)
    name = draw(st.sampled_from(NAMES) | TEXT.filter(lambda t: t.strip() and "\0" not in t))
    prefix = draw(st.sampled_from(["", "", "./", "../", f"{root}/", "~/"]))
    return prefix + name + draw(st.sampled_from(["", ".msh", ".geo", ".vtu", "/", ".vtu/"]))


PATH_KEYS = {"output": "folder", "initial": "path", "container": "path"}


def case_with_path(section: str, value: str) -> str:
    data = copy.deepcopy(CASE_DATA)
    if section == "initial":
        data["initial"] = {"psi": "file", "path": value}
    elif section == "container":
        data["container"] = {"shape": "file", "path": value}
    else:
        data["output"]["folder"] = value
    return to_toml(data)


@budget(40)
@given(data=st.data())
def test_path_keys_of_a_case_exit_0_or_2(tmp_path, capsys, monkeypatch, playground, data):
    """[output] folder, [initial] path and [container] path set to hostile strings: a run
    either happens (the string named something usable) or is refused with exit 2 naming
    the key or the path. The home folder is the playground's, so '~' stays inside it."""
    section = data.draw(st.sampled_from(sorted(PATH_KEYS)))
    value = data.draw(path_values(playground))
    monkeypatch.chdir(playground)
    monkeypatch.setenv("HOME", str(playground / "home"))
    (tmp_path / "case.toml").write_text(case_with_path(section, value))
    out = tmp_path / "out"
    shutil.rmtree(out, ignore_errors=True)
    argv = ["run", tmp_path / "case.toml", "-q"] + ([] if section == "output" else ["-o", out])
    shown = Path(os.path.expanduser(value)).name or value
    cli(f"path keys: [{section}]", argv, capsys,
        names=(f"[{section}] {PATH_KEYS[section]}", shown[:40], "output", "Mesh file", "mesh"))


def test_a_case_path_with_non_utf8_bytes_exits_2(tmp_path, capsys):
    """TOML is UTF-8: a path key holding raw bytes that are not is refused as the file's
    encoding, naming the case file."""
    raw = CASE.encode().replace(b'"save_every" = 1.0}',
                                b'"save_every" = 1.0, "folder" = "run\xff\xfe"}')
    assert raw != CASE.encode()
    (tmp_path / "case.toml").write_bytes(raw)
    cli("fixed", ["run", tmp_path / "case.toml", "-q"], capsys, names=("case.toml",))


def test_a_case_in_a_folder_with_a_non_utf8_name_runs(tmp_path):
    """A folder name that is not UTF-8 (bytes 0xff 0xfe) reaches Python as surrogate
    escapes; the run and its messages must cope (a real process: its stderr encodes with
    backslashreplace, as a terminal session's does)."""
    folder = Path(os.fsdecode(bytes(tmp_path) + b"/\xff\xfe"))
    folder.mkdir()
    (folder / "case.toml").write_text(CASE)
    for argv, code in ((["run", "case.toml", "-o", "out", "-q"], 0),
                       (["run", "case.toml", "-o", "out", "-q"], 2)):   # exists now
        p = subprocess.run([sys.executable, "-m", "fem_granular", *argv], cwd=folder,
                           capture_output=True, text=True, errors="replace", timeout=300)
        assert p.returncode == code and "Traceback" not in p.stderr, p.stderr


@pytest.mark.skipif(os.geteuid() != 0, reason="only meaningful as root")
def test_unreadable_permissions_cannot_be_tested_as_root():
    """chmod 000 does not stop root from reading or writing, so an 'unreadable file' cannot
    be made here: this suite runs as root. Recorded as a skip with the reason."""
    pytest.skip("running as root: chmod 000 does not make a file unreadable for root")


UNUSABLE = pytest.mark.parametrize("value", ["a\0b", "x" * 256, "/".join(["y" * 200] * 25)],
                                   ids=["nul", "long-name", "long-path"])


@pytest.mark.parametrize("command", ["resume", "render", "analyze", "plot", "movie"])
@UNUSABLE
def test_run_folder_arguments_that_cannot_be_paths_exit_2(request, capsys, command, value):
    """A run folder argument with a NUL byte, or too long a name or path, used to end in a
    ValueError or OSError (ENAMETOOLONG) traceback from the first stat."""
    quiet = ["-q"] if command in ("resume", "render", "movie") else []
    cli("run folder arguments", [command, value, *quiet], capsys,
        names=("run folder", "not a usable path"))


@pytest.mark.parametrize("command", ["render", "plot", "analyze"])
@pytest.mark.parametrize("value", ["a\0b.png", "x" * 256 + ".png"], ids=["nul", "long"])
def test_output_arguments_that_cannot_be_paths_exit_2(pristine, tmp_path, capsys, command,
                                                      value):
    work = tmp_path / "run"
    shutil.copytree(pristine, work)
    value = value.replace(".png", ".json") if command == "analyze" else value
    cli("output arguments", [command, work, "-o", value], capsys,
        names=("not a usable path",))


# --------------------------------------------------------- 3. files a run folder reads back

#: Which commands read each file (only those are worth calling after damaging it).
READERS = {
    rf.CASE: ("resume", "analyze"), rf.MESH: ("resume",), rf.PVD: ("resume", "render", "analyze"),
    rf.CSV: ("resume", "analyze", "plot"), rf.STATUS: ("resume",),
    "frame": ("resume", "render", "analyze"), "newest checkpoint": ("resume",),
    "older checkpoint": ("resume",), "both checkpoints": ("resume",),
    rf.FRAMES: ("resume", "render", "analyze"), rf.CHECKPOINTS: ("resume",),
}


def _json_containers(inner):
    keys = st.sampled_from(["status", "t", "step", "message"]) | TEXT
    return st.lists(inner, max_size=3) | st.dictionaries(keys, inner, max_size=4)


JSON = st.recursive(st.none() | st.booleans() | st.floats() | st.integers() | TEXT
                    | st.sampled_from(["completed", "running", "blew-up", "io-error"]),
                    _json_containers, max_leaves=8)
CELLS = st.sampled_from(["nan", "inf", "-inf", "", "abc", "1e309", "0", "-1", "1.5", "7"])


def _bytes_damage(draw, data: bytes) -> bytes:
    kind = draw(st.sampled_from(["empty", "truncate", "flip", "junk", "insert"]))
    if kind == "empty" or not data:
        return b""
    if kind == "truncate":
        return data[:draw(st.integers(0, len(data) - 1))]
    if kind == "junk":
        return draw(st.binary(max_size=300))
    out = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        at = draw(st.integers(0, len(out) - 1))
        if kind == "flip":
            out[at] ^= draw(st.integers(1, 255))
        else:
            out[at:at] = draw(st.binary(min_size=1, max_size=20))
    return bytes(out)


def _pvd(draw, frames: list[str]) -> bytes:
    entries = []
    for _ in range(draw(st.integers(0, 6))):
        t = draw(st.sampled_from(["0", "1.0", "nan", "inf", "-1", "", "x", "1e400"]))
        f = draw(st.sampled_from([*frames, "../x.vtu", "/etc/passwd", rf.FRAMES, rf.MESH, "",
                                  "frames/missing.vtu", rf.CASE, "frames/../run.pvd"]))
        attrs = draw(st.sampled_from([f'timestep="{t}" file="{f}"', f'file="{f}"',
                                      f'timestep="{t}"', ""]))
        entries.append(f"<DataSet {attrs}/>")
    root = draw(st.sampled_from(["VTKFile", "Other"]))
    return (f'<?xml version="1.0"?><{root} type="Collection"><Collection>{"".join(entries)}'
            f"</Collection></{root}>").encode()


def _csv(draw) -> bytes:
    header = draw(st.sampled_from([",".join(rf.CSV_COLUMNS), "t,step", "", "a,b,c"]))
    rows = [",".join(draw(st.lists(CELLS | st.floats().map(repr), max_size=14)))
            for _ in range(draw(st.integers(0, 8)))]
    return ("\n".join([header, *rows]) + draw(st.sampled_from(["\n", ""]))).encode()


def _frame(draw, src: Path, dst: Path) -> None:
    m = meshio.read(src)
    pts, tri, data = m.points.copy(), m.cells_dict["triangle"].copy(), dict(m.point_data)
    kind = draw(st.sampled_from(["drop field", "non-finite", "2d field", "fewer points",
                                 "points dropped under the triangles", "index out of range",
                                 "negative index", "lines only", "moved points",
                                 "extra field"]))
    name = draw(st.sampled_from(sorted(data)))
    if kind == "drop field":
        del data[name]
    elif kind == "points dropped under the triangles":     # meshio checks the fields
        pts, data = pts[:-3], {k: v[:-3] for k, v in data.items()}
    elif kind == "non-finite":
        data[name] = data[name].copy()
        data[name][draw(st.integers(0, len(pts) - 1))] = draw(st.sampled_from(
            [np.nan, np.inf, -np.inf]))
    elif kind == "2d field":
        data[name] = np.column_stack([data[name], data[name]])
    elif kind == "fewer points":
        pts, tri = pts[:-3], tri[(tri < len(pts) - 3).all(axis=1)]
        data = {k: v[:-3] for k, v in data.items()}
    elif kind in ("index out of range", "negative index"):
        tri[0, 0] = len(pts) + 5 if kind == "index out of range" else -3
    elif kind == "moved points":
        pts = pts + draw(st.floats(0.01, 10.0))
    elif kind == "extra field":
        data["extra"] = np.zeros(len(pts))
    cells = [("line", tri[:, :2])] if kind == "lines only" else [("triangle", tri)]
    meshio.write(dst, meshio.Mesh(pts, cells, point_data=data), file_format="vtu")


def _mesh(draw, path: Path) -> None:
    m = meshio.read(path)
    pts, tri = m.points.copy(), m.cells_dict["triangle"].copy()
    kind = draw(st.sampled_from(["moved node", "dropped triangles", "no triangles",
                                 "3d", "same mesh, ascii"]))
    if kind == "moved node":
        pts[draw(st.integers(0, len(pts) - 1)), :2] += draw(st.floats(1e-9, 1.0))
    elif kind == "dropped triangles":
        tri = tri[draw(st.integers(1, len(tri) - 1)):]
    elif kind == "3d":
        pts[:, 2] = np.arange(len(pts))
    cells = [("line", tri[:, :2])] if kind == "no triangles" else [("triangle", tri)]
    meshio.write(path, meshio.Mesh(pts, cells), file_format="gmsh22", binary=False)


def _checkpoint(draw, path: Path) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    key = draw(st.sampled_from(sorted(arrays)))
    kind = draw(st.sampled_from(["drop", "float32", "text", "short", "2d", "nan", "extra"]))
    if kind == "drop":
        del arrays[key]
    elif kind == "float32":
        arrays[key] = np.asarray(arrays[key]).astype(np.float32, casting="unsafe") \
            if arrays[key].dtype.kind in "fiu" else np.array(1.0, np.float32)
    elif kind == "text":
        arrays[key] = np.array("junk")
    elif kind == "short":
        arrays[key] = np.atleast_1d(arrays[key])[:-1]
    elif kind == "2d":
        arrays[key] = np.atleast_1d(arrays[key])[None, :]
    elif kind == "nan":
        arrays[key] = np.full(np.shape(arrays[key]), np.nan)
    else:
        arrays["extra"] = np.zeros(3)
    if draw(st.booleans()):     # a forged checksum: only the checks of content remain
        from fem_granular.checkpoint import digest

        arrays["checksum"] = np.array(digest({k: v for k, v in arrays.items()
                                              if k != "checksum"}))
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


@st.composite
def damage(draw, run: Path):
    """(target, what was done, command): damage one file or folder of the run at ``run``."""
    command = draw(st.sampled_from(["resume", "render", "analyze", "plot"]))
    target = draw(st.sampled_from(sorted(t for t, cmds in READERS.items() if command in cmds)))
    frames = [name for _, name in rf.read_pvd(run)]
    ckpts = [p.relative_to(run) for p in list_checkpoints(run)]
    paths = {"frame": [Path(draw(st.sampled_from(frames)))],
             "newest checkpoint": ckpts[-1:], "older checkpoint": ckpts[:1],
             "both checkpoints": ckpts}.get(target, [Path(target)])
    structured = {rf.STATUS: "json", rf.PVD: "xml", rf.CSV: "csv", "frame": "vtu",
                  rf.MESH: "msh", rf.CASE: "toml"}
    kind = draw(st.sampled_from(["bytes", "bytes", "folder", "structure"]))
    if kind == "structure" and target not in structured and "checkpoint" not in target:
        kind = "bytes"
    for rel in paths:
        p = run / rel
        if target in (rf.FRAMES, rf.CHECKPOINTS):           # a file where a folder belongs
            shutil.rmtree(p)
            p.write_bytes(draw(st.binary(max_size=50)))
        elif kind == "folder":
            p.unlink()
            p.mkdir()
        elif kind == "bytes":
            p.write_bytes(_bytes_damage(draw, p.read_bytes()))
        elif "checkpoint" in target:
            _checkpoint(draw, p)
        elif target == rf.STATUS:
            p.write_text(json.dumps(draw(JSON)))
        elif target == rf.PVD:
            p.write_bytes(_pvd(draw, frames))
        elif target == rf.CSV:
            p.write_bytes(_csv(draw))
        elif target == "frame":
            _frame(draw, p, p)
        elif target == rf.MESH:
            _mesh(draw, p)
        else:
            data = tomllib.loads(p.read_text())
            where = draw(st.sampled_from(list(_paths(data))[1:]))
            p.write_text(to_toml(_mutate(data, where, "replace", draw(VALUES))))
    shown = {"frame": paths[0].name, "newest checkpoint": "ckpt_", "older checkpoint":
             "ckpt_", "both checkpoints": "ckpt_"}.get(target, target)
    return target, kind, command, shown


#: Resumes that exited 0 although a frame they kept does not read back (counted, see
#: test_resume_keeps_a_damaged_earlier_frame_unnoticed).
UNREADABLE_AFTER_RESUME: Counter = Counter()


def assert_consistent(run: Path) -> None:
    """After a successful resume: completed, every listed frame on disk, a row each."""
    assert rf.read_status(run)["status"] == "completed"
    entries = rf.read_pvd(run)
    assert entries and all((run / name).is_file() for _, name in entries)
    assert len(rf.read_rows(run)) == len(entries)
    for _, name in entries:
        try:
            rf.read_frame_file(run / name)
        except InputError:
            UNREADABLE_AFTER_RESUME[name] += 1


@budget(30)
@given(data=st.data())
def test_damaged_run_folder_files_exit_0_or_2(tmp_path, capsys, pristine, data):
    """Damage one file of a real run folder, then call a command that reads it."""
    work, out = tmp_path / "run", tmp_path / "out"
    for p in (work, out):
        shutil.rmtree(p, ignore_errors=True)
    shutil.copytree(pristine, work)
    out.mkdir()
    target, kind, command, shown = data.draw(damage(work))
    argv = {"resume": ["resume", work, "-q"],
            "render": ["render", work, "--frames", "all", "-o", out, "--size", "48", "-q"],
            "analyze": ["analyze", work, "-o", out / "a.json"],
            "plot": ["plot", work, "-o", out / "d.png"]}[command]
    names = (shown, rf.FRAMES, rf.PVD, rf.CSV) if target in (rf.PVD, rf.FRAMES) else (shown,)
    code = cli(f"run folder: {command}", argv, capsys, names=names)
    COUNTS.setdefault("run folder targets", Counter())[f"{target} ({kind}): exit {code}"] += 1
    if code == 0 and command == "resume":
        assert_consistent(work)


# ------------------------------------------------------------ 4. a study's result files

def study_toml(folder: Path) -> str:
    """Two runs (gamma 1.8 and 1.9) of noise on a disk of radius 4, h = 1, to t = 2."""
    return to_toml({
        "study": {"folder": str(folder), "scale": "none"},
        "base": {"model": {**FIG2_MODEL, "gamma": 1.85}, "mesh": {"h": 1.0},
                 "initial": {"psi": "noise", "amplitude": 0.1, "seed": 3},
                 "time": {"dt": 0.5, "t_end": 2.0}, "output": {"save_every": 1.0}},
        "container": [{"shape": "disk", "radius": 4.0}],
        "grid": {"model": {"gamma": [1.8, 1.9]}}})


@pytest.fixture(scope="module")
def study_folder(tmp_path_factory):
    """A finished two-run study, made once on an in-process Dask cluster (threads: it
    starts in a second); returns (study file, pristine copy, working folder)."""
    distributed = pytest.importorskip("distributed")
    d = tmp_path_factory.mktemp("study")
    path = d / "s.toml"
    path.write_text(study_toml(d / "out"))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=":0") as cluster, \
            distributed.Client(cluster) as client:
        result = parallel.run_study(load_study(path), client=client, report=False)
    assert not result.failed
    shutil.copytree(d / "out", d / "pristine")
    return path, d / "pristine", d / "out"


STUDY_FILES = ("plan.json", "results.csv", "result.json 0", "result.json 1")


@budget(25)
@given(data=st.data())
def test_damaged_study_files_exit_0_or_2(capsys, monkeypatch, study_folder, data):
    """``study --resume`` after damaging plan.json, a run's result.json or results.csv.
    results.csv is rewritten, never read, so its damage is harmless (exit 0, and it reads
    back whole); a damaged plan or result is refused naming the file, or, where it still
    reads as a result that is not 'completed', the run is sent again. Sending runs is
    Dask's part, tested in test_study.py; here ``_run_tasks`` only records what it got."""
    path, pristine, work = study_folder
    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(pristine, work)
    sent: list[str] = []
    monkeypatch.setattr(parallel, "_run_tasks",
                        lambda study, todo, *a, **k: sent.extend(r.run_id for r in todo))
    target = data.draw(st.sampled_from(STUDY_FILES))
    runs = sorted((work / "runs").iterdir())
    p = runs[int(target[-1])] / "result.json" if target.startswith("result.json") else work / target
    kind = data.draw(st.sampled_from(["bytes", "bytes", "structure", "folder"]))
    if kind == "folder":
        p.unlink()
        p.mkdir()
    elif kind == "bytes":
        p.write_bytes(_bytes_damage(data.draw, p.read_bytes()))
    elif target == "results.csv":
        p.write_bytes(_csv(data.draw))
    else:
        value = data.draw(JSON | st.dictionaries(
            st.sampled_from([*parallel.RESULT_COLUMNS, "x"]), JSON, max_size=6).map(
                lambda d: {**d, "status": "completed"}))
        p.write_text(json.dumps(value))
    code = cli("study --resume", ["study", path, "--resume", "--no-report", "-q"], capsys,
               names=(p.name, str(p.parent.name)))
    COUNTS.setdefault("study targets", Counter())[f"{target} ({kind}): exit {code}"] += 1
    if code == 0:
        assert len(parallel.read_results(work)) + len(sent) == 2


# ------------------------------------------- the faults the fuzzing found, one test each


@pytest.mark.parametrize("command", ["render", "analyze"])
def test_a_damaged_frame_is_refused_naming_it(pristine, tmp_path, capsys, command):
    """Found: meshio.read ends the process with sys.exit(1) (and prints to stdout) when a
    VTU does not parse, so render and analyze exited 1 with 'Couldn't read file'. The frame
    reader now calls meshio's VTU reader itself, which raises."""
    work = tmp_path / "run"
    shutil.copytree(pristine, work)
    (work / rf.frame_name(2)).write_bytes(b"<VTKFile")
    argv = ([command, work, "-o", tmp_path / "x.json"] if command == "analyze" else
            [command, work, "--frames", "all", "-o", tmp_path, "--size", "48", "-q"])
    assert cli("fixed", argv, capsys, names=("frame_000002.vtu",)) == 2


def test_a_damaged_initial_frame_is_refused_naming_the_key(pristine, tmp_path, capsys):
    (tmp_path / "seed.vtu").write_bytes(b"")
    (tmp_path / "case.toml").write_text(case_with_path("initial", "seed.vtu"))
    assert cli("fixed", ["run", tmp_path / "case.toml", "-o", tmp_path / "out", "-q"], capsys,
               names=("[initial] path",)) == 2
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("name", [rf.PVD, rf.CSV, rf.STATUS])
def test_resume_refuses_a_folder_where_a_run_file_belongs(pristine, tmp_path, capsys, name):
    """Found: run.pvd replaced by a folder made resume end in IsADirectoryError from the
    rename of the rebuilt index."""
    work = tmp_path / "run"
    shutil.copytree(pristine, work)
    (work / name).unlink()
    (work / name).mkdir()
    assert cli("fixed", ["resume", work, "-q"], capsys, names=(name,)) == 2


@pytest.mark.parametrize("section", sorted(PATH_KEYS))
@pytest.mark.parametrize("value", ["a\0b", "x" * 256 + ".msh", "/".join(["y" * 200] * 25)],
                         ids=["nul", "long-name", "long-path"])
def test_path_keys_that_cannot_be_paths_are_refused(tmp_path, capsys, section, value):
    """Found: a NUL byte or too long a name in [output] folder or [initial] path ended in
    ValueError or OSError (ENAMETOOLONG) tracebacks from the first stat or mkdir."""
    (tmp_path / "case.toml").write_text(case_with_path(section, value))
    out = [] if section == "output" else ["-o", tmp_path / "out"]
    assert cli("fixed", ["run", tmp_path / "case.toml", *out, "-q"], capsys,
               names=(f"[{section}] {PATH_KEYS[section]}",)) == 2


def test_a_tilde_in_the_output_folder_is_the_home_folder(tmp_path, monkeypatch, capsys):
    """'~/runs/a' is the home folder's runs/a, as for [container] path (it used to make a
    folder named '~' in the current one)."""
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.chdir(tmp_path)
    (tmp_path / "case.toml").write_text(case_with_path("output", "~/runs/a"))
    assert cli("fixed", ["run", "case.toml", "-q"], capsys) == 0
    assert rf.is_run_folder(tmp_path / "home" / "runs" / "a")
    assert not (tmp_path / "~").exists()


@pytest.mark.parametrize("target,content", [("plan.json", b"{"), ("result.json", b"[1]"),
                                            ("result.json", b"\xff"), ("results.csv", None),
                                            ("result.json", None)])
def test_study_resume_refuses_damaged_study_files(capsys, study_folder, target, content):
    """Found: a damaged plan.json or result.json gave a JSONDecodeError or AttributeError
    traceback, and results.csv replaced by a folder an IsADirectoryError. None is a folder
    in place of the file."""
    path, pristine, work = study_folder
    shutil.rmtree(work, ignore_errors=True)
    shutil.copytree(pristine, work)
    p = (sorted((work / "runs").iterdir())[0] if target == "result.json" else work) / target
    p.unlink()
    p.mkdir() if content is None else p.write_bytes(content)
    assert cli("fixed", ["study", path, "--resume", "--no-report", "-q"], capsys,
               names=(target,)) == 2


@pytest.mark.parametrize("where", ["file name", "[study] folder"])
def test_study_paths_that_cannot_be_paths_are_refused(tmp_path, capsys, where):
    """A NUL byte in the study file's name or in its [study] folder: exit 2, not the
    ValueError of the first open or mkdir."""
    path = tmp_path / "s.toml"
    path.write_text(study_toml(tmp_path / "out\0x" if where != "file name" else tmp_path))
    argv = ["study", f"{path}\0" if where == "file name" else path, "--no-report", "-q"]
    assert cli("fixed", argv, capsys, names=("study",)) == 2


# ------------------------------------------------------------------- 5. broken pipes


@pytest.mark.parametrize("command,reader", [("theory", "head -c1"), ("analyze", "head -c1"),
                                            ("theory", "true")])
def test_a_closed_stdout_ends_quietly(pristine, tmp_path, command, reader):
    """``fem-granular theory case.toml | head -c1``: the reader goes away; the command ends
    with exit 0 and nothing on stderr (no BrokenPipeError, no 'Exception ignored'). With
    ``true`` as the reader the pipe is closed before the command has started, so its first
    write certainly fails (head may still be reading when a short output is written)."""
    work = tmp_path / "run"
    shutil.copytree(pristine, work)
    target = work / rf.CASE if command == "theory" else work
    p = subprocess.run(["bash", "-c", f'{sys.executable} -m fem_granular {command} "$0" | '
                        f'{reader} >/dev/null; exit "${{PIPESTATUS[0]}}"', target],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0 and p.stderr == "", p.stderr


# ----------------------------------------- 6. faults found in other modules, fixed there


@pytest.mark.parametrize("value", ["~nosuchuser.msh", "~.geo"])
def test_container_path_naming_an_unknown_user_exits_2(tmp_path, capsys, value):
    (tmp_path / "case.toml").write_text(case_with_path("container", value))
    cli("container path", ["run", tmp_path / "case.toml", "-o", tmp_path / "out", "-q"], capsys,
        names=("[container] path",))


def test_resume_refuses_a_damaged_earlier_frame(pristine, tmp_path, capsys):
    work = tmp_path / "run"
    shutil.copytree(pristine, work)
    (work / rf.frame_name(1)).write_bytes(b"")
    assert cli("resume", ["resume", work, "-q"], capsys) == 2


@pytest.mark.parametrize("argv", [["theory", "x" * 256], ["cases", "--copy", "rolls", "a\0b"],
                                  ["cases", "--copy", "rolls", "x" * 256]],
                         ids=["theory-long", "cases-nul", "cases-long"])
def test_other_command_arguments_that_cannot_be_paths_exit_2(tmp_path, monkeypatch, capsys,
                                                             argv):
    monkeypatch.chdir(tmp_path)
    assert cli("other arguments", argv, capsys) == 2


def test_cases_copy_onto_a_file_exits_2(tmp_path, monkeypatch, capsys):
    """Not in this task's files either (examples.copy_example): DEST a file."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x")
    assert cli("cases --copy", ["cases", "--copy", "rolls", "afile"], capsys) == 2


# ------------------------------------- 7. file kinds at every run-file name (review 6, 9)

#: Every name a run writes, with the commands that read it (resume reads them all). A VTU
#: run has no run.xdmf or mesh.h5: those two are planted in an XDMF run.
KIND_READERS = {
    rf.STATUS: ("resume", "analyze", "render"), rf.LOCK: ("resume", "analyze"),
    rf.PROVENANCE: ("resume",), rf.LOG: ("resume",), rf.CASE: ("resume", "analyze"),
    rf.MESH: ("resume",), rf.PVD: ("resume", "analyze", "render"),
    rf.XDMF: ("resume", "analyze", "render"), rf.MESH_H5: ("resume", "analyze", "render"),
    rf.CSV: ("resume", "analyze", "plot"), "frame": ("resume", "analyze", "render"),
    "checkpoint": ("resume",), rf.FRAMES: ("resume", "analyze", "render"),
    rf.CHECKPOINTS: ("resume",),
}
KINDS = ("fifo", "link to /dev/zero", "link outside", "hard link outside", "device")

#: Runs the commands given as JSON in argv[1] ([[label, argv], ...]) through the CLI, one
#: after the other, and prints one JSON line per command: its label, exit code and stderr
#: (an exception that escapes main is printed as a traceback, so it fails the test).
HARNESS = """
import contextlib, io, json, sys, traceback
from fem_granular.cli import main
for label, argv in json.loads(sys.argv[1]):
    print(json.dumps({"start": label}), flush=True)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except BaseException:
            traceback.print_exc()
            code = "raised"
    print(json.dumps({"label": label, "code": code, "err": err.getvalue()}), flush=True)
"""


@pytest.fixture(scope="module")
def pristine_xdmf(tmp_path_factory) -> Path:
    """The run of CASE written as XDMF (run.xdmf, mesh.h5, frames/*.h5)."""
    d = tmp_path_factory.mktemp("pristine-xdmf")
    (d / "case.toml").write_text(CASE)
    assert main(["run", str(d / "case.toml"), "-o", str(d / "run"), "--set",
                 'output.format="xdmf"', "-q"]) == 0
    return d / "run"


def _target(run: Path, name: str) -> Path:
    if name == "frame":
        return run / rf.frame_name(len(rf.read_pvd(run)) - 1)     # the one resume rewrites
    if name == "checkpoint":
        return list_checkpoints(run)[-1]
    return run / name


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p)
    elif os.path.lexists(p):
        p.unlink()


def plant_kind(p: Path, kind: str, outside: Path) -> None:
    """Put a file of ``kind`` at ``p``: a FIFO, a character device like /dev/null, a symlink
    to /dev/zero, or a symlink or hard link to a copy of it in ``outside`` (the sentinel;
    for a folder, a hard link of each of its files)."""
    outside.mkdir()
    copy = outside / p.name
    if p.is_dir():
        shutil.copytree(p, copy)
    elif p.exists():
        shutil.copy(p, copy)
    else:
        copy.write_bytes(b"sentinel outside the run folder\n")
    if kind == "hard link outside":
        if p.is_dir():
            for f in copy.iterdir():
                (p / f.name).unlink(missing_ok=True)
                os.link(f, p / f.name)
        else:
            _remove(p)
            os.link(copy, p)
        return
    _remove(p)
    if kind == "fifo":
        os.mkfifo(p)
    elif kind == "device":
        os.mknod(p, 0o644 | stat.S_IFCHR, os.makedev(1, 3))
    else:
        p.symlink_to("/dev/zero" if kind == "link to /dev/zero" else copy)


def _mknod_allowed(tmp_path: Path) -> bool:
    try:
        os.mknod(tmp_path / "probe", 0o644 | stat.S_IFCHR, os.makedev(1, 3))
    except PermissionError:
        return False
    (tmp_path / "probe").unlink()
    return True


@pytest.mark.parametrize("kind", KINDS)
def test_every_run_file_name_of_every_file_kind_exits_0_or_2(tmp_path, pristine,
                                                             pristine_xdmf, kind):
    """Found: a status.json linked to /dev/zero was read whole before the symlink check
    (MemoryError in resume, render and analyze), a FIFO there or at run.log,
    diagnostics.csv, case.toml, a frame hung them, and a hard-linked .lock or run.log was
    written through (the lock truncated the file it linked to). For every name a run
    writes, each kind of file is planted in a copy of a real run folder; then every
    command that reads it runs in one subprocess (which must end within the timeout: no
    hang): each exits 0 or 2 (with one paragraph), never a traceback, and the file outside
    the run folder is kept byte for byte."""
    if kind == "device" and not _mknod_allowed(tmp_path):
        pytest.skip("os.mknod of a character device is not permitted here")
    jobs, sentinels = [], {}
    for i, (name, commands) in enumerate(KIND_READERS.items()):
        run = tmp_path / f"{i}" / "run"
        shutil.copytree(pristine_xdmf if name in (rf.XDMF, rf.MESH_H5) else pristine, run)
        outside = tmp_path / f"{i}" / "outside"
        plant_kind(_target(run, name), kind, outside)
        sentinels[name] = (outside, tree_of(outside))
        out = tmp_path / f"{i}" / "out"
        argv = {"resume": ["resume", run, "-q"],
                "analyze": ["analyze", run, "-o", out / "a.json"],
                "render": ["render", run, "--frames", "all", "-o", out, "--size", "48", "-q"],
                "plot": ["plot", run, "-o", out / "d.png"]}
        out.mkdir()
        jobs += [[f"{name} {c}", [str(a) for a in argv[c]]] for c in commands]
    try:
        p = subprocess.run([sys.executable, "-c", HARNESS, json.dumps(jobs)], cwd=tmp_path,
                           capture_output=True, text=True, timeout=600)
    except subprocess.TimeoutExpired as err:
        started = [json.loads(x) for x in (err.stdout or b"").decode().splitlines()]
        pytest.fail(f"hung at {started[-1] if started else 'the start'}")
    results = [json.loads(x) for x in p.stdout.splitlines() if '"label"' in x]
    assert len(results) == len(jobs), p.stderr
    bad = []
    for r in results:
        err = r["err"]
        last = err.rstrip("\n").split("\n")[-1]
        COUNTS.setdefault(f"file kinds: {kind}", Counter())[f"exit {r['code']}"] += 1
        if ("Traceback" in err or r["code"] not in (0, 2)
                or r["code"] == 2 and not last.startswith("fem-granular: error: ")):
            bad.append(f"{r['label']}: exit {r['code']}: {err[-600:]}")
    assert not bad, "\n".join(bad)
    for name, (outside, before) in sentinels.items():
        assert tree_of(outside) == before, f"{name}: the file outside was changed"


def tree_of(folder: Path) -> dict[str, bytes]:
    """The bytes of every file under ``folder``, by relative path."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


def test_a_hard_linked_lock_or_log_is_refused_before_anything_is_written(pristine,
                                                                          tmp_path, capsys):
    """The lock used to be opened without O_EXCL, truncated and written: a .lock hard-linked
    to a file of the user's emptied it. Now resume refuses, naming the link, before any
    write, and the linked file keeps its bytes."""
    for name in (rf.LOCK, rf.LOG):
        work = tmp_path / name / "run"
        shutil.copytree(pristine, work)
        victim = tmp_path / name / "victim.txt"
        victim.write_text("my thesis\n")
        (work / name).unlink()
        os.link(victim, work / name)
        before = {p.name: p.read_bytes() for p in work.iterdir() if p.is_file()}
        assert cli("file kinds", ["resume", work, "-q"], capsys, names=("hard links",)) == 2
        assert victim.read_text() == "my thesis\n"
        assert {p.name: p.read_bytes() for p in work.iterdir() if p.is_file()} == before


def test_report_how_many_inputs_were_tried():
    """Printed with -s; the counts go into docs/reliability.md."""
    if not COUNTS:
        pytest.skip("the property tests were deselected")
    for name, counts in sorted(COUNTS.items()):
        print(f"{name}: {dict(sorted(counts.items()))}")
    print("resumes that exited 0 keeping a frame that does not read:",
          sum(UNREADABLE_AFTER_RESUME.values()))
