"""The Python API a notebook uses: ``fg.run`` with trackers and frames in memory, pictures of
an in-memory run, Ctrl-C that stops the cell after the checkpoint, ``fg.resume``, the
README's Python snippet (run verbatim) and the example script (issue 13, part 6)."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import press_ctrl_c_at

import fem_granular as fg
from fem_granular.errors import CaseError
from fem_granular.render import BACKGROUND, render_frame, render_frames
from fem_granular.runfolder import read_pvd, read_status

ROOT = Path(__file__).resolve().parents[1]

# The Fig. 2 model above gamma_c on a small disk: 80 steps, 9 saved frames, a growing state.
CASE = {
    "model": {"gamma": 1.85, "omega": 1.0, "b": 2.0, "alpha": 1.0, "eta": 2.78, "mu": 0.527},
    "container": {"shape": "disk", "radius": 6.0},
    "mesh": {"h": 0.8},
    "initial": {"psi": "gaussians", "bumps": [{"x": 1.0, "y": 0.0, "amplitude": 1.5,
                                               "width": 3.0}]},
    "time": {"dt": 0.25, "t_end": 20.0},
    "output": {"folder": "unused", "save_every": 2.5},
}


def test_frames_in_memory_match_the_diagnostics_and_the_final_state():
    r = fg.run(CASE, write=False)
    assert len(r.frames) == len(r.diagnostics["t"]) == 9
    assert [f.t for f in r.frames] == list(r.diagnostics["t"])
    last = r.frames[-1]
    np.testing.assert_array_equal(last.psi, r.psi)       # the same numbers, not a copy's
    np.testing.assert_array_equal(last.rho, r.rho)
    # |psi| by hypot against sqrt(u^2 + v^2): the same to a couple of roundings
    assert np.max(np.abs(last.psi)) == pytest.approx(r.diagnostics["max_abs_psi"][-1],
                                                     rel=4 * np.finfo(float).eps)
    assert not np.array_equal(r.frames[0].psi, last.psi)


def test_frames_are_not_kept_when_written_unless_asked(tmp_path):
    case = {**CASE, "output": {**CASE["output"], "folder": str(tmp_path / "a")}}
    written = fg.run(case)
    assert written.kept == [] and len(written.frames) == 9     # these read the folder
    case["output"]["folder"] = str(tmp_path / "b")
    assert len(fg.run(case, keep_frames=True).kept) == 9


def test_trackers_are_called_at_their_simulated_times():
    seen, fine = [], []
    r = fg.run(CASE, write=False, trackers=[lambda t, s: seen.append((t, s.step)),
                                            (1.0, lambda t, s: fine.append(t))])
    assert [t for t, _ in seen] == list(r.diagnostics["t"])       # each saved frame
    assert [step for _, step in seen] == [round(t / 0.25) for t, _ in seen]
    assert fine == [float(k) for k in range(21)]                   # every 1.0, from t = 0


def test_bad_trackers_are_case_errors():
    with pytest.raises(CaseError, match="not callable"):
        fg.run(CASE, write=False, trackers=["plot"])
    with pytest.raises(CaseError, match="whole number of time steps"):
        fg.run(CASE, write=False, trackers=[(0.3, lambda t, s: None)])   # dt = 0.25


def test_an_in_memory_run_renders(tmp_path):
    r = fg.run(CASE, write=False)
    pic = render_frame(r, "abs_psi", frame=-1, out=tmp_path / "a.png", size=200)
    assert pic.path.is_file()
    img = pic.image.reshape(-1, 3)
    inside = ~np.all(img == BACKGROUND, axis=1)
    assert inside.mean() > 0.2               # the disk fills much of the panel
    assert len(np.unique(img[inside], axis=0)) > 20    # and is shaded, not one colour
    assert render_frame(r, "abs_psi").path is None       # drawn, not written
    with pytest.raises(fg.InputError, match="output path"):
        render_frames(r, "abs_psi")          # files, but no folder to put them in


def test_ctrl_c_in_a_notebook_raises_after_the_checkpoint(tmp_path, monkeypatch):
    """A KeyboardInterrupt (Ctrl-C in a notebook, no signal handlers) must stop the cell,
    not return silently, and only after the state is saved; fg.resume then finishes."""
    case = {**CASE, "output": {**CASE["output"], "folder": str(tmp_path / "run")}}
    press_ctrl_c_at(monkeypatch, 10.0)      # one press of Ctrl-C
    with pytest.raises(KeyboardInterrupt, match="fem_granular.resume"):
        fg.run(case)
    monkeypatch.undo()
    assert read_status(tmp_path / "run")["status"] == "interrupted"
    r = fg.resume(tmp_path / "run")
    assert r.status == "completed" and read_pvd(tmp_path / "run")[-1][0] == 20.0
    reference = fg.run(CASE, write=False)
    np.testing.assert_array_equal(r.state.U, reference.state.U)


def test_ctrl_c_with_signals_caught_returns_the_run(tmp_path):
    """The CLI's way: the signal is caught, the run returns with status interrupted."""
    case = {**CASE, "output": {**CASE["output"], "folder": str(tmp_path / "run")}}
    sent = []

    def once(t, state):
        if t >= 10.0 and not sent:
            sent.append(t)
            signal.raise_signal(signal.SIGINT)

    r = fg.run(case, catch_signals=True, trackers=[once])
    assert r.status == "interrupted" and r.state.t == 10.0


def python_snippet() -> str:
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1, "the README has one Python snippet, run here verbatim"
    return blocks[0]


def test_readme_snippet_runs_as_a_script(tmp_path):
    script = tmp_path / "snippet.py"
    script.write_text(python_snippet())
    p = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr


def test_example_script_runs(tmp_path):
    """examples/parameter_scan.py, in its quick mode: a scan, a live plot, a picture."""
    p = subprocess.run([sys.executable, str(ROOT / "examples" / "parameter_scan.py"),
                        "--quick", "--out", str(tmp_path)], capture_output=True, text=True,
                       timeout=600)
    assert p.returncode == 0, p.stderr
    for name in ("scan.png", "live.png", "picture.png"):
        assert (tmp_path / name).stat().st_size > 1000, name
    assert "gamma" in p.stdout
