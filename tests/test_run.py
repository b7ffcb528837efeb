"""End-to-end tests of the user's path: a case file to a run folder, through the CLI and the API.

Every check is against what must hold (file formats that read back, counts that follow from
the case, the discrete mass the scheme conserves, the linear theory's closed forms), not
against output printed by an earlier run. Cases are small (disk of radius 5, h = 1) so the
whole file runs in seconds.
"""

from __future__ import annotations

import copy
import csv
import hashlib
import json
import math
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import meshio
import numpy as np
import pytest

import fem_granular as fg
from fem_granular.case import load_case
from fem_granular.cli import main
from fem_granular.diagnostics import COLUMNS
from fem_granular.meshing import CACHE_ENV, build_mesh
from fem_granular.pde import PSI_MAX, RHO_NEGATIVE_TOL
from fem_granular.runfolder import CSV_COLUMNS
from fem_granular.stepper import IMEXStepper
from fem_granular.triangulation import load_mesh

FIELDS = ("re_psi", "im_psi", "abs_psi", "rho")

# The Fig. 2 parameters (Tsimring & Aranson 1997) on a small disk, seeded with noise.
# dt = 0.5 and save_every = 2 are exact binary fractions: the saved times are exact.
BASE: dict = {
    "model": {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527},
    "container": {"shape": "disk", "radius": 5.0},
    "mesh": {"h": 1.0},
    "initial": {"psi": "noise", "amplitude": 0.1, "seed": 3},
    "time": {"dt": 0.5, "t_end": 10.0},
    "output": {"folder": "out", "save_every": 2.0},
}

# Found by trying: gamma far above threshold with dt = 1 makes the explicit terms overshoot
# after a few good steps (|psi| > PSI_MAX or rho < 0 at step 3), so the last good state is
# not the initial one; save_every = 3 steps means that state is not on the save stride.
# The large shift keeps the implicit part decaying, so the case passes the dt check of
# simulation.check_step_size and the failure is the explicit terms'.
BLOWUP: dict = {
    **copy.deepcopy(BASE),
    "model": {**BASE["model"], "gamma": 5.0},
    "initial": {"psi": "noise", "amplitude": 0.1, "seed": 1},
    "time": {"dt": 1.0, "t_end": 21.0, "shift": 4.0},
    "output": {"folder": "out", "save_every": 3.0},
}


# --------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="session", autouse=True)
def _private_mesh_cache(tmp_path_factory):
    """Meshes go to a temporary cache, also for subprocesses (they inherit os.environ)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv(CACHE_ENV, str(tmp_path_factory.mktemp("mesh-cache")))
        yield


def case_with(base: dict = BASE, **sections: dict) -> dict:
    """A deep copy of ``base`` with the keys of ``sections`` merged into its sections."""
    case = copy.deepcopy(base)
    for name, keys in sections.items():
        case.setdefault(name, {}).update(keys)
    return case


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # an ASCII JSON string is a TOML basic string
    raise TypeError(value)


def toml_text(case: dict) -> str:
    lines = []
    for section, table in case.items():
        lines.append(f"[{section}]")
        lines += [f"{key} = {_toml_value(value)}" for key, value in table.items()]
        lines.append("")
    return "\n".join(lines)


def write_case(path: Path, case: dict) -> Path:
    path.write_text(toml_text(case))
    return path


def n_frames(case: dict) -> int:
    ratio = case["time"]["t_end"] / case["output"]["save_every"]
    assert ratio == int(ratio)
    return int(ratio) + 1


def file_hashes(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def read_pvd(folder: Path) -> list[tuple[float, str]]:
    root = ET.parse(folder / "run.pvd").getroot()
    assert root.get("type") == "Collection"
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


def read_csv(folder: Path) -> tuple[list[str], dict[str, np.ndarray]]:
    with (folder / "diagnostics.csv").open(newline="") as fh:
        reader = csv.DictReader(fh)
        rows = list(reader)
        header = list(reader.fieldnames or [])
    return header, {k: np.array([float(r[k]) for r in rows]) for k in header}


def lumped_mass(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """P1 lumped mass: a third of each triangle's area to each of its nodes."""
    p0, p1, p2 = (points[triangles[:, k]] for k in range(3))
    area = 0.5 * np.abs((p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1])
                        - (p1[:, 1] - p0[:, 1]) * (p2[:, 0] - p0[:, 0]))
    m = np.zeros(len(points))
    for k in range(3):
        np.add.at(m, triangles[:, k], area / 3.0)
    return m


def check_run_folder(folder: Path, case_file: Path, case: dict) -> None:
    """Everything a completed run folder must hold, checked against the case."""
    assert (folder / "case.toml").is_file()
    assert (folder / "mesh.msh").is_file()
    assert (folder / "run.pvd").is_file()
    assert (folder / "diagnostics.csv").is_file()
    assert not list(folder.rglob("*.tmp")), "a temporary file was left behind"

    # case.toml is the case as run: it parses back to the same case
    written, given = load_case(folder / "case.toml"), load_case(case_file)
    assert written.model == given.model
    assert written.time == given.time
    assert written.container == given.container
    assert written.mesh == given.mesh
    assert written.initial == given.initial

    # frames: t_end / save_every + 1 of them, listed in order by the PVD
    count = n_frames(case)
    frame_files = sorted((folder / "frames").glob("*.vtu"))
    assert len(frame_files) == count
    pvd = read_pvd(folder)
    assert len(pvd) == count
    assert [folder / f for _, f in pvd] == frame_files
    save_every, dt = case["output"]["save_every"], case["time"]["dt"]
    times = [t for t, _ in pvd]
    assert times == [k * save_every for k in range(count)]

    # diagnostics: the documented columns, one row per frame, same times as the PVD
    header, diag = read_csv(folder)
    assert header == list(CSV_COLUMNS)
    assert diag["t"].tolist() == times
    stride = round(save_every / dt)
    assert diag["step"].tolist() == [k * stride for k in range(count)]
    assert np.all(np.abs(diag["mass_drift"]) < 1e-12)
    assert np.all(np.diff(diag["wall_time"]) >= 0)

    # the mesh file is in the node order of the frames
    mesh = load_mesh(folder / "mesh.msh", renumber=False)
    m = lumped_mass(mesh.points, mesh.triangles)
    mu = case["model"]["mu"]
    assert diag["mass"][0] == pytest.approx(mu * m.sum(), rel=1e-12)
    for k, path in enumerate(frame_files):
        frame = meshio.read(path)
        assert len(frame.points) == len(mesh.points)
        np.testing.assert_array_equal(frame.points[:, :2], mesh.points)
        assert set(FIELDS) <= set(frame.point_data)
        f = {name: np.asarray(frame.point_data[name]) for name in FIELDS}
        for name in FIELDS:
            assert f[name].shape == (len(mesh.points),)
            assert np.all(np.isfinite(f[name]))
        np.testing.assert_array_equal(f["abs_psi"], np.hypot(f["re_psi"], f["im_psi"]))
        # the CSV row describes this very frame
        assert diag["min_rho"][k] == f["rho"].min()
        assert diag["max_rho"][k] == f["rho"].max()
        assert diag["max_abs_psi"][k] == pytest.approx(f["abs_psi"].max(), rel=1e-12)
        # mass conserved by the frames themselves, with an independently built lumped mass
        assert m @ f["rho"] == pytest.approx(diag["mass"][0], rel=1e-12)


# --------------------------------------------------------------------------------------
# 1. A run through the CLI writes a complete, self-consistent run folder
# --------------------------------------------------------------------------------------


def test_cli_run_writes_run_folder(tmp_path, monkeypatch, capsys):
    """Default folder from [output] folder, relative to the working directory."""
    monkeypatch.chdir(tmp_path)
    case_file = write_case(tmp_path / "disk.toml", BASE)
    assert main(["run", str(case_file), "-q"]) == 0
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    assert "completed" in out
    check_run_folder(tmp_path / "out", case_file, BASE)


def test_subprocess_run_writes_run_folder(tmp_path):
    case_file = write_case(tmp_path / "disk.toml", BASE)
    folder = tmp_path / "elsewhere" / "run1"
    proc = subprocess.run(
        [sys.executable, "-m", "fem_granular", "run", str(case_file), "-o", str(folder), "-q"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    check_run_folder(folder, case_file, BASE)
    assert not (tmp_path / "out").exists(), "-o must replace [output] folder"


def test_pyvista_reads_the_time_series(tmp_path):
    pv = pytest.importorskip("pyvista")
    case_file = write_case(tmp_path / "disk.toml", BASE)
    folder = tmp_path / "run"
    assert main(["run", str(case_file), "-o", str(folder), "-q"]) == 0
    reader = pv.get_reader(str(folder / "run.pvd"))
    _, diag = read_csv(folder)
    assert list(reader.time_values) == diag["t"].tolist()
    n_nodes = len(load_mesh(folder / "mesh.msh", renumber=False).points)
    reader.set_active_time_value(reader.time_values[-1])
    data = reader.read()
    block = data[0] if isinstance(data, pv.MultiBlock) else data
    assert block.n_points == n_nodes
    assert set(FIELDS) <= set(block.point_data.keys())
    rho = np.asarray(block.point_data["rho"])
    assert rho.min() == diag["min_rho"][-1]
    last = meshio.read(folder / read_pvd(folder)[-1][1])
    np.testing.assert_array_equal(np.asarray(block.point_data["re_psi"]),
                                  last.point_data["re_psi"])


def test_saved_times_with_a_step_that_is_not_a_binary_fraction(tmp_path):
    """dt = 0.1: the saved times are k * save_every to round-off, the CSV and PVD agree."""
    case = case_with(time={"dt": 0.1, "t_end": 2.0}, output={"save_every": 0.5})
    case_file = write_case(tmp_path / "disk.toml", case)
    folder = tmp_path / "run"
    assert main(["run", str(case_file), "-o", str(folder), "-q"]) == 0
    times = [t for t, _ in read_pvd(folder)]
    _, diag = read_csv(folder)
    assert diag["t"].tolist() == times
    assert diag["step"].tolist() == [0, 5, 10, 15, 20]
    np.testing.assert_allclose(times, [0.0, 0.5, 1.0, 1.5, 2.0], rtol=0, atol=1e-12)


def test_last_frame_is_t_end_when_save_every_does_not_divide_it(tmp_path):
    """t_end = 10, save_every = 3: frames at 0, 3, 6, 9 and the final state at 10."""
    case = case_with(output={"save_every": 3.0})
    case_file = write_case(tmp_path / "disk.toml", case)
    folder = tmp_path / "run"
    assert main(["run", str(case_file), "-o", str(folder), "-q"]) == 0
    times = [t for t, _ in read_pvd(folder)]
    _, diag = read_csv(folder)
    assert times == diag["t"].tolist() == [0.0, 3.0, 6.0, 9.0, 10.0]
    assert diag["step"].tolist() == [0, 6, 12, 18, 20]
    assert len(list((folder / "frames").glob("*.vtu"))) == 5


# --------------------------------------------------------------------------------------
# 2. Existing folders are never replaced silently
# --------------------------------------------------------------------------------------


def test_second_run_needs_overwrite(tmp_path, capsys):
    case_file = write_case(tmp_path / "disk.toml", BASE)
    folder = tmp_path / "run"
    assert main(["run", str(case_file), "-o", str(folder), "-q"]) == 0
    before = file_hashes(folder)
    capsys.readouterr()

    assert main(["run", str(case_file), "-o", str(folder), "-q"]) == 2
    out, err = capsys.readouterr()
    assert str(folder) in err
    assert "--overwrite" in err
    assert "Traceback" not in err
    assert file_hashes(folder) == before

    # --overwrite replaces the whole run: a case with fewer frames leaves no stale ones
    fewer = case_with(output={"save_every": 5.0})
    write_case(case_file, fewer)
    assert main(["run", str(case_file), "-o", str(folder), "-q", "--overwrite"]) == 0
    check_run_folder(folder, case_file, fewer)
    assert len(list((folder / "frames").iterdir())) == n_frames(fewer) == 3


@pytest.mark.parametrize("overwrite", [False, True], ids=["plain", "overwrite"])
def test_unrelated_folder_is_never_emptied(tmp_path, capsys, overwrite):
    case_file = write_case(tmp_path / "disk.toml", BASE)
    folder = tmp_path / "thesis"
    folder.mkdir()
    (folder / "chapter1.tex").write_text("Precious work.\n")
    before = file_hashes(folder)
    argv = ["run", str(case_file), "-o", str(folder), "-q"] + (["--overwrite"] * overwrite)
    assert main(argv) == 2
    _, err = capsys.readouterr()
    assert str(folder) in err
    assert "Traceback" not in err
    assert file_hashes(folder) == before
    assert sorted(p.name for p in folder.iterdir()) == ["chapter1.tex"]


def test_output_path_that_is_a_file_is_refused(tmp_path, capsys):
    case_file = write_case(tmp_path / "disk.toml", BASE)
    target = tmp_path / "results.txt"
    target.write_text("not a folder\n")
    assert main(["run", str(case_file), "-o", str(target), "-q"]) == 2
    _, err = capsys.readouterr()
    assert str(target) in err
    assert target.read_text() == "not a folder\n"


# --------------------------------------------------------------------------------------
# 3. Bad case files: exit 2, one paragraph naming the field, nothing written
# --------------------------------------------------------------------------------------

BAD_CASES = {
    "unknown-key": (case_with(model={"foo": 1.0}), ["[model] foo"]),
    "beta-and-eta": (case_with(model={"beta": 0.36}), ["[model] beta", "[model] eta"]),
    "negative-h": (case_with(mesh={"h": -1.0}), ["[mesh] h"]),
    "t_end-not-whole-steps": (case_with(time={"dt": 0.3}), ["[time] t_end", "dt"]),
    "save_every-not-whole-steps": (case_with(output={"save_every": 0.75}),
                                   ["[output] save_every", "dt"]),
    "broken-toml": ("[model]\ngamma = = 1.8\n", ["line 2"]),
    "missing-file": (None, ["nowhere.toml", "not found"]),
}


@pytest.mark.parametrize("name", list(BAD_CASES))
def test_bad_case_exits_2_without_traceback(tmp_path, monkeypatch, capsys, name):
    monkeypatch.chdir(tmp_path)
    case, expected = BAD_CASES[name]
    case_file = tmp_path / ("nowhere.toml" if case is None else "bad.toml")
    if isinstance(case, dict):
        write_case(case_file, case)
    elif isinstance(case, str):
        case_file.write_text(case)
    before = sorted(p.name for p in tmp_path.iterdir())
    assert main(["run", str(case_file), "-o", str(tmp_path / "run"), "-q"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert "Traceback" not in err
    text = err.strip()
    assert text.startswith("fem-granular: error:")
    assert "\n\n" not in text, "more than one paragraph"
    for piece in expected:
        assert piece in text
    assert sorted(p.name for p in tmp_path.iterdir()) == before, "something was written"


def test_bad_case_in_a_real_process(tmp_path):
    case_file = write_case(tmp_path / "bad.toml", case_with(mesh={"h": -1.0}))
    proc = subprocess.run(
        [sys.executable, "-m", "fem_granular", "run", str(case_file), "-q"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "[mesh] h" in proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


# --------------------------------------------------------------------------------------
# 4. Blow-up: exit 3, a useful message, the last good state kept
# --------------------------------------------------------------------------------------


def _assert_good_state(rho: np.ndarray, abs_psi: np.ndarray, mu: float) -> None:
    assert np.all(np.isfinite(rho)) and np.all(np.isfinite(abs_psi))
    assert abs_psi.max() <= PSI_MAX
    assert rho.min() >= -RHO_NEGATIVE_TOL * max(mu, 1.0)


def test_cli_blow_up_exits_3_and_keeps_last_good_frame(tmp_path, capsys):
    case_file = write_case(tmp_path / "blowup.toml", BLOWUP)
    folder = tmp_path / "run"
    assert main(["run", str(case_file), "-o", str(folder), "-q"]) == 3
    _, err = capsys.readouterr()
    assert "Traceback" not in err
    assert "blow-up" in err
    assert "dt" in err
    pvd = read_pvd(folder)
    _, diag = read_csv(folder)
    assert diag["t"].tolist() == [t for t, _ in pvd]
    # the message names the last good state; it is the last frame, also off the save stride
    kept = float(re.search(r"last good state, t = ([^,]+),", err).group(1))
    assert pvd[-1][0] == pytest.approx(kept, rel=1e-5)
    assert kept < BLOWUP["time"]["t_end"]
    last_step = int(diag["step"][-1])
    stride = round(BLOWUP["output"]["save_every"] / BLOWUP["time"]["dt"])
    assert last_step >= 1
    assert diag["step"].tolist() == [*range(0, last_step, stride), last_step]
    last = meshio.read(folder / pvd[-1][1])
    _assert_good_state(last.point_data["rho"], last.point_data["abs_psi"],
                       BLOWUP["model"]["mu"])
    assert np.all(np.abs(diag["mass_drift"]) < 1e-12)


def test_cli_blow_up_in_a_real_process(tmp_path):
    case = case_with(BLOWUP, time={"dt": 50.0, "t_end": 1000.0},
                     output={"save_every": 100.0}, initial={"amplitude": 3.0})
    case_file = write_case(tmp_path / "blowup.toml", case)
    proc = subprocess.run(
        [sys.executable, "-m", "fem_granular", "run", str(case_file), "-o", "run", "-q"],
        cwd=tmp_path, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 3, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "blow-up" in proc.stderr and "dt" in proc.stderr
    frames = read_pvd(tmp_path / "run")
    assert len(frames) >= 1
    last = meshio.read(tmp_path / "run" / frames[-1][1])
    _assert_good_state(last.point_data["rho"], last.point_data["abs_psi"], case["model"]["mu"])


def test_api_blow_up_raises_with_the_last_good_state(tmp_path):
    folder = tmp_path / "run"
    with pytest.raises(fg.RunBlewUp) as info:
        fg.run(BLOWUP, folder=folder)
    r = info.value.run
    assert r.status == "blew-up"
    assert "blow-up" in str(info.value) and "dt" in str(info.value)
    assert r.message == str(info.value)
    assert 1 <= r.state.step < round(BLOWUP["time"]["t_end"] / BLOWUP["time"]["dt"])
    assert np.all(np.isfinite(r.state.U)) and np.all(np.isfinite(r.state.rho))
    assert fg.build(BLOWUP).pde.check(r.state.U, r.state.rho) is None
    assert r.folder == folder
    # what was kept in memory is what was written last
    assert len(r.files) == len(r.diagnostics["t"]) == len(read_pvd(folder))
    assert r.diagnostics["t"][-1] == r.state.t == r.files[-1][0]
    last = meshio.read(folder / r.files[-1][1])
    np.testing.assert_array_equal(last.point_data["re_psi"], r.psi.real)
    np.testing.assert_array_equal(last.point_data["im_psi"], r.psi.imag)
    np.testing.assert_array_equal(last.point_data["rho"], r.rho)


def test_ctrl_c_exits_130_and_keeps_what_was_computed(tmp_path, monkeypatch, capsys):
    """A KeyboardInterrupt during step 8 (simulated) stops the run at the state after step 7."""
    real_step = IMEXStepper.step

    def step(self, state):
        if state.step == 7:
            raise KeyboardInterrupt
        return real_step(self, state)

    monkeypatch.setattr(IMEXStepper, "step", step)
    case_file = write_case(tmp_path / "disk.toml", BASE)
    folder = tmp_path / "run"
    assert main(["run", str(case_file), "-o", str(folder), "-q"]) == 130
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    assert "interrupted" in out
    pvd = read_pvd(folder)
    _, diag = read_csv(folder)
    assert [t for t, _ in pvd] == diag["t"].tolist() == [0.0, 2.0, 3.5]
    assert diag["step"].tolist() == [0, 4, 7]
    assert np.all(np.abs(diag["mass_drift"]) < 1e-12)


# --------------------------------------------------------------------------------------
# 5. fem-granular theory: the closed forms of the linear theory
# --------------------------------------------------------------------------------------


def _theory(tmp_path: Path, capsys, model: dict) -> dict[str, str]:
    case_file = write_case(tmp_path / "theory.toml", case_with(model=model))
    assert main(["theory", str(case_file)]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    values = dict(re.fullmatch(r"\s*(.+?):\s+(\S+)\s*", line).groups()
                  for line in out.splitlines() if line.strip())
    assert {"k_c", "gamma_c", "branch"} <= values.keys()
    return values


@pytest.mark.parametrize("omega, b", [(1.0, 2.0), (-1.0, -2.0)], ids=["fig2", "negative"])
def test_theory_finite_k(tmp_path, capsys, omega, b):
    mu = 0.527
    values = _theory(tmp_path, capsys, {"omega": omega, "b": b, "mu": mu})
    assert omega * b > 1 + mu
    k_c = math.sqrt((omega * b - 1 - mu) / (1 + b**2))
    gamma_c = math.sqrt((omega + b * (1 + mu)) ** 2 / (1 + b**2))
    assert values["branch"] == "finite-k"
    assert float(values["k_c"]) == pytest.approx(k_c, rel=1e-5)
    assert float(values["gamma_c"]) == pytest.approx(gamma_c, rel=1e-5)
    if omega > 0:  # the numbers the paper quotes for Fig. 2
        assert float(values["gamma_c"]) == pytest.approx(1.813, abs=5e-4)
        assert float(values["k_c"]) == pytest.approx(0.31, abs=5e-3)


@pytest.mark.parametrize("omega, b", [(1.0, 0.5), (-1.0, 2.0)], ids=["small-b", "negative-omega"])
def test_theory_uniform(tmp_path, capsys, omega, b):
    mu = 0.527
    values = _theory(tmp_path, capsys, {"omega": omega, "b": b, "mu": mu})
    assert omega * b < 1 + mu
    assert values["branch"] == "uniform"
    assert float(values["k_c"]) == 0.0
    assert float(values["gamma_c"]) == pytest.approx(math.sqrt((1 + mu) ** 2 + omega**2),
                                                     rel=1e-5)


def test_theory_of_a_bad_case_exits_2(tmp_path, capsys):
    case_file = write_case(tmp_path / "bad.toml", case_with(model={"beta": 0.36}))
    assert main(["theory", str(case_file)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "Traceback" not in err
    assert "[model] beta" in err


# --------------------------------------------------------------------------------------
# 6. The API without files
# --------------------------------------------------------------------------------------


def test_api_run_without_writing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    case = copy.deepcopy(BASE)
    del case["output"]["folder"]  # the default, runs/case, relative to the cwd
    r = fg.run(case, write=False)
    assert sorted(tmp_path.iterdir()) == [], "write=False wrote something"
    assert r.status == "completed"
    assert r.folder is None and r.files == []
    count = n_frames(case)
    assert set(r.diagnostics) == set(CSV_COLUMNS)
    for name, values in r.diagnostics.items():
        assert len(values) == count, name
    n_steps = round(case["time"]["t_end"] / case["time"]["dt"])
    assert r.state.step == n_steps
    assert r.state.t == pytest.approx(case["time"]["t_end"], rel=1e-12)
    parsed = fg.build(case).case
    n_nodes = len(build_mesh(parsed.container, parsed.mesh).points)
    assert len(r.points) == n_nodes
    assert r.psi.shape == (n_nodes,) and np.iscomplexobj(r.psi)
    assert r.rho.shape == (n_nodes,)
    assert np.all(np.abs(r.diagnostics["mass_drift"]) < 1e-12)
    assert sorted(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------------------
# 7. Progress bar
# --------------------------------------------------------------------------------------


def test_progress_bar_only_on_a_terminal(tmp_path, capsys):
    """The bar shows when stderr is a terminal (a pseudo-terminal here) and stays out of a
    batch log (stderr a file or pipe), so that logs stay clean; there a line at each tenth
    of the run shows instead (tests/test_progress.py); -q hides both."""
    import fcntl
    import pty
    import struct
    import termios

    case = case_with(time={"dt": 0.1, "t_end": 10.0}, output={"save_every": 5.0})  # 100 steps
    case_file = write_case(tmp_path / "disk.toml", case)
    leader, follower = pty.openpty()
    # a new pseudo-terminal is 0 columns wide, in which tqdm draws nothing
    fcntl.ioctl(follower, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
    p = subprocess.Popen([sys.executable, "-m", "fem_granular", "run", str(case_file), "-o",
                          str(tmp_path / "tty")], stdout=subprocess.DEVNULL, stderr=follower)
    os.close(follower)
    seen = b""
    while True:
        try:
            chunk = os.read(leader, 4096)
        except OSError:          # EIO: the child closed the terminal
            break
        if not chunk:
            break
        seen += chunk
    assert p.wait(timeout=120) == 0
    os.close(leader)
    assert b"t=" in seen and b"steps/s" in seen and b"Traceback" not in seen
    assert b"(50 %)" not in seen                  # the bar, not the lines of a batch log

    assert main(["run", str(case_file), "-o", str(tmp_path / "batch")]) == 0
    _, err = capsys.readouterr()
    assert "t=" not in err and "\r" not in err and "Traceback" not in err
    assert "t = 5 of 10 (50 %), step 50, " in err
    assert main(["run", str(case_file), "-o", str(tmp_path / "quiet"), "-q"]) == 0
    _, err = capsys.readouterr()
    assert "steps/s" not in err and "t=" not in err


# --------------------------------------------------------------------------------------
# 8. Determinism
# --------------------------------------------------------------------------------------


def test_seeded_runs_repeat_bit_for_bit():
    first, again = fg.run(BASE, write=False), fg.run(BASE, write=False)
    np.testing.assert_array_equal(first.state.U, again.state.U)
    np.testing.assert_array_equal(first.state.rho, again.state.rho)
    for name in COLUMNS:
        np.testing.assert_array_equal(first.diagnostics[name], again.diagnostics[name])

    other = fg.run(case_with(initial={"seed": 4}), write=False)
    assert other.psi.shape == first.psi.shape
    assert not np.array_equal(other.state.U, first.state.U)
    assert not np.array_equal(other.state.rho, first.state.rho)


def test_seeded_run_files_repeat_bit_for_bit(tmp_path):
    """The written fields, too, are identical between two runs of the same case."""
    case_file = write_case(tmp_path / "disk.toml", BASE)
    for name in ("a", "b"):
        assert main(["run", str(case_file), "-o", str(tmp_path / name), "-q"]) == 0
    a, b = file_hashes(tmp_path / "a"), file_hashes(tmp_path / "b")
    frames = [k for k in a if k.startswith("frames")]
    assert len(frames) == n_frames(BASE)
    for k in [*frames, "mesh.msh", "run.pvd"]:
        assert a[k] == b[k], k
    # the case as run records its own folder (-o), and nothing else differs
    texts = [(tmp_path / n / "case.toml").read_text().replace(str(tmp_path / n), "X")
             for n in ("a", "b")]
    assert texts[0] == texts[1]


def test_environment_uses_private_mesh_cache():
    cache = Path(os.environ[CACHE_ENV])
    assert cache.is_dir()
    assert Path(__file__).resolve().parents[1] not in cache.resolve().parents
