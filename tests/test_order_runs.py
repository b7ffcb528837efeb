"""``[mesh] order`` 2-4 through the commands: run, exact resume after a stop, analyze,
render, the files ParaView and pyvista read, and bad orders refused."""

from __future__ import annotations

import subprocess
import sys

import meshio
import numpy as np
import pytest
from conftest import press_ctrl_c_at

import fem_granular as fg
from fem_granular.runfolder import read_pvd, read_status

CASE = {
    "model": {"gamma": 1.8, "omega": 1.0, "b": 2.0, "alpha": 1.0, "mu": 0.527, "eta": 2.78},
    "container": {"shape": "disk", "radius": 12.0},
    "mesh": {"h": 2.0, "order": 3},
    "initial": {"psi": "gaussians",
                "bumps": [{"x": 0.0, "y": 0.0, "amplitude": 1.5, "width": 4.0}]},
    "time": {"dt": 0.5, "t_end": 10.0},
    "output": {"folder": "unused", "save_every": 2.5},
}


def _case(folder, **mesh) -> dict:
    return {**CASE, "mesh": {**CASE["mesh"], **mesh}, "output": {**CASE["output"],
                                                                "folder": str(folder)}}


@pytest.mark.parametrize("order", [2, 4])
def test_a_run_at_each_order_conserves_mass_and_writes_the_element_lattice(order, tmp_path):
    r = fg.run(_case(tmp_path / "run", order=order))
    assert r.status == "completed"
    mass = r.diagnostics["mass"]
    assert np.abs(mass - mass[0]).max() < 1e-12 * mass[0]
    # the frames: every dof a point, p^2 triangles an element; meshio reads them
    frame = meshio.read(next((tmp_path / "run" / "frames").glob("*.vtu")))
    sim = fg.build(_case(tmp_path / "x", order=order))
    assert len(frame.points) == sim.ops.n_nodes
    assert len(frame.cells_dict["triangle"]) == order**2 * len(sim.geometry.triangles)
    # mesh.msh is a Gmsh mesh of triangles of the order, on the dofs
    msh = meshio.read(tmp_path / "run" / "mesh.msh")
    assert len(msh.points) == sim.ops.n_nodes
    assert {"triangle6": 2, "triangle15": 4}[next(
        c.type for c in msh.cells if c.type.startswith("triangle"))] == order


def test_stopped_and_resumed_run_is_bit_identical(tmp_path, monkeypatch):
    """The P3 operators are rebuilt from mesh.msh to the last bit: a run stopped at t = 5
    and resumed ends where an uninterrupted one does, bit for bit."""
    case = _case(tmp_path / "run")
    press_ctrl_c_at(monkeypatch, 5.0)
    with pytest.raises(KeyboardInterrupt):
        fg.run(case)
    monkeypatch.undo()
    assert read_status(tmp_path / "run")["status"] == "interrupted"
    r = fg.resume(tmp_path / "run")
    assert r.status == "completed" and read_pvd(tmp_path / "run")[-1][0] == 10.0
    reference = fg.run(case, write=False)
    np.testing.assert_array_equal(r.state.U, reference.state.U)
    np.testing.assert_array_equal(r.state.rho, reference.state.rho)


def test_analyze_and_render_read_a_p3_run(tmp_path):
    pytest.importorskip("pyvista")
    folder = tmp_path / "run"
    fg.run(_case(folder))
    cli = [sys.executable, "-m", "fem_granular.cli"]
    out = subprocess.run([*cli, "analyze", str(folder)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "1 oscillon" in out.stdout
    png = tmp_path / "a.png"
    out = subprocess.run([*cli, "render", str(folder), "-o", str(png)], capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stderr
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize("order", [0, 5, 1.5, "2"])
def test_a_bad_order_is_refused_naming_the_key(order, tmp_path):
    with pytest.raises(fg.CaseError, match=r"\[mesh\] order"):
        fg.run(_case(tmp_path / "run", order=order), write=False)
