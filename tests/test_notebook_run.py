"""One run object for notebooks: a finished ``fg.run`` (written or in memory) and a folder
opened with ``fg.open_run`` read the same way (``times``, ``frames``, ``frame(k)``,
``field(name)``, ``diagnostics``, ``case``, ``mesh``); the diagnostics plot takes any of
them, and anything else is refused in one paragraph; a tracker's StopIteration ends the
run cleanly, records why, and the run resumes into the uninterrupted one.

References are independent paths: the in-memory run against the folder written by
another run of the same case (exact equality: the same arithmetic), the figure's lines
against the table they plot.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import fem_granular as fg
from fem_granular.plots import DiagnosticsError, diagnostics_figure
from fem_granular.runfolder import FIELDS, RunFolderError, read_status

# The Fig. 2 model above gamma_c on a small disk (about 150 nodes): 24 steps, 7 frames.
CASE = {
    "model": {"gamma": 1.85, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527},
    "container": {"shape": "disk", "radius": 6.0},
    "mesh": {"h": 0.8},
    "initial": {"psi": "gaussians",
                "bumps": [{"x": 1.0, "y": 0.0, "amplitude": 1.5, "width": 3.0}]},
    "time": {"dt": 0.25, "t_end": 6.0},
    "output": {"save_every": 1.0},
}


@pytest.fixture(scope="module")
def memory():
    return fg.run(CASE, write=False)


def _written(tmp_path, **kw):
    return fg.run(dict(CASE, output=dict(CASE["output"], folder=str(tmp_path / "run"))), **kw)


def test_a_run_in_memory_and_its_folder_read_the_same(memory, tmp_path):
    written = _written(tmp_path)          # frames on disk only (keep_frames is off)
    opened = fg.open_run(tmp_path / "run")
    assert memory.times == written.times == opened.times == tuple(map(float, range(7)))
    n = len(memory.points)
    for name in FIELDS:
        field = memory.field(name)
        assert field.shape == (7, n)
        np.testing.assert_array_equal(field, written.field(name))
        np.testing.assert_array_equal(field, opened.field(name))
    np.testing.assert_array_equal(opened.field("psi")[-1], memory.psi)
    np.testing.assert_array_equal(memory.frame(-1).rho, opened.frames[-1].rho)
    assert [f.t for f in opened.frames[::3]] == [0.0, 3.0, 6.0]
    for k, v in memory.diagnostics.items():
        if k != "wall_time":
            np.testing.assert_array_equal(opened.diagnostics[k], v, err_msg=k)
    assert dataclasses.replace(opened.case, source=None) == written.case
    assert opened.status == "completed"
    np.testing.assert_array_equal(opened.mesh.points, memory.mesh.points)
    np.testing.assert_array_equal(opened.mesh.triangles, memory.mesh.triangles)
    with pytest.raises(RunFolderError, match="numbered 0..6"):
        opened.frame(7)
    with pytest.raises(RunFolderError, match="re_psi, im_psi, abs_psi, rho"):
        memory.field("pressure")


def test_the_same_frame_from_a_written_run_its_folder_and_memory(memory, tmp_path):
    """Before, ``frames`` of a run written without keep_frames was an empty list."""
    written = _written(tmp_path)
    opened = fg.open_run(written.folder)
    assert written.kept == [] and len(written.frames) == len(opened.frames) == 7
    for k in (0, 3, -1):
        frames = (written.frames[k], opened.frames[k], memory.frames[k], memory.frame(k))
        for f in frames[1:]:
            assert f.t == frames[0].t
            for a, b in ((f.points, frames[0].points), (f.triangles, frames[0].triangles),
                         (f.psi, frames[0].psi), (f.rho, frames[0].rho)):
                np.testing.assert_array_equal(a, b)
    assert [f.t for f in written.frames[::3]] == [0.0, 3.0, 6.0]
    np.testing.assert_array_equal(written.frames[-1].psi, written.psi)
    assert memory.frames[-1] is memory.kept[-1]          # in memory: the kept frame itself
    # a notebook shows the repr of a run: one line, not the 250 kB of its arrays
    assert repr(memory) == "<run in memory: completed at t = 6, 7 frames>"
    assert repr(written) == f"<run {written.folder}: completed at t = 6, 7 frames>"


@pytest.mark.parametrize("kind", ["run", "series", "view"])
def test_the_diagnostics_figure_takes_any_run_object(memory, tmp_path, kind):
    run = {"run": memory, "series": memory.series(),
           "view": fg.open_run(_written(tmp_path).folder) if kind == "view" else None}[kind]
    fig = diagnostics_figure(run)
    drift = fig.axes[0].lines[0]
    np.testing.assert_array_equal(drift.get_xdata(), memory.diagnostics["t"])
    np.testing.assert_array_equal(drift.get_ydata(), memory.diagnostics["mass_drift"])


@pytest.mark.parametrize("thing", [{"t": np.zeros(100_000)}, np.zeros((300, 300)), 42])
def test_anything_else_is_one_paragraph_naming_its_type(thing):
    """Before, a plot of a run in memory failed with the repr of the run (30 kB)."""
    with pytest.raises(DiagnosticsError) as err:
        diagnostics_figure(thing)
    message = str(err.value)
    assert "\n" not in message and len(message) < 300, message
    assert type(thing).__name__ in message and "fem_granular.open_run" in message


def test_stop_iteration_from_a_tracker_ends_the_run_and_it_resumes(memory, tmp_path):
    def steady_enough(t, state):
        if t >= 2.5:
            raise StopIteration("max |psi| settled")

    stopped = _written(tmp_path, trackers=[(0.5, steady_enough)])
    assert stopped.status == "stopped" and "max |psi| settled" in stopped.message
    assert "t = 2.5" in stopped.message and stopped.state.t == 2.5
    status = read_status(tmp_path / "run")
    assert status["status"] == "stopped" and status["t"] == 2.5
    assert stopped.times[-1] == 2.5              # the stop frame, as at any stop
    resumed = fg.resume(tmp_path / "run")
    assert resumed.status == "completed" and resumed.times == memory.times
    np.testing.assert_array_equal(resumed.state.U, memory.state.U)
    np.testing.assert_array_equal(resumed.field("rho"), memory.field("rho"))


def test_plot_diagnostics_of_a_run_in_memory_needs_an_output(memory, tmp_path):
    from fem_granular.plots import plot_diagnostics

    with pytest.raises(DiagnosticsError, match="give out=") as err:
        plot_diagnostics(memory)
    assert "\n" not in str(err.value)
    assert plot_diagnostics(memory, tmp_path / "d.png").stat().st_size > 1000
    view = fg.open_run(_written(tmp_path).folder)
    assert plot_diagnostics(view) == tmp_path / "run" / "images" / "diagnostics.png"


def test_stop_when_steady_ends_a_decaying_run(tmp_path):
    """Below onset (gamma = 1 < gamma_c) psi decays and rho relaxes to uniform: the run
    stops long before t_end, once nothing changes by 1e-4 of its size per unit time."""
    case = dict(CASE, model=dict(CASE["model"], gamma=1.0), time={"dt": 0.25, "t_end": 200.0})
    r = fg.run(case, write=False, trackers=[(1.0, fg.StopWhenSteady(1e-4))])
    assert r.status == "stopped" and "steady" in r.message and r.state.t < 200.0
    assert r.times[-1] == r.state.t
    drift = np.max(np.abs(r.field("rho")[-1] - r.field("rho")[-2]))
    assert drift < 1e-4 * np.max(np.abs(r.field("rho")[-1]))   # steady as claimed
    with pytest.raises(ValueError, match="positive"):
        fg.StopWhenSteady(0.0)
