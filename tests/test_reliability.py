"""Checkpoints, exact resume after SIGKILL, clean stops on SIGINT/SIGTERM, refused resumes,
output safety, and malformed inputs that never end in a traceback."""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import meshio
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fem_granular import runfolder
from fem_granular.checkpoint import list_checkpoints, read_checkpoint
from fem_granular.cli import main

# Fig. 2 parameters slightly above gamma_c on a small disk: a nontrivial, evolving state.
# 2000 steps of ~1 ms: long enough to be killed in the middle, short enough for CI.
CASE = """\
[model]
gamma = 1.85
omega = 1.0
b = 2.0
alpha = 1.0
eta = 2.78
mu = 0.527
[container]
shape = "disk"
radius = 10.0
[mesh]
h = 0.6
[initial]
psi = "gaussians"
bumps = [{ x = 1.0, y = 0.0, amplitude = 1.5, width = 4.0 }]
[time]
dt = 0.25
t_end = 500.0
[output]
save_every = 25.0
checkpoint_every = 2.5
"""


def cli(*args: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "fem_granular", *args, "-q"], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def frames(folder: Path) -> list[dict[str, np.ndarray]]:
    return [meshio.read(f).point_data for f in sorted((folder / "frames").glob("*.vtu"))]


def diagnostics_rows(folder: Path) -> list[list[str]]:
    """CSV rows without the wall_time column (the only one that may differ)."""
    lines = (folder / "diagnostics.csv").read_text().splitlines()
    return [line.rsplit(",", 1)[0] for line in lines]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run."""
    d = tmp_path_factory.mktemp("ref")
    (d / "case.toml").write_text(CASE)
    p = cli("run", "case.toml", "-o", "ref", cwd=d)
    assert p.wait(timeout=300) == 0, p.stderr.read()
    return d / "ref"


def wait_for_checkpoint(folder: Path, proc: subprocess.Popen) -> None:
    deadline = time.monotonic() + 120
    while not list_checkpoints(folder):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline
        time.sleep(0.02)


def assert_same_run(a: Path, b: Path) -> None:
    fa, fb = frames(a), frames(b)
    assert len(fa) == len(fb) == 21
    for x, y in zip(fa, fb, strict=True):
        for k in x:
            assert np.array_equal(x[k], y[k]), k          # bit-identical
    assert diagnostics_rows(a) == diagnostics_rows(b)
    assert (a / "run.pvd").read_text() == (b / "run.pvd").read_text()


def test_reference_run_is_nontrivial(reference):
    last = frames(reference)[-1]
    assert last["abs_psi"].max() > 0.1


@pytest.mark.parametrize("attempt", range(2))
def test_sigkill_at_a_random_step_then_resume_is_bit_identical(reference, tmp_path, attempt):
    (tmp_path / "case.toml").write_text(CASE)
    p = cli("run", "case.toml", "-o", "run", cwd=tmp_path)
    wait_for_checkpoint(tmp_path / "run", p)
    time.sleep(random.uniform(0.0, 1.0))
    p.send_signal(signal.SIGKILL)
    p.wait()
    assert p.returncode == -signal.SIGKILL, "the run finished before the kill: make it longer"
    killed_at = read_checkpoint(list_checkpoints(tmp_path / "run")[-1])[0].step
    assert 0 < killed_at < 2000
    r = cli("resume", "run", cwd=tmp_path)
    assert r.wait(timeout=300) == 0, r.stderr.read()
    assert_same_run(reference, tmp_path / "run")


@pytest.mark.parametrize("sig,code,status", [(signal.SIGTERM, 143, "terminated"),
                                             (signal.SIGINT, 130, "interrupted")])
def test_signal_stops_cleanly_with_checkpoint_and_frame(reference, tmp_path, sig, code, status):
    (tmp_path / "case.toml").write_text(CASE)
    p = cli("run", "case.toml", "-o", "run", cwd=tmp_path)
    wait_for_checkpoint(tmp_path / "run", p)
    time.sleep(0.3)
    p.send_signal(sig)
    assert p.wait(timeout=60) == code
    err = p.stderr.read()
    assert status in err and "resume" in err and "Traceback" not in err
    folder = tmp_path / "run"
    info = json.loads((folder / "status.json").read_text())
    assert info["status"] == status
    ckpt_state, meta = read_checkpoint(list_checkpoints(folder)[-1])
    assert ckpt_state.step == info["step"]                 # a checkpoint at the stop
    last = frames(folder)[-1]                              # and the final frame of it
    assert np.array_equal(last["re_psi"], ckpt_state.u)
    assert meta["n_frames"] == len(frames(folder))
    r = cli("resume", "run", cwd=tmp_path)
    assert r.wait(timeout=300) == 0, r.stderr.read()
    assert_same_run(reference, folder)


def _stopped_run(tmp_path: Path) -> Path:
    (tmp_path / "case.toml").write_text(CASE)
    p = cli("run", "case.toml", "-o", "run", cwd=tmp_path)
    wait_for_checkpoint(tmp_path / "run", p)
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=60) == 143
    return tmp_path / "run"


def test_resume_refuses_a_changed_case_or_mesh(tmp_path, capsys):
    folder = _stopped_run(tmp_path)
    case_file = folder / "case.toml"
    original = case_file.read_text()
    case_file.write_text(original.replace("gamma = 1.85", "gamma = 1.86"))
    assert main(["resume", str(folder), "-q"]) == 2
    err = capsys.readouterr().err
    assert "not this run's checkpoint" in err and "[model] gamma" in err
    case_file.write_text(original)
    mesh = meshio.read(folder / "mesh.msh")
    mesh.points[5, 0] += 1e-9
    meshio.write(folder / "mesh.msh", mesh, file_format="gmsh22", binary=True)
    assert main(["resume", str(folder), "-q"]) == 2
    assert "mesh.msh differs" in capsys.readouterr().err


def test_resume_of_a_folder_without_checkpoint(tmp_path, capsys):
    assert main(["resume", str(tmp_path), "-q"]) == 2
    assert "not a fem-granular run folder" in capsys.readouterr().err


def test_not_enough_disk_space_is_refused_before_anything_is_written(tmp_path, monkeypatch,
                                                                     capsys):
    (tmp_path / "case.toml").write_text(CASE)
    monkeypatch.setattr(runfolder.folder.shutil, "disk_usage",
                        lambda _p: type("U", (), {"free": 10_000})())
    assert main(["run", str(tmp_path / "case.toml"), "-o", str(tmp_path / "run"), "-q"]) == 2
    assert "not enough disk space" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_unwritable_output_location(tmp_path, capsys):
    (tmp_path / "case.toml").write_text(CASE)
    (tmp_path / "afile").write_text("x")
    assert main(["run", str(tmp_path / "case.toml"), "-o", str(tmp_path / "afile" / "run"),
                 "-q"]) == 2
    assert "cannot create or write" in capsys.readouterr().err


ADAPTIVE = CASE.replace("t_end = 500.0", "t_end = 500.0\ntol = 1e-5\ndt_max = 4.0")


def test_adaptive_run_stopped_and_resumed_is_bit_identical(tmp_path):
    """The step controller's state (ladder level, counters) and the previous step are in
    the checkpoint, so an adaptive run resumes onto the same sequence of steps."""
    (tmp_path / "case.toml").write_text(ADAPTIVE)
    ref = cli("run", "case.toml", "-o", "ref", cwd=tmp_path)
    assert ref.wait(timeout=300) == 0, ref.stderr.read()
    p = cli("run", "case.toml", "-o", "run", cwd=tmp_path)
    wait_for_checkpoint(tmp_path / "run", p)
    p.send_signal(signal.SIGTERM)
    assert p.wait(timeout=60) == 143
    r = cli("resume", "run", cwd=tmp_path)
    assert r.wait(timeout=300) == 0, r.stderr.read()
    assert_same_run(tmp_path / "ref", tmp_path / "run")
    assert "rejected" in (tmp_path / "run" / "diagnostics.csv").read_text().splitlines()[0]


def test_pvd_is_always_readable(reference):
    """The index is replaced by rename: no temporary files remain and it parses."""
    assert not list(reference.glob("*.tmp"))
    assert len(list(ET.parse(reference / "run.pvd").getroot().iter("DataSet"))) == 21


# --------------------------------------------------------------------------- bad input

TINY = {
    "model": {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527},
    "container": {"shape": "disk", "radius": 3.0},
    "mesh": {"h": 1.0},
    "initial": {"psi": "noise", "amplitude": 0.01, "seed": 0},
    "time": {"dt": 0.5, "t_end": 1.0},
    "output": {"save_every": 0.5},
}
WRONG = st.one_of(
    st.sampled_from([None, True, "", "abc", [], {}, [1, 2], float("nan"), float("inf"),
                     -float("inf"), -1, 0, -1e-9, 1e300, -1e300, 10**30]),
    st.floats(allow_nan=True, allow_infinity=True), st.integers(), st.text(max_size=5),
)
RESULTS: dict[str, int] = {}
# Values that are valid but make a long run (millions of steps or nodes) are not what this
# test is about: they would only make it slow. Numbers beyond these bounds are either
# refused (too many steps or nodes) or plain expensive.
_CHEAP = {"t_end": (None, 10.0), "dt": (0.01, None), "h": (0.2, None), "radius": (None, 20.0)}


def _expensive(key: str, v) -> bool:
    if key not in _CHEAP or isinstance(v, bool) or not isinstance(v, int | float) or v <= 0:
        return False
    lo, hi = _CHEAP[key]
    return (lo is not None and v < lo) or (hi is not None and hi < v < 1e100)


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return {float("inf"): "inf", -float("inf"): "-inf"}.get(v, "nan" if v != v else repr(v))
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    return str(v)


def to_toml(case: dict) -> str:
    out = []
    for section, table in case.items():
        if not isinstance(table, dict):
            out.append(f"{section} = {toml_value(table)}")
            continue
        out.append(f"[{section}]")
        out += [f"{json.dumps(k)} = {toml_value(v)}" for k, v in table.items() if v is not None]
    return "\n".join(out) + "\n"


@st.composite
def malformed_cases(draw):
    case = json.loads(json.dumps(TINY))
    kind = draw(st.sampled_from(["replace", "drop", "unknown", "contradict", "section",
                                 "broken"]))
    section = draw(st.sampled_from(sorted(case)))
    if kind == "broken":
        text = to_toml(case)
        cut = draw(st.integers(1, len(text) - 1))
        return kind, text[:cut] + draw(st.sampled_from(["= =", "[[", "\"", "x = [1,", "]"]))
    if kind == "replace":
        key = draw(st.sampled_from(sorted(case[section])))
        case[section][key] = draw(WRONG.filter(lambda v, key=key: not _expensive(key, v)))
    elif kind == "drop":
        del case[section][draw(st.sampled_from(sorted(case[section])))]
    elif kind == "unknown":
        case[section][draw(st.sampled_from(["gama", "Radius", "dtt", "x", "hh"]))] = 1.0
    elif kind == "contradict":
        case["model"]["beta"] = draw(st.floats(0.1, 2.0))
    else:
        case[draw(st.sampled_from([section, "extra"]))] = draw(WRONG)
    return kind, to_toml(case)


@settings(max_examples=int(os.environ.get("FEM_GRANULAR_FUZZ_EXAMPLES", 150)), deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(malformed_cases())
def test_malformed_case_files_never_traceback(tmp_path, capsys, example):
    """Exit 2 with one paragraph and no run folder; or, when the mutation happened to be
    a valid case (e.g. a different seed), a normal run (exit 0) or a caught blow-up (3)."""
    kind, text = example
    case_file, out = tmp_path / "bad.toml", tmp_path / "out"
    case_file.write_text(text)
    if out.exists():        # hypothesis reuses tmp_path across examples
        shutil.rmtree(out)
    code = main(["run", str(case_file), "-o", str(out), "-q"])
    err = capsys.readouterr().err
    RESULTS[f"exit {code}"] = RESULTS.get(f"exit {code}", 0) + 1
    assert code in (0, 2, 3), err
    assert "Traceback" not in err
    if code == 2:
        assert err.startswith("fem-granular: error: ") and err.count("\n") == 1, err
        assert not out.exists()
    if kind in ("unknown", "contradict", "broken"):     # never valid
        assert code == 2, text


def test_report_how_many_inputs_were_tried():
    """Printed with -s; the counts go into docs/reliability.md."""
    if not RESULTS:
        pytest.skip("the property test was deselected")
    print("malformed case files tried:", sum(RESULTS.values()), RESULTS)
    assert sum(RESULTS.values()) >= min(100, int(os.environ.get("FEM_GRANULAR_FUZZ_EXAMPLES",
                                                                150)))


BAD_MESHES = {
    "truncated": lambda p: p.write_bytes(b"$MeshFormat\n2.2 0 8\n$EndMeshFormat\n$Nodes\n3\n1 0"),
    "3d": lambda p: meshio.write(p, meshio.Mesh(
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), [("tetra", [[0, 1, 2, 3]])]),
        file_format="gmsh22"),
    "no-triangles": lambda p: meshio.write(p, meshio.Mesh(
        np.array([[0, 0, 0], [1, 0, 0.0]]), [("line", [[0, 1]])]), file_format="gmsh22"),
    "degenerate": lambda p: meshio.write(p, meshio.Mesh(
        np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0.0]]),
        [("triangle", [[0, 1, 2], [0, 1, 3]])]), file_format="gmsh22"),
}


@pytest.mark.parametrize("name", sorted(BAD_MESHES))
def test_broken_mesh_files_exit_2(tmp_path, capsys, name):
    BAD_MESHES[name](tmp_path / "bad.msh")
    text = to_toml({**TINY, "container": {"shape": "file", "path": "bad.msh"}})
    (tmp_path / "case.toml").write_text(text)
    code = main(["run", str(tmp_path / "case.toml"), "-o", str(tmp_path / "out"), "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "bad.msh" in err and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_mesh_without_physical_tags_is_accepted(tmp_path):
    """Every wall is no-flux, so the solver needs no boundary tags: the wall is found as
    the edges with one triangle. A tag-free mesh runs."""
    pts = np.array([[x, y, 0.0] for y in range(4) for x in range(4)])
    tri = [[i + 4 * j, i + 1 + 4 * j, i + 5 + 4 * j] for j in range(3) for i in range(3)]
    tri += [[i + 4 * j, i + 5 + 4 * j, i + 4 + 4 * j] for j in range(3) for i in range(3)]
    meshio.write(tmp_path / "plain.msh", meshio.Mesh(pts, [("triangle", np.array(tri))]),
                 file_format="gmsh22")
    text = to_toml({**TINY, "container": {"shape": "file", "path": "plain.msh"},
                    "initial": {"psi": "flat"}})
    (tmp_path / "case.toml").write_text(text)
    assert main(["run", str(tmp_path / "case.toml"), "-o", str(tmp_path / "out"), "-q"]) == 0


@pytest.fixture(scope="module")
def good_msh(tmp_path_factory):
    from fem_granular.mesh_sizes import MeshOptions
    from fem_granular.meshing import generate_mesh
    from fem_granular.shapes import ContainerSpec
    d = tmp_path_factory.mktemp("msh")
    src = generate_mesh(ContainerSpec("disk", radius=3.0), MeshOptions(h=1.0))
    m = meshio.read(src)
    path = d / "good.msh"
    meshio.write(path, m, file_format="gmsh22", binary=False)
    return path


MESH_RESULTS: dict[str, int] = {}


@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(st.data())
def test_generated_broken_meshes_never_traceback(tmp_path, capsys, good_msh, data):
    """Broken variants of a real mesh file: truncated at a random byte, nodes lifted out of
    the plane, triangles collapsed onto an edge, triangles flipped, or elements dropped.
    Each either still is a usable mesh (exit 0) or is refused with exit 2."""
    text = good_msh.read_text()
    kind = data.draw(st.sampled_from(["truncate", "lift", "collapse", "flip", "drop"]))
    if kind == "truncate":
        text = text[:data.draw(st.integers(0, len(text) - 1))]
        (tmp_path / "bad.msh").write_text(text)
    else:
        m = meshio.read(good_msh)
        tri = m.cells_dict["triangle"].copy()
        idx = data.draw(st.lists(st.integers(0, len(tri) - 1), min_size=1, max_size=4))
        if kind == "lift":
            m.points[tri[idx, 0], 2] += data.draw(st.floats(0.01, 10.0))
        elif kind == "collapse":
            tri[idx, 2] = tri[idx, 1]
        elif kind == "flip":
            tri[idx] = tri[idx][:, ::-1]
        else:
            tri = np.delete(tri, idx, axis=0)
        meshio.write(tmp_path / "bad.msh", meshio.Mesh(m.points, [("triangle", tri)]),
                     file_format="gmsh22")
    (tmp_path / "case.toml").write_text(to_toml(
        {**TINY, "container": {"shape": "file", "path": "bad.msh"}, "initial": {"psi": "flat"}}))
    out = tmp_path / "out"
    if out.exists():
        shutil.rmtree(out)
    code = main(["run", str(tmp_path / "case.toml"), "-o", str(out), "-q"])
    err = capsys.readouterr().err
    MESH_RESULTS[f"{kind}: exit {code}"] = MESH_RESULTS.get(f"{kind}: exit {code}", 0) + 1
    assert code in (0, 2) and "Traceback" not in err, err
    if code == 2:
        assert "bad.msh" in err and not out.exists()
    if kind in ("lift", "collapse", "flip"):
        assert code == 2


def test_report_broken_meshes_tried():
    if not MESH_RESULTS:
        pytest.skip("the property test was deselected")
    print("broken meshes tried:", sum(MESH_RESULTS.values()), MESH_RESULTS)
    assert sum(MESH_RESULTS.values()) >= 30
